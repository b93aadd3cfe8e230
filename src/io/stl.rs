//! Binary STL writer (and the reader behind [`crate::io::read_mesh`] for `.stl`).
//!
//! # Format
//!
//! 80-byte header `medsurf output SPACE=LPS` (space-padded; the `SPACE=` tag is what 3D
//! Slicer reads from STL headers), `u32` triangle count, then per triangle the outward unit
//! normal (computed in `f64` from the written `f32` coordinates; zero for a degenerate
//! triangle), the three corners and a zero attribute word, all little-endian.
//!
//! # Frame
//!
//! Corners are written in the requested [`Space`] via [`Space::from_lps`]. LPS → RAS is a
//! rotation by 180° about z (determinant +1), so counter-clockwise-from-outside winding and
//! outward normals stay outward.
//!
//! # Atomicity
//!
//! The file is written through [`write_atomic`] (temporary name, then rename).

use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::Space;
use crate::mesh::Mesh;
use glam::Vec3;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

/// The 80-byte header written for `space`.
pub fn stl_header(space: Space) -> [u8; 80] {
    let mut h = [b' '; 80];
    let text = format!("medsurf output SPACE={}", space.tag());
    h[..text.len()].copy_from_slice(text.as_bytes());
    h
}

/// Outward unit normal of a triangle (zero when degenerate), computed in f64.
fn facet_normal(a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
    let n = (b - a).cross(c - a);
    let len = n.length();
    if len.is_finite() && len > 0.0 {
        (n / len).as_vec3()
    } else {
        Vec3::ZERO
    }
}

/// Writes binary STL with outward facet normals, header recording `SPACE=LPS|RAS`. Atomic.
///
/// Attributes are not written (STL has none). An empty mesh gives a valid 84-byte file.
pub fn write_stl(path: &Path, mesh: &Mesh, space: Space) -> Result<()> {
    mesh.check().map_err(|m| Error::format(path, m))?;
    let nt = mesh.triangles.len();
    let count = u32::try_from(nt)
        .map_err(|_| Error::format(path, format!("{nt} triangles exceed STL's u32 count")))?;
    let pos: Vec<Vec3> = mesh.positions.iter().map(|&p| space.from_lps(p)).collect();
    let mut out = Vec::with_capacity(84 + 50 * nt);
    out.extend_from_slice(&stl_header(space));
    out.extend_from_slice(&count.to_le_bytes());
    for t in &mesh.triangles {
        let [a, b, c] = [pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]];
        for v in [facet_normal(a, b, c), a, b, c] {
            for x in v.to_array() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    write_atomic(path, |w| w.write_all(&out))
}

/// Reads binary STL, welding bit-identical corners; returns the mesh in the file's frame
/// and that frame (`SPACE=RAS` in the header → RAS, otherwise LPS).
pub(crate) fn read_stl(path: &Path) -> Result<(Mesh, Space)> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if data.len() < 84 {
        return Err(Error::format(
            path,
            format!("{} bytes, too short for binary STL", data.len()),
        ));
    }
    let n = u32::from_le_bytes(data[80..84].try_into().expect("4 bytes")) as usize;
    let expect = 84u64 + 50 * n as u64;
    if data.len() as u64 != expect {
        let ascii = data.starts_with(b"solid");
        return Err(Error::format(
            path,
            if ascii {
                "ASCII STL is not supported (binary STL expected)".to_string()
            } else {
                format!(
                    "binary STL of {n} triangles should be {expect} bytes, file has {}",
                    data.len()
                )
            },
        ));
    }
    let header = String::from_utf8_lossy(&data[..80]);
    let space = if header.contains("SPACE=RAS") {
        Space::Ras
    } else {
        Space::Lps
    };
    let mut index: HashMap<[u32; 3], u32> = HashMap::with_capacity(n / 2 + 1);
    let mut mesh = Mesh {
        triangles: Vec::with_capacity(n),
        ..Default::default()
    };
    for rec in data[84..].chunks_exact(50) {
        let mut tri = [0u32; 3];
        for (k, corner) in tri.iter_mut().enumerate() {
            let o = 12 + 12 * k;
            let f = |i: usize| {
                f32::from_le_bytes(rec[o + 4 * i..o + 4 * i + 4].try_into().expect("4 bytes"))
            };
            let p = Vec3::new(f(0), f(1), f(2));
            // Weld on the bit pattern, with -0.0 folded onto 0.0.
            let key = (p + Vec3::ZERO).to_array().map(f32::to_bits);
            let next = mesh.positions.len() as u32;
            *corner = *index.entry(key).or_insert_with(|| {
                mesh.positions.push(p);
                next
            });
        }
        mesh.triangles.push(tri);
    }
    Ok((mesh, space))
}
