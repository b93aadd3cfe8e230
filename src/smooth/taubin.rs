//! Taubin λ/μ smoothing (Taubin 1995): a shrinking step λ > 0 then an inflating step
//! μ < 0 with |μ| > λ; pass-band `k_PB = 1/λ + 1/μ`.

use super::laplace::{edge_weights, LaplaceWeights};
use super::{Ctx, Mesh};
use glam::DVec3;

/// Options of Taubin smoothing.
#[derive(Debug, Clone, PartialEq)]
pub struct TaubinOptions {
    /// Shrink factor λ > 0. Default 0.5.
    pub lambda: f64,
    /// Pass-band frequency k_PB ∈ (0, 1); μ = 1 / (k_PB − 1/λ). Default 0.1
    /// (λ 0.5 → μ ≈ −0.5263).
    pub pass_band: f64,
    /// λ/μ pairs. Default 20.
    pub iterations: usize,
    /// Laplacian weights. Default uniform.
    pub weights: LaplaceWeights,
}

impl Default for TaubinOptions {
    fn default() -> Self {
        TaubinOptions {
            lambda: 0.5,
            pass_band: 0.1,
            iterations: 20,
            weights: LaplaceWeights::Uniform,
        }
    }
}

impl TaubinOptions {
    /// μ from λ and the pass band: `1/λ + 1/μ = k_PB`. Negative, |μ| > λ.
    pub fn mu(&self) -> f64 {
        1.0 / (self.pass_band - 1.0 / self.lambda)
    }
}

/// One unconstrained Laplace pass `p ← p + factor·Δp` (uniform weights): a λ pass
/// (factor > 0) shrinks a convex surface, a μ pass (factor < 0) inflates it. Public so
/// the sign convention can be tested (the InVesalius sign error).
pub fn single_pass(mesh: &Mesh, factor: f64) -> Mesh {
    let (out, _) = super::smooth(
        mesh,
        &super::SmoothOptions {
            method: super::Method::Laplace(super::LaplaceOptions {
                lambda: factor,
                iterations: 1,
                weights: LaplaceWeights::Uniform,
            }),
            volume_correction: super::VolumeCorrection::Off,
            ..Default::default()
        },
        &super::Constraint::default(),
    );
    out
}

pub(crate) fn run(ctx: &mut Ctx, p: &mut [DVec3], o: &TaubinOptions) -> usize {
    let mu = o.mu();
    let mut w = edge_weights(ctx.tris, &ctx.adj, p, LaplaceWeights::Uniform);
    for _ in 0..o.iterations {
        super::laplace::step(ctx, p, o.lambda, o.weights, &mut w);
        super::laplace::step(ctx, p, mu, o.weights, &mut w);
    }
    o.iterations
}
