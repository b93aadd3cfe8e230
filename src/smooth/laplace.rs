//! Laplace smoothing with uniform (umbrella) or cotangent weights.

use super::{Adjacency, Ctx};
use glam::DVec3;
use rayon::prelude::*;

/// Edge weights of the discrete Laplacian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaplaceWeights {
    /// Umbrella operator: every neighbour weighs 1.
    Uniform,
    /// Cotangent weights (Desbrun et al. 1999), clamped at 0 and normalised.
    Cotangent,
}

/// Options of Laplace smoothing.
#[derive(Debug, Clone, PartialEq)]
pub struct LaplaceOptions {
    /// Step factor λ ∈ (0, 1]. Default 0.5.
    pub lambda: f64,
    /// Iterations. Default 20.
    pub iterations: usize,
    /// Weights. Default uniform.
    pub weights: LaplaceWeights,
}

impl Default for LaplaceOptions {
    fn default() -> Self {
        LaplaceOptions {
            lambda: 0.5,
            iterations: 20,
            weights: LaplaceWeights::Uniform,
        }
    }
}

/// Normalised edge weights per CSR slot (sum 1 per vertex) at positions `p`.
pub fn edge_weights(
    tris: &[[u32; 3]],
    adj: &Adjacency,
    p: &[DVec3],
    kind: LaplaceWeights,
) -> Vec<f64> {
    let mut w = vec![0.0; adj.neighbours.len()];
    match kind {
        LaplaceWeights::Uniform => w.iter_mut().for_each(|x| *x = 1.0),
        LaplaceWeights::Cotangent => {
            for t in tris {
                for c in 0..3 {
                    let (a, b, o) = (t[c], t[(c + 1) % 3], t[(c + 2) % 3]);
                    let (u, v) = (p[a as usize] - p[o as usize], p[b as usize] - p[o as usize]);
                    let cr = u.cross(v).length();
                    let cot = if cr > 1e-300 { u.dot(v) / cr } else { 0.0 };
                    let h = 0.5 * cot;
                    if let Some(s) = adj.slot(a as usize, b) {
                        w[s] += h;
                    }
                    if let Some(s) = adj.slot(b as usize, a) {
                        w[s] += h;
                    }
                }
            }
            w.iter_mut().for_each(|x| *x = x.max(0.0));
        }
    }
    for i in 0..adj.offsets.len() - 1 {
        let r = adj.offsets[i]..adj.offsets[i + 1];
        let s: f64 = w[r.clone()].iter().sum();
        if s > 0.0 {
            w[r].iter_mut().for_each(|x| *x /= s);
        } else if !r.is_empty() {
            let k = r.len() as f64;
            w[r].iter_mut().for_each(|x| *x = 1.0 / k);
        }
    }
    w
}

/// The Laplacian Δp_i = Σ_j w_ij p_j − p_i (weights normalised).
pub fn laplacian(adj: &Adjacency, w: &[f64], p: &[DVec3]) -> Vec<DVec3> {
    (0..p.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            let r = adj.offsets[i]..adj.offsets[i + 1];
            if r.is_empty() {
                return DVec3::ZERO;
            }
            let mut s = DVec3::ZERO;
            for k in r {
                s += w[k] * p[adj.neighbours[k] as usize];
            }
            s - p[i]
        })
        .collect()
}

/// One weighted, bounded step `p ← p + factor·Δp`.
pub(crate) fn step(
    ctx: &mut Ctx,
    p: &mut [DVec3],
    factor: f64,
    kind: LaplaceWeights,
    w: &mut Vec<f64>,
) {
    if kind == LaplaceWeights::Cotangent {
        *w = edge_weights(ctx.tris, &ctx.adj, p, kind);
    }
    let l = laplacian(&ctx.adj, w, p);
    let cand: Vec<DVec3> = p.iter().zip(&l).map(|(q, d)| *q + factor * *d).collect();
    ctx.apply(p, &cand);
}

pub(crate) fn run(ctx: &mut Ctx, p: &mut [DVec3], o: &LaplaceOptions) -> usize {
    let mut w = edge_weights(ctx.tris, &ctx.adj, p, LaplaceWeights::Uniform);
    for _ in 0..o.iterations {
        step(ctx, p, o.lambda, o.weights, &mut w);
    }
    o.iterations
}
