//! Tube/junction remeshing of vessel trees (after Sibbing et al. 2012), in stages:
//!
//! - [`skeleton`]: topology-preserving 3D thinning (Lee, Kashyap & Chu 1994) and spur
//!   pruning.
//! - [`distance_transform`]: exact anisotropic Euclidean distance transform
//!   (Felzenszwalb & Huttenlocher 2012).
//! - [`centreline`]: centreline graph with radii; [`decompose`]: tube and junction
//!   patches; [`tubes`]: quad rings along the tubes.
//! - [`pants_layout`]: three-way junctions as quad sheets joining their end rings;
//!   [`hull_layout`]: junctions of four or more branches, sheets and poles from the
//!   convex hull of the branch directions;
//!   [`relax`]: tangential relaxation with projection onto the smoothed surface;
//!   [`snap`]: final placement on the blurred-mask level set with chord balancing.
//! - [`assemble`]: junctions, caps, triangle pairing and the closed quad-dominant mesh,
//!   with the triangle fallback ([`assemble::remesh_tubes`] runs the whole chain).
//!
//! D. Sibbing, H.-C. Ebke, K. I. Esser, L. Kobbelt, "Topology Aware Quad Dominant
//! Meshing for Vascular Structures", MICCAI Workshop on Mesh Processing in Medical
//! Image Analysis (MeshMed), LNCS 7599, pp. 147–158, Springer, 2012.
//!
//! See `docs/remesh.md` for what is built and measured.

pub mod assemble;
pub mod centreline;
pub mod decompose;
pub mod distance_transform;
pub mod hull_layout;
pub mod pants_layout;
pub mod relax;
pub mod skeleton;
pub mod snap;
pub mod tubes;
