//! Centreline graph of the `vessel-tree` phantom against its analytic capsules: node and
//! branch counts, branch radii, distance of the smoothed centreline to the true axes;
//! loops are counted (torus).

use glam::DVec3;
use medsurf::metrics::closest_point_on_segment;
use medsurf::phantom::{self, Shape};
use medsurf::remesh::centreline::{centreline_graph, CentrelineGraph, CentrelineOptions, NodeKind};
use medsurf::remesh::distance_transform::distance_to_background;
use medsurf::remesh::skeleton::{prune_spurs, skeletonize, PruneOptions};
use medsurf::volume::Volume;

fn graph_of(mask: &Volume<u8>) -> CentrelineGraph {
    let dist = distance_to_background(mask);
    let mut skel = skeletonize(mask);
    prune_spurs(&mut skel, &dist, &PruneOptions::default());
    centreline_graph(&skel, &dist, &CentrelineOptions::default())
}

#[test]
fn vessel_tree_graph_matches_the_capsules() {
    check_vessel_tree(phantom::load("vessel-tree").unwrap());
}

#[test]
fn vessel_tree_on_an_anisotropic_grid_matches_the_capsules() {
    // The same capsules on 0.5 × 0.5 × 0.8 mm voxels (thicker slices).
    let mut ph = phantom::load("vessel-tree").unwrap();
    let g = ph.grid;
    let sp = [0.5, 0.5, 0.8];
    let dims = [
        g.dims[0],
        g.dims[1],
        ((g.dims[2] - 1) as f64 * g.spacing[2] / sp[2]).ceil() as usize + 1,
    ];
    ph.grid = medsurf::volume::Grid::new(dims, sp, g.origin);
    check_vessel_tree(ph);
}

fn check_vessel_tree(ph: phantom::Phantom) {
    let mask = ph.voxelise().mask_of(1);
    let g = graph_of(&mask);
    let caps: Vec<(DVec3, DVec3, f64)> = ph
        .shapes
        .iter()
        .filter_map(|(_, s)| match s {
            Shape::Capsule { a, b, r } => Some((*a, *b, *r)),
            _ => None,
        })
        .collect();
    assert_eq!(caps.len(), 5);
    assert_eq!(g.count(NodeKind::Junction), 2, "{:?}", g.nodes);
    assert_eq!(g.count(NodeKind::End), 4);
    assert_eq!(g.branches.len(), 5);
    assert_eq!(g.loops, 0);
    let h = ph.grid.spacing.iter().copied().fold(0.0, f64::max);
    let mut matched = vec![0; caps.len()];
    let (mut worst_rel, mut worst_axis) = (0.0f64, 0.0f64);
    for (bi, br) in g.branches.iter().enumerate() {
        // The capsule whose axis is nearest to the branch midpoint.
        let mid = br.points[br.points.len() / 2];
        let (ci, &(a, b, r)) = caps
            .iter()
            .enumerate()
            .min_by(|x, y| {
                let dx = (closest_point_on_segment(mid, x.1 .0, x.1 .1) - mid).length();
                let dy = (closest_point_on_segment(mid, y.1 .0, y.1 .1) - mid).length();
                dx.total_cmp(&dy)
            })
            .unwrap();
        matched[ci] += 1;
        // Sample the part of the branch away from the nodes: beyond 1.5 radii of a
        // junction (where the union widens) and beyond one radius of a cap end.
        let guard = |n: usize| {
            let node = &g.nodes[br.nodes[n]];
            match node.kind {
                NodeKind::Junction => 1.5 * node.radius.max(r),
                NodeKind::End => r,
            }
        };
        let (g0, g1) = (guard(0), guard(1));
        let mut s = 0.0;
        let mut radii = Vec::new();
        let total = br.length();
        let mut axis_max = 0.0f64;
        for i in 0..br.points.len() {
            if i > 0 {
                s += (br.points[i] - br.points[i - 1]).length();
            }
            if s < g0 || s > total - g1 {
                continue;
            }
            radii.push(br.radii[i]);
            let p = br.points[i];
            axis_max = axis_max.max((closest_point_on_segment(p, a, b) - p).length());
        }
        assert!(radii.len() >= 3, "branch {bi}: {} samples", radii.len());
        radii.sort_by(f64::total_cmp);
        let med = radii[radii.len() / 2];
        let rel = (med - r).abs() / r;
        eprintln!(
            "{:?}: branch {bi} → capsule {ci} (r {r}): median radius {med:.3} ({:.1} %), max axis distance {axis_max:.3} mm, length {total:.1} mm, {} samples",
            ph.grid.spacing,
            100.0 * rel,
            radii.len()
        );
        worst_rel = worst_rel.max(rel);
        worst_axis = worst_axis.max(axis_max);
    }
    assert_eq!(matched, vec![1; 5], "each capsule is one branch");
    // Issue 8: branch radii within 10 % of the truth.
    assert!(worst_rel <= 0.10, "worst radius error {worst_rel}");
    // The smoothed centreline stays within one voxel of the analytic axis.
    assert!(worst_axis <= h, "worst axis distance {worst_axis} mm");
}

#[test]
fn torus_skeleton_is_reported_as_a_loop() {
    let ph = phantom::load("torus").unwrap();
    let mask = ph.voxelise().mask_of(ph.labels()[0]);
    let g = graph_of(&mask);
    eprintln!(
        "torus: {} nodes, {} branches, loops {}",
        g.nodes.len(),
        g.branches.len(),
        g.loops
    );
    assert_eq!(g.loops, 1);
    assert_eq!(g.components, 1);
}
