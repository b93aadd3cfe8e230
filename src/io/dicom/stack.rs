//! A stack of planes (the files of a series, or the frames of an enhanced image) → the
//! grid: sorting along the normal, duplicates, jitter, gaps, rectilinear slice axes and
//! gantry tilt. The rules are stated in the module docs of [`super`] ("Slice positions").

use super::util::tag_name;
use super::{DicomInfo, DicomReadOptions};
use crate::error::{Error, Result};
use crate::volume::Grid;
use dicom_dictionary_std::tags;
use glam::{DMat3, DVec3};
use std::path::{Path, PathBuf};

/// One plane of a stack: a single-frame file or a frame of an enhanced file.
#[derive(Clone)]
pub(super) struct Slice {
    /// File holding it.
    pub(super) path: PathBuf,
    /// How messages name it: the file (series) or `frame N` (enhanced).
    pub(super) what: String,
    /// Suffix for tag names in messages (`""` or ` of frame N`).
    pub(super) ctx: String,
    /// ImagePositionPatient.
    pub(super) pos: DVec3,
    /// `pos · n`.
    pub(super) d: f64,
    /// Frame index in the file (0 for single-frame files).
    pub(super) frame: usize,
}

/// Checked in-plane geometry shared by every plane of a stack.
pub(super) struct Plane {
    pub(super) row: DVec3,
    pub(super) col: DVec3,
    pub(super) normal: DVec3,
    pub(super) iop: Vec<f64>,
    pub(super) ps: Vec<f64>,
    pub(super) rows: u64,
    pub(super) cols: u64,
}

pub(super) fn check_plane(
    path: &Path,
    ctx: &str,
    iop: Vec<f64>,
    ps: Vec<f64>,
    rows: u64,
    cols: u64,
) -> Result<Plane> {
    if rows == 0 || cols == 0 {
        return Err(Error::header(
            path,
            tag_name(tags::ROWS),
            format!("{rows} rows × {cols} columns"),
        ));
    }
    if ps.iter().any(|&s| s <= 0.0) {
        return Err(Error::header(
            path,
            format!("{}{ctx}", tag_name(tags::PIXEL_SPACING)),
            format!("{ps:?}: expected > 0"),
        ));
    }
    let row = DVec3::new(iop[0], iop[1], iop[2]);
    let col = DVec3::new(iop[3], iop[4], iop[5]);
    if (row.length() - 1.0).abs() > 1e-3
        || (col.length() - 1.0).abs() > 1e-3
        || row.dot(col).abs() > 1e-3
    {
        return Err(Error::header(
            path,
            format!("{}{ctx}", tag_name(tags::IMAGE_ORIENTATION_PATIENT)),
            format!("{iop:?}: row and column cosines must be unit and orthogonal"),
        ));
    }
    let row = row.normalize();
    let col = col.normalize();
    Ok(Plane {
        row,
        col,
        normal: row.cross(col).normalize(),
        iop,
        ps,
        rows,
        cols,
    })
}

pub(super) fn same_iop(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-4)
}

pub(super) fn same_ps(a: &[f64], b: &[f64]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-4 * y.abs().max(1.0))
}

/// Sub-micrometre: positions this close to a uniform line are exact (as a writer that
/// computes `origin + k · step` stores them), and take the uniform path unchanged.
const EXACT_MM: f64 = 1e-4;

/// Least-squares line `y ≈ a + b·x`.
fn fit_line(x: &[f64], y: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    (my - b * mx, b)
}

/// Median of a non-empty list.
pub(super) fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

/// A gap in a stack: step `i` (between sorted slices `i` and `i + 1`) is longer than
/// `factor` × the longer of its neighbouring steps (the one neighbour at the ends). A
/// missing slice doubles a step against neighbours of the usual length; a protocol that
/// changes its spacing (1 mm steps, then 3 mm steps) has a neighbour of the new length at
/// the change, so it is no gap.
pub(super) fn gaps(steps: &[f64], factor: f64) -> Vec<(usize, f64)> {
    let n = steps.len();
    (0..n)
        .filter_map(|i| {
            let prev = if i > 0 { steps[i - 1] } else { 0.0 };
            let next = if i + 1 < n { steps[i + 1] } else { 0.0 };
            let nb = prev.max(next);
            (nb > 0.0 && steps[i] > factor * nb).then_some((i, nb))
        })
        .collect()
}

/// Sorts `slices` along the normal and derives the grid (see the module docs, "Slice
/// positions"): exact positions give today's uniform grid; positions within the jitter
/// tolerance the least-squares uniform grid, with a warning; larger irregularity a
/// rectilinear k axis at the measured positions, after the gap check. Refuses
/// duplicates, positions off a line and (unless allowed) gantry tilt. `single` is the
/// SliceThickness used for a one-plane stack. Fills the geometry fields of `info`.
pub(super) fn stack_grid(
    slices: &mut [Slice],
    plane: &Plane,
    single: Option<f64>,
    opts: &DicomReadOptions,
    info: &mut DicomInfo,
) -> Result<Grid> {
    slices.sort_by(|a, b| {
        a.d.total_cmp(&b.d)
            .then_with(|| a.path.cmp(&b.path))
            .then_with(|| a.frame.cmp(&b.frame))
    });
    let n = slices.len();
    let normal = plane.normal;
    let ps0 = &plane.ps;
    let ipp = tag_name(tags::IMAGE_POSITION_PATIENT);
    let err = |s: &Slice, msg: String| Error::header(&s.path, format!("{ipp}{}", s.ctx), msg);
    let mut origin = slices[0].pos;
    let mut offsets = None;
    info.slice_axis = "uniform".into();
    let (kdir, kspacing) = if n == 1 {
        let t = single.filter(|t| *t > 0.0);
        info.spacing_source = match t {
            Some(_) => "single slice: SliceThickness".into(),
            None => "single slice: no SliceThickness, 1 mm assumed".into(),
        };
        (normal, t.unwrap_or(1.0))
    } else {
        let steps: Vec<f64> = slices.windows(2).map(|w| w[1].d - w[0].d).collect();
        let med = median(&steps);
        let scale = ps0[0].min(ps0[1]);
        for (s, w) in steps.iter().zip(slices.windows(2)) {
            if *s < 1e-3 * scale.max(med) {
                return Err(err(
                    &w[1],
                    format!(
                        "duplicate slice position {:?}: same as {} (distance along the normal {s:.6} mm)",
                        w[1].pos.to_array(),
                        w[0].what
                    ),
                ));
            }
        }
        info.slice_steps_mm = [
            steps.iter().copied().fold(f64::INFINITY, f64::min),
            med,
            steps.iter().copied().fold(0.0, f64::max),
        ];
        let first = slices[0].pos;
        let last = slices[n - 1].pos;
        let kvec = (last - first) / (n - 1) as f64;
        let exact = slices
            .iter()
            .enumerate()
            .all(|(k, s)| (s.pos - (first + kvec * k as f64)).length() <= EXACT_MM);
        if exact {
            info.slice_position_max_deviation_mm = slices
                .iter()
                .enumerate()
                .map(|(k, s)| (s.pos - (first + kvec * k as f64)).dot(normal).abs())
                .fold(0.0, f64::max);
            exact_stack(slices, kvec, normal, opts, info, err)?
        } else {
            let m = measured_stack(slices, &steps, plane, opts, info, err)?;
            origin = m.origin;
            offsets = m.offsets;
            (m.kdir, m.spacing)
        }
    };
    info.slice_step = kspacing;
    let mut grid = Grid {
        dims: [plane.cols as usize, plane.rows as usize, n],
        spacing: [ps0[1], ps0[0], kspacing],
        origin,
        direction: DMat3::from_cols(plane.row, plane.col, kdir),
        slice_positions: None,
    };
    let grid_err = |source| Error::Grid {
        path: slices[0].path.clone(),
        source,
    };
    if let Some(t) = offsets {
        grid = grid.with_slice_positions(&t).map_err(grid_err)?;
        info.slice_step = grid.spacing[2];
        info.slice_positions_mm = t;
    }
    grid.validate().map_err(grid_err)?;
    Ok(grid)
}

/// The uniform grid of a stack whose positions lie on `first + k · kvec` within
/// [`EXACT_MM`]: k along the normal with the mean step, or (tilted, when allowed) along
/// `kvec` itself. Returns the k direction and spacing.
fn exact_stack(
    slices: &[Slice],
    kvec: DVec3,
    normal: DVec3,
    opts: &DicomReadOptions,
    info: &mut DicomInfo,
    err: impl Fn(&Slice, String) -> Error,
) -> Result<(DVec3, f64)> {
    let n = slices.len();
    let mean = kvec.dot(normal);
    let inplane = kvec - normal * mean;
    let tilt = inplane.length().atan2(mean).to_degrees();
    info.tilt_degrees = tilt;
    if inplane.length() > 1e-4 * mean.max(1.0) && inplane.length() > 1e-4 {
        if !opts.allow_tilt {
            return Err(err(&slices[n - 1], tilt_refusal(tilt, inplane.length())));
        }
        info.warnings.push(format!(
            "gantry tilt {tilt:.3}°: sheared grid (k along the slice-position step, not the normal)"
        ));
        info.spacing_source = "ImagePositionPatient step vector (tilted stack)".into();
        Ok((kvec.normalize(), kvec.length()))
    } else {
        info.spacing_source = "ImagePositionPatient projected on the normal".into();
        Ok((normal, mean))
    }
}

fn tilt_refusal(tilt: f64, per_slice: f64) -> String {
    format!(
        "gantry tilt of {tilt:.3}°: slice positions move {per_slice:.4} mm in-plane per slice \
         (stack axis is not the normal row × column); refused — allow tilt \
         (--allow-tilt) to build the sheared grid"
    )
}

/// The k axis [`measured_stack`] derives.
struct Measured {
    /// Unit k direction (the normal, or the tilted stack line).
    kdir: DVec3,
    /// The step (the mean step of a rectilinear axis), mm along `kdir`.
    spacing: f64,
    /// Position of slice 0's first pixel.
    origin: DVec3,
    /// A rectilinear axis: each slice's offset along `kdir` from slice 0, mm.
    offsets: Option<Vec<f64>>,
}

/// Measured (not exactly uniform) positions. Along the normal, the least-squares line
/// `d_k ≈ d_0 + a + b·k`; in-plane, the drift of each position per mm along the normal
/// (least squares through the first slice).
fn measured_stack(
    slices: &[Slice],
    steps: &[f64],
    plane: &Plane,
    opts: &DicomReadOptions,
    info: &mut DicomInfo,
    err: impl Fn(&Slice, String) -> Error,
) -> Result<Measured> {
    let n = slices.len();
    let normal = plane.normal;
    let px = plane.ps[0].min(plane.ps[1]);
    let p0 = slices[0].pos;
    let dd: Vec<f64> = slices.iter().map(|s| s.d - slices[0].d).collect();
    let ks: Vec<f64> = (0..n).map(|k| k as f64).collect();
    let (a, b) = fit_line(&ks, &dd);
    let dev = dd
        .iter()
        .zip(&ks)
        .map(|(d, k)| (d - a - b * k).abs())
        .fold(0.0, f64::max);
    info.slice_position_max_deviation_mm = dev;
    // In-plane offsets of each position from the first, and their drift per mm.
    let u: Vec<DVec3> = slices
        .iter()
        .zip(&dd)
        .map(|(s, d)| (s.pos - p0) - normal * *d)
        .collect();
    let sdd: f64 = dd.iter().map(|d| d * d).sum();
    let v = u.iter().zip(&dd).map(|(u, d)| *u * *d).sum::<DVec3>() / sdd;
    let line_tol = opts.line_pixel_fraction * px;
    for (s, (u, d)) in slices.iter().zip(u.iter().zip(&dd)) {
        let off = (*u - v * *d).length();
        if off > line_tol {
            return Err(err(
                s,
                format!(
                    "slice positions do not lie on a line (off by {off:.4} mm in-plane; tolerance \
                     {line_tol:.4} mm = {} × the pixel spacing)",
                    opts.line_pixel_fraction
                ),
            ));
        }
    }
    let drift = v.length() * dd[n - 1];
    let tilted = drift > line_tol;
    let tilt = v.length().atan().to_degrees();
    info.tilt_degrees = if tilted { tilt } else { 0.0 };
    let (kdir, per_mm) = if tilted {
        if !opts.allow_tilt {
            return Err(err(&slices[n - 1], tilt_refusal(tilt, v.length() * b)));
        }
        info.warnings.push(format!(
            "gantry tilt {tilt:.3}°: sheared grid (k along the slice-position line, not the normal)"
        ));
        ((normal + v).normalize(), (normal + v).length())
    } else {
        (normal, 1.0)
    };
    let step_tol = opts.jitter_step_fraction * b;
    let px_tol = opts.jitter_pixel_fraction * px;
    if dev <= step_tol && dev <= px_tol {
        // (Only the in-plane coordinates off by more than EXACT_MM: nothing to say.)
        if dev > EXACT_MM {
            info.warnings.push(format!(
                "slice positions deviate up to {dev:.4} mm from a uniform {b:.4} mm step \
                 (within {} × the step and {} × the pixel spacing: jitter, e.g. positions \
                 stored with few decimals): uniform grid used",
                opts.jitter_step_fraction, opts.jitter_pixel_fraction
            ));
        }
        info.spacing_source = if tilted {
            "least-squares line through ImagePositionPatient (jittered, tilted stack)".into()
        } else {
            "least-squares fit of ImagePositionPatient on the normal (jittered positions)".into()
        };
        return Ok(Measured {
            kdir,
            spacing: b * per_mm,
            origin: p0 + kdir * (per_mm * a),
            offsets: None,
        });
    }
    // A rectilinear axis: every slice where it was acquired.
    let found = gaps(steps, opts.gap_factor);
    for &(i, nb) in &found {
        let (s0, s1) = (&slices[i], &slices[i + 1]);
        let what = format!(
            "gap of {:.4} mm between {} ({:.4} mm along the normal) and {} ({:.4} mm): {:.2} × \
             the neighbouring step{} of {nb:.4} mm",
            steps[i],
            s0.what,
            dd[i],
            s1.what,
            dd[i + 1],
            steps[i] / nb,
            if i == 0 || i + 1 == steps.len() {
                ""
            } else {
                "s"
            },
        );
        if !opts.allow_gaps {
            return Err(err(
                s1,
                format!(
                    "{what} (more than {} ×): missing slice(s); allow gaps (--allow-gaps) to \
                     keep the slices at their measured positions",
                    opts.gap_factor
                ),
            ));
        }
        info.warnings.push(format!(
            "{what}: accepted (--allow-gaps), the surface spans it"
        ));
    }
    let [lo, med, hi] = info.slice_steps_mm;
    info.warnings.push(format!(
        "slice spacing varies: steps {lo:.4}..{hi:.4} mm (median {med:.4}), up to {dev:.4} mm \
         from a uniform step: slices kept at their measured positions (rectilinear k axis)"
    ));
    info.slice_axis = "rectilinear".into();
    info.spacing_source = "ImagePositionPatient projected on the normal, per slice".into();
    let offsets: Vec<f64> = dd.iter().map(|d| d * per_mm).collect();
    Ok(Measured {
        kdir,
        spacing: offsets[n - 1] / (n - 1) as f64,
        origin: p0,
        offsets: Some(offsets),
    })
}
