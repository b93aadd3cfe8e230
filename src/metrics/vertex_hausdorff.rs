//! Vertex-sampled two-sided Hausdorff distance, with a bounded search for the common case
//! of a mesh and its own moved copy.

use super::distance_points_to_mesh;
use crate::mesh::Mesh;

/// Vertex-sampled two-sided Hausdorff distance between `a` and `b` (exact point-to-
/// triangle distances from every vertex of each to the other surface): cheap enough for
/// million-triangle cases; dense-sample Hausdorff is [`super::hausdorff`]'s job.
///
/// When `a` is `b` with moved vertices (same triangles: smoothing without decimation)
/// each vertex's copy in the other mesh is where it came from, which is what
/// [`super::decimation_hausdorff`] needs as its map: the identity. Its search then gives
/// the same maximum with few exact queries (the distance to the copy bounds each vertex;
/// the copy's ring, only where that bound can matter; a face grid of the other mesh for
/// the vertices whose bound can beat the largest exact distance), and no index of either
/// mesh unless a query needs it. A vertex no face uses is no point of its surface and
/// is left out (as there).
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
    let identity: Vec<u32> = (0..a.positions.len() as u32).collect();
    super::decimation_hausdorff(a, b, &identity)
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
