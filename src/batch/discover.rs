//! Case discovery in a folder: each `.nii` / `.nii.gz` file, each folder holding DICOM
//! slices (one case per folder), and each DICOM SEG file is a case.
//!
//! The walk is recursive and sorted by path, so the case order (and hence `--shard`)
//! is the same on every machine. Other files are listed as ignored. DICOM files are
//! recognised by the Part 10 magic (`DICM` at byte 128) and told apart by their
//! Modality (`SEG`) read from the header only.

use super::case::{dedupe_ids, sanitize_id, Case};
use crate::error::{Error, Result};
use crate::io::{is_dicom_file, is_nifti_name};
use std::path::{Path, PathBuf};

/// What a folder walk found.
#[derive(Debug, Clone, Default)]
pub struct Discovered {
    /// Cases in path order.
    pub cases: Vec<Case>,
    /// Files that are none of the above (kept for the summary).
    pub ignored: Vec<PathBuf>,
}

fn is_seg(path: &Path) -> bool {
    use dicom_dictionary_std::tags;
    crate::io::dicom::open_header(path)
        .ok()
        .and_then(|o| {
            o.element(tags::MODALITY)
                .ok()
                .and_then(|e| e.to_str().ok().map(|s| s.trim().to_string()))
        })
        .is_some_and(|m| m == "SEG")
}

/// Walks `set` (skipping `skip`, e.g. the output folder when it lies inside the set).
pub fn discover(set: &Path, skip: Option<&Path>) -> Result<Discovered> {
    let mut d = Discovered::default();
    let skip = skip.and_then(|s| s.canonicalize().ok());
    walk(set, set, skip.as_deref(), &mut d)?;
    dedupe_ids(&mut d.cases);
    Ok(d)
}

fn rel_id(root: &Path, p: &Path) -> String {
    let rel = p.strip_prefix(root).unwrap_or(p);
    let s = rel.to_string_lossy().replace(['/', '\\'], "_");
    if s.is_empty() {
        root.file_name()
            .map(|n| sanitize_id(&n.to_string_lossy()))
            .unwrap_or_else(|| "case".into())
    } else {
        sanitize_id(&s)
    }
}

fn walk(root: &Path, dir: &Path, skip: Option<&Path>, d: &mut Discovered) -> Result<()> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    let mut slices = false;
    for p in entries {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name.starts_with('.') {
            continue;
        }
        if p.is_dir() {
            if skip.is_some_and(|s| p.canonicalize().ok().as_deref() == Some(s)) {
                continue;
            }
            walk(root, &p, skip, d)?;
        } else if is_nifti_name(&p) {
            let stem = name
                .strip_suffix(".gz")
                .or_else(|| name.strip_suffix(".GZ"))
                .unwrap_or(&name);
            let stem = &stem[..stem.len() - 4];
            let rel_dir = rel_id(root, dir);
            let id = if dir == root {
                sanitize_id(stem)
            } else {
                format!("{rel_dir}_{}", sanitize_id(stem))
            };
            d.cases.push(Case::new(id, p.display().to_string()));
        } else if is_dicom_file(&p) {
            if is_seg(&p) {
                let id = rel_id(root, &p.with_extension(""));
                d.cases.push(Case::new(id, p.display().to_string()));
            } else {
                slices = true;
            }
        } else {
            d.ignored.push(p);
        }
    }
    if slices {
        d.cases
            .push(Case::new(rel_id(root, dir), dir.display().to_string()));
    }
    Ok(())
}
