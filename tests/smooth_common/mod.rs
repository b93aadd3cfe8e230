//! Shared helpers of the smoothing tests.
#![allow(dead_code)]

use glam::DVec3;
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::Mesh;
use medsurf::metrics::{distance_to_sdf, enclosed_volume, topology};
use medsurf::phantom::{self, Phantom};
use medsurf::smooth::{face_normals, flipped_faces, inverted_faces, positions_f64};

pub fn load(name: &str) -> Phantom {
    let path = format!("{}/phantoms/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    if std::path::Path::new(&path).is_file() {
        phantom::load(&path).unwrap()
    } else {
        phantom::load(name).unwrap()
    }
}

/// Raw MC surface of one label.
pub fn raw(ph: &Phantom, label: u16) -> Mesh {
    let lm = ph.voxelise();
    marching_cubes(&lm.mask_of(label), &McOptions::default())
}

/// Voxel-count volume of a label (the estimate the pipeline can pass as volume target).
pub fn voxel_volume(ph: &Phantom, label: u16) -> f64 {
    let lm = ph.voxelise();
    let n = lm
        .volume
        .as_fortran_slice()
        .iter()
        .filter(|&&v| v == label)
        .count();
    n as f64 * ph.grid.voxel_volume()
}

#[derive(Debug, Clone, Copy)]
pub struct Fidelity {
    pub dv_pct: f64,
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
    pub angle_deg: f64,
}

/// Mean angle between face normals and the SDF gradient at face centroids, degrees.
pub fn mean_normal_angle(m: &Mesh, sdf: &dyn Fn(DVec3) -> f64) -> f64 {
    let p = positions_f64(m);
    let fnrm = face_normals(&m.triangles, &p);
    let mut s = 0.0;
    let mut wsum = 0.0;
    for (t, n) in m.triangles.iter().zip(&fnrm) {
        let [a, b, c] = t.map(|v| p[v as usize]);
        let area = 0.5 * (b - a).cross(c - a).length();
        let q = (a + b + c) / 3.0;
        let h = 1e-4;
        let g = DVec3::new(
            sdf(q + DVec3::X * h) - sdf(q - DVec3::X * h),
            sdf(q + DVec3::Y * h) - sdf(q - DVec3::Y * h),
            sdf(q + DVec3::Z * h) - sdf(q - DVec3::Z * h),
        )
        .normalize_or_zero();
        s += area * n.dot(g).clamp(-1.0, 1.0).acos().to_degrees();
        wsum += area;
    }
    s / wsum
}

pub fn fidelity(ph: &Phantom, label: u16, m: &Mesh) -> Fidelity {
    let sdf = |p: DVec3| ph.sdf(label, p);
    let d = distance_to_sdf(m, &sdf);
    let v = ph.exact_volume(label);
    Fidelity {
        dv_pct: 100.0 * (enclosed_volume(m) - v) / v,
        mean: d.mean,
        p95: d.p95,
        max: d.max,
        angle_deg: mean_normal_angle(m, &sdf),
    }
}

/// Closed, manifold, no flipped and no inverted faces.
pub fn check_sound(before: &Mesh, after: &Mesh) {
    let t = topology(after);
    assert!(t.closed() && t.manifold(), "{t:?}");
    assert_eq!(t, topology(before));
    assert_eq!(flipped_faces(before, after), 0, "flipped faces");
    assert_eq!(inverted_faces(after), 0, "inverted faces");
}
