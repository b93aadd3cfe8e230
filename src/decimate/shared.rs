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

use super::qem::{decimate_qem, QemOptions, QemStats, StopReason};
use crate::mesh::{EdgeMap, Mesh};
use glam::Vec3;
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};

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
    let results: Vec<([u16; 2], Mesh, Vec<u32>, QemStats)> = patches
        .par_iter()
        .map(|(&pair, fs)| {
            // Compact patch mesh, faces oriented as [pair[0] inside, pair[1] outside].
            let mut local: HashMap<u32, u32> = HashMap::with_capacity(fs.len());
            let mut back: Vec<u32> = Vec::new();
            let mut tris = Vec::with_capacity(fs.len());
            for &f in fs {
                let mut t = triangles[f];
                if face_labels[f][0] != pair[0] {
                    t.swap(1, 2);
                }
                let t = t.map(|v| {
                    *local.entry(v).or_insert_with(|| {
                        back.push(v);
                        (back.len() - 1) as u32
                    })
                });
                tris.push(t);
            }
            let mesh = Mesh {
                positions: back.iter().map(|&v| positions[v as usize]).collect(),
                triangles: tris,
                ..Default::default()
            };
            // A patch's own boundary edges are outline too (a patch is open wherever it
            // meets another); protect every vertex on them and on shared outlines.
            let em = EdgeMap::new(&mesh);
            let mut protected: Vec<bool> = back
                .iter()
                .map(|&v| outline[v as usize] || opts.protected.get(v as usize) == Some(&true))
                .collect();
            for (&(a, b), fs) in &em.edges {
                if fs.len() != 2 {
                    protected[a as usize] = true;
                    protected[b as usize] = true;
                }
            }
            let q = QemOptions {
                reduction,
                target_faces: None,
                protected: protected.clone(),
                ..opts.clone()
            };
            let (out, stats) = decimate_qem(&mesh, &q);
            // Map protected (unmoved, bit-identical) vertices back to their global ids.
            let key = |p: Vec3| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
            let fixed: HashMap<[u32; 3], u32> = back
                .iter()
                .zip(&protected)
                .filter(|(_, &p)| p)
                .map(|(&v, _)| (key(positions[v as usize]), v))
                .collect();
            let ids: Vec<u32> = out
                .positions
                .iter()
                .map(|&p| fixed.get(&key(p)).copied().unwrap_or(u32::MAX))
                .collect();
            (pair, out, ids, stats)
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
    for (pair, mesh, ids, st) in results {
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
    stats.faces_after = out_tris.len();
    (
        DecimatedComplex {
            positions: positions_c,
            triangles: out_tris,
            face_labels: out_labels,
        },
        stats,
    )
}
