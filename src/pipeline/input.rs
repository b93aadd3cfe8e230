//! Input loading: a NIfTI file, DICOM (a folder of slices, an enhanced multi-frame file
//! or a SEG), or `phantom:NAME` voxelised on the fly. The loader is picked from the path
//! (`.nii` / `.nii.gz` by name, DICOM by the Part 10 magic, see
//! [`crate::io::is_dicom_file`]); the result keeps where it came from for the report.

use crate::error::{Error, Result};
use crate::io::{self, Image};
use crate::phantom::{self, Phantom};
use std::path::Path;

/// A loaded input: the image plus where it came from.
#[derive(Debug, Clone)]
pub struct Input {
    /// The image.
    pub image: Image,
    /// The input string as given (path or `phantom:NAME`).
    pub source: String,
    /// The phantom, when the input is one (for truth measurements).
    pub phantom: Option<Phantom>,
    /// Loader details (header fields) for reports and `info`.
    pub details: serde_json::Value,
    /// One mask per segment when a DICOM SEG's segments overlap (then `image` is their
    /// lossy union and [`super::extract_all`] extracts each mask on its own).
    pub masks: Option<Vec<io::dicom::SegMask>>,
}

/// Loads `INPUT`: a `.nii`/`.nii.gz` path, or `phantom:NAME` (a built-in phantom or a
/// phantom `.toml` path), voxelised on the fly.
///
/// `series_uid` picks one series when a DICOM folder holds several.
pub fn load_input(source: &str, series_uid: Option<&str>) -> Result<Input> {
    let dopts = io::dicom::DicomReadOptions {
        series_uid: series_uid.map(str::to_string),
        ..Default::default()
    };
    load_input_with(source, &dopts)
}

/// [`load_input`] with every DICOM reading option (series, tilt, spacing tolerance).
pub fn load_input_with(source: &str, dopts: &io::dicom::DicomReadOptions) -> Result<Input> {
    if let Some(name) = source.strip_prefix("phantom:") {
        return load_phantom(source, name);
    }
    let path = Path::new(source);
    let is_nifti = io::is_nifti_name(path);
    if path.is_dir() || (!is_nifti && io::is_dicom_file(path)) {
        return load_dicom(source, path, dopts);
    }
    if !is_nifti {
        if !path.exists() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        return Err(Error::Usage(format!(
            "{source}: unsupported input; expected a .nii/.nii.gz file, a DICOM file (SEG) or a folder of \
             DICOM slices, or phantom:NAME"
        )));
    }
    load_nifti(source, path)
}

/// `phantom:NAME`: the phantom voxelised on its grid.
fn load_phantom(source: &str, name: &str) -> Result<Input> {
    let ph = phantom::load(name)?;
    let labels = ph.voxelise();
    let details = serde_json::json!({
        "kind": "phantom",
        "name": ph.name,
        "description": ph.description,
    });
    Ok(Input {
        image: Image::Labels(labels),
        source: source.to_string(),
        phantom: Some(ph),
        details,
        masks: None,
    })
}

/// A DICOM folder or file (series, enhanced multi-frame, SEG).
fn load_dicom(source: &str, path: &Path, dopts: &io::dicom::DicomReadOptions) -> Result<Input> {
    let d = io::dicom::read_input(path, dopts)?;
    let (image, info) = (d.image, d.info);
    let mut details = serde_json::to_value(&info).unwrap_or_default();
    if let Some(o) = details.as_object_mut() {
        o.insert("format".into(), "dicom".into());
    }
    Ok(Input {
        image,
        source: source.to_string(),
        phantom: None,
        details,
        masks: d.masks,
    })
}

/// A `.nii` / `.nii.gz` file.
fn load_nifti(source: &str, path: &Path) -> Result<Input> {
    let (image, info) = io::nifti::read(path)?;
    let mut details = serde_json::to_value(&info).unwrap_or_default();
    if let Some(o) = details.as_object_mut() {
        o.insert("kind".into(), "nifti".into());
    }
    Ok(Input {
        image,
        source: source.to_string(),
        phantom: None,
        details,
        masks: None,
    })
}
