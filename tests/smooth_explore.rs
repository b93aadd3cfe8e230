//! Exploration: prints the fidelity of every method on the phantoms (ignored).
mod smooth_common;
use medsurf::smooth::*;
use smooth_common::*;

#[test]
#[ignore = "parameter sweeps that print tables for tuning, not assertions"]
fn explore() {
    let which = std::env::var("PH").unwrap_or("sphere-r40".into());
    let ph = load(&which);
    let m0 = raw(&ph, 1);
    let vv = voxel_volume(&ph, 1);
    eprintln!(
        "{which}: {} faces raw {:?}",
        m0.num_faces(),
        fidelity(&ph, 1, &m0)
    );
    let st = if which.contains("aniso") || which.contains("oblique") {
        Some(StaircaseAware::from_grid(&ph.grid))
    } else {
        None
    };
    let methods = vec![
        Method::Laplace(LaplaceOptions::default()),
        Method::Laplace(LaplaceOptions {
            weights: LaplaceWeights::Cotangent,
            ..Default::default()
        }),
        Method::Taubin(TaubinOptions::default()),
        Method::Taubin(TaubinOptions {
            iterations: 50,
            ..Default::default()
        }),
        Method::Hc(HcOptions::default()),
        Method::WindowedSinc(SincOptions::default()),
        Method::WindowedSinc(SincOptions {
            pass_band: 0.001,
            iterations: 40,
        }),
        Method::WindowedSinc(SincOptions {
            pass_band: 0.05,
            iterations: 20,
        }),
    ];
    for m in methods {
        for vc in [
            VolumeCorrection::Off,
            VolumeCorrection::ToOriginal,
            VolumeCorrection::ToValue(vv),
        ] {
            for c in [None, st.clone()] {
                let t = std::time::Instant::now();
                let cons = Constraint {
                    staircase: c.clone(),
                    ..Default::default()
                };
                let (out, s) = smooth(
                    &m0,
                    &SmoothOptions {
                        method: m.clone(),
                        volume_correction: vc,
                        ..Default::default()
                    },
                    &cons,
                );
                let f = fidelity(&ph, 1, &out);
                eprintln!(
                    "{:?} vc={:?} st={} {:.3}s dv={:.3}% mean={:.3} p95={:.3} max={:.3} ang={:.2} flips={} inv={} share={:?}",
                    m, vc, c.is_some(), t.elapsed().as_secs_f64(), f.dv_pct, f.mean, f.p95, f.max, f.angle_deg,
                    flipped_faces(&m0, &out), inverted_faces(&out), s.staircase_share
                );
            }
        }
    }
}

#[test]
#[ignore = "parameter sweeps that print tables for tuning, not assertions"]
fn sweep_staircase() {
    let which = std::env::var("PH").unwrap_or("sphere-r40-aniso".into());
    let ph = load(&which);
    let m0 = raw(&ph, 1);
    let vv = voxel_volume(&ph, 1);
    for (pb, it) in [(0.001, 40), (0.002, 40), (0.001, 30), (0.002, 30)] {
        for floor in [0.8, 0.9] {
            for dec in [3.0, 6.0] {
                let mut s = StaircaseAware::from_grid(&ph.grid);
                s.floor = floor;
                s.decay_mm = dec * s.slice_spacing;
                let cons = Constraint {
                    staircase: Some(s),
                    ..Default::default()
                };
                let (out, _) = smooth(
                    &m0,
                    &SmoothOptions {
                        method: Method::WindowedSinc(SincOptions {
                            pass_band: pb,
                            iterations: it,
                        }),
                        volume_correction: VolumeCorrection::ToValue(vv),
                        ..Default::default()
                    },
                    &cons,
                );
                let f = fidelity(&ph, 1, &out);
                eprintln!(
                    "pb={pb} it={it} floor={floor} dec={dec} dv={:.3}% mean={:.3} p95={:.3} max={:.3} ang={:.2} F={}",
                    f.dv_pct, f.mean, f.p95, f.max, f.angle_deg, flipped_faces(&m0, &out)
                );
            }
        }
    }
}
