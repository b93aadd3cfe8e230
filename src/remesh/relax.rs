//! Tangential relaxation of polygon-mesh vertices with re-projection onto a surface.
//!
//! The smoothing step of remeshers such as M. Botsch, L. Kobbelt, "A Remeshing Approach
//! to Multiresolution Modeling", SGP 2004 (§4, "tangential relaxation"): each free vertex
//! moves to the average of its edge neighbours with the component along its normal
//! removed, then back onto the reference surface by closest point (exact, through
//! [`TriangleIndex`]). Jacobi updates; fixed vertices (tube end rings) never move.
//!
//! Contract: positions in world mm; only vertices with `free[v]` move; the connectivity
//! is untouched, so closedness and orientation are kept. Every moved vertex ends on the
//! reference surface.

use crate::metrics::TriangleIndex;
use crate::poly_mesh::PolyMesh;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Options of [`relax_tangential`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelaxOptions {
    /// Relaxation passes.
    pub iterations: usize,
    /// Step towards the target (1 = all the way).
    pub step: f64,
    /// Weight of the ideal-shape target against the umbrella (neighbour mean) target.
    pub shape_weight: f64,
}

impl Default for RelaxOptions {
    fn default() -> Self {
        RelaxOptions {
            iterations: 40,
            step: 0.5,
            shape_weight: 0.5,
        }
    }
}

/// Relaxes the free vertices of `pm` tangentially and projects them onto `surface`;
/// see the module docs.
pub fn relax_tangential(
    pm: &mut PolyMesh,
    free: &[bool],
    surface: &TriangleIndex,
    opts: &RelaxOptions,
) {
    let nv = pm.positions.len();
    let mut nbrs: Vec<Vec<u32>> = vec![Vec::new(); nv];
    let mut normal = vec![DVec3::ZERO; nv];
    for f in 0..pm.num_faces() {
        let v = pm.face(f);
        for k in 0..v.len() {
            let (a, b) = (v[k], v[(k + 1) % v.len()]);
            if free[a as usize] && !nbrs[a as usize].contains(&b) {
                nbrs[a as usize].push(b);
            }
            if free[b as usize] && !nbrs[b as usize].contains(&a) {
                nbrs[b as usize].push(a);
            }
        }
    }
    for _ in 0..opts.iterations {
        normal.iter_mut().for_each(|n| *n = DVec3::ZERO);
        for f in 0..pm.num_faces() {
            let v = pm.face(f);
            let c = v
                .iter()
                .map(|&i| pm.positions[i as usize].as_dvec3())
                .sum::<DVec3>()
                / v.len() as f64;
            let mut n = DVec3::ZERO;
            for k in 0..v.len() {
                let p = pm.positions[v[k] as usize].as_dvec3() - c;
                let q = pm.positions[v[(k + 1) % v.len()] as usize].as_dvec3() - c;
                n += p.cross(q);
            }
            for &i in v {
                normal[i as usize] += n;
            }
        }
        // Ideal positions: per incident face, where this corner would sit if the face
        // were a square (quad) or an equilateral triangle on the diagonal through its two
        // neighbours; averaged with the umbrella (neighbour mean).
        let mut ideal = vec![(DVec3::ZERO, 0usize); nv];
        for f in 0..pm.num_faces() {
            let v = pm.face(f);
            let k = v.len();
            if !(3..=4).contains(&k) {
                continue;
            }
            for i in 0..k {
                let vi = v[i] as usize;
                if !free[vi] {
                    continue;
                }
                let a = pm.positions[v[(i + k - 1) % k] as usize].as_dvec3();
                let c = pm.positions[v[(i + 1) % k] as usize].as_dvec3();
                let m = 0.5 * (a + c);
                // The side of the diagonal a–c the corner belongs on follows from the
                // face's orientation (CCW about the outward vertex normal), not from
                // where the corner is: a corner folded over the diagonal is pulled back.
                let w = (c - a).cross(normal[vi].normalize_or_zero()) * 0.5;
                let target = if k == 4 { m + w } else { m + w * 3f64.sqrt() };
                ideal[vi].0 += target;
                ideal[vi].1 += 1;
            }
        }
        // Jacobi: every vertex from the previous positions, in parallel (the result does
        // not depend on the thread count).
        let next: Vec<Option<Vec3>> = (0..nv)
            .into_par_iter()
            .map(|v| {
                if !free[v] || nbrs[v].is_empty() {
                    return None;
                }
                let p = pm.positions[v].as_dvec3();
                let umbrella = nbrs[v]
                    .iter()
                    .map(|&u| pm.positions[u as usize].as_dvec3())
                    .sum::<DVec3>()
                    / nbrs[v].len() as f64;
                let avg = if ideal[v].1 > 0 {
                    let shape = ideal[v].0 / ideal[v].1 as f64;
                    umbrella * (1.0 - opts.shape_weight) + shape * opts.shape_weight
                } else {
                    umbrella
                };
                let n = normal[v].normalize_or_zero();
                let d = (avg - p) * opts.step;
                let q = p + d - n * d.dot(n);
                let q = surface.nearest(q).map_or(q, |x| x.point);
                Some(Vec3::new(q.x as f32, q.y as f32, q.z as f32))
            })
            .collect();
        for (v, q) in next.into_iter().enumerate() {
            if let Some(q) = q {
                pm.positions[v] = q;
            }
        }
    }
}
