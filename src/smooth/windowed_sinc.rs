//! Windowed sinc smoothing (Taubin, Zhang & Golub 1996): a polynomial low-pass filter
//! `f(k) = Σ_{i=0}^{N} w_i c_i T_i(1 − k/2)` of the umbrella Laplacian's frequency
//! `k ∈ [0, 2]`, with `T_i` the Chebyshev polynomials, `c_i` the Fourier coefficients of
//! the ideal low-pass step at `θ_PB = arccos(1 − k_PB/2)`, and a Hamming window `w_i`.
//! As in VTK, the cut-off is shifted by σ (Newton) so the windowed filter is 1 at the
//! pass band `k_PB`. Applied by the Chebyshev recurrence
//! `T_{i+1} = 2(I − L/2)T_i − T_{i−1}`, `T_0 = p`, `T_1 = (I − L/2)p`.
//!
//! Departure from VTK: the coefficients are then rescaled so that `f(0) = Σ a_i = 1`
//! exactly. A filter with `f(0) ≠ 1` scales the mesh about the coordinate origin, which
//! is why VTK offers "normalize coordinates" (move into a unit cube around the centre
//! first). With `f(0) = 1` the filter is translation invariant and, with uniform
//! weights, scale invariant, so running it directly in world mm is equivalent and
//! needs no normalisation.

use super::shape_bias::{ShapeBias, ShapeBiasStats};
use super::Ctx;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Options of windowed sinc smoothing.
#[derive(Debug, Clone, PartialEq)]
pub struct SincOptions {
    /// Pass band k_PB ∈ (0, 2). Default 0.01 (3D Slicer's "smoothing 0.5").
    pub pass_band: f64,
    /// Filter degree N (VTK's "iterations"). Default 20.
    pub iterations: usize,
}

impl Default for SincOptions {
    fn default() -> Self {
        SincOptions {
            pass_band: 0.01,
            iterations: 20,
        }
    }
}

/// Filter coefficients `w_i c_i`, i = 0..=N.
pub fn coefficients(pass_band: f64, n: usize) -> Vec<f64> {
    debug_assert!(pass_band > 0.0 && pass_band <= 2.0, "pass band {pass_band}");
    let theta = (1.0 - 0.5 * pass_band).acos();
    let win: Vec<f64> = (0..=n)
        .map(|i| 0.54 + 0.46 * (i as f64 * PI / (n as f64 + 1.0)).cos())
        .collect();
    let coef = |s: f64| -> Vec<f64> {
        let t = theta + s;
        (0..=n)
            .map(|i| {
                let c = if i == 0 {
                    t / PI
                } else {
                    2.0 * (i as f64 * t).sin() / (i as f64 * PI)
                };
                c * win[i]
            })
            .collect()
    };
    // f(θ) = Σ a_i cos(iθ); find σ with f(θ_PB) = 1 (VTK's criterion).
    let eval = |a: &[f64]| -> f64 {
        a.iter()
            .enumerate()
            .map(|(i, ai)| ai * (i as f64 * theta).cos())
            .sum()
    };
    let mut s = 0.0;
    for _ in 0..100 {
        let f = eval(&coef(s)) - 1.0;
        if f.abs() < 1e-10 {
            break;
        }
        let h = 1e-7;
        let df = (eval(&coef(s + h)) - eval(&coef(s - h))) / (2.0 * h);
        if df.abs() < 1e-14 {
            break;
        }
        s -= f / df;
    }
    let a = coef(s);
    // Normalise so f(0) = Σ a_i = 1: the filter keeps constants (translations) exactly.
    let sum: f64 = a.iter().sum();
    a.iter().map(|x| x / sum).collect()
}

/// Filters `p` (the original positions) and applies the result through the constraint;
/// with `bias`, the shape bias is taken out of the filtered positions first and the
/// crease bounds are installed (`smooth::shape_bias`).
pub(crate) fn run(
    ctx: &mut Ctx,
    p: &mut [DVec3],
    o: &SincOptions,
    bias: Option<&ShapeBias>,
) -> (usize, Option<ShapeBiasStats>) {
    debug_assert!(o.iterations >= 1, "windowed sinc needs at least one term");
    let n = o.iterations;
    let a = coefficients(o.pass_band, n);
    let adj = &ctx.adj;
    // X t = (I − L/2) t = t + Δt/2 with Δ the umbrella operator (uniform weights: the
    // mean of the one-ring minus the vertex; a vertex without neighbours stays).
    let x_at = |t: &[DVec3], i: usize| -> DVec3 {
        let nb = adj.of(i);
        if nb.is_empty() {
            return t[i];
        }
        let mut s = DVec3::ZERO;
        for &j in nb {
            s += t[j as usize];
        }
        let mean = s / nb.len() as f64;
        t[i] + 0.5 * (mean - t[i])
    };
    // Chebyshev recurrence T_{k+1} = 2 X T_k − T_{k−1}, fused with the accumulation in one
    // parallel pass per term; T_{k−1}'s buffer receives T_{k+1}.
    let mut tm = p.to_vec();
    let mut t1: Vec<DVec3> = (0..p.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| x_at(&tm, i))
        .collect();
    let mut acc: Vec<DVec3> = tm
        .par_iter()
        .zip(&t1)
        .map(|(u, v)| a[0] * *u + a[1] * *v)
        .collect();
    for &ai in a.iter().skip(2) {
        {
            let t1r = &t1;
            tm.par_iter_mut()
                .zip(acc.par_iter_mut())
                .enumerate()
                .with_min_len(4096)
                .for_each(|(i, (m, s))| {
                    let t2 = 2.0 * x_at(t1r, i) - *m;
                    *s += ai * t2;
                    *m = t2;
                });
        }
        std::mem::swap(&mut tm, &mut t1);
    }
    let stats = bias.map(|b| {
        let (creases, st) = super::shape_bias::remove(ctx.tris, &ctx.adj, p, &mut acc, b);
        ctx.res.creases = Some(creases);
        st
    });
    ctx.apply(p, &acc);
    (n, stats)
}
