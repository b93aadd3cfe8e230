//! Volume correction after smoothing: the enclosed volume is brought to a target (the
//! input mesh's, or a mask's voxel volume) by moving vertices along their area-weighted
//! normals, `p_i ← p_i + s·w_i·n_i`, with one scalar `s` found by Newton's method on
//! `V(s) = V_target` (`dV/ds ≈ Σ w_i A_i`, `A_i` a third of the incident faces' area),
//! applied through the same bounds and distance guard as the smoothers.
//!
//! The weights say where the volume goes back:
//! - [`CorrectionWeights::Displacement`] (default), two phases. First `w_i` is how far
//!   smoothing moved the surface around vertex `i` against the needed direction (inwards
//!   when volume was lost, outwards when it was gained): the normal displacement
//!   low-passed over a few one-rings, so that the systematic shrinkage of a thin vessel
//!   counts and the alternating in/out of removed voxel steps does not (weighting the raw
//!   displacement pushed the cut staircase corners back out: sphere-oblique's Hausdorff
//!   0.21 → 0.52 mm), with `s ≤ 1` so that no region is moved back further than smoothing
//!   moved it (uncapped, the tip of a thin branch overshot by 0.36 mm). What is still
//!   missing after that is restored by the uniform offset. A thin vessel that the
//!   low-pass filter shrank gets its volume back; a thick part that smoothing did not move
//!   is not inflated.
//! - [`CorrectionWeights::Uniform`]: `w_i = 1`, one common offset for the whole surface
//!   (the earlier behaviour; it restores the total by inflating the thick parts while
//!   thin ones stay eroded).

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

/// Where the volume correction moves the surface (module docs). `Uniform` is the
/// default: with the voxel-consistency constraint on, the thin parts can no longer erode
/// past their voxel centres, and on sphere-r40 (default preset, band on) uniform weights
/// give max 0.293 mm / mean 0.025 mm to the truth against 0.306 / 0.031 for
/// `Displacement` (tests/smooth_fidelity.rs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CorrectionWeights {
    /// Where smoothing moved the surface against the needed direction.
    Displacement,
    /// Everywhere alike.
    #[default]
    Uniform,
}

/// What a volume correction did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CorrectionStats {
    /// Weighting used.
    pub weights: CorrectionWeights,
    /// Target volume, mm³.
    pub target_mm3: f64,
    /// Volume before the correction (after smoothing), mm³.
    pub before_mm3: f64,
    /// Volume after it, mm³.
    pub after_mm3: f64,
    /// Largest distance a vertex was moved by the correction, mm.
    pub max_shift_mm: f64,
}

/// Per-vertex area (a third of the incident faces' areas).
pub(crate) fn vertex_areas(tris: &[[u32; 3]], p: &[DVec3]) -> Vec<f64> {
    let mut a = vec![0.0; p.len()];
    for t in tris {
        let [x, y, z] = t.map(|v| p[v as usize]);
        let s = 0.5 * (y - x).cross(z - x).length() / 3.0;
        for &v in t {
            a[v as usize] += s;
        }
    }
    a
}

/// Passes of one-ring averaging that take the displacement field to its low frequencies
/// (a diffusion length of about four edges: a thin tube's systematic shrinkage survives,
/// the alternating in/out of removed voxel steps averages out).
const DISPLACEMENT_SMOOTHING_PASSES: usize = 24;

/// The scalar field `d` (one value per vertex) after [`DISPLACEMENT_SMOOTHING_PASSES`]
/// passes of `d_i ← (d_i + mean of the one-ring)/2`.
pub(crate) fn low_pass(adj: &super::Adjacency, d: Vec<f64>) -> Vec<f64> {
    low_pass_n(adj, d, DISPLACEMENT_SMOOTHING_PASSES)
}

/// [`low_pass`] with `passes` passes (each vertex of a pass in parallel, from the pass
/// before: the same values in any thread order).
pub(crate) fn low_pass_n(adj: &super::Adjacency, mut d: Vec<f64>, passes: usize) -> Vec<f64> {
    use rayon::prelude::*;
    let mut next = d.clone();
    for _ in 0..passes {
        let prev = &d;
        next.par_iter_mut()
            .enumerate()
            .with_min_len(4096)
            .for_each(|(i, x)| {
                let nb = adj.of(i);
                if nb.is_empty() {
                    return;
                }
                let m = nb.iter().map(|&j| prev[j as usize]).sum::<f64>() / nb.len() as f64;
                *x = 0.5 * (prev[i] + m);
            });
        std::mem::swap(&mut d, &mut next);
    }
    d
}

/// Newton steps `p_i += s·w_i·n_i` towards `target`; with `capped`, the steps' sum `s`
/// stays within [0, 1] (no vertex is moved further than its weight).
fn newton(ctx: &mut Ctx, p: &mut [DVec3], target: f64, w: &[f64], capped: bool) {
    let mut total = 0.0;
    for _ in 0..6 {
        let v = volume_of(ctx.tris, p);
        if ((v - target) / target).abs() < 1e-7 {
            break;
        }
        let nrm = vertex_normals(ctx.tris, p);
        let area = vertex_areas(ctx.tris, p);
        let rate: f64 = w.iter().zip(&area).map(|(w, a)| w * a).sum();
        if rate <= 0.0 {
            break;
        }
        let mut s = (target - v) / rate;
        if capped {
            let s2 = (total + s).clamp(0.0, 1.0);
            s = s2 - total;
            total = s2;
            if s == 0.0 {
                break;
            }
        }
        for i in 0..p.len() {
            let cand = p[i] + (s * w[i]) * nrm[i];
            let b = ctx.res.bound(i, ctx.orig[i], cand);
            let prev = p[i];
            p[i] = ctx.res.guard(i, ctx.orig[i], prev, b);
        }
    }
}

/// Displacement weights (module docs) of positions `p` against the originals `o` along
/// the normals `n`, for a correction in direction `sign` (+1 outwards): the normal
/// displacement, low-passed over the one-rings of `adj`, where it points against `sign`.
pub(crate) fn displacement_weights(
    adj: &super::Adjacency,
    p: &[DVec3],
    o: &[DVec3],
    n: &[DVec3],
    sign: f64,
) -> Vec<f64> {
    let d: Vec<f64> = p
        .iter()
        .zip(o)
        .zip(n)
        .map(|((q, o), n)| (*q - *o).dot(*n))
        .collect();
    let d = low_pass(adj, d);
    d.iter().map(|x| (-sign * x).max(0.0)).collect()
}

pub(crate) fn correct(
    ctx: &mut Ctx,
    p: &mut [DVec3],
    target: f64,
    weights: CorrectionWeights,
) -> CorrectionStats {
    let before = volume_of(ctx.tris, p);
    let start = p.to_vec();
    let mut st = CorrectionStats {
        weights,
        target_mm3: target,
        before_mm3: before,
        after_mm3: before,
        max_shift_mm: 0.0,
    };
    if weights == CorrectionWeights::Displacement {
        let sign = if before < target { 1.0 } else { -1.0 };
        let nrm = vertex_normals(ctx.tris, p);
        let w = displacement_weights(&ctx.adj, p, ctx.orig, &nrm, sign);
        newton(ctx, p, target, &w, true);
    }
    let uniform = vec![1.0; p.len()];
    newton(ctx, p, target, &uniform, false);
    st.after_mm3 = volume_of(ctx.tris, p);
    st.max_shift_mm = p
        .iter()
        .zip(&start)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0, f64::max);
    st
}
