//! Tube/junction decomposition of the smoothed vessel-tree surface: every patch is one
//! connected piece with the topology its role implies (tube between junctions: annulus,
//! χ = 0; tube ending in a cap: disc, χ = 1; junction with d incident tubes: sphere minus
//! d discs, χ = 2 − d), and the patches tile the closed surface.

use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::{Attribute, Mesh};
use medsurf::metrics;
use medsurf::phantom;
use medsurf::remesh::centreline::{centreline_graph, CentrelineGraph, CentrelineOptions, NodeKind};
use medsurf::remesh::decompose::{decompose, decompose_with_cuts, default_cuts, DecomposeOptions};
use medsurf::remesh::distance_transform::distance_to_background;
use medsurf::remesh::skeleton::{prune_spurs, skeletonize, PruneOptions};
use medsurf::smooth::{smooth, Constraint, SmoothOptions};

fn patch(mesh: &Mesh, region: &[u32], r: u32) -> Mesh {
    let mut m = Mesh {
        positions: mesh.positions.clone(),
        triangles: mesh
            .triangles
            .iter()
            .zip(region)
            .filter(|(_, &x)| x == r)
            .map(|(t, _)| *t)
            .collect(),
        ..Default::default()
    };
    m.remove_unused_vertices();
    m
}

/// The vessel-tree phantom's centreline graph and its default-smoothed MC surface.
fn vessel_tree() -> (CentrelineGraph, Mesh) {
    let ph = phantom::load("vessel-tree").unwrap();
    let mask = ph.voxelise().mask_of(1);
    let dist = distance_to_background(&mask);
    let mut skel = skeletonize(&mask);
    prune_spurs(&mut skel, &dist, &PruneOptions::default());
    let graph = centreline_graph(&skel, &dist, &CentrelineOptions::default());
    let raw = marching_cubes(&mask, &McOptions::default());
    let (surf, _) = smooth(&raw, &SmoothOptions::default(), &Constraint::default());
    (graph, surf)
}

#[test]
fn vessel_tree_patches_have_tube_and_junction_topology() {
    let (graph, mut surf) = vessel_tree();
    let t = metrics::topology(&surf);
    assert!(t.closed() && t.manifold());
    let dec = decompose(&surf, &graph, &DecomposeOptions::default());
    assert_eq!(dec.tubes, 5);
    assert_eq!(dec.junction_nodes.len(), 2);
    for r in 0..(dec.tubes + dec.junction_nodes.len()) as u32 {
        let p = patch(&surf, &dec.region, r);
        let tp = metrics::topology(&p);
        let expected = if (r as usize) < dec.tubes {
            let b = &graph.branches[r as usize];
            2 - b
                .nodes
                .iter()
                .filter(|&&n| graph.nodes[n].kind == NodeKind::Junction)
                .count() as i64
        } else {
            let n = dec.junction_nodes[r as usize - dec.tubes];
            2 - graph.nodes[n].branches.len() as i64
        };
        eprintln!(
            "region {r}: {} faces, components {}, χ {} (expected {expected}), boundary edges {}",
            tp.faces, tp.components, tp.euler, tp.boundary_edges
        );
        assert!(tp.faces > 0, "region {r} is empty");
        assert_eq!(tp.components, 1, "region {r}");
        assert_eq!(tp.euler, expected, "region {r}");
    }
    dec.label(&mut surf);
    assert!(matches!(
        surf.cell_attribute("region"),
        Some(Attribute::I32(v)) if v.len() == surf.num_faces()
    ));
}

#[test]
fn growing_one_junctions_cut_takes_faces_from_its_own_tubes_only() {
    // The assembly grows one junction's cut when its patch cannot be joined; the other
    // junction's patch and every tube not incident to the grown junction must not change,
    // and the grown patch must reach farther along its branches (the faces it gains come
    // from its incident tubes).
    let (graph, surf) = vessel_tree();
    let opts = DecomposeOptions::default();
    let (nodes, cuts) = default_cuts(&graph, &opts);
    assert_eq!(cuts.len(), 2);
    let base = decompose_with_cuts(&surf, &graph, &cuts);
    assert_eq!(
        base,
        decompose(&surf, &graph, &opts),
        "default cuts = decompose"
    );
    let mut grown_cuts = cuts.clone();
    grown_cuts[0] *= 2.0;
    let grown = decompose_with_cuts(&surf, &graph, &grown_cuts);
    assert_eq!(grown.cut_mm(nodes[0]), Some(grown_cuts[0]));
    assert_eq!(grown.cut_mm(nodes[1]), Some(cuts[1]));
    let j0 = (base.tubes) as u32;
    let incident = &graph.nodes[nodes[0]].branches;
    let mut gained = 0;
    for (f, (&a, &b)) in base.region.iter().zip(&grown.region).enumerate() {
        if a == b {
            continue;
        }
        assert_eq!(
            b, j0,
            "face {f} moved from region {a} to {b}, not to the grown junction"
        );
        assert!(
            incident.contains(&(a as usize)),
            "face {f} came from region {a}, not a tube of the grown junction"
        );
        gained += 1;
    }
    eprintln!("grown junction gained {gained} faces");
    assert!(
        gained > 100,
        "the grown junction gained only {gained} faces"
    );
    // Still one connected piece with the junction's topology.
    let tp = metrics::topology(&patch(&surf, &grown.region, j0));
    assert_eq!(tp.components, 1);
    assert_eq!(tp.euler, 2 - incident.len() as i64);
}
