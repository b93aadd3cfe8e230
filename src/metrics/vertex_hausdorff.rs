//! Vertex-sampled two-sided Hausdorff distance, with a bounded search for the common case
//! of a mesh and its own moved copy.

use super::{distance_points_to_mesh, point_triangle_distance, TriangleIndex};
use crate::mesh::Mesh;
use rayon::prelude::*;

/// Vertex-sampled two-sided Hausdorff distance between `a` and `b` (exact point-to-
/// triangle distances from every vertex of each to the other surface): cheap enough for
/// million-triangle cases; dense-sample Hausdorff is [`super::hausdorff`]'s job.
///
/// When `a` is `b` with moved vertices (same triangles: smoothing without decimation) the
/// result is the same maximum, found with few exact queries: the distance of vertex `i`
/// to the triangles around its own copy in the other mesh is an upper bound `u_i` (≤ the
/// vertex's displacement); vertices are then queried exactly in decreasing `u_i`, each
/// bounded by its `u_i`, until `u_i` falls to the largest exact distance found — no later
/// vertex can exceed it.
pub fn vertex_hausdorff(a: &Mesh, b: &Mesh) -> f64 {
    let pts = |m: &Mesh| m.positions.iter().map(|p| p.as_dvec3()).collect::<Vec<_>>();
    if a.triangles != b.triangles || a.positions.len() != b.positions.len() {
        let x = distance_points_to_mesh(&pts(a), b);
        let y = distance_points_to_mesh(&pts(b), a);
        return x.max.max(y.max);
    }
    if a.positions == b.positions {
        return 0.0;
    }
    let (start, faces) = vertex_faces(a);
    let one_way = |from: &Mesh, to: &Mesh| -> f64 {
        let order = ring_bounds(from, to, &start, &faces);
        bounded_max_distance(from, to, &order)
    };
    one_way(a, b).max(one_way(b, a))
}

/// Vertex → incident faces of `m` as CSR: the faces of vertex `i` are
/// `faces[start[i]..start[i + 1]]`.
pub(super) fn vertex_faces(m: &Mesh) -> (Vec<u32>, Vec<u32>) {
    vertex_face_table(m.positions.len(), &m.triangles)
}

/// Vertex → incident faces of the triangles `tris` over `n` vertices as CSR `(start,
/// faces)`: the faces of vertex `i` are `faces[start[i]..start[i + 1]]`, ascending, a face
/// once per corner it gives the vertex. Counting sort, no per-vertex allocation.
pub(crate) fn vertex_face_table(n: usize, tris: &[[u32; 3]]) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; n + 1];
    for t in tris {
        for &v in t {
            start[v as usize + 1] += 1;
        }
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut faces = vec![0u32; start[n] as usize];
    for (f, t) in tris.iter().enumerate() {
        for &v in t {
            faces[fill[v as usize] as usize] = f as u32;
            fill[v as usize] += 1;
        }
    }
    (start, faces)
}

/// Per vertex of `from`, the distance to the triangles of `to` around its own index (an
/// upper bound of its distance to `to`), as `(bound, vertex)` in decreasing bound order.
fn ring_bounds(from: &Mesh, to: &Mesh, start: &[u32], faces: &[u32]) -> Vec<(f64, u32)> {
    let mut order: Vec<(f64, u32)> = (0..from.positions.len())
        .into_par_iter()
        .map(|i| {
            let p = from.positions[i].as_dvec3();
            let ring = &faces[start[i] as usize..start[i + 1] as usize];
            let u = ring
                .iter()
                .map(|&f| {
                    let [x, y, z] = to.tri(f as usize);
                    point_triangle_distance(p, x, y, z)
                })
                .fold(f64::INFINITY, f64::min);
            (if u.is_finite() { u } else { 0.0 }, i as u32)
        })
        .collect();
    order.par_sort_unstable_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
    order
}

/// The largest exact distance from the vertices of `from` to `to`, querying them in
/// `order` (decreasing upper bound) and stopping once no bound can beat the best found.
fn bounded_max_distance(from: &Mesh, to: &Mesh, order: &[(f64, u32)]) -> f64 {
    let index = TriangleIndex::new(to);
    let mut best = 0.0f64;
    // Exact queries in chunks of decreasing upper bound; stop once no bound can win.
    for chunk in order.chunks(4096) {
        if chunk[0].0 <= best {
            break;
        }
        let m = chunk
            .par_iter()
            .filter(|(u, _)| *u > best)
            .map(|&(u, i)| {
                // A hair above the bound so the ring's own nearest point is found.
                index.distance_within(
                    from.positions[i as usize].as_dvec3(),
                    u * (1.0 + 1e-9) + 1e-12,
                )
            })
            .reduce(|| 0.0, f64::max);
        best = best.max(m);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::marching_cubes::{marching_cubes, McOptions};

    /// The bounded search gives exactly the brute-force two-sided vertex Hausdorff, for
    /// small noise everywhere and for a few vertices moved far (the maximum is then one of
    /// them, and it must be found, not bounded away).
    #[test]
    fn vertex_hausdorff_equals_brute_force() {
        let lm = crate::phantom::load("sphere").unwrap().voxelise();
        let label = lm.label_counts()[0].0;
        let a = marching_cubes(&lm.mask_of(label), &McOptions::default());
        let mut state = 99u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f32 / (1u64 << 53) as f32 - 0.5
        };
        for big in [0usize, 3] {
            let mut b = a.clone();
            for p in b.positions.iter_mut() {
                *p += glam::Vec3::new(rnd(), rnd(), rnd()) * 0.2;
            }
            for k in 0..big {
                let i = (k * 7919 + 13) % b.positions.len();
                b.positions[i] += glam::Vec3::new(rnd(), rnd(), rnd()) * 6.0;
            }
            let pts = |m: &Mesh| m.positions.iter().map(|p| p.as_dvec3()).collect::<Vec<_>>();
            let x = distance_points_to_mesh(&pts(&a), &b).max;
            let y = distance_points_to_mesh(&pts(&b), &a).max;
            let want = x.max(y);
            let got = vertex_hausdorff(&a, &b);
            assert!(
                (got - want).abs() <= 1e-9 * want.max(1.0),
                "{big} far vertices: bounded {got} vs brute force {want}"
            );
        }
        assert_eq!(vertex_hausdorff(&a, &a), 0.0);
    }
}
