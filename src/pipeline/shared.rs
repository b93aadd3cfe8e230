//! The shared multi-label route's extraction: when two selected labels touch (or
//! `--multilabel shared`), the labels are component-filtered on a copy of the map and
//! then extracted together as ONE separating surface (`extract::multilabel`), so the
//! interface between two labels is the same vertices and faces in both. The later stages
//! of this route (smoothing, decimation) move that surface once
//! ([`super::smooth_stage`], [`super::decimate_stage`]) and rebuild the label meshes.

use super::extract::{voxels_mm3, ExtractedSurface};
use super::options::RunOptions;
use super::Timings;
use crate::components::{self, ComponentOptions, ComponentReport, KeepRule};
use crate::extract::multilabel::{separating_surface, MultilabelOptions};
use crate::shared_surface::SharedSurface;
use crate::volume::{LabelMap, Volume};
use rayon::prelude::*;
use std::time::Instant;

/// True when two of `labels` are 26-neighbours somewhere in `map`.
pub fn labels_touch(map: &LabelMap, labels: &[u16]) -> bool {
    let mut sel = vec![false; 65536];
    for &l in labels {
        sel[l as usize] = true;
    }
    let [nx, ny, nz] = map.volume.grid.dims;
    let d = map.volume.as_fortran_slice();
    let at = |i: usize, j: usize, k: usize| d[i + nx * (j + ny * k)];
    // Half of the 26 offsets (the other half is the same pair seen from the other side).
    let mut offs = Vec::new();
    for dk in -1i64..=1 {
        for dj in -1i64..=1 {
            for di in -1i64..=1 {
                if (dk, dj, di) > (0, 0, 0) {
                    offs.push((di, dj, dk));
                }
            }
        }
    }
    (0..nz).into_par_iter().any(|k| {
        for j in 0..ny {
            for i in 0..nx {
                let a = at(i, j, k);
                if a == 0 || !sel[a as usize] {
                    continue;
                }
                for &(di, dj, dk) in &offs {
                    let (x, y, z) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                    if x < 0 || y < 0 || x >= nx as i64 || y >= ny as i64 || z >= nz as i64 {
                        continue;
                    }
                    let b = at(x as usize, y as usize, z as usize);
                    if b != a && b != 0 && sel[b as usize] {
                        return true;
                    }
                }
            }
        }
        false
    })
}

/// The shared route: component filtering per label on a copy of the map, then one
/// separating surface for all chosen labels; returns the label surfaces (the label
/// meshes of the shared surface) and the shared surface.
pub(super) fn extract_shared(
    labels: &LabelMap,
    chosen: &[(u16, usize)],
    opts: &RunOptions,
    timings: &mut Timings,
) -> (Vec<ExtractedSurface>, SharedSurface) {
    let owned;
    let mut counts: Vec<(u16, usize, Option<ComponentReport>)> =
        chosen.iter().map(|&(l, c)| (l, c, None)).collect();
    let map = match opts.keep {
        KeepRule::All => labels,
        keep => {
            let t = Instant::now();
            owned = filter_label_components(labels, &mut counts, opts, keep);
            timings.add("components", t);
            &owned
        }
    };
    let t = Instant::now();
    let ls: Vec<u16> = counts.iter().map(|c| c.0).collect();
    let shared = separating_surface(
        map,
        &ls,
        &MultilabelOptions {
            method: opts.shared_surface,
        },
    );
    timings.add("extract", t);
    let wanted: Vec<u16> = counts.iter().map(|c| c.0).collect();
    let meshes = shared.label_meshes_of(&wanted);
    let surfaces = counts
        .into_iter()
        .zip(meshes)
        .map(|((label, voxel_count, components), (mesh, _))| {
            let mm3 = voxels_mm3(&map.volume, voxel_count, |&v| v == label);
            let mut s = ExtractedSurface::new(label, labels.name_of(label), mesh, voxel_count, mm3);
            s.components = components;
            s
        })
        .collect();
    (surfaces, shared)
}

/// A copy of `labels` with each counted label's dropped components set to background;
/// the counts become the kept voxel counts, with the filter's report.
fn filter_label_components(
    labels: &LabelMap,
    counts: &mut [(u16, usize, Option<ComponentReport>)],
    opts: &RunOptions,
    keep: KeepRule,
) -> LabelMap {
    let mut m = labels.clone();
    let mut mask = Volume::<u8>::zeros(m.volume.grid);
    for entry in counts {
        m.mask_into(entry.0, &mut mask);
        let copts = ComponentOptions {
            connectivity: opts.connectivity,
            keep,
        };
        let r = components::filter_mask_in_place(&mut mask, &copts);
        let label = entry.0;
        m.volume
            .data
            .iter_mut()
            .zip(mask.data.iter())
            .for_each(|(v, &k)| {
                if *v == label && k == 0 {
                    *v = 0;
                }
            });
        entry.1 = r.kept_count as usize;
        entry.2 = Some(r);
    }
    m
}
