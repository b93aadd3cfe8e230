//! Extraction routes: which voxels become which surface, with the component filter
//! that runs before extraction.
//!
//! [`extract_all`] picks one route from the input and the options:
//! - **iso**: `--iso V`, one surface of the intensities (component filter on the mesh);
//! - **SEG masks**: a DICOM SEG whose segments overlap, one surface per segment mask;
//! - **labels**: a label map (or the `--threshold` mask), one surface per selected label,
//!   each label's voxel components filtered first, extracted by `method` on its own;
//! - **shared**: several touching labels extracted together as one separating surface
//!   ([`super::shared`]).
//!
//! Every route ends in [`Extracted`]: one [`ExtractedSurface`] per label, none empty.

use super::options::{LabelSelection, Method, MultiLabel, RunOptions, Threshold};
use super::{Input, Timings};
use crate::components::{self, ComponentOptions, ComponentReport, KeepRule};
use crate::decimate::DecimationStats;
use crate::error::{Error, Result};
use crate::extract::cuberille::{cuberille, CuberilleOptions};
use crate::extract::marching_cubes::{marching_cubes, McOptions};
use crate::extract::mask_field::gaussian_mask_field;
use crate::extract::precise_marching_cubes::{precise_marching_cubes, PmcOptions, PmcStats};
use crate::io::Image;
use crate::mesh::Mesh;
use crate::shared_surface::SharedSurface;
use crate::smooth::SmoothStats;
use crate::volume::{LabelMap, Volume};
use rayon::prelude::*;
use std::time::Instant;

/// One extracted surface.
#[derive(Debug, Clone)]
pub struct ExtractedSurface {
    /// Label value.
    pub label: u16,
    /// Label name.
    pub name: String,
    /// The surface.
    pub mesh: Mesh,
    /// Voxels of the label after component filtering.
    pub voxel_count: usize,
    /// Their volume, mm³ (count × voxel volume; slice by slice on a rectilinear k axis).
    pub voxel_volume_mm3: f64,
    /// What the component filter kept and dropped (when `keep` is not `all`).
    pub components: Option<ComponentReport>,
    /// Smoothing statistics, when it ran.
    pub smoothing: Option<SmoothStats>,
    /// Decimation statistics, when it ran.
    pub decimation: Option<DecimationStats>,
    /// Hausdorff distance extracted ↔ final, when a later stage changed the mesh.
    pub hausdorff_to_extracted_mm: Option<f64>,
    /// What precise marching cubes did (method `pmc`).
    pub pmc: Option<PmcStats>,
}

impl ExtractedSurface {
    /// A surface as extraction left it (no later stage has run): `voxel_count` voxels
    /// of `voxel_volume_mm3` mm³ in all.
    pub(crate) fn new(
        label: u16,
        name: String,
        mesh: Mesh,
        voxel_count: usize,
        voxel_volume_mm3: f64,
    ) -> Self {
        ExtractedSurface {
            label,
            name,
            mesh,
            voxel_count,
            voxel_volume_mm3,
            components: None,
            smoothing: None,
            decimation: None,
            hausdorff_to_extracted_mm: None,
            pmc: None,
        }
    }
}

/// Result of [`extract_all`]: one mesh per label, with its report.
#[derive(Debug, Clone)]
pub struct Extracted {
    /// One per label.
    pub surfaces: Vec<ExtractedSurface>,
    /// Voxel volume, mm³.
    pub voxel_volume: f64,
    /// The shared multi-label surface when the labels were extracted together
    /// ([`MultiLabel::Shared`]); `surfaces[i].mesh` are its label meshes, rebuilt after
    /// every stage that moves it.
    pub shared: Option<SharedSurface>,
    /// What the stages chose that the user should know (one line each; the library
    /// records them in the report, the CLI prints them).
    pub warnings: Vec<String>,
}

/// Extracts one surface per selected label (or one iso/threshold surface). `opts` must
/// have passed [`RunOptions::validate`].
pub fn extract_all(input: &Input, opts: &RunOptions, timings: &mut Timings) -> Result<Extracted> {
    let _steps = timings.start("extract", 0, "");
    let voxel_volume = input.image.grid().voxel_volume();
    let src = &input.source;
    if let Some(iso) = opts.iso {
        let s = extract_iso(&input.image, iso, opts, timings);
        return finish(vec![s], voxel_volume, src);
    }
    if let (Some(masks), None) = (&input.masks, opts.threshold) {
        let surfaces = extract_seg_masks(masks, opts, timings, src)?;
        return finish(surfaces, voxel_volume, src);
    }
    let t = Instant::now();
    let owned;
    let labels: &LabelMap = match (&input.image, opts.threshold) {
        (img, Some(Threshold { lo, hi })) => {
            owned = LabelMap::new(threshold_as::<u16>(img, lo, hi));
            &owned
        }
        (Image::Labels(l), None) => l,
        (Image::Scalar(_), None) => {
            return Err(Error::Usage(format!(
                "{src}: the image holds intensities (float or scaled values), not labels; \
                 give --iso VALUE or --threshold LO[:HI]"
            )))
        }
    };
    let present = labels.label_counts();
    timings.add("labels", t);
    if present.is_empty() {
        return Err(Error::Empty(format!(
            "{src}: the segmentation is empty (no non-zero voxel)"
        )));
    }
    let chosen = select_labels(&present, &opts.labels, src)?;
    if takes_shared_route(labels, &chosen, opts, timings) {
        let (surfaces, shared) = super::shared::extract_shared(labels, &chosen, opts, timings);
        let mut ex = finish(surfaces, voxel_volume, src)?;
        ex.shared = Some(shared);
        return Ok(ex);
    }
    let surfaces = extract_labels(labels, chosen, opts, timings);
    finish(surfaces, voxel_volume, src)
}

/// The iso route: one surface `{f = iso}` of the samples (label 1, named `iso_V`), then
/// the component filter on the mesh.
fn extract_iso(
    img: &Image,
    iso: f32,
    opts: &RunOptions,
    timings: &mut Timings,
) -> ExtractedSurface {
    let t = Instant::now();
    let mut pmc = None;
    let (mesh, count, mm3) = match (img, opts.method) {
        (img, Method::Pmc) => {
            let f32v = match img {
                Image::Scalar(v) => v.clone(),
                Image::Labels(l) => Volume::from_fortran_vec(
                    l.volume.grid,
                    l.volume
                        .as_fortran_slice()
                        .iter()
                        .map(|&x| x as f32)
                        .collect(),
                ),
            };
            let count = f32v
                .as_fortran_slice()
                .iter()
                .filter(|&&x| x >= iso)
                .count();
            let (m, st) = precise_marching_cubes(&f32v, &pmc_options(opts, iso));
            pmc = Some(st);
            let mm3 = voxels_mm3(&f32v, count, |&x| x >= iso);
            (m, count, mm3)
        }
        (Image::Scalar(v), Method::Mc) => {
            let count = v.as_fortran_slice().iter().filter(|&&x| x >= iso).count();
            let mm3 = voxels_mm3(v, count, |&x| x >= iso);
            (marching_cubes(v, &McOptions { iso }), count, mm3)
        }
        (Image::Labels(l), Method::Mc) => {
            let v = &l.volume;
            let count = v
                .as_fortran_slice()
                .iter()
                .filter(|&&x| x as f32 >= iso)
                .count();
            let mm3 = voxels_mm3(v, count, |&x| x as f32 >= iso);
            (marching_cubes(v, &McOptions { iso }), count, mm3)
        }
        (img, Method::Cuberille) => {
            let mask = threshold_mask(img, iso, None);
            let c = count_nonzero(&mask);
            let mm3 = voxels_mm3(&mask, c, |&x| x != 0);
            (cuberille(&mask, &CuberilleOptions::default()), c, mm3)
        }
    };
    timings.add("extract", t);
    let (mesh, components) = match opts.keep {
        KeepRule::All => (mesh, None),
        keep => {
            let t = Instant::now();
            let (m, r) = components::filter_mesh(&mesh, &keep);
            timings.add("components", t);
            (m, Some(r))
        }
    };
    let mut s = ExtractedSurface::new(1, format!("iso_{iso}"), mesh, count, mm3);
    s.components = components;
    s.pmc = pmc;
    s
}

/// The SEG route: overlapping segments, each mask extracted on its own (label = segment
/// number, name = SegmentLabel).
fn extract_seg_masks(
    masks: &[crate::io::dicom::SegMask],
    opts: &RunOptions,
    timings: &mut Timings,
    src: &str,
) -> Result<Vec<ExtractedSurface>> {
    let present: Vec<(u16, usize)> = masks
        .iter()
        .map(|m| (m.info.number, count_nonzero(&m.mask)))
        .filter(|(_, c)| *c > 0)
        .collect();
    let mut surfaces = Vec::new();
    for (label, count) in select_labels(&present, &opts.labels, src)? {
        let m = masks
            .iter()
            .find(|m| m.info.number == label)
            .expect("selected from masks");
        let mut mask = m.mask.clone();
        let s = surface_of_mask(&mut mask, label, &m.info.label, count, opts, timings);
        surfaces.push(s);
    }
    Ok(surfaces)
}

/// True when the chosen labels go through the shared route: `shared` with two or more
/// labels, or `auto` with marching cubes when two of them touch.
fn takes_shared_route(
    labels: &LabelMap,
    chosen: &[(u16, usize)],
    opts: &RunOptions,
    timings: &mut Timings,
) -> bool {
    match opts.multilabel {
        MultiLabel::Separate => false,
        MultiLabel::Shared => chosen.len() > 1,
        MultiLabel::Auto => {
            chosen.len() > 1 && opts.method == Method::Mc && {
                let t = Instant::now();
                let ls: Vec<u16> = chosen.iter().map(|c| c.0).collect();
                let touch = super::shared::labels_touch(labels, &ls);
                timings.add("labels", t);
                touch
            }
        }
    }
}

/// The label route: each chosen label's mask, component-filtered and extracted on its own.
fn extract_labels(
    labels: &LabelMap,
    chosen: Vec<(u16, usize)>,
    opts: &RunOptions,
    timings: &mut Timings,
) -> Vec<ExtractedSurface> {
    let mut mask = Volume::<u8>::zeros(labels.volume.grid);
    let mut surfaces = Vec::new();
    for (label, count) in chosen {
        let t = Instant::now();
        labels.mask_into(label, &mut mask);
        timings.add("labels", t);
        let name = labels.name_of(label);
        surfaces.push(surface_of_mask(
            &mut mask, label, &name, count, opts, timings,
        ));
    }
    surfaces
}

/// The chosen labels with their voxel counts: all present ones, or the listed ones (each
/// must be present).
fn select_labels(
    present: &[(u16, usize)],
    sel: &LabelSelection,
    source: &str,
) -> Result<Vec<(u16, usize)>> {
    match sel {
        LabelSelection::All => Ok(present.to_vec()),
        LabelSelection::List(ls) => ls
            .iter()
            .map(|l| {
                present
                    .iter()
                    .find(|(p, _)| p == l)
                    .copied()
                    .ok_or_else(|| {
                        let have: Vec<String> =
                            present.iter().map(|(p, _)| p.to_string()).collect();
                        Error::Usage(format!(
                            "{source}: label {l} is not present (labels present: {})",
                            have.join(",")
                        ))
                    })
            })
            .collect(),
    }
}

/// Component filter (when `keep` is not `all`) and extraction of one label's mask.
fn surface_of_mask(
    mask: &mut Volume<u8>,
    label: u16,
    name: &str,
    count: usize,
    opts: &RunOptions,
    timings: &mut Timings,
) -> ExtractedSurface {
    let (voxel_count, components) = match opts.keep {
        KeepRule::All => (count, None),
        keep => {
            let t = Instant::now();
            let copts = ComponentOptions {
                connectivity: opts.connectivity,
                keep,
            };
            let r = components::filter_mask_in_place(mask, &copts);
            timings.add("components", t);
            (r.kept_count as usize, Some(r))
        }
    };
    let t = Instant::now();
    let mut pmc = None;
    let mesh = match opts.method {
        Method::Cuberille => cuberille(mask, &CuberilleOptions::default()),
        Method::Mc => marching_cubes(mask, &McOptions::default()),
        Method::Pmc => {
            let sigma = opts.pmc_sigma_mm.unwrap_or_else(|| {
                mask.grid
                    .spacing
                    .iter()
                    .cloned()
                    .fold(f64::INFINITY, f64::min)
            });
            let field = gaussian_mask_field(mask, sigma);
            let (m, st) = precise_marching_cubes(&field, &pmc_options(opts, 0.5));
            pmc = Some(st);
            m
        }
    };
    timings.add("extract", t);
    let mm3 = voxels_mm3(mask, voxel_count, |&v| v != 0);
    let mut s = ExtractedSurface::new(label, name.to_string(), mesh, voxel_count, mm3);
    s.components = components;
    s.pmc = pmc;
    s
}

/// The precise-marching-cubes options of a run at `iso`.
fn pmc_options(opts: &RunOptions, iso: f32) -> PmcOptions {
    PmcOptions {
        iso,
        epsilon: opts.pmc_epsilon,
        ..Default::default()
    }
}

/// The surfaces as [`Extracted`], refusing an empty one.
fn finish(surfaces: Vec<ExtractedSurface>, voxel_volume: f64, src: &str) -> Result<Extracted> {
    if let Some(l) = surfaces
        .iter()
        .find(|s| s.mesh.num_faces() == 0)
        .map(|s| s.label)
    {
        return Err(Error::Empty(format!(
            "{src}: label {l} produced an empty surface"
        )));
    }
    Ok(Extracted {
        surfaces,
        voxel_volume,
        shared: None,
        warnings: Vec::new(),
    })
}

/// Volume (mm³) of the `count` voxels of `v` where `inside` holds: `count × voxel volume`
/// on a uniform grid (no pass over the data), slice by slice on a rectilinear k axis.
pub(super) fn voxels_mm3<T: Sync>(
    v: &Volume<T>,
    count: usize,
    inside: impl Fn(&T) -> bool + Sync,
) -> f64 {
    if v.grid.is_uniform() {
        count as f64 * v.grid.voxel_volume()
    } else {
        v.volume_where(inside)
    }
}

fn count_nonzero(m: &Volume<u8>) -> usize {
    m.as_fortran_slice().iter().filter(|&&v| v != 0).count()
}

/// A mask of the samples in `[lo, hi]` (`hi` open when `None`).
pub fn threshold_mask(img: &Image, lo: f32, hi: Option<f32>) -> Volume<u8> {
    threshold_as(img, lo, hi)
}

/// The samples in `[lo, hi]` as 1, others 0, in the output type `O` (a `u8` mask or a
/// `u16` label map, built in one parallel pass without an intermediate copy).
fn threshold_as<O: From<bool> + Send>(img: &Image, lo: f32, hi: Option<f32>) -> Volume<O> {
    let hi = hi.unwrap_or(f32::INFINITY);
    let inside = |x: f32| O::from(x >= lo && x <= hi);
    let vals: Vec<O> = match img {
        Image::Scalar(v) => v
            .as_fortran_slice()
            .par_iter()
            .map(|&x| inside(x))
            .collect(),
        Image::Labels(l) => l
            .volume
            .as_fortran_slice()
            .par_iter()
            .map(|&x| inside(x as f32))
            .collect(),
    };
    Volume::from_fortran_vec(*img.grid(), vals)
}
