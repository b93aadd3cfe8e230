//! The TOML phantom definition format (see `docs/phantoms.md`) and its validation.

use super::atlas::{self, AtlasParams, GapCell};
use super::shapes::{frame_from_axis, Shape};
use crate::error::{Error, Result};
use crate::volume::{Grid, LabelInfo};
use glam::{DMat3, DQuat, DVec3};
use serde::Deserialize;

/// A rotation: axis + angle in degrees, or a 3×3 matrix given as its three columns.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub(crate) enum RotationSpec {
    AxisAngle { axis: [f64; 3], angle_deg: f64 },
    Columns { columns: [[f64; 3]; 3] },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct GridSpec {
    pub spacing: [f64; 3],
    pub dims: Option<[usize; 3]>,
    pub origin: Option<[f64; 3]>,
    pub direction: Option<RotationSpec>,
    #[serde(default)]
    pub left_handed: bool,
    /// Fit dims and origin to the shapes' bounds plus this many voxels of margin.
    pub fit_margin: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LabelSpec {
    pub value: u16,
    pub name: String,
    pub color: Option<[f32; 3]>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct IntensitySpec {
    #[serde(default = "one")]
    pub inside: f64,
    #[serde(default)]
    pub outside: f64,
    #[serde(default)]
    pub noise_sigma: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "four")]
    pub supersample: usize,
}

fn one() -> f64 {
    1.0
}
fn four() -> usize {
    4
}

impl Default for IntensitySpec {
    fn default() -> Self {
        IntensitySpec {
            inside: 1.0,
            outside: 0.0,
            noise_sigma: 0.0,
            seed: 0,
            supersample: 4,
        }
    }
}

/// `[mask_noise]`: label noise on the voxelised map (see `Phantom::mask_noise`).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct MaskNoiseSpec {
    /// Probability that a boundary voxel takes a differing 6-neighbour's label.
    pub flip: f64,
    #[serde(default)]
    pub seed: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RegionSpec {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub(crate) enum ShapeSpec {
    Sphere {
        label: u16,
        centre: [f64; 3],
        radius: f64,
    },
    Ellipsoid {
        label: u16,
        centre: [f64; 3],
        radii: [f64; 3],
        rotation: Option<RotationSpec>,
    },
    Torus {
        label: u16,
        centre: [f64; 3],
        axis: [f64; 3],
        major: f64,
        minor: f64,
    },
    Box {
        label: u16,
        centre: [f64; 3],
        half_extents: [f64; 3],
        rotation: Option<RotationSpec>,
    },
    Capsule {
        label: u16,
        a: [f64; 3],
        b: [f64; 3],
        radius: f64,
    },
    Shell {
        label: u16,
        centre: [f64; 3],
        outer_radii: [f64; 3],
        inner_radii: [f64; 3],
        rotation: Option<RotationSpec>,
    },
    Blobs {
        labels: Vec<u16>,
        count: usize,
        seed: u64,
        radius: [f64; 2],
        #[serde(default = "half")]
        ellipsoid_fraction: f64,
        #[serde(default = "aniso")]
        max_aspect: f64,
        region: Option<RegionSpec>,
    },
    Atlas {
        centre: [f64; 3],
        radii: [f64; 3],
        rotation: Option<RotationSpec>,
        #[serde(default = "fill_label")]
        label: u16,
        cells: usize,
        seed: u64,
        cell_radius: [f64; 2],
        #[serde(default = "half")]
        ellipsoid_fraction: f64,
        #[serde(default = "atlas_aspect")]
        max_aspect: f64,
        #[serde(default = "atlas_separation")]
        min_separation: f64,
        #[serde(default)]
        gaps: Vec<GapSpec>,
        #[serde(default)]
        capsules: usize,
        #[serde(default = "capsule_radius")]
        capsule_radius: [f64; 2],
        #[serde(default = "capsule_length")]
        capsule_length: [f64; 2],
        #[serde(default)]
        plates: usize,
        #[serde(default = "plate_thickness")]
        plate_thickness: f64,
        #[serde(default = "plate_size")]
        plate_size: [f64; 2],
    },
}

/// One sulcus class of an atlas: this fraction of the cells sit behind a background
/// shell this wide (mm).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct GapSpec {
    pub fraction: f64,
    pub width: f64,
}

/// `[truth]`: the contract of the integrated volumes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TruthSpec {
    pub volume_rel_tol: f64,
}

fn fill_label() -> u16 {
    1
}
fn atlas_aspect() -> f64 {
    1.6
}
fn atlas_separation() -> f64 {
    0.7
}
fn capsule_radius() -> [f64; 2] {
    [1.0, 1.5]
}
fn capsule_length() -> [f64; 2] {
    [20.0, 40.0]
}
fn plate_thickness() -> f64 {
    2.0
}
fn plate_size() -> [f64; 2] {
    [10.0, 16.0]
}

fn half() -> f64 {
    0.5
}
fn aniso() -> f64 {
    1.8
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PhantomSpec {
    pub name: String,
    pub description: String,
    pub grid: GridSpec,
    #[serde(default)]
    pub labels: Vec<LabelSpec>,
    pub intensity: Option<IntensitySpec>,
    pub mask_noise: Option<MaskNoiseSpec>,
    pub truth: Option<TruthSpec>,
    pub shapes: Vec<ShapeSpec>,
}

/// The parsed, validated content of a definition.
pub(crate) struct Parsed {
    pub name: String,
    pub description: String,
    pub grid: Grid,
    pub table: Vec<LabelInfo>,
    pub intensity: IntensitySpec,
    pub mask_noise: Option<MaskNoiseSpec>,
    pub shapes: Vec<(u16, Shape)>,
    /// Contracted relative error of integrated volumes.
    pub volume_rel_tol: f64,
    /// The gap cells of generated atlases, their shape indices into `shapes`.
    pub gap_cells: Vec<GapCell>,
    /// Whether an `atlas` entry generated some of the shapes.
    pub has_atlas: bool,
}

/// Allowed `[truth] volume_rel_tol` range.
const VOLUME_REL_TOL_RANGE: std::ops::RangeInclusive<f64> = 1e-7..=1e-2;

/// SplitMix64: small, seedable, platform-independent.
pub(crate) struct SplitMix(pub u64);
impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
}

fn v3(a: [f64; 3]) -> DVec3 {
    DVec3::from_array(a)
}

fn rotation(
    spec: &Option<RotationSpec>,
    what: &str,
    err: &dyn Fn(String) -> Error,
) -> Result<DMat3> {
    match spec {
        None => Ok(DMat3::IDENTITY),
        Some(RotationSpec::AxisAngle { axis, angle_deg }) => {
            let a = v3(*axis);
            if !(a.length() > 0.0 && a.is_finite() && angle_deg.is_finite()) {
                return Err(err(format!(
                    "{what}: rotation axis must be a non-zero finite vector"
                )));
            }
            Ok(DMat3::from_axis_angle(
                a.normalize(),
                angle_deg.to_radians(),
            ))
        }
        Some(RotationSpec::Columns { columns }) => {
            let m = DMat3::from_cols(v3(columns[0]), v3(columns[1]), v3(columns[2]));
            for (i, c) in columns.iter().enumerate() {
                let l = v3(*c).length();
                if (l - 1.0).abs() >= 1e-6 || l.is_nan() {
                    return Err(err(format!(
                        "{what}: column {i} has length {l}; expected unit columns"
                    )));
                }
            }
            Ok(m)
        }
    }
}

fn positive(v: f64, what: &str, err: &dyn Fn(String) -> Error) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(err(format!("{what} must be a finite number > 0, got {v}")))
    }
}

/// Parses and validates a definition. `source` names it in errors.
pub(crate) fn parse(text: &str, source: &str) -> Result<Parsed> {
    let err = |m: String| Error::Phantom {
        name: source.to_string(),
        message: m,
    };
    let spec: PhantomSpec = toml::from_str(text).map_err(|e| err(e.to_string()))?;
    let err = |m: String| Error::Phantom {
        name: spec.name.clone(),
        message: format!("{source}: {m}"),
    };
    let err: &dyn Fn(String) -> Error = &err;

    // Shapes (blobs need the grid's bounds; resolve the grid direction first).
    let g = &spec.grid;
    for a in 0..3 {
        positive(g.spacing[a], &format!("grid.spacing[{a}]"), err)?;
    }
    let mut direction = rotation(&g.direction, "grid.direction", err)?;
    if g.left_handed {
        direction.z_axis = -direction.z_axis;
    }

    let mut shapes = Vec::new();
    let mut blob_specs = Vec::new();
    let mut gap_cells: Vec<GapCell> = Vec::new();
    let mut has_atlas = false;
    for (n, s) in spec.shapes.iter().enumerate() {
        let what = format!("shapes[{n}]");
        // Any label, 0 included: label 0 paints background over earlier shapes.
        let sh = match s {
            ShapeSpec::Sphere {
                label,
                centre,
                radius,
            } => (
                *label,
                Shape::Sphere {
                    c: v3(*centre),
                    r: positive(*radius, &format!("{what}.radius"), err)?,
                },
            ),
            ShapeSpec::Ellipsoid {
                label,
                centre,
                radii,
                rotation: r,
            } => {
                for (i, v) in radii.iter().enumerate() {
                    positive(*v, &format!("{what}.radii[{i}]"), err)?;
                }
                (
                    *label,
                    Shape::Ellipsoid {
                        c: v3(*centre),
                        radii: v3(*radii),
                        rot: rotation(r, &what, err)?,
                    },
                )
            }
            ShapeSpec::Torus {
                label,
                centre,
                axis,
                major,
                minor,
            } => {
                let (ma, mi) = (positive(*major, &what, err)?, positive(*minor, &what, err)?);
                if mi >= ma {
                    return Err(err(format!(
                        "{what}: minor radius {mi} must be < major radius {ma}"
                    )));
                }
                let ax = v3(*axis);
                if ax.length() <= 0.0 || !ax.is_finite() {
                    return Err(err(format!("{what}.axis must be non-zero")));
                }
                (
                    *label,
                    Shape::Torus {
                        c: v3(*centre),
                        rot: frame_from_axis(ax),
                        major: ma,
                        minor: mi,
                    },
                )
            }
            ShapeSpec::Box {
                label,
                centre,
                half_extents,
                rotation: r,
            } => {
                for (i, v) in half_extents.iter().enumerate() {
                    positive(*v, &format!("{what}.half_extents[{i}]"), err)?;
                }
                (
                    *label,
                    Shape::Box {
                        c: v3(*centre),
                        half: v3(*half_extents),
                        rot: rotation(r, &what, err)?,
                    },
                )
            }
            ShapeSpec::Capsule {
                label,
                a,
                b,
                radius,
            } => {
                let r = positive(*radius, &format!("{what}.radius"), err)?;
                (
                    *label,
                    Shape::Capsule {
                        a: v3(*a),
                        b: v3(*b),
                        r,
                    },
                )
            }
            ShapeSpec::Shell {
                label,
                centre,
                outer_radii,
                inner_radii,
                rotation: r,
            } => {
                for i in 0..3 {
                    positive(outer_radii[i], &format!("{what}.outer_radii[{i}]"), err)?;
                    positive(inner_radii[i], &format!("{what}.inner_radii[{i}]"), err)?;
                    if inner_radii[i] >= outer_radii[i] {
                        return Err(err(format!(
                            "{what}: inner_radii[{i}] = {} must be < outer_radii[{i}] = {} \
                             (the inner ellipsoid strictly inside the outer)",
                            inner_radii[i], outer_radii[i]
                        )));
                    }
                }
                (
                    *label,
                    Shape::Shell {
                        c: v3(*centre),
                        outer: v3(*outer_radii),
                        inner: v3(*inner_radii),
                        rot: rotation(r, &what, err)?,
                    },
                )
            }
            ShapeSpec::Blobs { .. } => {
                blob_specs.push((shapes.len(), n, s.clone()));
                continue;
            }
            ShapeSpec::Atlas { .. } => {
                let params = atlas_params(s, &what, err)?;
                let gen = atlas::generate(&params).map_err(|m| err(format!("{what}: {m}")))?;
                let base = shapes.len();
                has_atlas = true;
                gap_cells.extend(gen.gap_cells.into_iter().map(|g| GapCell {
                    shape: g.shape + base,
                    ..g
                }));
                shapes.extend(gen.shapes);
                continue;
            }
        };
        if !sh.1.aabb().0.is_finite() || !sh.1.aabb().1.is_finite() {
            return Err(err(format!("{what}: non-finite coordinates")));
        }
        shapes.push(sh);
    }

    // Grid: explicit, or fitted to the explicit shapes.
    let grid = match (g.dims, g.origin, g.fit_margin) {
        (Some(dims), Some(origin), None) => Grid {
            dims,
            spacing: g.spacing,
            origin: v3(origin),
            direction,
            slice_positions: None,
        },
        (None, None, Some(margin)) => {
            if shapes.is_empty() {
                return Err(err("grid.fit_margin needs explicit shapes to fit".into()));
            }
            let lin = direction * DMat3::from_diagonal(v3(g.spacing));
            let inv = lin.inverse();
            let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
            for (_, s) in &shapes {
                let (mn, mx) = s.aabb();
                for c in 0..8 {
                    let p = DVec3::new(
                        if c & 1 == 0 { mn.x } else { mx.x },
                        if c & 2 == 0 { mn.y } else { mx.y },
                        if c & 4 == 0 { mn.z } else { mx.z },
                    );
                    let q = inv * p;
                    lo = lo.min(q);
                    hi = hi.max(q);
                }
            }
            // Index-frame box [lo − m, hi + m] (in voxel units), origin at its low corner.
            let lo = lo - DVec3::splat(margin);
            let hi = hi + DVec3::splat(margin);
            let ext = hi - lo;
            let dims = [
                ext.x.ceil() as usize + 1,
                ext.y.ceil() as usize + 1,
                ext.z.ceil() as usize + 1,
            ];
            Grid {
                dims,
                spacing: g.spacing,
                origin: lin * lo,
                direction,
                slice_positions: None,
            }
        }
        _ => {
            return Err(err(
                "grid: give either `dims` and `origin`, or `fit_margin` (voxels)".into(),
            ))
        }
    };
    grid.validate().map_err(|e| err(format!("grid: {e}")))?;

    // Blobs, inserted at their position in the list.
    let mut inserted = 0;
    for (pos, n, s) in blob_specs {
        let ShapeSpec::Blobs {
            labels,
            count,
            seed,
            radius,
            ellipsoid_fraction,
            max_aspect,
            region,
        } = s
        else {
            unreachable!()
        };
        let what = format!("shapes[{n}] (blobs)");
        if labels.is_empty() || labels.contains(&0) {
            return Err(err(format!(
                "{what}: labels must be non-empty and non-zero"
            )));
        }
        let (r0, r1) = (
            positive(radius[0], &what, err)?,
            positive(radius[1], &what, err)?,
        );
        if r0 > r1 || count > 100_000 || !(1.0..=10.0).contains(&max_aspect) {
            return Err(err(format!(
                "{what}: need radius[0] ≤ radius[1], count ≤ 100000, 1 ≤ max_aspect ≤ 10"
            )));
        }
        let (mn, mx) = match region {
            Some(r) => (v3(r.min), v3(r.max)),
            None => {
                // The grid's world box, inset by the largest radius.
                let (mut lo, mut hi) =
                    (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
                for c in 0..8 {
                    let ijk = DVec3::new(
                        if c & 1 == 0 {
                            0.0
                        } else {
                            (grid.dims[0] - 1) as f64
                        },
                        if c & 2 == 0 {
                            0.0
                        } else {
                            (grid.dims[1] - 1) as f64
                        },
                        if c & 4 == 0 {
                            0.0
                        } else {
                            (grid.dims[2] - 1) as f64
                        },
                    );
                    let p = grid.to_world(ijk);
                    lo = lo.min(p);
                    hi = hi.max(p);
                }
                (lo + DVec3::splat(r1), hi - DVec3::splat(r1))
            }
        };
        let mut rng = SplitMix(seed);
        let mut gen = Vec::with_capacity(count);
        for _ in 0..count {
            let c = DVec3::new(
                rng.range(mn.x, mx.x),
                rng.range(mn.y, mx.y),
                rng.range(mn.z, mx.z),
            );
            let r = rng.range(r0, r1);
            let label = labels[(rng.next_u64() % labels.len() as u64) as usize];
            let shape = if rng.unit() < ellipsoid_fraction {
                let radii = DVec3::new(
                    r,
                    r / rng.range(1.0, max_aspect),
                    r / rng.range(1.0, max_aspect),
                );
                let q = DQuat::from_xyzw(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
                let q = if q.length() > 1e-6 {
                    q.normalize()
                } else {
                    DQuat::IDENTITY
                };
                Shape::Ellipsoid {
                    c,
                    radii,
                    rot: DMat3::from_quat(q),
                }
            } else {
                Shape::Sphere { c, r }
            };
            gen.push((label, shape));
        }
        // `pos` counts explicit shapes before this entry; earlier blobs shift it.
        let at = pos + inserted;
        inserted += gen.len();
        for g in gap_cells.iter_mut().filter(|g| g.shape >= at) {
            g.shape += gen.len();
        }
        shapes.splice(at..at, gen);
    }

    if shapes.is_empty() {
        return Err(err("no shapes".into()));
    }
    let table = spec
        .labels
        .iter()
        .map(|l| LabelInfo {
            value: l.value,
            name: l.name.clone(),
            color: l.color,
        })
        .collect();
    let intensity = spec.intensity.clone().unwrap_or_default();
    if intensity.supersample == 0
        || intensity.supersample > 16
        || intensity.noise_sigma.is_nan()
        || intensity.noise_sigma < 0.0
    {
        return Err(err(
            "intensity: need 1 ≤ supersample ≤ 16 and noise_sigma ≥ 0".into(),
        ));
    }
    if let Some(n) = spec.mask_noise {
        if !(0.0..=1.0).contains(&n.flip) {
            return Err(err(format!(
                "mask_noise.flip must be a probability in [0, 1], got {}",
                n.flip
            )));
        }
    }
    let volume_rel_tol = match &spec.truth {
        None => super::UNION_VOLUME_REL_TOL,
        Some(t) if VOLUME_REL_TOL_RANGE.contains(&t.volume_rel_tol) => t.volume_rel_tol,
        Some(t) => {
            return Err(err(format!(
                "truth.volume_rel_tol = {} must lie in [{:e}, {:e}]",
                t.volume_rel_tol,
                VOLUME_REL_TOL_RANGE.start(),
                VOLUME_REL_TOL_RANGE.end()
            )))
        }
    };
    Ok(Parsed {
        name: spec.name,
        description: spec.description,
        grid,
        table,
        intensity,
        mask_noise: spec.mask_noise,
        shapes,
        volume_rel_tol,
        gap_cells,
        has_atlas,
    })
}

/// A `[min, max]` range with `0 < min ≤ max`.
fn range(v: [f64; 2], what: &str, err: &dyn Fn(String) -> Error) -> Result<[f64; 2]> {
    positive(v[0], what, err)?;
    positive(v[1], what, err)?;
    if v[0] > v[1] {
        return Err(err(format!("{what} = {v:?}: min > max")));
    }
    Ok(v)
}

/// Validates an `atlas` entry (everything but whether its cells fit, which the
/// generator reports).
fn atlas_params(s: &ShapeSpec, what: &str, err: &dyn Fn(String) -> Error) -> Result<AtlasParams> {
    let ShapeSpec::Atlas {
        centre,
        radii,
        rotation: rot,
        label,
        cells,
        seed,
        cell_radius,
        ellipsoid_fraction,
        max_aspect,
        min_separation,
        gaps,
        capsules,
        capsule_radius,
        capsule_length,
        plates,
        plate_thickness,
        plate_size,
    } = s
    else {
        unreachable!()
    };
    let what = format!("{what} (atlas)");
    for (i, v) in radii.iter().enumerate() {
        positive(*v, &format!("{what}.radii[{i}]"), err)?;
    }
    if *label == 0 {
        return Err(err(format!(
            "{what}: label (the fill) must be non-zero; 0 is the background"
        )));
    }
    let last = *label as usize + cells + capsules + plates;
    if last > u16::MAX as usize {
        return Err(err(format!(
            "{what}: label {label} + cells + capsules + plates = {last} exceeds {}",
            u16::MAX
        )));
    }
    let cell_radius = range(*cell_radius, &format!("{what}.cell_radius"), err)?;
    let capsule_radius = range(*capsule_radius, &format!("{what}.capsule_radius"), err)?;
    let capsule_length = range(*capsule_length, &format!("{what}.capsule_length"), err)?;
    let plate_size = range(*plate_size, &format!("{what}.plate_size"), err)?;
    positive(*plate_thickness, &format!("{what}.plate_thickness"), err)?;
    if !(0.0..=1.0).contains(ellipsoid_fraction) {
        return Err(err(format!("{what}.ellipsoid_fraction must lie in [0, 1]")));
    }
    if !(1.0..=10.0).contains(max_aspect) {
        return Err(err(format!("{what}.max_aspect must lie in [1, 10]")));
    }
    if !(*min_separation > 0.0 && *min_separation <= 2.0) {
        return Err(err(format!("{what}.min_separation must lie in (0, 2]")));
    }
    let mut sum = 0.0;
    for (i, g) in gaps.iter().enumerate() {
        if !(0.0..=1.0).contains(&g.fraction) {
            return Err(err(format!("{what}.gaps[{i}].fraction must lie in [0, 1]")));
        }
        positive(g.width, &format!("{what}.gaps[{i}].width"), err)?;
        sum += g.fraction;
    }
    if sum > 1.0 + 1e-12 {
        return Err(err(format!("{what}.gaps: fractions sum to {sum} > 1")));
    }
    let max_width = gaps.iter().map(|g| g.width).fold(0.0, f64::max);
    let min_radius = radii.iter().cloned().fold(f64::INFINITY, f64::min);
    if *cells > 0 && cell_radius[1] + max_width >= min_radius {
        return Err(err(format!(
            "{what}: cells (cell_radius up to {} plus a {max_width} mm sulcus) do not fit \
             the ellipsoid's smallest semi-axis {min_radius}",
            cell_radius[1]
        )));
    }
    Ok(AtlasParams {
        centre: v3(*centre),
        radii: v3(*radii),
        rot: rotation(rot, &what, err)?,
        label: *label,
        cells: *cells,
        seed: *seed,
        cell_radius,
        ellipsoid_fraction: *ellipsoid_fraction,
        max_aspect: *max_aspect,
        min_separation: *min_separation,
        gaps: gaps.iter().map(|g| (g.fraction, g.width)).collect(),
        capsules: *capsules,
        capsule_radius,
        capsule_length,
        plates: *plates,
        plate_thickness: *plate_thickness,
        plate_size,
    })
}
