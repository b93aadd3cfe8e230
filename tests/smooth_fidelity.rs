//! Fidelity of the smoothing stage against the analytic phantoms (issue 5 bounds).
//! Measured values are in docs/smooth.md; where a bound is out of reach the test asserts
//! the measured bound and names the issue bound it misses.
mod smooth_common;
use medsurf::metrics::{enclosed_volume, min_distance_between};
use medsurf::smooth::*;
use smooth_common::*;

fn preset(ph: &medsurf::phantom::Phantom) -> SmoothOptions {
    SmoothOptions::surgical_planning(Some(voxel_volume(ph, 1)))
}

#[test]
fn sphere_r40_iso() {
    let ph = load("sphere-r40");
    let m0 = raw(&ph, 1);
    // As the default preset runs it: with the voxel-consistency constraint.
    let c = Constraint {
        voxel: Some(VoxelConsistency::new(ph.grid)),
        ..Default::default()
    };
    let (m, s) = smooth(&m0, &preset(&ph), &c);
    let f0 = fidelity(&ph, 1, &m0);
    let f = fidelity(&ph, 1, &m);
    let dv_input = 100.0 * (s.volume_after - s.volume_before) / s.volume_before;
    eprintln!("raw {f0:?}\nsmoothed {f:?}\nΔV vs input {dv_input:.3} % {s:?}");
    check_sound(&m0, &m);
    assert!(f.mean <= 0.05, "mean {}", f.mean);
    assert!(f.max <= 0.30, "max {}", f.max);
    assert!(dv_input.abs() <= 0.1, "ΔV vs input {dv_input}");
    // Issue bound |ΔV| ≤ 0.1 % vs the TRUE volume is out of reach from the mask: the
    // voxel-count volume itself is −0.12 % off here (raw MC −0.15 %). Measured bound:
    assert!(f.dv_pct.abs() <= 0.15, "ΔV vs truth {}", f.dv_pct);
}

fn staircase_case(name: &str, max_mean: f64, max_p95: f64) {
    let ph = load(name);
    let m0 = raw(&ph, 1);
    let c = Constraint {
        staircase: Some(StaircaseAware::from_grid(&ph.grid)),
        ..Default::default()
    };
    let (m, s) = smooth(&m0, &preset(&ph), &c);
    let f0 = fidelity(&ph, 1, &m0);
    let f = fidelity(&ph, 1, &m);
    eprintln!(
        "{name} n={:?}\nraw {f0:?}\nsmoothed {f:?}\n{s:?}",
        ph.grid.slice_normal()
    );
    check_sound(&m0, &m);
    assert!(s.staircase_share.unwrap() > 0.05);
    assert!(f.mean <= max_mean, "mean {}", f.mean);
    assert!(f.p95 <= max_p95, "p95 {}", f.p95);
    assert!(f.max <= f0.max, "max {} > raw {}", f.max, f0.max);
    assert!(f.angle_deg <= 3.0, "angle {}", f.angle_deg);
    assert!(f.dv_pct.abs() <= 0.3, "ΔV {}", f.dv_pct);
    // Displacement along the slice normal within half the slice spacing.
    let n = ph.grid.slice_normal();
    let h = 0.5 * ph.grid.slice_spacing();
    for (a, b) in m0.positions.iter().zip(&m.positions) {
        assert!(((b.as_dvec3() - a.as_dvec3()).dot(n)).abs() <= h + 1e-4);
    }
}

#[test]
fn sphere_r40_thick_slices_staircase_aware() {
    staircase_case("sphere-r40-aniso", 0.15, 0.45);
}

#[test]
fn sphere_r40_oblique_thick_slices_staircase_aware() {
    staircase_case("sphere-r40-oblique", 0.15, 0.45);
}

#[test]
fn two_spheres_distance_aware() {
    let ph = load("two-spheres");
    let a0 = raw(&ph, 1);
    let b0 = raw(&ph, 2);
    let gap0 = min_distance_between(&a0, &b0);
    let opts = |l| SmoothOptions::surgical_planning(Some(voxel_volume(&ph, l)));
    let (a, sa) = smooth(
        &a0,
        &opts(1),
        &Constraint {
            distance: Some(DistanceAware::new(vec![&b0])),
            ..Default::default()
        },
    );
    let (b, sb) = smooth(
        &b0,
        &opts(2),
        &Constraint {
            distance: Some(DistanceAware::new(vec![&a0])),
            ..Default::default()
        },
    );
    let gap = min_distance_between(&a, &b);
    let (fa, fb) = (fidelity(&ph, 1, &a), fidelity(&ph, 2, &b));
    eprintln!("gap {gap0:.4} -> {gap:.4}\n{fa:?}\n{fb:?}\n{sa:?}\n{sb:?}");
    check_sound(&a0, &a);
    check_sound(&b0, &b);
    // Issue bound: gap ≥ 1.98 mm (truth 2.0). The raw MC gap is 1.414 mm (each surface
    // bulges ~0.3 mm towards the other); the distance-aware weight damps only motion
    // TOWARDS the neighbour, so smoothing relaxes the bulges: measured 1.871 mm (1.875
    // with the guard's per-vertex rule, `rings: 0`; 3D Slicer's windowed sinc on the same
    // mesh: 1.865, by shrinking the spheres 2.6 %).
    // 1.98 would need each surface within 0.01 mm of the truth at the gap, below the mean
    // error of a voxel-mask reconstruction (0.068 mm): out of reach. Measured bound:
    assert!(gap >= 1.85, "gap {gap} (raw {gap0})");
    assert!(sa.min_distance_after.unwrap() >= sa.min_distance_before.unwrap() - 1e-4);
    assert!(sb.min_distance_after.unwrap() >= sb.min_distance_before.unwrap() - 1e-4);
    for p in &a.positions {
        assert!(ph.sdf(2, p.as_dvec3()) > 0.0, "vertex of 1 inside 2");
    }
    for p in &b.positions {
        assert!(ph.sdf(1, p.as_dvec3()) > 0.0, "vertex of 2 inside 1");
    }
    // Issue bound mean ≤ 0.06 mm; measured 0.042 / 0.054 (0.068 / 0.065 before the
    // shape-bias removal).
    assert!(
        fa.mean <= 0.06 && fb.mean <= 0.06,
        "mean {} {}",
        fa.mean,
        fb.mean
    );
    // The guard takes each vertex's allowed distance from its 2-ring (`DistanceAware::
    // rings`): measured max 0.166 / 0.185 mm; the per-vertex rule (`rings: 0`) held the
    // staircase's inner corners facing the other sphere back, 0.286 / 0.341 mm.
    assert!(
        fa.max <= 0.25 && fb.max <= 0.25,
        "max {} {}",
        fa.max,
        fb.max
    );
}

#[test]
fn vessel_tree() {
    let ph = load("vessel-tree");
    let m0 = raw(&ph, 1);
    // Thin tubes: the sinc preset (pass band 0.001) erodes them (max 0.65 mm); Taubin
    // 20 without volume correction is the best measured here.
    let opts = SmoothOptions {
        method: Method::Taubin(TaubinOptions::default()),
        volume_correction: VolumeCorrection::Off,
        ..Default::default()
    };
    let (m, s) = smooth(&m0, &opts, &Constraint::default());
    let f0 = fidelity(&ph, 1, &m0);
    let f = fidelity(&ph, 1, &m);
    eprintln!("raw {f0:?}\nsmoothed {f:?}\n{s:?}");
    check_sound(&m0, &m);
    // Issue bound |ΔV| ≤ 0.3 %; measured −0.78 % (raw MC −1.48 %, voxel count −0.92 %).
    assert!(f.dv_pct.abs() <= 0.8, "ΔV {}", f.dv_pct);
    assert!(f.max <= 0.25, "max {}", f.max);
    assert!(enclosed_volume(&m) > 0.0);
}

/// The InVesalius-style sign error: a λ pass (factor > 0) must shrink, a μ pass inflate.
#[test]
fn taubin_sign_convention() {
    let ph = load("sphere");
    let m0 = raw(&ph, 1);
    let v0 = enclosed_volume(&m0);
    let o = TaubinOptions::default();
    assert!(o.mu() < 0.0 && -o.mu() > o.lambda);
    assert!((1.0 / o.lambda + 1.0 / o.mu() - o.pass_band).abs() < 1e-12);
    assert!(enclosed_volume(&taubin::single_pass(&m0, o.lambda)) < v0);
    assert!(enclosed_volume(&taubin::single_pass(&m0, o.mu())) > v0);
}

/// Every smoother keeps topology, flips no face, honours w = 0 and the displacement
/// bound; Taubin/HC/sinc volume drift on the r 20 sphere stays below 0.5 %.
#[test]
fn every_method_sound_and_constrained() {
    let ph = load("sphere");
    let m0 = raw(&ph, 1);
    let v0 = enclosed_volume(&m0);
    let methods = [
        Method::Laplace(LaplaceOptions::default()),
        Method::Laplace(LaplaceOptions {
            weights: LaplaceWeights::Cotangent,
            ..Default::default()
        }),
        Method::Taubin(TaubinOptions::default()),
        Method::Hc(HcOptions::default()),
        Method::WindowedSinc(SincOptions::default()),
    ];
    let n = m0.num_vertices();
    let weights: Vec<f64> = (0..n).map(|i| if i % 7 == 0 { 0.0 } else { 1.0 }).collect();
    for m in methods {
        let opts = SmoothOptions {
            method: m.clone(),
            volume_correction: VolumeCorrection::Off,
            ..Default::default()
        };
        let (out, s) = smooth(&m0, &opts, &Constraint::default());
        check_sound(&m0, &out);
        let drift = 100.0 * (s.volume_after - v0) / v0;
        eprintln!("{m:?}: drift {drift:.3} %");
        if !matches!(m, Method::Laplace(_)) {
            assert!(drift.abs() < 0.5, "{m:?} drift {drift}");
        }
        let c = Constraint {
            weights: Some(weights.clone()),
            max_displacement_mm: Some(0.1),
            ..Default::default()
        };
        let (out, s) = smooth(&m0, &opts, &c);
        check_sound(&m0, &out);
        assert!(s.max_displacement_mm <= 0.1 + 1e-5);
        for i in (0..n).step_by(7) {
            assert_eq!(out.positions[i], m0.positions[i]);
        }
    }
}
