//! # medsurf
//!
//! Medical segmentations (NIfTI masks and label maps) to accurate, verified surface models.
//!
//! Stages are plain functions with options structs (`Default` is the only home of a
//! default) that return what they measured beside their result. See `docs/` and
//! `DESIGN.md` for the pipeline.
#![warn(missing_docs)]

pub mod batch;
#[cfg(feature = "cli")]
pub mod cli;
pub mod components;
pub mod decimate;
pub mod error;
pub mod extract;
pub mod io;
pub mod mesh;
pub mod metrics;
pub mod phantom;
pub mod pipeline;
pub mod poly_mesh;
pub mod remesh;
pub mod shared_surface;
pub mod smooth;
#[cfg(test)]
mod test_rng;
pub mod union_find;
pub mod volume;
