//! Test meshes shared by the `io_*` and `metrics_*` tests.
#![allow(dead_code)]

use glam::{DVec3, Vec3};
use medsurf::mesh::{Attribute, Mesh};
use std::collections::HashMap;

/// A closed icosphere (radius `r`, centre `c`, `level` subdivisions), CCW from outside,
/// with point arrays `height` (F32) and `normal` (Vec3) and cell arrays `label` (I32) and
/// `cell value` (F32, name with a space).
pub fn icosphere(level: u32, r: f32, c: Vec3) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut pos: Vec<DVec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| DVec3::new(x, y, z).normalize())
    .collect();
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for f in &mut faces {
        let (a, b, cc) = (pos[f[0] as usize], pos[f[1] as usize], pos[f[2] as usize]);
        if (b - a).cross(cc - a).dot(a + b + cc) < 0.0 {
            f.swap(1, 2);
        }
    }
    for _ in 0..level {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(faces.len() * 4);
        let mut m = |a: u32, b: u32, pos: &mut Vec<DVec3>| {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                pos.push(((pos[a as usize] + pos[b as usize]) * 0.5).normalize());
                pos.len() as u32 - 1
            })
        };
        for &[a, b, cc] in &faces {
            let ab = m(a, b, &mut pos);
            let bc = m(b, cc, &mut pos);
            let ca = m(cc, a, &mut pos);
            next.extend([[a, ab, ca], [b, bc, ab], [cc, ca, bc], [ab, bc, ca]]);
        }
        faces = next;
    }
    let positions: Vec<Vec3> = pos.iter().map(|p| p.as_vec3() * r + c).collect();
    let mut mesh = Mesh {
        positions,
        triangles: faces,
        ..Default::default()
    };
    let height = Attribute::F32(mesh.positions.iter().map(|p| p.z).collect());
    let normal = Attribute::Vec3(pos.iter().map(|p| p.as_vec3().to_array()).collect());
    mesh.set_point_data("height", height);
    mesh.set_point_data("normal", normal);
    let n = mesh.triangles.len();
    mesh.set_cell_data(
        "label",
        Attribute::I32((0..n).map(|i| (i % 7) as i32 - 3).collect()),
    );
    mesh.set_cell_data(
        "cell value",
        Attribute::F32((0..n).map(|i| i as f32 * 0.25).collect()),
    );
    mesh
}

/// Signed enclosed volume (f64) of a mesh, positive when outward oriented.
pub fn signed_volume(m: &Mesh) -> f64 {
    (0..m.num_faces())
        .map(|f| {
            let [a, b, c] = m.tri(f);
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

/// Surface area (f64).
pub fn area(m: &Mesh) -> f64 {
    (0..m.num_faces())
        .map(|f| {
            let [a, b, c] = m.tri(f);
            (b - a).cross(c - a).length() / 2.0
        })
        .sum()
}

/// Axis-aligned bounds `[xmin, xmax, ymin, ymax, zmin, zmax]` (VTK's order).
pub fn bounds(m: &Mesh) -> [f64; 6] {
    let mut b = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in &m.positions {
        for k in 0..3 {
            b[2 * k] = b[2 * k].min(p[k] as f64);
            b[2 * k + 1] = b[2 * k + 1].max(p[k] as f64);
        }
    }
    b
}

/// The mesh with positions mapped LPS → RAS (x, y negated).
pub fn to_ras(m: &Mesh) -> Mesh {
    let mut r = m.clone();
    for p in &mut r.positions {
        *p = medsurf::io::Space::Ras.from_lps(*p);
    }
    r
}

/// Files in `dir` (names), sorted.
pub fn listing(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}
