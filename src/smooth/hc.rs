//! Laplace + HC ("Humphrey's Classes") correction (Vollmer, Mencl & Müller 1999): after
//! each Laplace step, pull the vertices back towards a mix of the original and the
//! previous positions, spread over the one-ring.

use super::laplace::{edge_weights, laplacian, LaplaceWeights};
use super::Ctx;
use glam::DVec3;

/// Options of HC smoothing.
#[derive(Debug, Clone, PartialEq)]
pub struct HcOptions {
    /// α ∈ [0, 1]: weight of the original position in the pull-back. Default 0.0
    /// (the paper's recommendation for smoothing rather than noise removal is small α).
    pub alpha: f64,
    /// β ∈ [0, 1]: weight of the vertex's own correction vs its neighbours'. Default 0.5.
    pub beta: f64,
    /// Iterations. Default 20.
    pub iterations: usize,
}

impl Default for HcOptions {
    fn default() -> Self {
        HcOptions {
            alpha: 0.0,
            beta: 0.5,
            iterations: 20,
        }
    }
}

pub(crate) fn run(ctx: &mut Ctx, p: &mut [DVec3], o: &HcOptions) -> usize {
    let w = edge_weights(ctx.tris, &ctx.adj, p, LaplaceWeights::Uniform);
    let n = p.len();
    for _ in 0..o.iterations {
        let q = p.to_vec();
        let l = laplacian(&ctx.adj, &w, &q);
        let lap: Vec<DVec3> = q.iter().zip(&l).map(|(a, d)| *a + *d).collect();
        let b: Vec<DVec3> = (0..n)
            .map(|i| lap[i] - (o.alpha * ctx.orig[i] + (1.0 - o.alpha) * q[i]))
            .collect();
        let bl = laplacian(&ctx.adj, &w, &b);
        let cand: Vec<DVec3> = (0..n)
            .map(|i| {
                let mean_b = bl[i] + b[i];
                lap[i] - (o.beta * b[i] + (1.0 - o.beta) * mean_b)
            })
            .collect();
        ctx.apply(p, &cand);
    }
    o.iterations
}
