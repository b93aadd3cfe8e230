//! Readers and writers. `io` knows the core types and the file formats, nothing of the
//! algorithms.

pub mod atomic;
pub mod dicom;
pub mod nifti;
pub mod stl;
pub mod vtk;

use crate::error::{Error, Result};
use crate::mesh::{Attribute, Mesh};
use crate::volume::{LabelMap, Volume};
use std::path::Path;

/// True for `.nii` and `.nii.gz` names (case-insensitive): how a NIfTI input is told
/// apart (by name, as NIfTI has no magic at a fixed place in a `.gz` file).
pub fn is_nifti_name(path: &Path) -> bool {
    let l = path.to_string_lossy().to_ascii_lowercase();
    l.ends_with(".nii") || l.ends_with(".nii.gz")
}

/// True when `path` is a file with the DICOM Part 10 preamble: 128 bytes, then the
/// magic `DICM`. The one test of "is this a DICOM file" (input loading, batch discovery
/// and the DICOM folder reader all use it); unreadable or short files are not DICOM.
pub fn is_dicom_file(path: &Path) -> bool {
    use std::io::Read;
    let mut b = [0u8; 132];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut b))
        .is_ok_and(|_| &b[128..132] == b"DICM")
}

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
        "vtp" => vtk::read_vtp(path)?,
        "vtk" => vtk::read_legacy(path)?,
        "stl" => stl::read_stl(path)?,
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
                *x = Space::Ras.from_lps(glam::Vec3::from_array(*x)).to_array();
            }
        }
    }
}

/// Creates the folder `path` will be written in, when it does not exist yet.
pub fn create_parent_dir(path: &Path) -> Result<()> {
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() && !parent.exists() => {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))
        }
        _ => Ok(()),
    }
}

/// An image as loaded from disk.
#[derive(Debug, Clone)]
pub enum Image {
    /// Integer samples that fit `u16` exactly (after scaling): a mask or a label map.
    Labels(LabelMap),
    /// Any other samples (float, negative, scaled), as `f32`: an intensity volume.
    Scalar(Volume<f32>),
}

impl Image {
    /// The image's grid.
    pub fn grid(&self) -> &crate::volume::Grid {
        match self {
            Image::Labels(l) => &l.volume.grid,
            Image::Scalar(v) => &v.grid,
        }
    }
}

/// Frame of written coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// DICOM/ITK patient frame: +x left, +y posterior, +z superior (medsurf's internal frame).
    #[default]
    Lps,
    /// NIfTI/Slicer-world frame: +x right, +y anterior, +z superior (x, y negated).
    Ras,
}

impl Space {
    /// Maps an internal LPS point to this frame.
    pub fn from_lps(self, p: glam::Vec3) -> glam::Vec3 {
        match self {
            Space::Lps => p,
            Space::Ras => glam::Vec3::new(-p.x, -p.y, p.z),
        }
    }

    /// The word 3D Slicer reads from the file header comment (`SPACE=LPS`).
    pub fn tag(self) -> &'static str {
        match self {
            Space::Lps => "LPS",
            Space::Ras => "RAS",
        }
    }
}
