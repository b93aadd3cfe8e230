//! NIfTI-1 / NIfTI-2 reader and writer (`.nii`, `.nii.gz`). STUB — to be implemented.
use crate::error::Result;
use crate::io::Image;
use crate::volume::Volume;
use std::path::Path;

/// What the header said, for `medsurf info` and reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NiftiInfo {
    /// 1 or 2.
    pub version: u8,
    /// Datatype name (e.g. "uint8", "int16", "float32").
    pub datatype: String,
    /// sform_code.
    pub sform_code: i32,
    /// qform_code.
    pub qform_code: i32,
    /// Which affine was used: "sform", "qform" or "pixdim".
    pub affine_source: String,
    /// scl_slope as applied (1 when the header said 0).
    pub scl_slope: f64,
    /// scl_inter as applied.
    pub scl_inter: f64,
    /// descrip field.
    pub descrip: String,
}

/// Reads a NIfTI file. Integer data that is a valid u16 label map after scaling comes back
/// as [`Image::Labels`], everything else as [`Image::Scalar`] (`f32`). World frame LPS mm.
pub fn read(path: &Path) -> Result<(Image, NiftiInfo)> {
    let _ = path;
    unimplemented!("nifti::read")
}

/// Writes a label volume (uint8 if all labels < 256, else uint16) with sform and qform
/// (code 1, scanner), converting LPS → RAS. `.nii.gz` is gzip-compressed. Atomic.
pub fn write_labels(path: &Path, vol: &Volume<u16>) -> Result<()> {
    let _ = (path, vol);
    unimplemented!("nifti::write_labels")
}

/// Writes a float32 volume, as [`write_labels`] does for labels.
pub fn write_scalar(path: &Path, vol: &Volume<f32>) -> Result<()> {
    let _ = (path, vol);
    unimplemented!("nifti::write_scalar")
}
