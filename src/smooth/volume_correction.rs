//! Global volume correction: one common offset along the area-weighted vertex normals,
//! found by Newton's method on `V(δ) = V_target` (dV/dδ ≈ area), applied through the
//! same weights-free bounds and distance guard as the smoothers.

use super::{vertex_normals, volume_of, Ctx};
use glam::DVec3;

/// Whether and to what the enclosed volume is restored after smoothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VolumeCorrection {
    /// No correction.
    Off,
    /// Restore the volume of the input mesh.
    ToOriginal,
    /// Restore a given volume, mm³ (e.g. voxel count × voxel volume of a binary mask,
    /// an unbiased estimate of the true volume).
    ToValue(f64),
}

fn area(tris: &[[u32; 3]], p: &[DVec3]) -> f64 {
    tris.iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| p[v as usize]);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum()
}

pub(crate) fn correct(ctx: &mut Ctx, p: &mut [DVec3], target: f64) {
    for _ in 0..4 {
        let v = volume_of(ctx.tris, p);
        let a = area(ctx.tris, p);
        if a <= 0.0 || ((v - target) / target).abs() < 1e-7 {
            break;
        }
        let delta = (target - v) / a;
        let nrm = vertex_normals(ctx.tris, p);
        for i in 0..p.len() {
            let cand = p[i] + delta * nrm[i];
            let b = ctx.res.bound(i, ctx.orig[i], cand);
            let prev = p[i];
            p[i] = ctx.res.guard(i, ctx.orig[i], prev, b);
        }
    }
}
