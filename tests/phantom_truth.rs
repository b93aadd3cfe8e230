//! Phantom truth: loading, analytic volumes, the union integrator, SDF values,
//! voxelisation convergence, world placement of the grid, intensity images.
use glam::DVec3;
use medsurf::phantom::{self, Phantom, VolumeMethod, UNION_VOLUME_REL_TOL};
use std::f64::consts::PI;

const SMALL: &[&str] = &[
    "sphere",
    "sphere-aniso",
    "sphere-oblique",
    "torus",
    "two-spheres",
    "three-labels",
    "vessel-tree",
];

fn parse(text: &str) -> Phantom {
    phantom::from_toml(text, "test").unwrap()
}

#[test]
fn every_builtin_loads_and_small_ones_voxelise() {
    let names: Vec<String> = phantom::list()
        .into_iter()
        .map(|(n, d)| {
            assert!(!d.is_empty(), "{n} has no description");
            n
        })
        .collect();
    for n in SMALL.iter().chain(&["blobs-256", "blobs-512"]) {
        assert!(names.iter().any(|x| x == n), "missing {n}");
    }
    for &n in SMALL {
        let ph = phantom::load(n).unwrap();
        assert_eq!(ph.name, n);
        let t = std::time::Instant::now();
        let lm = ph.voxelise();
        let counts = lm.label_counts();
        let labels: Vec<u16> = counts.iter().map(|c| c.0).collect();
        assert_eq!(labels, ph.labels(), "{n}");
        // Voxel count × voxel volume close to the exact volume; no label touches the border.
        for (l, c) in counts {
            let v = c as f64 * ph.grid.voxel_volume();
            let e = ph.exact_volume(l);
            eprintln!(
                "{n}#{l}: {c} voxels, {v:.1} vs exact {e:.1} ({:+.3} %), dims {:?}, {:.3}s",
                100.0 * (v - e) / e,
                ph.grid.dims,
                t.elapsed().as_secs_f64()
            );
            assert!(((v - e) / e).abs() < 0.03, "{n}#{l}");
        }
        let [nx, ny, nz] = ph.grid.dims;
        let d = &lm.volume.data;
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    if i == 0 || j == 0 || k == 0 || i == nx - 1 || j == ny - 1 || k == nz - 1 {
                        assert_eq!(d[[i, j, k]], 0, "{n}: label on the grid border");
                    }
                }
            }
        }
    }
    // Blobs: header only (512³ voxelisation is a benchmark, not a test).
    for (n, dim) in [("blobs-256", 256), ("blobs-512", 512)] {
        let ph = phantom::load(n).unwrap();
        assert_eq!(ph.grid.dims, [dim; 3]);
        assert!(ph.shapes.len() >= 300);
        assert_eq!(ph.labels(), vec![1, 2, 3, 4]);
    }
}

#[test]
fn unknown_name_lists_builtins_and_files_load() {
    let e = phantom::load("nosuch").unwrap_err().to_string();
    assert!(
        e.contains("nosuch") && e.contains("sphere-oblique") && e.contains("vessel-tree"),
        "{e}"
    );
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("mine.toml");
    std::fs::write(&p, include_str!("../phantoms/two-spheres.toml")).unwrap();
    let ph = phantom::load(p.to_str().unwrap()).unwrap();
    assert_eq!(ph.labels(), vec![1, 2]);
    assert_eq!(ph.label_name(2), "small");
    assert_eq!(ph.label_name(9), "label_9");
    // Bad definitions are errors naming the problem.
    let bad = include_str!("../phantoms/sphere.toml").replace("radius = 20.0", "radius = -1.0");
    let e = phantom::from_toml(&bad, "bad").unwrap_err().to_string();
    assert!(e.contains("radius"), "{e}");
    let e = phantom::from_toml("name = 1", "bad")
        .unwrap_err()
        .to_string();
    assert!(e.contains("phantom"), "{e}");
    assert!(phantom::load("/no/such/file.toml").is_err());
}

#[test]
fn analytic_volumes_match_formulas() {
    let s = phantom::load("sphere").unwrap();
    assert_eq!(s.volume_method(1), VolumeMethod::Analytic);
    assert!((s.exact_volume(1) - 4.0 / 3.0 * PI * 8000.0).abs() < 1e-9);
    let t = phantom::load("torus").unwrap();
    assert!((t.exact_volume(1) - 2.0 * PI * PI * 14.0 * 25.0).abs() < 1e-9);
    let b = phantom::load("three-labels").unwrap();
    for (l, v) in [
        (1, 10.0 * 16.0 * 12.0),
        (2, 14.0 * 12.0 * 12.0),
        (3, 14.0 * 12.0 * 8.0),
    ] {
        assert_eq!(b.volume_method(l), VolumeMethod::Analytic);
        assert!((b.exact_volume(l) - v).abs() < 1e-9, "box {l}");
    }
    let two = phantom::load("two-spheres").unwrap();
    assert!((two.exact_volume(2) - 4.0 / 3.0 * PI * 512.0).abs() < 1e-9);
    assert_eq!(two.exact_volume(7), 0.0);
    let v = phantom::load("vessel-tree").unwrap();
    assert_eq!(v.volume_method(1), VolumeMethod::Integrated);
}

fn lens_phantom(r1: f64, r2: f64, d: f64) -> Phantom {
    parse(&format!(
        r#"
name = "lens"
description = "two overlapping balls, one label"
[grid]
spacing = [1.0, 1.0, 1.0]
fit_margin = 2.0
[[shapes]]
kind = "sphere"
label = 1
centre = [0.3, -0.2, 0.1]
radius = {r1}
[[shapes]]
kind = "sphere"
label = 1
centre = [{x}, {y}, 0.1]
radius = {r2}
"#,
        x = 0.3 + 0.6 * d,
        y = -0.2 + 0.8 * d
    ))
}

#[test]
fn union_volume_two_overlapping_spheres_lens_formula() {
    for (r1, r2, d) in [(10.0, 8.0, 12.0), (5.0, 5.0, 3.0), (10.0, 3.0, 11.5)] {
        let ph = lens_phantom(r1, r2, d);
        assert_eq!(ph.volume_method(1), VolumeMethod::Integrated);
        let lens = PI
            * (r1 + r2 - d).powi(2)
            * (d * d + 2.0 * d * r2 - 3.0 * r2 * r2 + 2.0 * d * r1 + 6.0 * r1 * r2 - 3.0 * r1 * r1)
            / (12.0 * d);
        let exact = 4.0 / 3.0 * PI * (r1.powi(3) + r2.powi(3)) - lens;
        let t = std::time::Instant::now();
        let v = ph.exact_volume(1);
        let rel = (v - exact) / exact;
        eprintln!(
            "lens r1 {r1} r2 {r2} d {d}: rel error {rel:+.2e} in {:.3}s",
            t.elapsed().as_secs_f64()
        );
        assert!(rel.abs() < UNION_VOLUME_REL_TOL, "{rel}");
    }
}

#[test]
fn union_volume_integrator_matches_primitive_formulas() {
    // Capsule (oblique axis), ellipsoid, rotated box, torus: forced through the integrator.
    let ph = parse(
        r#"
name = "prims"
description = "one primitive per label"
[grid]
spacing = [1.0, 1.0, 1.0]
fit_margin = 2.0
[[shapes]]
kind = "capsule"
label = 1
a = [0.0, 0.0, 0.0]
b = [7.0, -3.0, 9.0]
radius = 2.5
[[shapes]]
kind = "ellipsoid"
label = 2
centre = [30.0, 0.0, 0.0]
radii = [6.0, 3.0, 4.0]
rotation = { axis = [1.0, 1.0, 0.0], angle_deg = 35.0 }
[[shapes]]
kind = "box"
label = 3
centre = [-30.0, 0.0, 0.0]
half_extents = [4.0, 2.0, 3.0]
rotation = { axis = [0.0, 1.0, 1.0], angle_deg = 20.0 }
[[shapes]]
kind = "torus"
label = 4
centre = [0.0, 40.0, 0.0]
axis = [0.0, 0.4, 1.0]
major = 6.0
minor = 2.0
[[shapes]]
kind = "capsule"
label = 5
a = [0.0, -30.0, 0.0]
b = [0.0, -30.0, 8.0]
radius = 2.0
"#,
    );
    // The torus (label 4) chord is found by SDF marching: correct but slow, so it is only
    // checked through its analytic volume here.
    for l in [1u16, 2, 3, 5] {
        assert_eq!(ph.volume_method(l), VolumeMethod::Analytic);
        let exact = ph.exact_volume(l);
        let t = std::time::Instant::now();
        let v = ph.integrated_volume(l);
        let rel = (v - exact) / exact;
        eprintln!(
            "label {l}: integrated rel error {rel:+.2e} in {:.3}s",
            t.elapsed().as_secs_f64()
        );
        assert!(rel.abs() < UNION_VOLUME_REL_TOL, "label {l}: {rel}");
    }
    let cap = PI * 2.5 * 2.5 * (49.0f64 + 9.0 + 81.0).sqrt() + 4.0 / 3.0 * PI * 2.5f64.powi(3);
    assert!((ph.exact_volume(1) - cap).abs() < 1e-9);
}

#[test]
fn painted_override_volume() {
    // Label 2 ball painted over a label 1 box: label 1 loses the overlap.
    let ph = parse(
        r#"
name = "paint"
description = "override"
[grid]
spacing = [1.0, 1.0, 1.0]
dims = [30, 26, 26]
origin = [-12.5, -12.5, -12.5]
[[shapes]]
kind = "box"
label = 1
centre = [0.0, 0.0, 0.0]
half_extents = [10.0, 10.0, 10.0]
[[shapes]]
kind = "sphere"
label = 2
centre = [10.0, 0.0, 0.0]
radius = 4.0
"#,
    );
    assert_eq!(ph.volume_method(1), VolumeMethod::Integrated);
    let exact1 = 8000.0 - 0.5 * 4.0 / 3.0 * PI * 64.0;
    let v1 = ph.exact_volume(1);
    assert!(
        ((v1 - exact1) / exact1).abs() < UNION_VOLUME_REL_TOL,
        "{v1} vs {exact1}"
    );
    assert!((ph.exact_volume(2) - 4.0 / 3.0 * PI * 64.0).abs() < 1e-9);
    let lm = ph.voxelise();
    let c = lm.label_counts();
    assert!(((c[0].1 as f64 - exact1) / exact1).abs() < 0.02, "{c:?}");
}

#[test]
fn sdf_signs_and_values() {
    let s = phantom::load("sphere").unwrap();
    let c = DVec3::new(0.25, -0.4, 0.15);
    assert!((s.sdf(1, c) + 20.0).abs() < 1e-12);
    assert!((s.sdf(1, c + DVec3::new(0.0, 25.0, 0.0)) - 5.0).abs() < 1e-12);
    assert!(s.sdf(1, c + DVec3::new(20.0, 0.0, 0.0)).abs() < 1e-12);
    assert_eq!(s.sdf(3, c), f64::INFINITY);
    // Two spheres: the gap is exactly 2 mm.
    let t = phantom::load("two-spheres").unwrap();
    let u = DVec3::new(0.6, 0.8, 0.0);
    let p1 = u * 10.0; // on sphere 1, facing sphere 2
    assert!(t.sdf(1, p1).abs() < 1e-12);
    assert!((t.sdf(2, p1) - 2.0).abs() < 1e-12);
    let p2 = DVec3::new(12.0, 16.0, 0.0) - u * 8.0;
    assert!((t.sdf(1, p2) - 2.0).abs() < 1e-12 && t.sdf(2, p2).abs() < 1e-12);
    // Minimum over sphere-1 surface samples of sdf(2) is the gap.
    let m = t
        .surface_samples(1, 0.05)
        .iter()
        .map(|&p| t.sdf(2, p))
        .fold(f64::INFINITY, f64::min);
    assert!((m - 2.0).abs() < 1e-4, "{m}");
    // Torus: centre line at distance minor inside.
    let tor = phantom::load("torus").unwrap();
    let samples = tor.surface_samples(1, 1.0);
    assert!(samples.iter().all(|&p| tor.sdf(1, p).abs() < 1e-9));
    assert!(tor.sdf(1, DVec3::new(3.2, -1.7, 5.4)) > 8.9 - 1e-9); // hole: major − minor = 9
                                                                  // Boxes: face, edge, corner distances.
    let b = phantom::load("three-labels").unwrap();
    assert!((b.sdf(1, DVec3::new(-10.0, 0.0, 0.0)) + 5.0).abs() < 1e-12);
    assert!((b.sdf(1, DVec3::new(-18.0, 11.0, 10.0)) - (9.0f64 + 9.0 + 16.0).sqrt()).abs() < 1e-12);
    assert!(
        b.sdf(2, DVec3::new(-5.0, 0.0, 0.0)).abs() < 1e-12
            && b.sdf(1, DVec3::new(-5.0, 0.0, 0.0)).abs() < 1e-12
    );
}

#[test]
fn ellipsoid_sdf_is_exact() {
    let ph = parse(
        r#"
name = "ell"
description = "ellipsoid"
[grid]
spacing = [1.0, 1.0, 1.0]
fit_margin = 2.0
[[shapes]]
kind = "ellipsoid"
label = 1
centre = [1.0, 2.0, 3.0]
radii = [9.0, 4.0, 6.0]
rotation = { axis = [1.0, 0.0, 1.0], angle_deg = 40.0 }
"#,
    );
    // Dense surface samples: the brute-force distance to the surface is close to |sdf|.
    let surf = ph.surface_samples(1, 0.05);
    assert!(surf.iter().all(|&p| ph.sdf(1, p).abs() < 1e-9));
    let mut seed = 5u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    for n in 0..300 {
        // Include points on the principal planes (degenerate cases) and inside.
        let mut p = DVec3::new(rnd(), rnd(), rnd()) * 12.0;
        if n % 3 == 0 {
            p.z = 0.0;
        }
        if n % 5 == 0 {
            p.y = 0.0;
        }
        let rot =
            glam::DMat3::from_axis_angle(DVec3::new(1.0, 0.0, 1.0).normalize(), 40f64.to_radians());
        let w = DVec3::new(1.0, 2.0, 3.0) + rot * p;
        let d = ph.sdf(1, w);
        let brute = surf
            .iter()
            .map(|&q| (q - w).length())
            .fold(f64::INFINITY, f64::min);
        // |sdf| ≤ brute (the true nearest point is at least as near as any sample) and
        // brute exceeds it by at most the sampling gap.
        assert!(
            d.abs() <= brute + 1e-9 && brute - d.abs() < 0.05,
            "{w}: sdf {d} brute {brute}"
        );
    }
}

#[test]
fn vessel_tree_union_sdf_and_samples() {
    let v = phantom::load("vessel-tree").unwrap();
    assert_eq!(v.grid.spacing, [0.5; 3]);
    // On the trunk axis, between junctions: depth 4 (exact, single capsule there).
    assert!((v.sdf(1, DVec3::new(0.0, 0.0, -10.0)) + 4.0).abs() < 1e-12);
    // Outside: exact distance to the union.
    assert!((v.sdf(1, DVec3::new(10.0, 0.0, -10.0)) - 6.0).abs() < 1e-12);
    let s = v.surface_samples(1, 0.25);
    assert!(s.len() > 10_000);
    // Every sample is on the union boundary: sdf 0 (not inside another capsule).
    assert!(s.iter().all(|&p| v.sdf(1, p).abs() < 1e-9));
    let vol = v.exact_volume(1);
    let sum: f64 = v.shapes.iter().map(|(_, s)| s.volume()).sum();
    assert!(vol < sum && vol > 0.8 * sum, "{vol} vs {sum}");
    eprintln!("vessel-tree volume {vol:.3} mm³ (sum of capsules {sum:.3})");
}

#[test]
fn voxel_count_converges_to_sphere_volume() {
    let s = phantom::load("sphere").unwrap();
    let n = s.voxelise().label_counts()[0].1 as f64;
    let exact = 4.0 / 3.0 * PI * 8000.0;
    assert!(((n - exact) / exact).abs() < 0.01, "{n} vs {exact}");
    assert!((s.exact_centroid(1).unwrap() - DVec3::new(0.25, -0.4, 0.15)).length() < 1e-12);
    assert!(phantom::load("vessel-tree")
        .unwrap()
        .exact_centroid(1)
        .is_none());
}

#[test]
fn oblique_grid_places_the_sphere_where_declared() {
    let ph = phantom::load("sphere-oblique").unwrap();
    let c = ph.exact_centroid(1).unwrap();
    assert!(c.length() > 100.0 && ph.grid.origin.length() > 100.0);
    // The direction is a proper rotation, 30° about (1, 2, 2)/3.
    let d = ph.grid.direction;
    assert!((d.determinant() - 1.0).abs() < 1e-12);
    let angle = ((d.x_axis.x + d.y_axis.y + d.z_axis.z - 1.0) / 2.0)
        .acos()
        .to_degrees();
    assert!((angle - 30.0).abs() < 1e-9);
    // The declared centre sits at index (19.3, 19.6, 15.4).
    let ijk = ph.grid.world_to_index().transform_point3(c);
    assert!(
        (ijk - DVec3::new(19.3, 19.6, 15.4)).length() < 1e-5,
        "{ijk}"
    );
    // Centroid of the voxel centres of the label ≈ sphere centre.
    let lm = ph.voxelise();
    let [nx, ny, nz] = ph.grid.dims;
    let (mut acc, mut n) = (DVec3::ZERO, 0.0);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if lm.volume.data[[i, j, k]] == 1 {
                    acc += ph.grid.to_world(DVec3::new(i as f64, j as f64, k as f64));
                    n += 1.0;
                }
            }
        }
    }
    assert!((acc / n - c).length() < 0.05, "{}", (acc / n - c).length());
    // Left-handed option flips the third column.
    let lh = include_str!("../phantoms/sphere-oblique.toml").replace(
        "angle_deg = 30.0 }",
        "angle_deg = 30.0 }\nleft_handed = true",
    );
    let g = phantom::from_toml(&lh, "lh").unwrap().grid;
    assert!(g.is_left_handed() && (g.direction.z_axis + d.z_axis).length() < 1e-12);
}

#[test]
fn intensity_partial_volume_and_noise() {
    let s = phantom::load("sphere").unwrap();
    let img = s.intensity(1);
    let vals = img.as_fortran_slice();
    let (inside, outside) = (s.intensity_params.inside, s.intensity_params.outside);
    // Sum of fractions × voxel volume ≈ exact volume (much closer than voxel counting).
    let frac: f64 = vals
        .iter()
        .map(|&v| (v as f64 - outside) / (inside - outside))
        .sum();
    let exact = s.exact_volume(1);
    let rel = (frac * s.grid.voxel_volume() - exact) / exact;
    eprintln!("partial-volume sum rel error {rel:+.2e}");
    assert!(rel.abs() < 2e-3, "{rel}");
    assert!(vals.iter().all(|&v| (0.0..=100.0).contains(&v)));
    assert!(vals.iter().any(|&v| v > 1.0 && v < 99.0));
    // Noise: deterministic, roughly the requested sigma.
    let noisy = include_str!("../phantoms/sphere.toml")
        .replace("noise_sigma = 0.0", "noise_sigma = 5.0\nseed = 3");
    let n1 = phantom::from_toml(&noisy, "n").unwrap().intensity(1);
    let n2 = phantom::from_toml(&noisy, "n").unwrap().intensity(1);
    assert_eq!(n1.as_fortran_slice(), n2.as_fortran_slice());
    let diffs: Vec<f64> = n1
        .as_fortran_slice()
        .iter()
        .zip(vals)
        .map(|(a, b)| (*a - *b) as f64)
        .collect();
    let sd = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
    assert!((sd - 5.0).abs() < 0.1, "{sd}");
}

/// A box (label 1) with a sphere (label 2) painted over its +x face and a small sphere of
/// label 1 painted back inside that: the painted region's SDF sign follows the painting
/// order, and its boundary samples lie on the true boundary, cut faces included.
#[test]
fn painted_region_follows_the_painting_order() {
    let ph = parse(
        r#"
name = "painted"
description = "box, sphere painted over it, small box-label sphere painted back"
[grid]
dims = [34, 30, 30]
spacing = [1.0, 1.0, 1.0]
origin = [-14.5, -14.5, -14.5]
[[shapes]]
kind = "box"
label = 1
centre = [0.0, 0.0, 0.0]
half_extents = [12.0, 12.0, 12.0]
[[shapes]]
kind = "sphere"
label = 2
centre = [8.0, 0.0, 0.0]
radius = 6.0
[[shapes]]
kind = "sphere"
label = 1
centre = [8.0, 0.0, 0.0]
radius = 2.0
"#,
    );
    // Reference painting, written out for these three shapes.
    let label_at = |p: DVec3| -> u16 {
        if (p - DVec3::new(8.0, 0.0, 0.0)).length() < 2.0 {
            1
        } else if (p - DVec3::new(8.0, 0.0, 0.0)).length() < 6.0 {
            2
        } else if p.abs().max_element() < 12.0 {
            1
        } else {
            0
        }
    };
    for l in [1u16, 2] {
        let region = ph.painted(l);
        // Sign on a lattice that avoids the surfaces' exact positions.
        for i in 0..30 {
            for j in 0..30 {
                for k in 0..30 {
                    let p = DVec3::new(-14.3 + i as f64, -14.1 + j as f64 * 0.97, -13.9 + k as f64);
                    let inside = region.sdf(p) < 0.0;
                    assert_eq!(inside, label_at(p) == l, "label {l} at {p}");
                }
            }
        }
        // Boundary samples: on the zero set, and the painted label changes across them.
        let samples = ph.painted_surface_samples(l, 0.5);
        assert!(!samples.is_empty());
        let mut on_cut = 0;
        for &p in &samples {
            assert!(
                region.sdf(p).abs() < 1e-9,
                "label {l}: sdf {} at {p}",
                region.sdf(p)
            );
            // Axis and diagonal steps (a diagonal one enters a box at its edges and corners).
            let near: Vec<u16> = (0..27)
                .map(|n| {
                    DVec3::new(
                        (n % 3) as f64 - 1.0,
                        ((n / 3) % 3) as f64 - 1.0,
                        (n / 9) as f64 - 1.0,
                    )
                })
                .map(|d| label_at(p + d * 1e-6))
                .collect();
            assert!(
                near.contains(&l) && near.iter().any(|&x| x != l),
                "label {l}: {p} is not on its boundary ({near:?})"
            );
            if l == 1 && ((p - DVec3::new(8.0, 0.0, 0.0)).length() - 6.0).abs() < 1e-9 {
                on_cut += 1;
            }
        }
        if l == 1 {
            // The sphere's surface inside the box bounds label 1 (≈ 5/6 of 4π·36 mm² at
            // 0.5 mm spacing, so hundreds of samples).
            assert!(on_cut > 300, "{on_cut} samples on the cut");
        }
    }
    // Without painting over, the painted region is the union of the label's shapes.
    let t = phantom::load("two-spheres").unwrap();
    for l in [1u16, 2] {
        assert_eq!(t.painted_surface_samples(l, 0.7), t.surface_samples(l, 0.7));
        let p = DVec3::new(3.0, -2.0, 1.0);
        assert_eq!(t.painted(l).sdf(p), t.sdf(l, p));
    }
}
