//! Readers and writers. `io` knows the core types and the file formats, nothing of the
//! algorithms.

pub mod atomic;
pub mod dicom;
pub mod nifti;
pub mod stl;
pub mod vtk;

use crate::volume::{LabelMap, Volume};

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
