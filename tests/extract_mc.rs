mod extract_common;
use extract_common::*;
use glam::DVec3;
use medsurf::extract::marching_cubes::{marching_cubes, table_stats, McOptions};
use medsurf::metrics::enclosed_volume;
use medsurf::volume::Volume;

fn mc(v: &Volume<u8>) -> medsurf::mesh::Mesh {
    marching_cubes(v, &McOptions::default())
}

#[test]
fn table_is_generated() {
    let s = table_stats();
    eprintln!("{s:?}");
    assert_eq!(s.entries, 256 * 64);
    assert!(s.max_triangles <= 12);
}

#[test]
fn empty_and_full_volume() {
    let m = mc(&mask([4, 4, 4], |_, _, _| false));
    assert_eq!(m.num_faces(), 0);
    assert_eq!(m.num_vertices(), 0);
    // Full volume touching every border is closed thanks to the virtual padding.
    let m = mc(&mask([3, 4, 5], |_, _, _| true));
    let t = check(&m);
    assert_eq!((t.euler, t.components), (2, 1));
}

#[test]
fn single_voxel_octahedron() {
    let m = mc(&mask([3, 3, 3], |i, j, k| (i, j, k) == (1, 1, 1)));
    assert_eq!(m.num_faces(), 8);
    assert_eq!(m.num_vertices(), 6);
    let t = check(&m);
    assert_eq!(t.euler, 2);
    // Octahedron with vertices at distance 0.5: volume 4/3 * 0.5^3.
    assert!((enclosed_volume(&m) - 4.0 / 3.0 * 0.125).abs() < 1e-6);
    // Also at the border (virtual padding).
    let m = mc(&mask([1, 1, 1], |_, _, _| true));
    assert_eq!(m.num_faces(), 8);
    assert_eq!(check(&m).euler, 2);
}

#[test]
fn edge_and_corner_touching_voxels() {
    // Sharing only an edge: faces are separated (tie) -> two octahedra.
    let m = mc(&mask([4, 4, 3], |i, j, k| {
        k == 1 && ((i, j) == (1, 1) || (i, j) == (2, 2))
    }));
    let t = check(&m);
    assert_eq!((t.euler, t.components), (4, 2));
    // Sharing only a corner.
    let m = mc(&mask([4, 4, 4], |i, j, k| {
        (i, j, k) == (1, 1, 1) || (i, j, k) == (2, 2, 2)
    }));
    let t = check(&m);
    assert_eq!((t.euler, t.components), (4, 2));
}

#[test]
fn checkerboard_2x2x2() {
    let m = mc(&mask([2, 2, 2], |i, j, k| (i + j + k) % 2 == 0));
    let t = check(&m);
    assert_eq!((t.euler, t.components), (8, 4));
    let m = mc(&mask([2, 2, 2], |i, j, k| (i + j + k) % 2 == 1));
    let t = check(&m);
    assert_eq!((t.euler, t.components), (8, 4));
}

fn sphere_mask(g: medsurf::volume::Grid, c: DVec3, r: f64) -> Volume<u8> {
    mask_on(g, |i, j, k| {
        (DVec3::new(i as f64, j as f64, k as f64) - c).length() <= r
    })
}

#[test]
fn sphere_oblique_left_handed() {
    let g = oblique_grid([25, 25, 25]);
    let v = sphere_mask(g, DVec3::splat(12.0), 10.0);
    let m = mc(&v);
    let t = check(&m);
    assert_eq!((t.euler, t.components), (2, 1));
    let vol = enclosed_volume(&m);
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 1000.0 * g.voxel_volume();
    let vox = count(&v) as f64 * g.voxel_volume();
    eprintln!(
        "MC sphere r=10: volume {vol:.1} analytic {exact:.1} rel {:.4} ; voxels {vox:.1}",
        (vol - exact) / exact
    );
    assert!(((vol - exact) / exact).abs() < 0.015);
}

#[test]
fn torus_genus_one() {
    let v = mask([40, 40, 16], |i, j, k| {
        let (x, y, z) = (i as f64 - 19.5, j as f64 - 19.5, k as f64 - 7.5);
        let q = ((x * x + y * y).sqrt() - 12.0).hypot(z);
        q <= 5.0
    });
    let t = check(&mc(&v));
    assert_eq!((t.euler, t.components), (0, 1));
}

#[test]
fn distance_field_vertices_on_sphere() {
    let g = oblique_grid([30, 30, 30]);
    let c = DVec3::splat(14.5);
    let r = 11.0;
    let v = field_on(g, |i, j, k| {
        (r - (DVec3::new(i as f64, j as f64, k as f64) - c).length()) as f32
    });
    let m = marching_cubes(&v, &McOptions { iso: 0.0 });
    let t = check(&m);
    assert_eq!((t.euler, t.components), (2, 1));
    let inv = g.world_to_index();
    let (mut worst, mut sum) = (0.0f64, 0.0f64);
    for p in &m.positions {
        let q = inv.transform_point3(p.as_dvec3());
        let e = ((q - c).length() - r).abs();
        worst = worst.max(e);
        sum += e;
    }
    eprintln!(
        "MC distance field R=11: max |radius error| = {worst:.2e} voxel, mean {:.2e}",
        sum / m.num_vertices() as f64
    );
    // Interpolating a distance field along an edge not through the centre is not exact;
    // the error is second order in 1/R. Measured bound, see docs/extract.md.
    assert!(worst < 0.03, "{worst}");
    let exact = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3) * g.voxel_volume();
    let rel = (enclosed_volume(&m) - exact) / exact;
    eprintln!("MC distance field volume rel error {rel:.2e}");
}

#[test]
fn object_touching_border() {
    let v = mask([10, 10, 10], |i, j, k| i < 4 || (j + k) % 3 == 0);
    let t = check(&mc(&v));
    assert_eq!(t.components, 1);
    let v = sphere_mask(
        extract_common::grid([12, 12, 12]),
        DVec3::new(0.0, 5.0, 11.0),
        6.0,
    );
    let t = check(&mc(&v));
    assert_eq!((t.euler, t.components), (2, 1));
}

#[test]
fn thread_count_determinism() {
    let g = oblique_grid([70, 60, 50]);
    let v = mask_on(g, |i, j, k| {
        let s = |cx: f64, cy: f64, cz: f64, r: f64| {
            (i as f64 - cx).powi(2) + (j as f64 - cy).powi(2) + (k as f64 - cz).powi(2) <= r * r
        };
        s(20.0, 20.0, 20.0, 15.0) || s(50.0, 40.0, 30.0, 18.0) || (i * 7 + j * 3 + k) % 11 == 0
    });
    let a = in_pool(1, || mc(&v));
    let b = in_pool(2, || mc(&v));
    let c = in_pool(3, || mc(&v));
    check(&a);
    assert_eq!(a, b);
    assert_eq!(a, c);
    let f = field_on(g, |i, j, k| ((i * 31 + j * 17 + k * 7) % 13) as f32);
    let a = in_pool(1, || marching_cubes(&f, &McOptions { iso: 6.0 }));
    let b = in_pool(2, || marching_cubes(&f, &McOptions { iso: 6.0 }));
    check(&a);
    assert_eq!(a, b);
}

#[test]
fn integer_samples_match_f32() {
    let g = extract_common::grid([9, 8, 7]);
    let vals: Vec<u8> = (0..9 * 8 * 7)
        .map(|n| ((n * 37 + n / 5) % 7) as u8)
        .collect();
    let f = Volume::from_fortran_vec(g, vals.iter().map(|&x| x as f32).collect());
    let b = Volume::from_fortran_vec(g, vals.clone());
    let w = Volume::from_fortran_vec(g, vals.iter().map(|&x| x as u16 * 3).collect());
    let f3 = Volume::from_fortran_vec(g, vals.iter().map(|&x| x as f32 * 3.0).collect());
    for iso in [-1.0f32, 0.0, 0.5, 2.0, 2.5, 6.0, 6.5, 300.0, f32::NAN] {
        let o = McOptions { iso };
        let mf = marching_cubes(&f, &o);
        assert_eq!(mf, marching_cubes(&b, &o), "u8 iso {iso}");
        let o3 = McOptions { iso: iso * 3.0 };
        assert_eq!(
            marching_cubes(&f3, &o3),
            marching_cubes(&w, &o3),
            "u16 iso {iso}"
        );
        check_loose(&mf);
    }
}

#[test]
fn plane_field_vertices_exact() {
    // A linear field: linear interpolation is exact, so vertices lie on the plane up to
    // the f32 rounding of world positions.
    let g = oblique_grid([20, 24, 18]);
    let n = DVec3::new(0.3, -0.5, 0.81).normalize();
    let d = 9.3;
    let v = field_on(g, |i, j, k| {
        (d - n.dot(DVec3::new(i as f64, j as f64, k as f64))) as f32
    });
    let m = marching_cubes(&v, &McOptions { iso: 0.0 });
    let t = check(&m);
    assert_eq!((t.euler, t.components), (2, 1));
    let inv = g.world_to_index();
    let mut worst = 0.0f64;
    for p in &m.positions {
        let q = inv.transform_point3(p.as_dvec3());
        // Vertices on the volume border caps are not on the plane.
        let inside_box = (0..3).all(|a| q[a] > -1e-3 && q[a] < g.dims[a] as f64 - 1.0 + 1e-3);
        if inside_box {
            worst = worst.max((n.dot(q) - d).abs());
        }
    }
    eprintln!("MC plane field: max distance to plane = {worst:.2e} voxel");
    assert!(worst < 1e-3, "{worst}");
}

#[test]
fn centre_vertex_frequency() {
    // Centre vertices = vertices - crossed lattice edges (including edges to the padding).
    let g = extract_common::grid([40, 40, 40]);
    let mut s = 0x1234_5678_9abc_def1u64;
    let v = field_on(g, |_, _, _| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s % 1000) as f32 / 1000.0
    });
    let iso = 0.5;
    let m = marching_cubes(&v, &McOptions { iso });
    check_loose(&m);
    let n = 40isize;
    let ins = |i: isize, j: isize, k: isize| {
        (0..n).contains(&i)
            && (0..n).contains(&j)
            && (0..n).contains(&k)
            && v.data[[i as usize, j as usize, k as usize]] >= iso
    };
    let mut edges = 0usize;
    for k in -1..=n {
        for j in -1..=n {
            for i in -1..=n {
                edges += (ins(i, j, k) != ins(i + 1, j, k)) as usize;
                edges += (ins(i, j, k) != ins(i, j + 1, k)) as usize;
                edges += (ins(i, j, k) != ins(i, j, k + 1)) as usize;
            }
        }
    }
    let centres = m.num_vertices() - edges;
    eprintln!(
        "random field 40^3: {} triangles, {edges} edge vertices, {centres} centre vertices",
        m.num_faces()
    );
    // White noise is the worst case (many joined faces); measured ≈ 1.6 %.
    assert!(centres * 20 < edges);
}
