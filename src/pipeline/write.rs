//! The write stage: the format from the output's extension, all labels in one mesh with a
//! `label` cell array (`.vtp`, `.vtk`, `.stl`) or one block per label (`.vtm`, plus the
//! shared interfaces when asked), through the writers of [`crate::io`] (every file to a
//! temporary name, then renamed).

use super::extract::ExtractedSurface;
use super::options::RunOptions;
use crate::error::{Error, Result};
use crate::io::{self, vtk::VtkWriteOptions};
use crate::mesh::{Attribute, Mesh};
use crate::shared_surface::SharedSurface;
use std::path::Path;

/// Output format, from the file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// XML PolyData.
    Vtp,
    /// Legacy VTK 4.2 binary.
    Vtk,
    /// Binary STL.
    Stl,
    /// Multiblock: one `.vtp` per label.
    Vtm,
}

impl Format {
    /// Chooses the format from the output path's extension.
    pub fn from_path(p: &Path) -> Result<Format> {
        let ext = p
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "vtp" => Ok(Format::Vtp),
            "vtk" => Ok(Format::Vtk),
            "stl" => Ok(Format::Stl),
            "vtm" => Ok(Format::Vtm),
            _ => Err(Error::Usage(format!(
                "{}: unknown output format; expected .vtp, .vtk, .stl or .vtm",
                p.display()
            ))),
        }
    }
}

/// Checks, before anything runs, that `path` names a format and that the options can be
/// written to it (`--interfaces` needs a `.vtm`).
pub fn check_output(path: &Path, opts: &RunOptions) -> Result<Format> {
    let fmt = Format::from_path(path)?;
    if opts.interfaces && fmt != Format::Vtm {
        return Err(Error::Usage(format!(
            "{}: --interfaces writes the interface mesh as a block of a .vtm output; \
             give an output ending in .vtm",
            path.display()
        )));
    }
    Ok(fmt)
}

/// Writes the surfaces: `.vtm` one block per label (plus a block `interfaces` with the
/// shared interface mesh when `opts.interfaces` and the labels were extracted together);
/// otherwise all labels in one mesh with a `label` cell array. Returns the file written
/// for each surface.
pub fn write_surfaces(
    path: &Path,
    surfaces: &[ExtractedSurface],
    shared: Option<&SharedSurface>,
    opts: &RunOptions,
) -> Result<Vec<String>> {
    let fmt = check_output(path, opts)?;
    io::create_parent_dir(path)?;
    let vopts = VtkWriteOptions {
        space: opts.space,
        compress: opts.compress,
    };
    let labelled = |label: u16, m: &Mesh| {
        let mut m = m.clone();
        m.set_cell_data("label", Attribute::I32(vec![label as i32; m.num_faces()]));
        m
    };
    match fmt {
        Format::Vtm => {
            let mut blocks: Vec<(String, Mesh)> = surfaces
                .iter()
                .map(|s| (s.name.clone(), labelled(s.label, &s.mesh)))
                .collect();
            if let (true, Some(sh)) = (opts.interfaces, shared) {
                blocks.push(("interfaces".to_string(), sh.interface_mesh()));
            }
            io::vtk::write_vtm(path, &blocks, &vopts)?;
            let names: Vec<&str> = surfaces.iter().map(|s| s.name.as_str()).collect();
            let dir = path.parent().unwrap_or(Path::new(""));
            Ok(io::vtk::vtm_block_files(path, &names)
                .iter()
                .map(|f| dir.join(f).display().to_string())
                .collect())
        }
        _ => {
            let mut all = Mesh::default();
            for s in surfaces {
                all.append(&labelled(s.label, &s.mesh));
            }
            match fmt {
                Format::Vtp => io::vtk::write_vtp(path, &all, &vopts)?,
                Format::Vtk => io::vtk::write_legacy(path, &all, &vopts)?,
                Format::Stl => io::stl::write_stl(path, &all, opts.space)?,
                Format::Vtm => unreachable!(),
            }
            Ok(vec![path.display().to_string(); surfaces.len()])
        }
    }
}
