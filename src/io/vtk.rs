//! VTK writers — XML PolyData `.vtp`, legacy `.vtk` (4.2, BINARY, big-endian) and `.vtm`
//! multiblock — and [`read_mesh`], a reader for `.vtp` / `.vtk` / `.stl` used by
//! `medsurf compare`.
//!
//! # Formats
//!
//! - **`.vtp`**: `<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian"
//!   header_type="UInt64">` with every array in one raw (not base64) `<AppendedData>` block.
//!   Points are `Float32`; `connectivity` / `offsets` are `Int32` when the values fit, else
//!   `Int64`. Point and cell attributes become `PointData` / `CellData` arrays
//!   ([`Attribute::I32`] → `Int32`, [`Attribute::F32`] → `Float32`, [`Attribute::Vec3`] →
//!   `Float32` × 3). With [`VtkWriteOptions::compress`] each array is cut into blocks of
//!   [`VTP_BLOCK_SIZE`] uncompressed bytes, each block zlib-compressed independently (in
//!   parallel, output identical to a serial run) and preceded by VTK's compression header
//!   `[nblocks, block_size, last_block_size, compressed sizes…]` (`UInt64`); otherwise each
//!   array is preceded by its `UInt64` byte count.
//! - **`.vtk`** (legacy): `# vtk DataFile Version 4.2`, `BINARY`, big-endian (the only byte
//!   order VTK reads for legacy binary), `DATASET POLYDATA`, `POINTS n float`, classic
//!   `POLYGONS n 4n` cells (`3 a b c`, `int`). The first scalar array of each kind is written
//!   as `SCALARS` (and the first `Vec3` array as `VECTORS`); the others go in a `FIELD`
//!   block so every reader gets all of them. Names are `%XX`-escaped as VTK does.
//! - **`.vtm`**: a `vtkMultiBlockDataSet` file listing `<stem>/<index>_<name>.vtp`.
//!
//! # Frame
//!
//! Coordinates are written in [`VtkWriteOptions::space`] (converted with
//! [`Space::from_lps`]); `Vec3` attributes are treated as world vectors and converted the
//! same way. The frame is recorded the way 3D Slicer (4.11+, `vtkMRMLModelStorageNode`)
//! writes and reads it:
//! - `.vtk`: the second header line, `medsurf output SPACE=LPS` (Slicer searches the header
//!   for `SPACE=RAS` / `SPACE=LPS`);
//! - `.vtp`: a one-value `String` field-data array named `SPACE` holding `LPS` or `RAS`
//!   (what Slicer reads for XML files), plus a human-readable `<!-- medsurf output
//!   SPACE=LPS -->` comment after the XML declaration.
//!
//! [`read_mesh`] converts back to LPS when the file says RAS and assumes LPS when the file
//! records no frame.
//!
//! # Atomicity
//!
//! Every file is written through [`write_atomic`]: to a temporary name beside the target,
//! then renamed. A failed write leaves neither a partial file nor a temporary file, and an
//! existing file is either left alone or replaced whole.

use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::Space;
use crate::mesh::{Attribute, Mesh};
use crate::poly_mesh::PolyMesh;
use glam::Vec3;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Uncompressed size of one compression block of a `.vtp` array (64 KiB).
pub const VTP_BLOCK_SIZE: usize = 1 << 16;

/// zlib level used for `.vtp` blocks (VTK's default for `vtkZLibDataCompressor` is 5).
pub const VTP_ZLIB_LEVEL: u32 = 5;

/// Options of the VTK writers.
#[derive(Debug, Clone)]
pub struct VtkWriteOptions {
    /// Frame of the written coordinates (default LPS), recorded as `SPACE=LPS|RAS`.
    pub space: Space,
    /// zlib-compress `.vtp` arrays (default true).
    pub compress: bool,
}

impl Default for VtkWriteOptions {
    fn default() -> Self {
        VtkWriteOptions {
            space: Space::Lps,
            compress: true,
        }
    }
}

// ---------------------------------------------------------------------------------------
// Shared helpers
// ---------------------------------------------------------------------------------------

/// Checks that indices and attribute lengths are consistent (so writers never panic and
/// never write a file a reader would reject).
pub(crate) fn validate(path: &Path, mesh: &Mesh) -> Result<()> {
    let nv = mesh.positions.len();
    if let Some((f, t)) = mesh
        .triangles
        .iter()
        .enumerate()
        .find(|(_, t)| t.iter().any(|&v| v as usize >= nv))
    {
        return Err(Error::format(
            path,
            format!("triangle {f} {t:?} references a vertex beyond the mesh's {nv} vertices"),
        ));
    }
    for (kind, attrs, n) in [
        ("point", &mesh.point_data, nv),
        ("cell", &mesh.cell_data, mesh.triangles.len()),
    ] {
        for (name, a) in attrs {
            if a.len() != n {
                return Err(Error::format(
                    path,
                    format!(
                        "{kind} attribute `{name}` has {} values, expected {n}",
                        a.len()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Positions in the output frame.
fn converted_positions(mesh: &Mesh, space: Space) -> Vec<Vec3> {
    mesh.positions.iter().map(|&p| space.from_lps(p)).collect()
}

fn convert_vec3(v: &[f32; 3], space: Space) -> [f32; 3] {
    space.from_lps(Vec3::from_array(*v)).to_array()
}

/// Escapes a string for an XML attribute value.
fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if (c as u32) < 0x20 => out.push_str(&format!("&#{};", c as u32)),
            c => out.push(c),
        }
    }
    out
}

fn xml_unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_string();
    }
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        rest = &rest[i..];
        let Some(end) = rest.find(';') else { break };
        let ent = &rest[1..end];
        let c = match ent {
            "amp" => Some('&'),
            "lt" => Some('<'),
            "gt" => Some('>'),
            "quot" => Some('"'),
            "apos" => Some('\''),
            e if e.starts_with("#x") => u32::from_str_radix(&e[2..], 16)
                .ok()
                .and_then(char::from_u32),
            e if e.starts_with('#') => e[1..].parse().ok().and_then(char::from_u32),
            _ => None,
        };
        match c {
            Some(c) => {
                out.push(c);
                rest = &rest[end + 1..];
            }
            None => {
                out.push('&');
                rest = &rest[1..];
            }
        }
    }
    out.push_str(rest);
    out
}

// ---------------------------------------------------------------------------------------
// .vtp writer
// ---------------------------------------------------------------------------------------

/// One array of the appended section, as little-endian bytes.
struct RawArray {
    /// `Name` attribute.
    name: String,
    /// VTK type name (`Float32`, `Int32`, `Int64`).
    vtk_type: &'static str,
    /// Components per tuple.
    ncomp: usize,
    /// Little-endian data.
    bytes: Vec<u8>,
}

fn f32_bytes(n: usize, it: impl Iterator<Item = f32>) -> Vec<u8> {
    let mut b = Vec::with_capacity(n * 4);
    for x in it {
        b.extend_from_slice(&x.to_le_bytes());
    }
    b
}

fn attr_array(name: &str, a: &Attribute, space: Space) -> RawArray {
    match a {
        Attribute::F32(v) => RawArray {
            name: name.to_string(),
            vtk_type: "Float32",
            ncomp: 1,
            bytes: f32_bytes(v.len(), v.iter().copied()),
        },
        Attribute::I32(v) => {
            let mut b = Vec::with_capacity(v.len() * 4);
            for x in v {
                b.extend_from_slice(&x.to_le_bytes());
            }
            RawArray {
                name: name.to_string(),
                vtk_type: "Int32",
                ncomp: 1,
                bytes: b,
            }
        }
        Attribute::Vec3(v) => RawArray {
            name: name.to_string(),
            vtk_type: "Float32",
            ncomp: 3,
            bytes: f32_bytes(v.len() * 3, v.iter().flat_map(|x| convert_vec3(x, space))),
        },
    }
}

/// Builds `connectivity` and `offsets` (Int32 when they fit, else Int64).
fn polys_arrays(mesh: &Mesh) -> (RawArray, RawArray) {
    let nt = mesh.triangles.len();
    let idx32 = mesh.positions.len() <= i32::MAX as usize;
    let off32 = nt.saturating_mul(3) <= i32::MAX as usize;
    let conn = if idx32 {
        let mut b = Vec::with_capacity(nt * 12);
        for t in &mesh.triangles {
            for &v in t {
                b.extend_from_slice(&(v as i32).to_le_bytes());
            }
        }
        RawArray {
            name: "connectivity".into(),
            vtk_type: "Int32",
            ncomp: 1,
            bytes: b,
        }
    } else {
        let mut b = Vec::with_capacity(nt * 24);
        for t in &mesh.triangles {
            for &v in t {
                b.extend_from_slice(&(v as i64).to_le_bytes());
            }
        }
        RawArray {
            name: "connectivity".into(),
            vtk_type: "Int64",
            ncomp: 1,
            bytes: b,
        }
    };
    let offs = if off32 {
        let mut b = Vec::with_capacity(nt * 4);
        for i in 1..=nt {
            b.extend_from_slice(&((3 * i) as i32).to_le_bytes());
        }
        RawArray {
            name: "offsets".into(),
            vtk_type: "Int32",
            ncomp: 1,
            bytes: b,
        }
    } else {
        let mut b = Vec::with_capacity(nt * 8);
        for i in 1..=nt {
            b.extend_from_slice(&((3 * i) as i64).to_le_bytes());
        }
        RawArray {
            name: "offsets".into(),
            vtk_type: "Int64",
            ncomp: 1,
            bytes: b,
        }
    };
    (conn, offs)
}

fn zlib(block: &[u8]) -> Vec<u8> {
    use flate2::write::ZlibEncoder;
    let mut e = ZlibEncoder::new(
        Vec::with_capacity(block.len() / 2 + 64),
        flate2::Compression::new(VTP_ZLIB_LEVEL),
    );
    // Writing into a Vec cannot fail.
    e.write_all(block).expect("zlib into Vec");
    e.finish().expect("zlib into Vec")
}

/// Encodes arrays into appended-data chunks; returns, per array, its chunks (header first).
fn encode_arrays(arrays: &[RawArray], compress: bool) -> Vec<Vec<Vec<u8>>> {
    if !compress {
        return arrays
            .iter()
            .map(|a| {
                let mut c = Vec::with_capacity(8 + a.bytes.len());
                c.extend_from_slice(&(a.bytes.len() as u64).to_le_bytes());
                c.extend_from_slice(&a.bytes);
                vec![c]
            })
            .collect();
    }
    // All blocks of all arrays in one parallel pass; collect keeps order (deterministic).
    let blocks: Vec<(usize, &[u8])> = arrays
        .iter()
        .enumerate()
        .flat_map(|(i, a)| a.bytes.chunks(VTP_BLOCK_SIZE).map(move |c| (i, c)))
        .collect();
    let compressed: Vec<(usize, Vec<u8>)> = blocks.par_iter().map(|&(i, b)| (i, zlib(b))).collect();
    let mut out: Vec<Vec<Vec<u8>>> = vec![Vec::new(); arrays.len()];
    let mut it = compressed.into_iter().peekable();
    for (i, a) in arrays.iter().enumerate() {
        let mut chunks = Vec::new();
        while let Some((_, _)) = it.peek().filter(|(j, _)| *j == i) {
            chunks.push(it.next().expect("peeked").1);
        }
        let nblocks = chunks.len();
        let last = a.bytes.len() % VTP_BLOCK_SIZE;
        let mut header = Vec::with_capacity(8 * (3 + nblocks));
        for v in [nblocks as u64, VTP_BLOCK_SIZE as u64, last as u64] {
            header.extend_from_slice(&v.to_le_bytes());
        }
        for c in &chunks {
            header.extend_from_slice(&(c.len() as u64).to_le_bytes());
        }
        let mut v = Vec::with_capacity(nblocks + 1);
        v.push(header);
        v.extend(chunks);
        out[i] = v;
    }
    out
}

/// Writes XML PolyData (binary appended, optional zlib). Atomic.
///
/// The frame is recorded as a `SPACE` field-data string (read by 3D Slicer) and in a
/// comment. An empty mesh gives a valid file with zero points and polygons.
pub fn write_vtp(path: &Path, mesh: &Mesh, opts: &VtkWriteOptions) -> Result<()> {
    validate(path, mesh)?;
    let space = opts.space;
    let pos = converted_positions(mesh, space);
    let points = RawArray {
        name: "Points".into(),
        vtk_type: "Float32",
        ncomp: 3,
        bytes: f32_bytes(pos.len() * 3, pos.iter().flat_map(|p| p.to_array())),
    };
    drop(pos);
    let (conn, offs) = polys_arrays(mesh);
    let mut arrays = Vec::with_capacity(3 + mesh.point_data.len() + mesh.cell_data.len());
    let npd = mesh.point_data.len();
    let ncd = mesh.cell_data.len();
    arrays.extend(mesh.point_data.iter().map(|(n, a)| attr_array(n, a, space)));
    arrays.extend(mesh.cell_data.iter().map(|(n, a)| attr_array(n, a, space)));
    arrays.push(points);
    arrays.push(conn);
    arrays.push(offs);
    let np = mesh.positions.len();
    write_vtp_arrays(path, np, mesh.triangles.len(), arrays, npd, ncd, opts)
}

/// Writes a [`PolyMesh`] (any polygon sizes: quads, triangles) as XML PolyData, like
/// [`write_vtp`]: same frame handling, cell data per polygon. Atomic.
pub fn write_poly_vtp(path: &Path, mesh: &PolyMesh, opts: &VtkWriteOptions) -> Result<()> {
    let nv = mesh.positions.len();
    let nf = mesh.num_faces();
    let mut last = 0u32;
    for (f, &o) in mesh.offsets.iter().enumerate() {
        if o < last + 3 || o as usize > mesh.connectivity.len() {
            return Err(Error::Usage(format!(
                "{}: polygon {f} has end offset {o} after {last} (need ≥ 3 corners within {} indices)",
                path.display(),
                mesh.connectivity.len()
            )));
        }
        last = o;
    }
    if let Some(&v) = mesh.connectivity.iter().find(|&&v| v as usize >= nv) {
        return Err(Error::Usage(format!(
            "{}: polygon vertex {v} out of range (mesh has {nv} vertices)",
            path.display()
        )));
    }
    if let Some((n, a)) = mesh.cell_data.iter().find(|(_, a)| a.len() != nf) {
        return Err(Error::Usage(format!(
            "{}: cell array `{n}` has {} values, expected {nf} (one per polygon)",
            path.display(),
            a.len()
        )));
    }
    let space = opts.space;
    let i64_array = |name: &str, v: &[u32]| RawArray {
        name: name.into(),
        vtk_type: "Int64",
        ncomp: 1,
        bytes: v.iter().flat_map(|&x| (x as i64).to_le_bytes()).collect(),
    };
    let mut arrays: Vec<RawArray> = mesh
        .cell_data
        .iter()
        .map(|(n, a)| attr_array(n, a, space))
        .collect();
    arrays.push(RawArray {
        name: "Points".into(),
        vtk_type: "Float32",
        ncomp: 3,
        bytes: f32_bytes(
            nv * 3,
            mesh.positions
                .iter()
                .flat_map(|&p| space.from_lps(p).to_array()),
        ),
    });
    arrays.push(i64_array("connectivity", &mesh.connectivity));
    arrays.push(i64_array("offsets", &mesh.offsets));
    let ncd = mesh.cell_data.len();
    write_vtp_arrays(path, nv, nf, arrays, 0, ncd, opts)
}

/// The XML and appended-data part of [`write_vtp`]: `arrays` = point data (`npd`), cell
/// data (`ncd`), then Points, connectivity, offsets.
fn write_vtp_arrays(
    path: &Path,
    npoints: usize,
    npolys: usize,
    arrays: Vec<RawArray>,
    npd: usize,
    ncd: usize,
    opts: &VtkWriteOptions,
) -> Result<()> {
    let space = opts.space;
    let encoded = encode_arrays(&arrays, opts.compress);
    let mut offsets = Vec::with_capacity(arrays.len());
    let mut at = 0usize;
    for chunks in &encoded {
        offsets.push(at);
        at += chunks.iter().map(Vec::len).sum::<usize>();
    }

    let tag = space.tag();
    let mut x = String::with_capacity(4096);
    x.push_str("<?xml version=\"1.0\"?>\n");
    x.push_str(&format!("<!-- medsurf output SPACE={tag} -->\n"));
    x.push_str("<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\"");
    if opts.compress {
        x.push_str(" compressor=\"vtkZLibDataCompressor\"");
    }
    x.push_str(">\n  <PolyData>\n    <FieldData>\n");
    let codes: Vec<String> = tag.bytes().chain([0u8]).map(|b| b.to_string()).collect();
    x.push_str(&format!(
        "      <Array type=\"String\" Name=\"SPACE\" NumberOfTuples=\"1\" format=\"ascii\">\n        {}\n      </Array>\n",
        codes.join(" ")
    ));
    x.push_str("    </FieldData>\n");
    x.push_str(&format!(
        "    <Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"{}\">\n",
        npoints, npolys
    ));
    let da = |x: &mut String, a: &RawArray, off: usize, indent: &str| {
        x.push_str(&format!(
            "{indent}<DataArray type=\"{}\" Name=\"{}\" NumberOfComponents=\"{}\" format=\"appended\" offset=\"{off}\"/>\n",
            a.vtk_type,
            xml_escape(&a.name),
            a.ncomp
        ));
    };
    x.push_str("      <PointData>\n");
    for i in 0..npd {
        da(&mut x, &arrays[i], offsets[i], "        ");
    }
    x.push_str("      </PointData>\n      <CellData>\n");
    for i in npd..npd + ncd {
        da(&mut x, &arrays[i], offsets[i], "        ");
    }
    x.push_str("      </CellData>\n      <Points>\n");
    let k = npd + ncd;
    da(&mut x, &arrays[k], offsets[k], "        ");
    x.push_str("      </Points>\n      <Polys>\n");
    da(&mut x, &arrays[k + 1], offsets[k + 1], "        ");
    da(&mut x, &arrays[k + 2], offsets[k + 2], "        ");
    x.push_str(
        "      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\"raw\">\n   _",
    );
    drop(arrays);

    write_atomic(path, |w| {
        w.write_all(x.as_bytes())?;
        for chunks in &encoded {
            for c in chunks {
                w.write_all(c)?;
            }
        }
        w.write_all(b"\n  </AppendedData>\n</VTKFile>\n")
    })
}

// ---------------------------------------------------------------------------------------
// Legacy .vtk writer
// ---------------------------------------------------------------------------------------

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
    validate(path, mesh)?;
    let bytes = legacy_bytes(path, mesh, opts.space)?;
    write_atomic(path, |w| w.write_all(&bytes))
}

// ---------------------------------------------------------------------------------------
// .vtm writer
// ---------------------------------------------------------------------------------------

/// A block name made safe as a file-name component: ASCII letters, digits, `-`, `_` and `.`
/// are kept, anything else becomes `_`; leading dots are dropped; at most 64 characters;
/// `block` when nothing is left.
pub fn sanitize_block_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let s = s.trim_start_matches('.');
    let s: String = s.chars().take(64).collect();
    if s.is_empty() {
        "block".into()
    } else {
        s
    }
}

/// The block files [`write_vtm`] writes for `path` and `names`, relative to the `.vtm`'s
/// folder (`<stem>/<index>_<sanitized name>.vtp`, with `/` separators).
pub fn vtm_block_files(path: &Path, names: &[&str]) -> Vec<String> {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "blocks".into());
    names
        .iter()
        .enumerate()
        .map(|(i, n)| format!("{stem}/{i}_{}.vtp", sanitize_block_name(n)))
        .collect()
}

/// Writes a `.vtm` multiblock: one `.vtp` per block in folder `<stem>/` beside it, each
/// block named. Atomic per file; the `.vtm` is written last.
pub fn write_vtm(path: &Path, blocks: &[(String, Mesh)], opts: &VtkWriteOptions) -> Result<()> {
    let names: Vec<&str> = blocks.iter().map(|(n, _)| n.as_str()).collect();
    let files = vtm_block_files(path, &names);
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if let Some(first) = files.first() {
        let dir = parent.join(first.split('/').next().unwrap_or("blocks"));
        if !parent.is_dir() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "folder does not exist"),
            ));
        }
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    }
    for ((_, mesh), file) in blocks.iter().zip(&files) {
        write_vtp(&parent.join(file), mesh, opts)?;
    }
    let mut x = String::with_capacity(256 + 128 * blocks.len());
    x.push_str("<?xml version=\"1.0\"?>\n");
    x.push_str(&format!(
        "<!-- medsurf output SPACE={} -->\n",
        opts.space.tag()
    ));
    x.push_str("<VTKFile type=\"vtkMultiBlockDataSet\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n");
    x.push_str("  <vtkMultiBlockDataSet>\n");
    for (i, ((name, _), file)) in blocks.iter().zip(&files).enumerate() {
        x.push_str(&format!(
            "    <DataSet index=\"{i}\" name=\"{}\" file=\"{}\"/>\n",
            xml_escape(name),
            xml_escape(file)
        ));
    }
    x.push_str("  </vtkMultiBlockDataSet>\n</VTKFile>\n");
    write_atomic(path, |w| w.write_all(x.as_bytes()))
}

// ---------------------------------------------------------------------------------------
// Reader
// ---------------------------------------------------------------------------------------

/// Reads a triangle mesh from `.vtp`, `.vtk` or `.stl` (by extension, case-insensitive),
/// returning it in the LPS frame.
///
/// The frame is taken from the file (`.vtp`: the `SPACE` field-data string, else a
/// `SPACE=` comment; `.vtk` / `.stl`: `SPACE=` in the header); a file that records no frame
/// is assumed to be LPS. RAS files are converted (x, y negated; `Vec3` attributes too).
/// Polygons with more than three corners are fan-triangulated; vertices, lines and strips
/// are ignored. `.stl` is binary STL; identical vertices are welded.
///
/// `.vtp`: every layout VTK's XML writer produces is parsed directly — appended raw or
/// base64, inline binary (base64) or ascii, zlib-compressed or not, `UInt32` or `UInt64`
/// headers (tested against files written by VTK). Anything else (other compressors,
/// big-endian) goes through vtkio's XML reader, whose panics become errors.
pub fn read_mesh(path: &Path) -> Result<Mesh> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let (mut mesh, space) = match ext.as_str() {
        "vtp" => read_vtp(path)?,
        "vtk" => read_legacy(path)?,
        "stl" => crate::io::stl::read_stl(path)?,
        _ => {
            return Err(Error::format(
                path,
                format!("unknown mesh extension `.{ext}` (expected .vtp, .vtk or .stl)"),
            ))
        }
    };
    if space == Space::Ras {
        to_lps(&mut mesh);
    }
    Ok(mesh)
}

/// Converts a RAS mesh (positions and `Vec3` attributes) to LPS in place.
fn to_lps(mesh: &mut Mesh) {
    // The RAS↔LPS map is its own inverse.
    for p in &mut mesh.positions {
        *p = Space::Ras.from_lps(*p);
    }
    for (_, a) in mesh.point_data.iter_mut().chain(mesh.cell_data.iter_mut()) {
        if let Attribute::Vec3(v) = a {
            for x in v.iter_mut() {
                *x = convert_vec3(x, Space::Ras);
            }
        }
    }
}

fn space_from_text(s: &str) -> Option<Space> {
    if s.contains("SPACE=RAS") {
        Some(Space::Ras)
    } else if s.contains("SPACE=LPS") {
        Some(Space::Lps)
    } else {
        None
    }
}

/// Numbers decoded from a file array.
enum Nums {
    F(Vec<f64>),
    I(Vec<i64>),
}

impl Nums {
    fn len(&self) -> usize {
        match self {
            Nums::F(v) => v.len(),
            Nums::I(v) => v.len(),
        }
    }
    fn as_f32(&self) -> Vec<f32> {
        match self {
            Nums::F(v) => v.iter().map(|&x| x as f32).collect(),
            Nums::I(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }
    fn as_i64(&self) -> Vec<i64> {
        match self {
            Nums::F(v) => v.iter().map(|&x| x as i64).collect(),
            Nums::I(v) => v.clone(),
        }
    }
}

/// Builds triangles from polygon connectivity / end offsets (fan triangulation).
fn polys_to_triangles(
    path: &Path,
    conn: &[i64],
    offsets: &[i64],
    nv: usize,
) -> Result<Vec<[u32; 3]>> {
    let mut tris = Vec::with_capacity(offsets.len());
    let mut start = 0i64;
    // Some writers include a leading 0.
    let offsets = if offsets.first() == Some(&0) {
        &offsets[1..]
    } else {
        offsets
    };
    for &end in offsets {
        if end < start || end as usize > conn.len() {
            return Err(Error::format(
                path,
                format!(
                    "polygon offsets are not increasing within 0..={}",
                    conn.len()
                ),
            ));
        }
        let c = &conn[start as usize..end as usize];
        for v in c {
            if *v < 0 || *v as usize >= nv {
                return Err(Error::format(
                    path,
                    format!("polygon references vertex {v} of {nv}"),
                ));
            }
        }
        for k in 1..c.len().saturating_sub(1) {
            tris.push([c[0] as u32, c[k] as u32, c[k + 1] as u32]);
        }
        start = end;
    }
    Ok(tris)
}

/// Turns a decoded array into a mesh attribute (1 or 3 components; others are skipped).
fn to_attribute(nums: &Nums, ncomp: usize, n: usize) -> Option<Attribute> {
    if nums.len() != n * ncomp {
        return None;
    }
    match (nums, ncomp) {
        (Nums::I(v), 1) => Some(Attribute::I32(v.iter().map(|&x| x as i32).collect())),
        (Nums::F(_), 1) => Some(Attribute::F32(nums.as_f32())),
        (_, 3) => Some(Attribute::Vec3(
            nums.as_f32()
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
        )),
        _ => None,
    }
}

// --- .vtp ----------------------------------------------------------------------------------

/// A parsed XML start tag.
struct Tag {
    name: String,
    attrs: Vec<(String, String)>,
    /// Byte offset just after `>`.
    end: usize,
    self_closing: bool,
    closing: bool,
}

impl Tag {
    fn get(&self, k: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(a, _)| a == k)
            .map(|(_, v)| v.as_str())
    }
}

/// Scans tags of `text` (no DTDs; comments and declarations skipped).
fn scan_tags(text: &str) -> Vec<Tag> {
    let mut tags = Vec::new();
    let mut i = 0;
    let b = text.as_bytes();
    while let Some(rel) = text[i..].find('<') {
        let s = i + rel;
        if text[s..].starts_with("<!--") {
            i = text[s..]
                .find("-->")
                .map(|e| s + e + 3)
                .unwrap_or(text.len());
            continue;
        }
        if text[s..].starts_with("<?") || text[s..].starts_with("<!") {
            i = text[s..].find('>').map(|e| s + e + 1).unwrap_or(text.len());
            continue;
        }
        // Find the closing '>' outside quotes.
        let mut j = s + 1;
        let mut quote = 0u8;
        while j < b.len() {
            let c = b[j];
            if quote != 0 {
                if c == quote {
                    quote = 0;
                }
            } else if c == b'"' || c == b'\'' {
                quote = c;
            } else if c == b'>' {
                break;
            }
            j += 1;
        }
        if j >= b.len() {
            break;
        }
        let inner = &text[s + 1..j];
        let closing = inner.starts_with('/');
        let self_closing = inner.ends_with('/');
        let inner = inner.trim_start_matches('/').trim_end_matches('/');
        let name_end = inner
            .find(|c: char| c.is_whitespace())
            .unwrap_or(inner.len());
        let name = inner[..name_end].to_string();
        let mut attrs = Vec::new();
        let mut rest = &inner[name_end..];
        while let Some(eq) = rest.find('=') {
            let key = rest[..eq].trim().to_string();
            let after = rest[eq + 1..].trim_start();
            let Some(q) = after.chars().next().filter(|c| *c == '"' || *c == '\'') else {
                break;
            };
            let Some(close) = after[1..].find(q) else {
                break;
            };
            attrs.push((key, xml_unescape(&after[1..1 + close])));
            rest = &after[close + 2..];
        }
        tags.push(Tag {
            name,
            attrs,
            end: j + 1,
            self_closing,
            closing,
        });
        i = j + 1;
    }
    tags
}

/// Where an array sits in the PolyData structure.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Section {
    Points,
    Polys,
    PointData,
    CellData,
    FieldData,
    Other,
}

struct ArrayDesc {
    section: Section,
    name: String,
    vtk_type: String,
    ncomp: usize,
    /// Appended offset, or `None` for inline ascii.
    offset: Option<usize>,
    /// Inline text: ascii numbers, or base64 when `binary`.
    ascii: String,
    /// Inline `format="binary"` (base64).
    binary: bool,
}

/// Errors that make our own parser hand over to vtkio.
struct Unsupported(String);

fn read_vtp(path: &Path) -> Result<(Mesh, Space)> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    match parse_vtp(path, &data) {
        Ok(r) => r,
        Err(Unsupported(why)) => {
            // vtkio panics on some malformed or unusual files: a panic is an error here.
            let imported = std::panic::catch_unwind(|| vtkio::Vtk::import(path)).map_err(|_| {
                Error::format(path, format!("{why}; vtkio's XML reader failed too"))
            })?;
            let vtk = imported.map_err(|e| {
                Error::format(path, format!("{why}; vtkio's XML reader failed too: {e}"))
            })?;
            let space = space_from_text(&String::from_utf8_lossy(&data[..data.len().min(4096)]))
                .unwrap_or(Space::Lps);
            Ok((from_vtkio(path, vtk)?, space))
        }
    }
}

type ParseResult = std::result::Result<Result<(Mesh, Space)>, Unsupported>;

fn parse_vtp(path: &Path, data: &[u8]) -> ParseResult {
    let fmt = |m: String| Ok(Err(Error::format(path, m)));
    // XML part: everything before the raw appended data.
    let app_tag = find_bytes(data, b"<AppendedData");
    let xml_end = app_tag.unwrap_or(data.len());
    let Ok(xml) = std::str::from_utf8(&data[..xml_end]) else {
        return fmt("XML header is not UTF-8".into());
    };
    let tags = scan_tags(xml);
    let Some(root) = tags.iter().find(|t| t.name == "VTKFile" && !t.closing) else {
        return fmt("not a VTK XML file (no <VTKFile>)".into());
    };
    if root.get("type") != Some("PolyData") {
        return fmt(format!(
            "VTK XML type is {:?}, expected PolyData",
            root.get("type").unwrap_or("?")
        ));
    }
    if root.get("byte_order").unwrap_or("LittleEndian") != "LittleEndian" {
        return Err(Unsupported("big-endian XML".into()));
    }
    let header64 = match root.get("header_type").unwrap_or("UInt32") {
        "UInt64" => true,
        "UInt32" => false,
        h => return fmt(format!("unknown header_type {h}")),
    };
    let compressed = match root.get("compressor") {
        None | Some("") => false,
        Some("vtkZLibDataCompressor") => true,
        Some(c) => return Err(Unsupported(format!("compressor {c}"))),
    };
    // Appended data start (raw bytes, or base64 text whose offsets count characters).
    let mut app_start = None;
    let mut app_b64 = false;
    if let Some(a) = app_tag {
        let rest = &data[a..];
        let Some(gt) = rest.iter().position(|&c| c == b'>') else {
            return fmt("unterminated <AppendedData>".into());
        };
        let tag_text = String::from_utf8_lossy(&rest[..gt]);
        app_b64 = tag_text.contains("base64");
        let Some(us) = rest[gt..].iter().position(|&c| c == b'_') else {
            return fmt("appended data has no `_` marker".into());
        };
        app_start = Some(a + gt + us + 1);
    }

    let mut stack: Vec<String> = Vec::new();
    let mut arrays = Vec::new();
    let mut pieces = 0;
    let mut npoints = 0usize;
    let mut npolys = 0usize;
    for t in &tags {
        if t.closing {
            stack.pop();
            continue;
        }
        if t.name == "Piece" {
            pieces += 1;
            npoints = t
                .get("NumberOfPoints")
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            npolys = t
                .get("NumberOfPolys")
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        }
        if t.name == "DataArray" || t.name == "Array" {
            let section = stack
                .iter()
                .rev()
                .find_map(|s| match s.as_str() {
                    "Points" => Some(Section::Points),
                    "Polys" => Some(Section::Polys),
                    "PointData" => Some(Section::PointData),
                    "CellData" => Some(Section::CellData),
                    "FieldData" => Some(Section::FieldData),
                    "Verts" | "Lines" | "Strips" => Some(Section::Other),
                    _ => None,
                })
                .unwrap_or(Section::Other);
            let format = t.get("format").unwrap_or("ascii");
            let (offset, ascii) = match format {
                "appended" => {
                    let Some(o) = t.get("offset").and_then(|v| v.parse().ok()) else {
                        return fmt(format!("array {:?} has no valid offset", t.get("Name")));
                    };
                    (Some(o), String::new())
                }
                "ascii" | "binary" => {
                    let end = xml[t.end..]
                        .find('<')
                        .map(|e| t.end + e)
                        .unwrap_or(xml.len());
                    (
                        None,
                        if t.self_closing {
                            String::new()
                        } else {
                            xml[t.end..end].to_string()
                        },
                    )
                }
                f => return Err(Unsupported(format!("{f} arrays"))),
            };
            arrays.push(ArrayDesc {
                section,
                name: t.get("Name").unwrap_or("").to_string(),
                vtk_type: t.get("type").unwrap_or("").to_string(),
                ncomp: t
                    .get("NumberOfComponents")
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(1),
                offset,
                ascii,
                binary: format == "binary",
            });
        }
        if !t.self_closing {
            stack.push(t.name.clone());
        }
    }
    if pieces > 1 {
        return Err(Unsupported("several pieces".into()));
    }

    let decode = |a: &ArrayDesc| -> Result<Nums> {
        match a.offset {
            None if a.binary => {
                let bytes =
                    inline_binary_bytes(path, &a.name, a.ascii.as_bytes(), header64, compressed)?;
                decode_binary(path, &a.vtk_type, &bytes)
            }
            None => decode_ascii(path, a),
            Some(o) => {
                let Some(s) = app_start else {
                    return Err(Error::format(
                        path,
                        format!(
                            "array `{}` is appended but there is no AppendedData",
                            a.name
                        ),
                    ));
                };
                let bytes = if app_b64 {
                    // This array's characters run to the next array's offset or to the
                    // end of the base64 run.
                    let start = s + o;
                    let run_end = data
                        .get(start..)
                        .and_then(|r| {
                            r.iter().position(|c| {
                                !(c.is_ascii_alphanumeric() || matches!(c, b'+' | b'/' | b'='))
                            })
                        })
                        .map_or(data.len(), |e| start + e);
                    let end = arrays
                        .iter()
                        .filter_map(|b| b.offset)
                        .filter(|&b| b > o)
                        .min()
                        .map_or(run_end, |b| (s + b).min(run_end));
                    let text = data.get(start..end.max(start)).ok_or_else(|| {
                        Error::format(path, format!("array `{}`: offset {o} past the end", a.name))
                    })?;
                    inline_binary_bytes(path, &a.name, text, header64, compressed)?
                } else {
                    appended_bytes(path, data, s + o, header64, compressed)?
                };
                decode_binary(path, &a.vtk_type, &bytes)
            }
        }
    };

    let mut space = None;
    let mut mesh = Mesh::default();
    let mut conn = None;
    let mut offs = None;
    for a in &arrays {
        match a.section {
            Section::FieldData if a.name == "SPACE" && a.vtk_type == "String" => {
                let codes: Vec<u8> = a
                    .ascii
                    .split_whitespace()
                    .filter_map(|w| w.parse().ok())
                    .collect();
                let s = String::from_utf8_lossy(&codes);
                space = if s.contains("RAS") {
                    Some(Space::Ras)
                } else if s.contains("LPS") {
                    Some(Space::Lps)
                } else {
                    None
                };
            }
            Section::Points => {
                let n = match decode(a) {
                    Ok(n) => n,
                    Err(e) => return Ok(Err(e)),
                };
                let f = n.as_f32();
                if a.ncomp != 3 || f.len() != 3 * npoints {
                    return fmt(format!(
                        "Points has {} values, expected 3 × {npoints}",
                        f.len()
                    ));
                }
                mesh.positions = f
                    .chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2]))
                    .collect();
            }
            Section::Polys if a.name == "connectivity" => conn = Some(decode(a)),
            Section::Polys if a.name == "offsets" => offs = Some(decode(a)),
            _ => {}
        }
    }
    if npoints > 0 && mesh.positions.is_empty() {
        return fmt("no Points array".into());
    }
    match (conn, offs) {
        (Some(c), Some(o)) => {
            let (c, o) = match (c, o) {
                (Ok(c), Ok(o)) => (c.as_i64(), o.as_i64()),
                (Err(e), _) | (_, Err(e)) => return Ok(Err(e)),
            };
            if o.len() != npolys && o.len() != npolys + 1 {
                return fmt(format!("Polys has {} offsets, expected {npolys}", o.len()));
            }
            match polys_to_triangles(path, &c, &o, mesh.positions.len()) {
                Ok(t) => mesh.triangles = t,
                Err(e) => return Ok(Err(e)),
            }
        }
        (None, None) if npolys == 0 => {}
        _ => return fmt("Polys needs both connectivity and offsets".into()),
    }
    // Attributes: only meaningful for cell data when every polygon is a triangle.
    let all_tris = mesh.triangles.len() == npolys;
    for a in &arrays {
        let (target, n) = match a.section {
            Section::PointData => (&mut mesh.point_data, npoints),
            Section::CellData if all_tris => (&mut mesh.cell_data, npolys),
            _ => continue,
        };
        let nums = match decode(a) {
            Ok(n) => n,
            Err(e) => return Ok(Err(e)),
        };
        if let Some(attr) = to_attribute(&nums, a.ncomp, n) {
            target.push((a.name.clone(), attr));
        }
    }
    let space = space.or_else(|| space_from_text(xml)).unwrap_or(Space::Lps);
    Ok(Ok((mesh, space)))
}

fn find_bytes(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

fn decode_ascii(path: &Path, a: &ArrayDesc) -> Result<Nums> {
    let bad = || Error::format(path, format!("array `{}`: bad ascii value", a.name));
    if a.vtk_type.starts_with("Float") {
        a.ascii
            .split_whitespace()
            .map(|w| w.parse::<f64>().map_err(|_| bad()))
            .collect::<Result<_>>()
            .map(Nums::F)
    } else {
        a.ascii
            .split_whitespace()
            .map(|w| w.parse::<i64>().map_err(|_| bad()))
            .collect::<Result<_>>()
            .map(Nums::I)
    }
}

/// Decodes an inline `format="binary"` array: base64 of the same header + payload as
/// appended data. VTK encodes the header and the payload as two base64 strings (each
/// padded); a single joint string is accepted too.
fn inline_binary_bytes(
    path: &Path,
    name: &str,
    text: &[u8],
    header64: bool,
    compressed: bool,
) -> Result<Vec<u8>> {
    use base64::Engine;
    let b64 = base64::engine::general_purpose::STANDARD;
    let text: Vec<u8> = text
        .iter()
        .copied()
        .filter(|c| !c.is_ascii_whitespace())
        .collect();
    let bad = |m: String| Error::format(path, format!("array `{name}`: {m}"));
    let hs = if header64 { 8 } else { 4 };
    // The first word decodes the same way whether or not the header is encoded apart.
    let first = text
        .get(..12)
        .ok_or_else(|| bad("base64 data too short".into()))?;
    let first = b64
        .decode(first)
        .map_err(|e| bad(format!("bad base64: {e}")))?;
    let word0 = if header64 {
        u64::from_le_bytes(first[..8].try_into().expect("9 bytes")) as usize
    } else {
        u32::from_le_bytes(first[..4].try_into().expect("9 bytes")) as usize
    };
    let header_len = if compressed {
        // Block count, bounded by what the text could hold.
        if word0 > text.len() {
            return Err(bad(format!("header claims {word0} blocks")));
        }
        hs * (3 + word0)
    } else {
        hs
    };
    let hc = header_len.div_ceil(3) * 4;
    // Separate encodings: header chars then payload chars; else one joint string.
    if let (Some(h), Some(d)) = (text.get(..hc), text.get(hc..)) {
        if let (Ok(mut h), Ok(d)) = (b64.decode(h), b64.decode(d)) {
            if h.len() == header_len {
                h.extend_from_slice(&d);
                if let Ok(out) = appended_bytes(path, &h, 0, header64, compressed) {
                    return Ok(out);
                }
            }
        }
    }
    let raw = b64
        .decode(&text)
        .map_err(|e| bad(format!("bad base64: {e}")))?;
    appended_bytes(path, &raw, 0, header64, compressed)
}

/// Reads one appended array's payload (decompressed) starting at byte `at`.
fn appended_bytes(
    path: &Path,
    data: &[u8],
    at: usize,
    header64: bool,
    compressed: bool,
) -> Result<Vec<u8>> {
    let hs = if header64 { 8 } else { 4 };
    let trunc = || Error::format(path, format!("appended data truncated at byte {at}"));
    let word = |i: usize| -> Result<usize> {
        let s = at.checked_add(i * hs).ok_or_else(trunc)?;
        let b = data.get(s..s + hs).ok_or_else(trunc)?;
        Ok(if header64 {
            u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize
        } else {
            u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize
        })
    };
    if !compressed {
        let n = word(0)?;
        let s = at + hs;
        return data
            .get(s..s.checked_add(n).ok_or_else(trunc)?)
            .map(<[u8]>::to_vec)
            .ok_or_else(trunc);
    }
    let nb = word(0)?;
    let bs = word(1)?;
    let last = word(2)?;
    if nb > data.len() / hs {
        return Err(trunc());
    }
    let sizes: Vec<usize> = (0..nb).map(|i| word(3 + i)).collect::<Result<_>>()?;
    let mut p = at + hs * (3 + nb);
    let total = if nb == 0 {
        0
    } else {
        bs * (nb - 1) + if last == 0 { bs } else { last }
    };
    let mut out = Vec::with_capacity(total.min(1 << 31));
    for (i, &cs) in sizes.iter().enumerate() {
        let block = data
            .get(p..p.checked_add(cs).ok_or_else(trunc)?)
            .ok_or_else(trunc)?;
        let expect = if i + 1 == nb && last != 0 { last } else { bs };
        let before = out.len();
        let mut d = flate2::read::ZlibDecoder::new(block);
        std::io::Read::read_to_end(&mut d, &mut out)
            .map_err(|e| Error::format(path, format!("zlib block {i} at byte {p}: {e}")))?;
        if out.len() - before != expect {
            return Err(Error::format(
                path,
                format!(
                    "zlib block {i} gave {} bytes, expected {expect}",
                    out.len() - before
                ),
            ));
        }
        p += cs;
    }
    Ok(out)
}

#[allow(clippy::modulo_one, clippy::unnecessary_cast)]
fn decode_binary(path: &Path, ty: &str, b: &[u8]) -> Result<Nums> {
    macro_rules! conv {
        ($t:ty, $n:expr, $variant:ident, $cast:ty) => {{
            if b.len() % $n != 0 {
                return Err(Error::format(
                    path,
                    format!("{ty} array of {} bytes", b.len()),
                ));
            }
            Nums::$variant(
                b.chunks_exact($n)
                    .map(|c| <$t>::from_le_bytes(c.try_into().expect("size")) as $cast)
                    .collect(),
            )
        }};
    }
    Ok(match ty {
        "Float32" => conv!(f32, 4, F, f64),
        "Float64" => conv!(f64, 8, F, f64),
        "Int8" => conv!(i8, 1, I, i64),
        "UInt8" => conv!(u8, 1, I, i64),
        "Int16" => conv!(i16, 2, I, i64),
        "UInt16" => conv!(u16, 2, I, i64),
        "Int32" => conv!(i32, 4, I, i64),
        "UInt32" => conv!(u32, 4, I, i64),
        "Int64" => conv!(i64, 8, I, i64),
        "UInt64" => conv!(u64, 8, I, i64),
        t => return Err(Error::format(path, format!("unsupported array type {t}"))),
    })
}

// --- legacy / vtkio ---------------------------------------------------------------------------

fn read_legacy(path: &Path) -> Result<(Mesh, Space)> {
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
fn from_vtkio(path: &Path, vtk: vtkio::Vtk) -> Result<Mesh> {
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
