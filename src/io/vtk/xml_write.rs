//! The XML writers: `.vtp` PolyData (every array in one raw appended block, optionally
//! zlib-compressed block by block in parallel) and the `.vtm` multiblock index with its
//! block files. See the module docs of [`super`] for the layout and the frame.

use super::{convert_vec3, converted_positions, VtkWriteOptions, VTP_BLOCK_SIZE, VTP_ZLIB_LEVEL};
use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::Space;
use crate::mesh::{Attribute, Mesh};
use crate::poly_mesh::PolyMesh;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};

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
    mesh.check().map_err(|m| Error::format(path, m))?;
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
