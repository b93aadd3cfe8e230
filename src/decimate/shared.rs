//! Decimation of a multi-label complex whose touching labels share their interfaces.
//!
//! The complex (a [`crate::shared_surface::SharedSurface`]: faces with `[inside, outside]`
//! labels) is cut into its *interface patches*, one per unordered label pair. Each patch
//! is decimated ONCE, for both labels that hold it, by [`decimate_qem`] with every vertex
//! on the patch's outline protected: the outlines are the junction lines where three or
//! more labels meet, which every incident patch shares, so keeping them fixed keeps the
//! patches stitched — every label's surface stays closed and 2-manifold, touching labels
//! stay gap- and overlap-free. Patches run in parallel and are reassembled in label-pair
//! order, so the output is deterministic.
//!
//! Each patch is reoriented so all its faces have the same `[inside, outside]` order
//! (consistent winding for the collapse checks) and is decimated by the same reduction
//! ratio; a face target for the whole case is turned into that ratio.

use super::qem::{decimate_qem_mapped, QemOptions, QemStats, StopReason};
use crate::mesh::Mesh;
use glam::Vec3;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// What a decimation of a complex did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ComplexDecimateStats {
    /// Faces before (each interface face once).
    pub faces_before: usize,
    /// Faces after.
    pub faces_after: usize,
    /// Interface patches decimated.
    pub patches: usize,
    /// Vertices kept fixed on patch outlines (junction lines).
    pub outline_vertices: usize,
    /// Largest collapse error over the patches, mm.
    pub max_error_mm: f64,
    /// Patches that stopped at the error bound.
    pub stopped_by_error: usize,
    /// Per patch `[inside, outside]` and its QEM statistics.
    pub per_patch: Vec<([u16; 2], QemStats)>,
}

/// The complex after decimation (compact vertices).
pub struct DecimatedComplex {
    /// Positions, world LPS mm.
    pub positions: Vec<Vec3>,
    /// Triangles.
    pub triangles: Vec<[u32; 3]>,
    /// `[inside, outside]` per face (the input's rule kept: the larger label inside).
    pub face_labels: Vec<[u16; 2]>,
    /// Per input vertex, the output vertex it was collapsed into (`u32::MAX` for an input
    /// vertex no face used), as [`super::qem::decimate_qem_mapped`] gives per patch.
    pub vertex_map: Vec<u32>,
}

/// Where every vertex of a label mesh of the complex ended after decimation: `before[i]`
/// is the complex vertex of label-mesh vertex `i` before (as
/// [`crate::shared_surface::SharedSurface::label_mesh`] returns), `after` the same for the
/// label mesh rebuilt from the decimated complex, `vertex_map` the complex's map. The
/// result maps label-mesh vertices before to label-mesh vertices after (`u32::MAX` where
/// unknown), for [`crate::metrics::decimation_hausdorff`].
pub fn label_vertex_map(before: &[u32], vertex_map: &[u32], after: &[u32]) -> Vec<u32> {
    let n = after.iter().map(|&c| c as usize + 1).max().unwrap_or(0);
    let mut inv = vec![u32::MAX; n];
    for (i, &c) in after.iter().enumerate() {
        inv[c as usize] = i as u32;
    }
    before
        .iter()
        .map(|&c| {
            let o = vertex_map.get(c as usize).copied().unwrap_or(u32::MAX);
            inv.get(o as usize).copied().unwrap_or(u32::MAX)
        })
        .collect()
}

/// Decimates the complex by `opts.reduction` per patch (or the ratio that reaches
/// `opts.target_faces` over the whole complex), stopping a patch early at
/// `opts.max_error_mm`. `opts.protected` (indexed like `positions`) is honoured as well.
pub fn decimate_complex(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    opts: &QemOptions,
) -> (DecimatedComplex, ComplexDecimateStats) {
    decimate_complex_with(positions, triangles, face_labels, opts, &|_, _| {})
}

/// [`decimate_complex`], calling `patches(done, total)` with `done = 0` once the patches
/// are known and then as each patch is decimated (from the worker threads; calls may
/// arrive out of order), for a progress display.
pub fn decimate_complex_with(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    opts: &QemOptions,
    patches_done: &(dyn Fn(usize, usize) + Sync),
) -> (DecimatedComplex, ComplexDecimateStats) {
    assert_eq!(
        triangles.len(),
        face_labels.len(),
        "one label pair per face"
    );
    let total = triangles.len();
    let reduction = match opts.target_faces {
        Some(t) if total > 0 => (1.0 - t as f64 / total as f64).clamp(0.0, 1.0),
        _ => opts.reduction, // in [0, 1]: RunOptions::validate; decimate_qem asserts it
    };
    // Patches by canonical pair [max, min].
    let mut patches: BTreeMap<[u16; 2], Vec<usize>> = BTreeMap::new();
    for (f, l) in face_labels.iter().enumerate() {
        patches
            .entry([l[0].max(l[1]), l[0].min(l[1])])
            .or_default()
            .push(f);
    }
    // Outline vertices: used by faces of more than one patch.
    let mut owner: Vec<u32> = vec![u32::MAX; positions.len()];
    let mut outline = vec![false; positions.len()];
    for (pi, fs) in patches.values().enumerate() {
        for &f in fs {
            for &v in &triangles[f] {
                let o = &mut owner[v as usize];
                if *o == u32::MAX {
                    *o = pi as u32;
                } else if *o != pi as u32 {
                    outline[v as usize] = true;
                }
            }
        }
    }
    // The options every patch shares (the caller's protected list is looked up, not
    // copied into each patch).
    let base = QemOptions {
        reduction,
        target_faces: None,
        protected: Vec::new(),
        // A patch is open wherever it meets another: its rim is outline, kept in place.
        lock_boundary: true,
        ..opts.without_protected()
    };
    type PatchOut = ([u16; 2], Mesh, Vec<u32>, QemStats, Vec<u32>, Vec<u32>);
    let done = std::sync::atomic::AtomicUsize::new(0);
    patches_done(0, patches.len());
    let results: Vec<PatchOut> = patches
        .par_iter()
        .map(|(&pair, fs)| {
            // Compact patch mesh (vertices in global order), faces oriented as
            // [pair[0] inside, pair[1] outside].
            let mut back: Vec<u32> = fs.iter().flat_map(|&f| triangles[f]).collect();
            back.sort_unstable();
            back.dedup();
            let local = |v: u32| back.binary_search(&v).expect("vertex of a patch face") as u32;
            let tris = fs
                .iter()
                .map(|&f| {
                    let mut t = triangles[f];
                    if face_labels[f][0] != pair[0] {
                        t.swap(1, 2);
                    }
                    t.map(local)
                })
                .collect();
            let mesh = Mesh {
                positions: back.iter().map(|&v| positions[v as usize]).collect(),
                triangles: tris,
                ..Default::default()
            };
            let protected: Vec<bool> = back
                .iter()
                .map(|&v| outline[v as usize] || opts.protected.get(v as usize) == Some(&true))
                .collect();
            let q = QemOptions {
                protected,
                ..base.clone()
            };
            let (out, stats, map) = decimate_qem_mapped(&mesh, &q);
            // Protected vertices are never moved or removed: each is its own output
            // vertex and keeps its global id.
            let mut ids = vec![u32::MAX; out.num_vertices()];
            for (v, _) in q.protected.iter().enumerate().filter(|(_, &p)| p) {
                if map[v] != u32::MAX {
                    ids[map[v] as usize] = back[v];
                }
            }
            let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            patches_done(k, patches.len());
            (pair, out, ids, stats, back, map)
        })
        .collect();

    // Reassemble: global ids for outline vertices, new ids for the rest.
    let mut new_id: Vec<u32> = vec![u32::MAX; positions.len()];
    let mut out_pos: Vec<Vec3> = Vec::new();
    let mut out_tris = Vec::new();
    let mut out_labels = Vec::new();
    let mut stats = ComplexDecimateStats {
        faces_before: total,
        patches: results.len(),
        outline_vertices: outline.iter().filter(|&&o| o).count(),
        ..Default::default()
    };
    // Where each input vertex went, before the final compaction.
    let mut went = vec![u32::MAX; positions.len()];
    for (pair, mesh, ids, st, back, map) in results {
        let local: Vec<u32> = mesh
            .positions
            .iter()
            .zip(&ids)
            .map(|(&p, &g)| {
                if g != u32::MAX {
                    if new_id[g as usize] == u32::MAX {
                        new_id[g as usize] = out_pos.len() as u32;
                        out_pos.push(positions[g as usize]);
                    }
                    new_id[g as usize]
                } else {
                    out_pos.push(p);
                    (out_pos.len() - 1) as u32
                }
            })
            .collect();
        for (&v, &o) in back.iter().zip(&map) {
            if o != u32::MAX {
                went[v as usize] = local[o as usize];
            }
        }
        for t in &mesh.triangles {
            out_tris.push(t.map(|v| local[v as usize]));
            out_labels.push(pair);
        }
        stats.max_error_mm = stats.max_error_mm.max(st.max_error_mm);
        if st.stop == StopReason::MaxError {
            stats.stopped_by_error += 1;
        }
        stats.per_patch.push((pair, st));
    }
    // Drop vertices no face uses (interior patch vertices of unreferenced ids).
    let mut used = vec![false; out_pos.len()];
    for t in &out_tris {
        for &v in t {
            used[v as usize] = true;
        }
    }
    let mut remap = vec![u32::MAX; out_pos.len()];
    let mut positions_c = Vec::with_capacity(out_pos.len());
    for (i, &u) in used.iter().enumerate() {
        if u {
            remap[i] = positions_c.len() as u32;
            positions_c.push(out_pos[i]);
        }
    }
    for t in &mut out_tris {
        *t = t.map(|v| remap[v as usize]);
    }
    let vertex_map = went
        .into_iter()
        .map(|o| if o == u32::MAX { o } else { remap[o as usize] })
        .collect();
    stats.faces_after = out_tris.len();
    (
        DecimatedComplex {
            positions: positions_c,
            triangles: out_tris,
            face_labels: out_labels,
            vertex_map,
        },
        stats,
    )
}
