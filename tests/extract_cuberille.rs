mod extract_common;
use extract_common::*;
use glam::DVec3;
use medsurf::extract::cuberille::{corner_table_stats, cuberille, CuberilleOptions};
use medsurf::metrics::enclosed_volume;
use medsurf::volume::{Grid, Volume};

fn cub(v: &Volume<u8>) -> medsurf::mesh::Mesh {
    cuberille(v, &CuberilleOptions::default())
}

fn exact_volume(v: &Volume<u8>, tol: f64) {
    let m = cub(v);
    let want = count(v) as f64 * v.grid.voxel_volume();
    let got = enclosed_volume(&m);
    let rel = (got - want).abs() / want.max(1e-300);
    assert!(rel <= tol, "volume {got} vs {want} (rel {rel:e})");
}

#[test]
fn tables() {
    let (multi, merged) = corner_table_stats();
    eprintln!("corner configs with >1 fan: {multi}, with merged edge pairs: {merged}");
    assert!(multi > 0 && merged > 0);
}

#[test]
fn empty() {
    let m = cub(&mask([3, 3, 3], |_, _, _| false));
    assert_eq!((m.num_vertices(), m.num_faces()), (0, 0));
}

#[test]
fn single_voxel_cube() {
    let g = Grid::new([3, 3, 3], [0.5, 2.0, 4.0], DVec3::new(1.0, 2.0, 3.0));
    let v = mask_on(g, |i, j, k| (i, j, k) == (1, 1, 1));
    let m = cub(&v);
    assert_eq!(m.num_faces(), 12);
    assert_eq!(m.num_vertices(), 8);
    let t = check(&m);
    assert_eq!(t.euler, 2);
    assert!((enclosed_volume(&m) - 4.0).abs() < 1e-12);
    // At the border of a 1-voxel volume.
    let m = cub(&mask([1, 1, 1], |_, _, _| true));
    assert_eq!((m.num_faces(), m.num_vertices()), (12, 8));
    check(&m);
}

#[test]
fn edge_touching_voxels_are_separate() {
    let v = mask([4, 4, 3], |i, j, k| {
        k == 1 && ((i, j) == (1, 1) || (i, j) == (2, 2))
    });
    let m = cub(&v);
    assert_eq!(m.num_faces(), 24);
    assert_eq!(m.num_vertices(), 16);
    let t = check(&m);
    assert_eq!((t.euler, t.components), (4, 2));
    exact_volume(&v, 1e-12);
}

#[test]
fn corner_touching_voxels_are_separate() {
    let v = mask([4, 4, 4], |i, j, k| {
        (i, j, k) == (1, 1, 1) || (i, j, k) == (2, 2, 2)
    });
    let m = cub(&v);
    assert_eq!(m.num_vertices(), 16);
    let t = check(&m);
    assert_eq!((t.euler, t.components), (4, 2));
}

#[test]
fn checkerboards() {
    for parity in 0..2 {
        let v = mask([2, 2, 2], |i, j, k| (i + j + k) % 2 == parity);
        let t = check(&cub(&v));
        assert_eq!((t.euler, t.components), (8, 4));
        exact_volume(&v, 1e-12);
    }
    let v = mask([5, 6, 7], |i, j, k| (i + j + k) % 2 == 0);
    let t = check(&cub(&v));
    assert_eq!(t.components, count(&v));
    exact_volume(&v, 1e-12);
}

#[test]
fn diagonal_cavities_sharing_an_edge() {
    // Two cavities touching along an edge inside a solid: the case that needs the edge
    // split (both end corners merge the two face pairs).
    let v = mask([4, 4, 3], |i, j, k| {
        !(k == 1 && ((i, j) == (1, 1) || (i, j) == (2, 2)))
    });
    let m = cub(&v);
    let t = check(&m);
    // Outer box (χ = 2) plus one cavity surface (the cavities are joined through the
    // edge, since the inside is 6-connected): χ = 4, two components.
    assert_eq!((t.euler, t.components), (4, 2));
    exact_volume(&v, 1e-12);
    // Two cavities sharing a corner only: the corner vertex is split per fan, so they are
    // two separate cavity surfaces.
    let v = mask([4, 4, 4], |i, j, k| {
        !((i, j, k) == (1, 1, 1) || (i, j, k) == (2, 2, 2))
    });
    let t = check(&cub(&v));
    assert_eq!((t.euler, t.components), (6, 3));
    exact_volume(&v, 1e-12);
}

#[test]
fn sphere_exact_volume_axis_aligned() {
    let g = Grid::new([25, 25, 25], [0.5, 0.25, 2.0], DVec3::new(8.0, -4.0, 16.0));
    let v = mask_on(g, |i, j, k| {
        (DVec3::new(i as f64, j as f64, k as f64) - DVec3::splat(12.0)).length() <= 10.0
    });
    let m = cub(&v);
    let t = check(&m);
    assert_eq!((t.euler, t.components), (2, 1));
    exact_volume(&v, 1e-12);
}

#[test]
fn sphere_oblique_left_handed() {
    let g = oblique_grid([25, 25, 25]);
    let c = DVec3::splat(12.0);
    let v = mask_on(g, |i, j, k| {
        (DVec3::new(i as f64, j as f64, k as f64) - c).length() <= 10.0
    });
    let m = cub(&v);
    let t = check(&m);
    assert_eq!((t.euler, t.components), (2, 1));
    let want = count(&v) as f64 * g.voxel_volume();
    let rel = (enclosed_volume(&m) - want) / want;
    eprintln!("cuberille oblique sphere: volume rel error {rel:.2e} (f32 positions)");
    assert!(rel.abs() < 1e-6);
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 1000.0 * g.voxel_volume();
    eprintln!(
        "cuberille sphere vs analytic: {:.4}",
        (want - exact) / exact
    );
    let inv = g.world_to_index();
    let worst = m
        .positions
        .iter()
        .map(|p| ((inv.transform_point3(p.as_dvec3()) - c).length() - 10.0).abs())
        .fold(0.0, f64::max);
    eprintln!("cuberille sphere: max |radius error| {worst:.3} voxel");
}

#[test]
fn torus_genus_one() {
    let v = mask([40, 40, 16], |i, j, k| {
        let (x, y, z) = (i as f64 - 19.5, j as f64 - 19.5, k as f64 - 7.5);
        ((x * x + y * y).sqrt() - 12.0).hypot(z) <= 5.0
    });
    let t = check(&cub(&v));
    assert_eq!((t.euler, t.components), (0, 1));
    exact_volume(&v, 1e-12);
}

#[test]
fn object_touching_border() {
    let v = mask([10, 10, 10], |i, j, k| i < 4 || (j + k) % 3 == 0);
    check(&cub(&v));
    exact_volume(&v, 1e-12);
    let t = check(&cub(&mask([3, 4, 5], |_, _, _| true)));
    assert_eq!(t.euler, 2);
}

#[test]
fn thread_count_determinism() {
    let g = oblique_grid([70, 60, 50]);
    let v = mask_on(g, |i, j, k| {
        let s = |cx: f64, cy: f64, cz: f64, r: f64| {
            (i as f64 - cx).powi(2) + (j as f64 - cy).powi(2) + (k as f64 - cz).powi(2) <= r * r
        };
        s(20.0, 20.0, 20.0, 15.0) && (i * 7 + j * 3 + k) % 11 != 0
            || s(50.0, 40.0, 30.0, 18.0)
            || (i * 5 + j * 3 + k) % 13 == 0
    });
    let a = in_pool(1, || cub(&v));
    let b = in_pool(2, || cub(&v));
    let c = in_pool(3, || cub(&v));
    check(&a);
    assert_eq!(a, b);
    assert_eq!(a, c);
}
