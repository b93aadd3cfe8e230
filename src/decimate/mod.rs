//! Mesh decimation.
//!
//! - [`qem`]: quadric-error-metric edge collapse after M. Garland and P. S. Heckbert,
//!   "Surface Simplification Using Quadric Error Metrics", Proceedings of SIGGRAPH 97,
//!   Computer Graphics Proceedings, Annual Conference Series, pp. 209–216, ACM, 1997.
//!
//! - [`balance`]: chord balancing of QEM's output against its input (a minimax vertex
//!   refinement along the normals; `QemOptions::balance`, off by default, on in the
//!   pipeline after smoothing).
//!
//! - [`schroeder`]: vertex decimation after W. J. Schroeder, J. A. Zarge and
//!   W. E. Lorensen, "Decimation of Triangle Meshes", Computer Graphics (Proceedings of
//!   SIGGRAPH 92) 26(2), pp. 65–70, ACM, 1992 (vertices are removed, never moved).
//!
//! Contract (see [`qem::decimate_qem`]): the output never has a non-manifold edge or vertex
//! the input did not have, never flips a face beyond the configured angle, keeps closed
//! meshes closed with the Euler characteristic unchanged, keeps boundary outlines
//! (penalty quadrics plus a pinch test; the balancing leaves boundary vertices where the
//! collapses put them), never moves or removes protected vertices, and
//! stops at the face target or the error bound, whichever comes first, reporting the
//! error reached. Output is deterministic (one collapse at a time from one heap, ties
//! broken by edge id; only the initial costs are computed in parallel, order kept).

pub mod balance;
pub mod qem;
pub mod schroeder;
pub mod shared;

pub use qem::{decimate_qem, decimate_qem_mapped, QemDriver, QemOptions, QemStats, StopReason};
pub use schroeder::{decimate_schroeder, SchroederOptions, SchroederStats};

/// Statistics of either decimator (reports serialise the inner struct as is).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum DecimationStats {
    /// From [`decimate_qem`].
    Qem(QemStats),
    /// From [`decimate_schroeder`].
    Schroeder(SchroederStats),
}

/// Faces to keep: `target_faces` when given, else `(1 − reduction)·faces` (reduction in
/// [0, 1], checked by the caller: `RunOptions::validate` in the pipeline); the stop rule
/// both decimators share.
pub(crate) fn face_target(faces: usize, reduction: f64, target_faces: Option<usize>) -> usize {
    match target_faces {
        Some(t) => t,
        None => {
            debug_assert!((0.0..=1.0).contains(&reduction), "reduction {reduction}");
            ((1.0 - reduction) * faces as f64).round() as usize
        }
    }
}
