//! The `shell` primitive's truth contract (exact SDF, analytic volume, containment, chords,
//! bounds, surface samples, rotation) and the `thin-shell` built-in: its wall is two to
//! four voxels thick along the normal and its voxelisation has no hole.
use glam::{DMat3, DVec3};
use medsurf::phantom::{self, Phantom, Shape, VolumeMethod, UNION_VOLUME_REL_TOL};
use std::collections::VecDeque;
use std::f64::consts::PI;

const C: [f64; 3] = [1.0, -2.0, 0.5];
const OUTER: [f64; 3] = [9.0, 6.0, 7.0];
const INNER: [f64; 3] = [7.5, 4.0, 6.2];

fn shell_phantom() -> Phantom {
    let text = format!(
        r#"
name = "shell"
description = "one rotated ellipsoidal shell"
[grid]
spacing = [0.7, 0.7, 1.1]
fit_margin = 2.0
[[shapes]]
kind = "shell"
label = 1
centre = {C:?}
outer_radii = {OUTER:?}
inner_radii = {INNER:?}
rotation = {{ axis = [1.0, 2.0, -0.5], angle_deg = 37.0 }}
"#
    );
    phantom::from_toml(&text, "shell").unwrap()
}

fn rnd(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

fn rot() -> DMat3 {
    DMat3::from_axis_angle(DVec3::new(1.0, 2.0, -0.5).normalize(), 37f64.to_radians())
}

#[test]
fn shell_volume_is_analytic_and_the_integrator_agrees() {
    let ph = shell_phantom();
    assert_eq!(ph.volume_method(1), VolumeMethod::Analytic);
    let (o, i) = (DVec3::from(OUTER), DVec3::from(INNER));
    let formula = 4.0 / 3.0 * PI * (o.x * o.y * o.z - i.x * i.y * i.z);
    assert!((ph.exact_volume(1) - formula).abs() < 1e-9 * formula);
    // The quadrature goes through z_chords' two intervals per line.
    let q = ph.integrated_volume(1);
    let rel = (q - formula) / formula;
    eprintln!("shell: integrated rel error {rel:+.2e}");
    assert!(rel.abs() < UNION_VOLUME_REL_TOL, "{rel}");
    // The voxel count converges to it (0.7 × 0.7 × 1.1 mm, wall 1.5-2 mm).
    let n = ph.voxelise().label_counts()[0].1 as f64 * ph.grid.voxel_volume();
    eprintln!("shell: voxel volume {n:.1} vs {formula:.1}");
    assert!(((n - formula) / formula).abs() < 0.03);
}

#[test]
fn shell_sdf_is_exact_on_both_sides_of_both_boundaries() {
    let ph = shell_phantom();
    let samples = ph.surface_samples(1, 0.08);
    assert!(samples.iter().all(|&p| ph.sdf(1, p).abs() < 1e-9));
    // Both boundaries are sampled: some samples lie on the inner ellipsoid.
    let (c, r) = (DVec3::from(C), rot());
    let on_inner = samples
        .iter()
        .filter(|&&p| ((r.transpose() * (p - c)) / DVec3::from(INNER)).length() < 1.0 + 1e-9)
        .count();
    assert!(
        on_inner > 1000 && on_inner < samples.len() - 1000,
        "{on_inner}"
    );
    let mut seed = 11u64;
    let (mut inside, mut cavity, mut outside) = (0, 0, 0);
    for _ in 0..200 {
        let p = c + DVec3::new(rnd(&mut seed), rnd(&mut seed), rnd(&mut seed)) * 11.0;
        let d = ph.sdf(1, p);
        let q = r.transpose() * (p - c);
        let (lo, li) = (
            (q / DVec3::from(OUTER)).length(),
            (q / DVec3::from(INNER)).length(),
        );
        match (lo <= 1.0, li >= 1.0) {
            (true, true) => inside += 1,
            (true, false) => cavity += 1,
            _ => outside += 1,
        }
        assert_eq!(d <= 0.0, lo <= 1.0 && li >= 1.0, "sign at {p}");
        let brute = samples
            .iter()
            .map(|&s| (s - p).length())
            .fold(f64::INFINITY, f64::min);
        // |sdf| ≤ brute (the nearest boundary point is at least as near as any sample),
        // and brute exceeds it by at most the sampling gap.
        assert!(
            d.abs() <= brute + 1e-9 && brute - d.abs() < 0.08,
            "{p}: sdf {d} brute {brute}"
        );
        let (blo, bhi) = ph.shapes[0].1.sdf_bounds(p);
        assert!(
            blo <= d + 1e-12 && d <= bhi + 1e-12,
            "bounds {blo} {d} {bhi}"
        );
    }
    assert!(
        inside > 5 && cavity > 5 && outside > 5,
        "{inside} {cavity} {outside}"
    );
}

#[test]
fn shell_chords_aabb_and_rotation_agree_with_contains() {
    let ph = shell_phantom();
    let sh = &ph.shapes[0].1;
    let mut seed = 3u64;
    let mut two = 0;
    let mut out = Vec::new();
    for _ in 0..400 {
        let (x, y) = (C[0] + 9.0 * rnd(&mut seed), C[1] + 9.0 * rnd(&mut seed));
        out.clear();
        sh.z_chords(x, y, &mut out);
        assert!(out.len() <= 2, "{out:?}");
        assert!(out.windows(2).all(|w| w[0].1 <= w[1].0), "{out:?}");
        two += (out.len() == 2) as usize;
        for n in 0..400 {
            let z = C[2] - 10.0 + 20.0 * (n as f64 + 0.37) / 400.0;
            let inside = out.iter().any(|&(a, b)| a <= z && z <= b);
            assert_eq!(
                inside,
                sh.contains(DVec3::new(x, y, z)),
                "({x}, {y}, {z}): {out:?}"
            );
        }
    }
    assert!(two > 50, "{two} lines through the cavity");
    // The box holds every boundary sample and is tight (each face touched).
    let (lo, hi) = sh.aabb();
    let s = sh.surface_samples(0.1);
    let (mut slo, mut shi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for &p in &s {
        assert!(p.cmpge(lo - 1e-9).all() && p.cmple(hi + 1e-9).all());
        slo = slo.min(p);
        shi = shi.max(p);
    }
    assert!((slo - lo).abs().max_element() < 0.05 && (shi - hi).abs().max_element() < 0.05);
    // Rotation: the rotated shell's SDF at the rotated point is the same.
    let r = DMat3::from_axis_angle(DVec3::new(0.2, -1.0, 0.4).normalize(), 1.1);
    let rs = sh.rotated(r);
    for _ in 0..100 {
        let p = DVec3::new(rnd(&mut seed), rnd(&mut seed), rnd(&mut seed)) * 12.0;
        assert!((rs.sdf(r * p) - sh.sdf(p)).abs() < 1e-9);
        assert_eq!(rs.contains(r * p), sh.contains(p));
    }
    assert!((rs.volume() - sh.volume()).abs() < 1e-12 * sh.volume());
    assert!(matches!(rs, Shape::Shell { .. }));
}

#[test]
fn shell_definition_errors_name_the_field() {
    let bad = r#"
name = "bad"
description = "inner not inside"
[grid]
spacing = [1.0, 1.0, 1.0]
fit_margin = 2.0
[[shapes]]
kind = "shell"
label = 1
centre = [0.0, 0.0, 0.0]
outer_radii = [9.0, 6.0, 7.0]
inner_radii = [7.0, 6.0, 5.0]
"#;
    let e = phantom::from_toml(bad, "bad").unwrap_err().to_string();
    assert!(
        e.contains("inner_radii[1]") && e.contains("outer_radii[1]"),
        "{e}"
    );
    let neg = bad.replace("[7.0, 6.0, 5.0]", "[7.0, -1.0, 5.0]");
    let e = phantom::from_toml(&neg, "bad").unwrap_err().to_string();
    assert!(e.contains("inner_radii[1]"), "{e}");
}

/// Where the ray `o + t·d` (world) meets the boundary of the ellipsoid `(c, radii, rot)`
/// first for `t > 0`, from inside it.
fn exit_t(o: DVec3, d: DVec3, c: DVec3, radii: DVec3, rot: DMat3) -> f64 {
    let (q, v) = (
        (rot.transpose() * (o - c)) / radii,
        (rot.transpose() * d) / radii,
    );
    let (a, b, cc) = (v.length_squared(), q.dot(v), q.length_squared() - 1.0);
    (-b + (b * b - a * cc).sqrt()) / a
}

#[test]
fn thin_shell_wall_is_two_to_four_voxels_and_the_voxels_have_no_hole() {
    let ph = phantom::load("thin-shell").unwrap();
    let g = ph.grid;
    assert_eq!(g.spacing, [1.0, 1.0, 2.5]);
    assert!(g.len() < 300_000, "{:?}", g.dims);
    let Shape::Shell {
        c,
        outer,
        inner,
        rot,
    } = ph.shapes[0].1
    else {
        panic!("thin-shell is one shell")
    };
    // Wall thickness along the outer surface's normal, in index space (voxel units): the
    // index map is affine, so both ellipsoids stay ellipsoids there; from each outer
    // point walk along the index-space inward normal to the inner ellipsoid.
    let lin = g.linear();
    let inv = lin.inverse();
    let (mut tmin, mut tmax) = (f64::INFINITY, 0.0f64);
    let unit = Shape::Sphere {
        c: DVec3::ZERO,
        r: 1.0,
    };
    for u in unit.surface_samples(0.02) {
        let u = u.normalize();
        let p = c + rot * (u * outer);
        // World normal ∝ rot · (q / outer²); index-space normal ∝ linᵀ · world normal.
        let nw = rot * (u / outer);
        let ni = (lin.transpose() * nw).normalize();
        // The world step of one index-space unit along −ni.
        let d = -(lin * ni);
        // The ray from p enters the cavity; its first hit of the inner ellipsoid is where
        // it leaves the wall.
        let (q, v) = (
            (rot.transpose() * (p - c)) / inner,
            (rot.transpose() * d) / inner,
        );
        let (a, b, cc) = (v.length_squared(), q.dot(v), q.length_squared() - 1.0);
        let disc = b * b - a * cc;
        assert!(disc > 0.0, "the inward normal at {p} misses the cavity");
        let t = (-b - disc.sqrt()) / a;
        tmin = tmin.min(t);
        tmax = tmax.max(t);
        // And it stays inside the outer ellipsoid until then.
        assert!(exit_t(p + d * 1e-9, d, c, outer, rot) > t);
    }
    eprintln!("thin-shell wall along the normal: {tmin:.3}-{tmax:.3} voxels");
    assert!((2.0..=4.0).contains(&tmin) && (2.0..=4.0).contains(&tmax));

    // No hole: the background inside the cavity is not 26-connected to the background
    // outside (so every lattice line, axis or diagonal, through the wall meets a shell
    // voxel centre).
    let lm = ph.voxelise();
    let [nx, ny, nz] = g.dims;
    let d = lm.volume.as_fortran_slice();
    let idx = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    let mut seen = vec![false; d.len()];
    let mut queue = VecDeque::from([idx(0, 0, 0)]);
    seen[0] = true;
    while let Some(n) = queue.pop_front() {
        let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
        for dk in -1i64..=1 {
            for dj in -1i64..=1 {
                for di in -1i64..=1 {
                    let (a, b, cc) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                    if a < 0
                        || b < 0
                        || cc < 0
                        || a >= nx as i64
                        || b >= ny as i64
                        || cc >= nz as i64
                    {
                        continue;
                    }
                    let m = idx(a as usize, b as usize, cc as usize);
                    if !seen[m] && d[m] == 0 {
                        seen[m] = true;
                        queue.push_back(m);
                    }
                }
            }
        }
    }
    let ci = inv * (c - g.origin);
    let centre = idx(
        ci.x.round() as usize,
        ci.y.round() as usize,
        ci.z.round() as usize,
    );
    assert_eq!(d[centre], 0, "the centre is in the cavity");
    assert!(
        !seen[centre],
        "the cavity leaks to the outside through the wall"
    );
    let cavity = d.iter().zip(&seen).filter(|(&v, &s)| v == 0 && !s).count();
    // Every unreached background voxel is inside the inner ellipsoid.
    for (n, (&v, &s)) in d.iter().zip(&seen).enumerate() {
        if v == 0 && !s {
            let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
            let p = g.to_world(DVec3::new(i as f64, j as f64, k as f64));
            assert!(((rot.transpose() * (p - c)) / inner).length() < 1.0);
        }
    }
    // The voxel volume is the shell's within 3 %.
    let shell = d.iter().filter(|&&v| v == 1).count() as f64 * g.voxel_volume();
    let exact = ph.exact_volume(1);
    eprintln!(
        "thin-shell: {cavity} cavity voxels, shell {shell:.0} vs exact {exact:.0} mm³ ({:+.2} %)",
        100.0 * (shell - exact) / exact
    );
    assert!(((shell - exact) / exact).abs() < 0.03);
}
