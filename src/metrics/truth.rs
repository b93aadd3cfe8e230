//! Distances between a mesh and a phantom label's analytic surface (the "truth" of the
//! reports and tests).

use super::{distance_points_to_mesh, distance_to_sdf, DistanceStats};
use crate::mesh::Mesh;
use crate::phantom::Phantom;

/// Distances between a mesh and a phantom label's analytic surface, both ways:
/// mesh → truth is |SDF| at mesh samples; truth → mesh starts from true-surface samples
/// spaced half the smallest voxel spacing.
pub fn truth_distances(p: &Phantom, label: u16, mesh: &Mesh) -> (DistanceStats, DistanceStats) {
    // The painted region: where a later label is painted over this one, that part of its
    // shapes is not its truth (a label inside another, blobs painted over each other).
    let region = p.painted(label);
    let sdf = |q: glam::DVec3| region.sdf(q);
    let m2t = distance_to_sdf(mesh, &sdf);
    let spacing = p.grid.spacing.iter().cloned().fold(f64::INFINITY, f64::min) * 0.5;
    let t2m = distance_points_to_mesh(&p.painted_surface_samples(label, spacing), mesh);
    (m2t, t2m)
}
