//! A sub-voxel reference surface from the binary mask, for the final placement of the
//! remeshed vertices: the 0.5 level set of the Gaussian-blurred mask
//! ([`gaussian_mask_field`]), trilinear between samples, with the blur's curvature shift
//! put back.
//!
//! Why: on the capsule phantoms the remeshed vertices on the smoothed triangle surface
//! were within 0.12–0.24 mm of the truth, but the flat faces between them sagged below the
//! rounded ends and bridged the junction crotches (0.34–0.47 mm at face samples). Two
//! things are done here: the vertices go to a closer reference, and the chord error is
//! balanced ([`place_on_reference`]). The reference: the blurred mask averages the
//! inside/outside decision of every voxel within ~2σ, so its level set sits between the
//! voxel centres at sub-voxel precision. Blurring the indicator of a convex body moves
//! the 0.5 level inward by about `σ²·(κ₁ + κ₂)/2` (Gaussian scale space, J. J.
//! Koenderink, "The structure of images", Biol. Cybern. 50, 1984; for a cylinder
//! `σ²/(2r)`, a sphere `σ²/r`); the sum of the principal curvatures is measured on the
//! field itself (divergence of its unit normal, by central differences) and the point
//! moved back out by that amount. A concave crease (where two tubes meet) is rounded by
//! the blur; that part is not recovered.
//!
//! Contract: world mm. [`MaskSurface::snap`] finds the level-set point on the line
//! through `p` along the field's normal at `p` (the root nearest `p` within `reach`,
//! bracketed then bisected) and returns it shifted by the curvature correction; `None`
//! when the line does not cross the level within `reach` (the caller keeps its point).
//! Deterministic.

use crate::extract::mask_field::gaussian_mask_field;
use crate::volume::Volume;
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// The blurred-mask reference surface; see the module docs.
pub struct MaskSurface {
    field: Volume<f32>,
    sigma: f64,
    /// World → continuous index (linear part and origin).
    inv: DMat3,
    origin: DVec3,
    /// Finite-difference step for gradients and curvature, mm.
    h: f64,
    /// Apply the curvature correction.
    pub correct_curvature: bool,
}

impl MaskSurface {
    /// The reference of `mask` blurred with `sigma_mm` (world mm, every axis).
    pub fn new(mask: &Volume<u8>, sigma_mm: f64) -> Self {
        let field = gaussian_mask_field(mask, sigma_mm);
        let g = mask.grid;
        let h = g.spacing.iter().cloned().fold(f64::INFINITY, f64::min) * 0.5;
        MaskSurface {
            inv: g.linear().inverse(),
            origin: g.origin,
            field,
            sigma: sigma_mm.max(0.0),
            h,
            correct_curvature: true,
        }
    }

    /// Blur σ in mm.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Trilinear value of the blurred indicator at world `p` (0 outside the grid).
    pub fn value(&self, p: DVec3) -> f64 {
        let q = self.inv * (p - self.origin);
        let [nx, ny, nz] = self.field.grid.dims;
        let s = self.field.as_fortran_slice();
        let at = |i: isize, j: isize, k: isize| -> f64 {
            if i < 0 || j < 0 || k < 0 || i as usize >= nx || j as usize >= ny || k as usize >= nz {
                0.0
            } else {
                s[i as usize + nx * (j as usize + ny * k as usize)] as f64
            }
        };
        let (i, j, k) = (q.x.floor(), q.y.floor(), q.z.floor());
        let (x, y, z) = (q.x - i, q.y - j, q.z - k);
        let (i, j, k) = (i as isize, j as isize, k as isize);
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let c00 = lerp(at(i, j, k), at(i + 1, j, k), x);
        let c10 = lerp(at(i, j + 1, k), at(i + 1, j + 1, k), x);
        let c01 = lerp(at(i, j, k + 1), at(i + 1, j, k + 1), x);
        let c11 = lerp(at(i, j + 1, k + 1), at(i + 1, j + 1, k + 1), x);
        lerp(lerp(c00, c10, y), lerp(c01, c11, y), z)
    }

    /// Central-difference gradient (world, per mm) at `p`.
    pub fn gradient(&self, p: DVec3) -> DVec3 {
        let h = self.h;
        let d = |e: DVec3| (self.value(p + e * h) - self.value(p - e * h)) / (2.0 * h);
        DVec3::new(d(DVec3::X), d(DVec3::Y), d(DVec3::Z))
    }

    /// Outward unit normal at `p` (the field decreases outward); zero where flat.
    pub fn normal(&self, p: DVec3) -> DVec3 {
        (-self.gradient(p)).normalize_or_zero()
    }

    /// Sum of the principal curvatures of the level set through `p` (positive convex),
    /// 1/mm: divergence of the outward unit normal.
    pub fn curvature_sum(&self, p: DVec3) -> f64 {
        let h = 2.0 * self.h;
        let mut div = 0.0;
        for (a, e) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().enumerate() {
            let np = self.normal(p + e * h);
            let nm = self.normal(p - e * h);
            div += (np[a] - nm[a]) / (2.0 * h);
        }
        div
    }

    /// The level-set point on the line through `p` along `dir` nearest `p` within
    /// `reach` mm, without the curvature correction.
    pub fn level_point(&self, p: DVec3, dir: DVec3, reach: f64) -> Option<DVec3> {
        let dir = dir.normalize_or_zero();
        if dir == DVec3::ZERO || reach.is_nan() || reach <= 0.0 {
            return None;
        }
        let f = |t: f64| self.value(p + dir * t) - 0.5;
        // Scan outwards from t = 0 in both directions in steps of a quarter of the
        // smallest spacing; the first sign change brackets the nearest root.
        let step = 0.5 * self.h;
        let n = (reach / step).ceil() as usize;
        let f0 = f(0.0);
        if f0 == 0.0 {
            return Some(p);
        }
        let (mut lo_prev, mut hi_prev) = (f0, f0);
        for s in 1..=n {
            let t = (s as f64 * step).min(reach);
            for sgn in [1.0, -1.0] {
                let ft = f(sgn * t);
                let prev = if sgn > 0.0 { hi_prev } else { lo_prev };
                if ft == 0.0 {
                    return Some(p + dir * (sgn * t));
                }
                if (ft > 0.0) != (prev > 0.0) {
                    let (mut a, mut b) = (sgn * (t - step).max(0.0), sgn * t);
                    let mut fa = prev;
                    for _ in 0..40 {
                        let m = 0.5 * (a + b);
                        let fm = f(m);
                        if (fm > 0.0) == (fa > 0.0) {
                            a = m;
                            fa = fm;
                        } else {
                            b = m;
                        }
                    }
                    return Some(p + dir * (0.5 * (a + b)));
                }
                if sgn > 0.0 {
                    hi_prev = ft;
                } else {
                    lo_prev = ft;
                }
            }
        }
        None
    }

    /// The corrected reference point for `p`: the level-set point along the field's
    /// normal at `p`, moved outward by `σ²·(κ₁ + κ₂)/2` (when `correct_curvature`).
    pub fn snap(&self, p: DVec3, reach: f64) -> Option<DVec3> {
        self.snap_along(p, self.normal(p), reach)
    }

    /// [`MaskSurface::snap`] along a given line: the level point on the line through `p`
    /// along `dir` nearest `p` within `reach`, then the curvature shift along the field's
    /// normal there.
    pub fn snap_along(&self, p: DVec3, dir: DVec3, reach: f64) -> Option<DVec3> {
        let mut q = self.level_point(p, dir, reach)?;
        if self.correct_curvature {
            let nq = self.normal(q);
            let shift = 0.5 * self.sigma * self.sigma * self.curvature_sum(q);
            // A shift larger than the blur itself means the curvature estimate is not
            // meaningful there (a tube thinner than the blur); keep the level point.
            if shift.abs() <= self.sigma {
                q += nq * shift;
            }
        }
        Some(q)
    }
}

/// Signed distance of `p` to the reference (positive outside), through [`MaskSurface::snap`]
/// from `p`; `None` where the snap finds no level point within `reach`.
pub fn signed_offset(rf: &MaskSurface, p: DVec3, reach: f64) -> Option<f64> {
    let q = rf.snap(p, reach)?;
    let d = p - q;
    let n = rf.normal(q);
    Some(if n == DVec3::ZERO {
        d.length()
    } else {
        d.dot(n).signum() * d.length()
    })
}

/// Places the vertices of `pm` used by a face (all, ring vertices included) on the
/// reference `refs[which[v]]` of each vertex `v`, then balances the chord error over
/// `balance_passes` passes (see the comments). Returns the number of vertices that
/// found no level point (kept where they were).
pub fn place_on_reference(
    pm: &mut crate::poly_mesh::PolyMesh,
    refs: &[&MaskSurface],
    which: &[usize],
    reach: f64,
    balance_passes: usize,
) -> usize {
    let nv = pm.positions.len();
    let mut used = vec![false; nv];
    for f in 0..pm.num_faces() {
        for &v in pm.face(f) {
            used[v as usize] = true;
        }
    }
    if refs.is_empty() {
        return 0;
    }
    let ref_of = |v: usize| which.get(v).copied().unwrap_or(0).min(refs.len() - 1);
    let placed: Vec<Option<Option<DVec3>>> = (0..nv)
        .into_par_iter()
        .map(|v| used[v].then(|| refs[ref_of(v)].snap(pm.positions[v].as_dvec3(), reach)))
        .collect();
    let mut missed = 0;
    for (v, q) in placed.into_iter().enumerate() {
        match q {
            Some(Some(q)) => pm.positions[v] = q.as_vec3(),
            Some(None) => missed += 1,
            None => {}
        }
    }
    // Chord balancing: a flat face spanning a curved surface lies inside it (convex) or
    // outside it (concave) between its vertices by the chord sag. Each vertex moves along
    // the reference normal so that the range of signed offsets over itself and the
    // sample points of its faces (fan-triangle centroids and edge midpoints, the
    // triangulation the writers use) is centred on the reference: vertices end up
    // about half a sag outside a convex part, the face interiors half a sag inside.
    // A face's sample offsets are computed once per pass for each reference its
    // vertices use (not once per vertex), in parallel; the result does not depend on
    // the thread count.
    let mut faces_of: Vec<Vec<usize>> = vec![Vec::new(); nv];
    for f in 0..pm.num_faces() {
        for &v in pm.face(f) {
            faces_of[v as usize].push(f);
        }
    }
    for _ in 0..balance_passes {
        let pm_ref = &*pm;
        // Per face: (reference index, signed offsets of its samples) for each reference
        // one of its vertices uses.
        let offsets: Vec<Vec<(usize, Vec<Option<f64>>)>> = (0..pm_ref.num_faces())
            .into_par_iter()
            .map(|f| {
                let ids = pm_ref.face(f);
                let p: Vec<DVec3> = ids
                    .iter()
                    .map(|&i| pm_ref.positions[i as usize].as_dvec3())
                    .collect();
                let mut samples = Vec::new();
                for k in 0..p.len() {
                    samples.push(0.5 * (p[k] + p[(k + 1) % p.len()]));
                }
                for k in 1..p.len().saturating_sub(1) {
                    samples.push((p[0] + p[k] + p[k + 1]) / 3.0);
                    if k > 1 {
                        samples.push(0.5 * (p[0] + p[k]));
                    }
                }
                let mut out: Vec<(usize, Vec<Option<f64>>)> = Vec::new();
                for &i in ids {
                    let r = ref_of(i as usize);
                    if out.iter().any(|(q, _)| *q == r) {
                        continue;
                    }
                    let offs = samples
                        .iter()
                        .map(|&x| signed_offset(refs[r], x, reach))
                        .collect();
                    out.push((r, offs));
                }
                out
            })
            .collect();
        let moved: Vec<Option<DVec3>> = (0..nv)
            .into_par_iter()
            .map(|v| {
                if !used[v] {
                    return None;
                }
                let ri = ref_of(v);
                let r = refs[ri];
                let p = pm_ref.positions[v].as_dvec3();
                let mut lo = signed_offset(r, p, reach)?;
                let mut hi = lo;
                for &f in &faces_of[v] {
                    let offs = offsets[f]
                        .iter()
                        .find(|(q, _)| *q == ri)
                        .map(|(_, o)| o.as_slice())
                        .unwrap_or(&[]);
                    for s in offs.iter().flatten() {
                        lo = lo.min(*s);
                        hi = hi.max(*s);
                    }
                }
                let delta = (-0.5 * (lo + hi)).clamp(-0.5 * reach, 0.5 * reach);
                Some(p + r.normal(p) * delta)
            })
            .collect();
        for (v, q) in moved.into_iter().enumerate() {
            if let Some(q) = q {
                pm.positions[v] = q.as_vec3();
            }
        }
    }
    missed
}

/// Options of the final placement on the mask reference ([`place_on_reference`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapOptions {
    /// Blur σ of the mask in mm for tube and cap vertices (and the ring vertices); `0`
    /// (or less) keeps every vertex on the smoothed triangle surface (no placement).
    pub sigma_mm: f64,
    /// Blur σ in mm for the junction vertices (a smaller blur fills the crotch less).
    pub junction_sigma_mm: f64,
    /// How far along the normal a level point is looked for, mm.
    pub reach_mm: f64,
    /// Chord-balancing passes after the snap (0: vertices on the reference).
    pub balance_passes: usize,
    /// The caps of branches whose median radius is below `thin_radius_factor` ×
    /// `sigma_mm` are placed on the junction field instead: a blur comparable to the
    /// radius pulls the level set of a thin tube's rounded end back by most of a radius,
    /// beyond what the curvature shift can put back. Measured (docs/remesh.md): an r 1.2
    /// mm branch on 0.45 mm voxels has its tip 0.63 mm inside the truth on σ 0.75 and
    /// 0.23 mm on σ 0.35 (σ/r 0.65), while the r 1.5 mm branch of the vessel tree is
    /// better on σ 0.75 (0.269 vs 0.339 mm over the tree, σ/r 0.51); 1.8 sits between.
    pub thin_radius_factor: f64,
}

impl Default for SnapOptions {
    fn default() -> Self {
        SnapOptions {
            sigma_mm: 0.75,
            junction_sigma_mm: 0.35,
            reach_mm: 1.0,
            balance_passes: 2,
            thin_radius_factor: 1.8,
        }
    }
}
