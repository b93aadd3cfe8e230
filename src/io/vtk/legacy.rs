//! Legacy `.vtk` (4.2, BINARY, big-endian POLYDATA): the writer, and the reader through
//! vtkio (also used for the XML layouts our own parser hands over).

use super::VtkWriteOptions;
use super::{convert_vec3, polys_to_triangles, space_from_text, to_attribute, Nums};
use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::Space;
use crate::mesh::{Attribute, Mesh};
use glam::Vec3;
use std::io::Write;
use std::path::Path;

/// `%XX`-escapes a legacy array name the way VTK's writer does (spaces and non-printables).
fn legacy_name(name: &str) -> String {
    if name.is_empty() {
        return "unnamed".into();
    }
    let mut out = String::with_capacity(name.len());
    for b in name.bytes() {
        if b.is_ascii_graphic() && b != b'%' {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// Decodes `%XX` escapes of legacy names.
fn legacy_unescape(name: &str) -> String {
    if !name.contains('%') {
        return name.to_string();
    }
    let b = name.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            if let Some(v) = std::str::from_utf8(&b[i + 1..i + 3])
                .ok()
                .and_then(|h| u8::from_str_radix(h, 16).ok())
            {
                out.push(v);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn be_f32(out: &mut Vec<u8>, it: impl Iterator<Item = f32>) {
    for x in it {
        out.extend_from_slice(&x.to_be_bytes());
    }
}

fn be_i32(out: &mut Vec<u8>, it: impl Iterator<Item = i32>) {
    for x in it {
        out.extend_from_slice(&x.to_be_bytes());
    }
}

/// Appends one attribute section (`POINT_DATA n` / `CELL_DATA n`).
fn legacy_attrs(
    out: &mut Vec<u8>,
    kind: &str,
    n: usize,
    attrs: &[(String, Attribute)],
    space: Space,
) {
    if attrs.is_empty() || n == 0 {
        return;
    }
    out.extend_from_slice(format!("{kind} {n}\n").as_bytes());
    let scalar = attrs
        .iter()
        .position(|(_, a)| !matches!(a, Attribute::Vec3(_)));
    let vector = attrs
        .iter()
        .position(|(_, a)| matches!(a, Attribute::Vec3(_)));
    let mut field = Vec::new();
    for (i, (name, a)) in attrs.iter().enumerate() {
        let lname = legacy_name(name);
        if Some(i) == scalar {
            let ty = if matches!(a, Attribute::I32(_)) {
                "int"
            } else {
                "float"
            };
            out.extend_from_slice(
                format!("SCALARS {lname} {ty} 1\nLOOKUP_TABLE default\n").as_bytes(),
            );
        } else if Some(i) == vector {
            out.extend_from_slice(format!("VECTORS {lname} float\n").as_bytes());
        } else {
            field.push(i);
            continue;
        }
        legacy_values(out, a, space);
        out.push(b'\n');
    }
    if !field.is_empty() {
        out.extend_from_slice(format!("FIELD FieldData {}\n", field.len()).as_bytes());
        for i in field {
            let (name, a) = &attrs[i];
            let (nc, ty) = match a {
                Attribute::F32(_) => (1, "float"),
                Attribute::I32(_) => (1, "int"),
                Attribute::Vec3(_) => (3, "float"),
            };
            out.extend_from_slice(format!("{} {nc} {n} {ty}\n", legacy_name(name)).as_bytes());
            legacy_values(out, a, space);
            out.push(b'\n');
        }
    }
}

fn legacy_values(out: &mut Vec<u8>, a: &Attribute, space: Space) {
    match a {
        Attribute::F32(v) => be_f32(out, v.iter().copied()),
        Attribute::I32(v) => be_i32(out, v.iter().copied()),
        Attribute::Vec3(v) => be_f32(out, v.iter().flat_map(|x| convert_vec3(x, space))),
    }
}

/// Builds the whole legacy file in memory.
fn legacy_bytes(path: &Path, mesh: &Mesh, space: Space) -> Result<Vec<u8>> {
    let nv = mesh.positions.len();
    let nt = mesh.triangles.len();
    if nv > i32::MAX as usize || nt.saturating_mul(4) > i32::MAX as usize {
        return Err(Error::format(
            path,
            format!("mesh too large for legacy VTK ({nv} vertices, {nt} triangles)"),
        ));
    }
    let attr_bytes: usize = mesh
        .point_data
        .iter()
        .chain(&mesh.cell_data)
        .map(|(_, a)| 12 * a.len() + 64)
        .sum();
    let mut out = Vec::with_capacity(256 + nv * 12 + nt * 16 + attr_bytes);
    let header = format!(
        "# vtk DataFile Version 4.2\nmedsurf output SPACE={}\nBINARY\nDATASET POLYDATA\nPOINTS {nv} float\n",
        space.tag()
    );
    out.extend_from_slice(header.as_bytes());
    be_f32(
        &mut out,
        mesh.positions
            .iter()
            .flat_map(|&p| space.from_lps(p).to_array()),
    );
    out.push(b'\n');
    // VTK's reader rejects `POLYGONS 0 0`; like VTK's writer, omit the section when empty.
    if nt > 0 {
        out.extend_from_slice(format!("POLYGONS {nt} {}\n", 4 * nt).as_bytes());
        for t in &mesh.triangles {
            out.extend_from_slice(&3i32.to_be_bytes());
            for &v in t {
                out.extend_from_slice(&(v as i32).to_be_bytes());
            }
        }
        out.push(b'\n');
    }
    legacy_attrs(&mut out, "CELL_DATA", nt, &mesh.cell_data, space);
    legacy_attrs(&mut out, "POINT_DATA", nv, &mesh.point_data, space);
    Ok(out)
}

/// Writes legacy VTK 4.2 BINARY (big-endian) POLYDATA. Atomic.
///
/// The second header line is `medsurf output SPACE=LPS|RAS`, which 3D Slicer reads.
pub fn write_legacy(path: &Path, mesh: &Mesh, opts: &VtkWriteOptions) -> Result<()> {
    mesh.check().map_err(|m| Error::format(path, m))?;
    let bytes = legacy_bytes(path, mesh, opts.space)?;
    write_atomic(path, |w| w.write_all(&bytes))
}

/// Reads a legacy `.vtk` file: the mesh in the file's frame, and that frame.
pub(crate) fn read_legacy(path: &Path) -> Result<(Mesh, Space)> {
    let vtk =
        vtkio::Vtk::import(path).map_err(|e| Error::format(path, format!("legacy VTK: {e}")))?;
    let space = space_from_text(&vtk.title).unwrap_or(Space::Lps);
    Ok((from_vtkio(path, vtk)?, space))
}

fn iobuf_nums(b: &vtkio::model::IOBuffer) -> Option<Nums> {
    use vtkio::model::IOBuffer as B;
    Some(match b {
        B::F32(_) | B::F64(_) => Nums::F(b.cast_into::<f64>()?),
        B::Bit(_) => return None,
        _ => Nums::I(b.cast_into::<i64>()?),
    })
}

/// Converts a vtkio PolyData (single inline piece) into a mesh.
pub(super) fn from_vtkio(path: &Path, vtk: vtkio::Vtk) -> Result<Mesh> {
    use vtkio::model::{Attribute as VA, DataSet, Piece, VertexNumbers};
    let DataSet::PolyData { pieces, .. } = vtk.data else {
        return Err(Error::format(path, "not POLYDATA"));
    };
    let mut out = Mesh::default();
    for piece in pieces {
        let Piece::Inline(p) = piece else {
            return Err(Error::format(
                path,
                "PolyData pieces in other files are not supported",
            ));
        };
        let pos = iobuf_nums(&p.points)
            .ok_or_else(|| Error::format(path, "bad points"))?
            .as_f32();
        let positions: Vec<Vec3> = pos
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect();
        let nv = positions.len();
        let (npolys, triangles) = match p.polys {
            None => (0, Vec::new()),
            Some(VertexNumbers::Legacy {
                num_cells,
                vertices,
            }) => {
                let mut conn = Vec::with_capacity(vertices.len());
                let mut offs = Vec::with_capacity(num_cells as usize);
                let mut i = 0usize;
                for _ in 0..num_cells {
                    let n = *vertices
                        .get(i)
                        .ok_or_else(|| Error::format(path, "POLYGONS truncated"))?
                        as usize;
                    let c = vertices
                        .get(i + 1..i + 1 + n)
                        .ok_or_else(|| Error::format(path, "POLYGONS truncated"))?;
                    conn.extend(c.iter().map(|&v| v as i64));
                    offs.push(conn.len() as i64);
                    i += 1 + n;
                }
                (
                    num_cells as usize,
                    polys_to_triangles(path, &conn, &offs, nv)?,
                )
            }
            Some(VertexNumbers::XML {
                connectivity,
                offsets,
            }) => {
                let c: Vec<i64> = connectivity.iter().map(|&v| v as i64).collect();
                let o: Vec<i64> = offsets.iter().map(|&v| v as i64).collect();
                let n = if o.first() == Some(&0) {
                    o.len() - 1
                } else {
                    o.len()
                };
                (n, polys_to_triangles(path, &c, &o, nv)?)
            }
        };
        let mut m = Mesh {
            positions,
            triangles,
            ..Default::default()
        };
        let all_tris = m.triangles.len() == npolys;
        for (attrs, is_point) in [(&p.data.point, true), (&p.data.cell, false)] {
            let n = if is_point { nv } else { npolys };
            if !is_point && !all_tris {
                continue;
            }
            let mut push = |name: &str, ncomp: usize, buf: &vtkio::model::IOBuffer| {
                if let Some(a) = iobuf_nums(buf).and_then(|nums| to_attribute(&nums, ncomp, n)) {
                    let t = if is_point {
                        &mut m.point_data
                    } else {
                        &mut m.cell_data
                    };
                    t.push((legacy_unescape(name), a));
                }
            };
            for a in attrs {
                match a {
                    VA::DataArray(d) => push(&d.name, d.elem.num_comp() as usize, &d.data),
                    VA::Field { data_array, .. } => {
                        for f in data_array {
                            push(&f.name, f.elem as usize, &f.data);
                        }
                    }
                }
            }
        }
        if out.positions.is_empty() && out.triangles.is_empty() {
            out = m;
        } else {
            out.append(&m);
        }
    }
    Ok(out)
}
