//! Vertex-sampled two-sided Hausdorff distance between a surface and a decimation of it,
//! found through the decimator's collapse map with bounded exact queries.

use super::vertex_hausdorff::vertex_faces;
use super::{point_triangle_distance, TriangleIndex};
use crate::mesh::Mesh;
use glam::DVec3;
use rayon::prelude::*;

/// Vertex-sampled two-sided Hausdorff distance between a surface `a` and a decimation `b`
/// of it (mm): the largest exact distance from a vertex of either to the other surface,
/// the same value as querying every vertex against a [`TriangleIndex`] of the other mesh,
/// at a fraction of the cost.
///
/// `map[v]` is the vertex of `b` that vertex `v` of `a` was collapsed into (as returned by
/// [`crate::decimate::qem::decimate_qem_mapped`]; `u32::MAX` = unknown). It only serves to
/// find a near triangle quickly, so a wrong entry costs time, never correctness:
///
/// 1. **Upper bounds from the collapse map.** A vertex `v` of `a` is at most its distance
///    `u_v` to the faces of `b` around `map[v]`; a vertex `w` of `b` is at most its
///    distance `u_w` to the faces of `a` that have a corner mapped to `w` (the part of `a`
///    merged into it and its rim). One pass over each mesh's faces.
/// 2. **Exact values only where the maximum can be.** Vertices are taken in decreasing
///    `u`, a chunk at a time; for a chunk, one parallel pass over the other mesh's
///    triangles (a k-d tree over the chunk's points finds the triangles whose bounding
///    ball comes within `u` of a point) gives their exact distances. Once the next bound
///    is no larger than the largest exact distance found, no later vertex can exceed it
///    and the search stops. On a decimation the bounds are nearly tight, so usually one
///    chunk per direction (and none at all for `b → a` when its bounds stay below the
///    `a → b` maximum) is evaluated.
///
/// `f64::INFINITY` when `b` has no face but `a` has; 0 when both are empty.
pub fn decimation_hausdorff(a: &Mesh, b: &Mesh, map: &[u32]) -> f64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    assert_eq!(map.len(), a.num_vertices(), "one map entry per vertex of a");
    if a.num_faces() == 0 || b.num_faces() == 0 {
        return if a.num_faces() == b.num_faces() {
            0.0
        } else {
            f64::INFINITY
        };
    }
    let pa: Vec<DVec3> = a.positions.iter().map(|p| p.as_dvec3()).collect();
    let pb: Vec<DVec3> = b.positions.iter().map(|p| p.as_dvec3()).collect();
    let tri =
        |pos: &[DVec3], t: [u32; 3]| [pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]];
    // a → b: distance to the faces of b around map[v].
    let (start, faces) = vertex_faces(b);
    let ua: Vec<f64> = (0..pa.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|v| {
            let w = map[v] as usize;
            if w >= pb.len() {
                return f64::INFINITY;
            }
            faces[start[w] as usize..start[w + 1] as usize]
                .iter()
                .map(|&f| {
                    let [x, y, z] = tri(&pb, b.triangles[f as usize]);
                    point_triangle_distance(pa[v], x, y, z)
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    // b → a: distance to the faces of a with a corner mapped to w.
    let ub: Vec<AtomicU64> = (0..pb.len())
        .map(|_| AtomicU64::new(f64::INFINITY.to_bits()))
        .collect();
    a.triangles.par_iter().with_min_len(1024).for_each(|t| {
        let [x, y, z] = tri(&pa, *t);
        let ws = t.map(|v| map[v as usize]);
        for (k, &w) in ws.iter().enumerate() {
            if (w as usize) < pb.len() && !ws[..k].contains(&w) {
                let d = point_triangle_distance(pb[w as usize], x, y, z);
                // Non-negative f64 bit patterns order like the values.
                ub[w as usize].fetch_min(d.to_bits(), Ordering::Relaxed);
            }
        }
    });
    let ub: Vec<f64> = ub
        .into_iter()
        .map(|x| f64::from_bits(x.into_inner()))
        .collect();
    // Only vertices used by a face count (as for a vertex-sampled distance of a surface).
    let used = |m: &Mesh| {
        let mut u = vec![false; m.num_vertices()];
        for t in &m.triangles {
            for &v in t {
                u[v as usize] = true;
            }
        }
        u
    };
    let h = refine_max(&pa, &ua, &used(a), b, &pb, 0.0);
    refine_max(&pb, &ub, &used(b), a, &pa, h)
}

/// The largest of `lower` and the exact distances from `points[i]` (where `used[i]`) to
/// `target`, given upper bounds `upper[i]` on them: points are made exact in decreasing
/// bound, a chunk per pass over the target's triangles, until no bound left can win.
fn refine_max(
    points: &[DVec3],
    upper: &[f64],
    used: &[bool],
    target: &Mesh,
    tpos: &[DVec3],
    lower: f64,
) -> f64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    const CHUNK: usize = 4096;
    let mut order: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| used[i as usize] && upper[i as usize] > lower)
        .collect();
    order.par_sort_unstable_by(|&x, &y| {
        upper[y as usize]
            .total_cmp(&upper[x as usize])
            .then(x.cmp(&y))
    });
    let mut best = lower;
    let mut at = 0;
    // Points without a bound (a vertex the map does not place) are queried on an index.
    let unbounded = order.partition_point(|&i| upper[i as usize] == f64::INFINITY);
    if unbounded > 0 {
        let index = TriangleIndex::new(target);
        best = order[..unbounded]
            .par_iter()
            .map(|&i| index.distance(points[i as usize]))
            .reduce(|| best, f64::max);
        at = unbounded;
    }
    while at < order.len() && upper[order[at] as usize] > best {
        let chunk = &order[at..(at + CHUNK).min(order.len())];
        at += chunk.len();
        let pts: Vec<[f64; 3]> = chunk
            .iter()
            .map(|&i| points[i as usize].to_array())
            .collect();
        let tree: kiddo::ImmutableKdTree<f64, 3> =
            kiddo::ImmutableKdTree::new_from_slice(&pts).expect("chunk of u32 ids");
        // Exact distance, capped at the upper bound (attained by a real triangle, or
        // infinite when there was none).
        let exact: Vec<AtomicU64> = chunk
            .iter()
            .map(|&i| AtomicU64::new(upper[i as usize].to_bits()))
            .collect();
        let reach = upper[chunk[0] as usize];
        target
            .triangles
            .par_iter()
            .with_min_len(1024)
            .for_each(|t| {
                let [x, y, z] = [
                    tpos[t[0] as usize],
                    tpos[t[1] as usize],
                    tpos[t[2] as usize],
                ];
                let c = (x + y + z) / 3.0;
                let r = (x - c).length().max((y - c).length()).max((z - c).length());
                let rr = reach + r;
                let hits = tree
                    .query(&c.to_array())
                    .within::<kiddo::SquaredEuclidean<f64>>(rr * rr)
                    .unsorted()
                    .execute();
                for h in hits {
                    let k = h.item as usize;
                    let p = points[chunk[k] as usize];
                    let cur = f64::from_bits(exact[k].load(Ordering::Relaxed));
                    if (p - c).length() - r < cur {
                        let d = point_triangle_distance(p, x, y, z);
                        exact[k].fetch_min(d.to_bits(), Ordering::Relaxed);
                    }
                }
            });
        for e in exact {
            best = best.max(f64::from_bits(e.into_inner()));
        }
    }
    best
}
