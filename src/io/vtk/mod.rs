//! VTK files: the writers — XML PolyData `.vtp` and `.vtm` multiblock (`xml_write`),
//! legacy `.vtk` 4.2 BINARY big-endian (`legacy`) — and the readers behind
//! [`crate::io::read_mesh`]: our own XML PolyData parser (`xml_read`) with vtkio's
//! readers for legacy files and for the XML layouts the parser hands over.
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
//! [`crate::io::read_mesh`] converts back to LPS when the file says RAS and assumes LPS when the file
//! records no frame.
//!
//! # Atomicity
//!
//! Every file is written through [`write_atomic`]: to a temporary name beside the target,
//! then renamed. A failed write leaves neither a partial file nor a temporary file, and an
//! existing file is either left alone or replaced whole.

mod legacy;
mod xml_read;
mod xml_write;

pub(crate) use legacy::read_legacy;
pub use legacy::write_legacy;
pub(crate) use xml_read::read_vtp;
pub use xml_write::{sanitize_block_name, vtm_block_files, write_poly_vtp, write_vtm, write_vtp};

/// The former home of [`crate::io::read_mesh`] (which reads `.stl` too), re-exported for
/// its callers.
pub use super::read_mesh;

use crate::error::{Error, Result};
use crate::io::Space;
use crate::mesh::{Attribute, Mesh};
use glam::Vec3;
use std::path::Path;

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
// Shared by the writers and the readers
// ---------------------------------------------------------------------------------------

/// Positions in the output frame.
pub(super) fn converted_positions(mesh: &Mesh, space: Space) -> Vec<Vec3> {
    mesh.positions.iter().map(|&p| space.from_lps(p)).collect()
}

pub(super) fn convert_vec3(v: &[f32; 3], space: Space) -> [f32; 3] {
    space.from_lps(Vec3::from_array(*v)).to_array()
}

pub(super) fn space_from_text(s: &str) -> Option<Space> {
    if s.contains("SPACE=RAS") {
        Some(Space::Ras)
    } else if s.contains("SPACE=LPS") {
        Some(Space::Lps)
    } else {
        None
    }
}

/// Numbers decoded from a file array.
pub(super) enum Nums {
    /// Floating-point values.
    F(Vec<f64>),
    /// Integer values.
    I(Vec<i64>),
}

impl Nums {
    pub(super) fn len(&self) -> usize {
        match self {
            Nums::F(v) => v.len(),
            Nums::I(v) => v.len(),
        }
    }
    pub(super) fn as_f32(&self) -> Vec<f32> {
        match self {
            Nums::F(v) => v.iter().map(|&x| x as f32).collect(),
            Nums::I(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }
    pub(super) fn as_i64(&self) -> Vec<i64> {
        match self {
            Nums::F(v) => v.iter().map(|&x| x as i64).collect(),
            Nums::I(v) => v.clone(),
        }
    }
}

/// Builds triangles from polygon connectivity / end offsets (fan triangulation).
pub(super) fn polys_to_triangles(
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
pub(super) fn to_attribute(nums: &Nums, ncomp: usize, n: usize) -> Option<Attribute> {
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
