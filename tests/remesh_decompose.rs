//! Tube/junction decomposition of the smoothed vessel-tree surface: every patch is one
//! connected piece with the topology its role implies (tube between junctions: annulus,
//! χ = 0; tube ending in a cap: disc, χ = 1; junction with d incident tubes: sphere minus
//! d discs, χ = 2 − d), and the patches tile the closed surface.

use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::{Attribute, Mesh};
use medsurf::metrics;
use medsurf::phantom;
use medsurf::remesh::centreline::{centreline_graph, CentrelineOptions, NodeKind};
use medsurf::remesh::decompose::{decompose, DecomposeOptions};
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

#[test]
fn vessel_tree_patches_have_tube_and_junction_topology() {
    let ph = phantom::load("vessel-tree").unwrap();
    let mask = ph.voxelise().mask_of(1);
    let dist = distance_to_background(&mask);
    let mut skel = skeletonize(&mask);
    prune_spurs(&mut skel, &dist, &PruneOptions::default());
    let graph = centreline_graph(&skel, &dist, &CentrelineOptions::default());
    let raw = marching_cubes(&mask, &McOptions::default());
    let (mut surf, _) = smooth(&raw, &SmoothOptions::default(), &Constraint::default());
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
