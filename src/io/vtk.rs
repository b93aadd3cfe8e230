//! VTK writers (XML PolyData `.vtp`, legacy `.vtk` 4.2 binary, `.vtm` multiblock) and a
//! reader for `.vtp` / `.vtk` / `.stl` used by `medsurf compare`. STUB — to be implemented.
use crate::error::Result;
use crate::io::Space;
use crate::mesh::Mesh;
use std::path::Path;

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

/// Writes XML PolyData (binary appended, optional zlib). Atomic.
pub fn write_vtp(path: &Path, mesh: &Mesh, opts: &VtkWriteOptions) -> Result<()> {
    let _ = (path, mesh, opts);
    unimplemented!("write_vtp")
}

/// Writes legacy VTK 4.2 BINARY (big-endian) POLYDATA. Atomic.
pub fn write_legacy(path: &Path, mesh: &Mesh, opts: &VtkWriteOptions) -> Result<()> {
    let _ = (path, mesh, opts);
    unimplemented!("write_legacy")
}

/// Writes a `.vtm` multiblock: one `.vtp` per block in folder `<stem>/` beside it, each
/// block named. Atomic per file; the `.vtm` is written last.
pub fn write_vtm(path: &Path, blocks: &[(String, Mesh)], opts: &VtkWriteOptions) -> Result<()> {
    let _ = (path, blocks, opts);
    unimplemented!("write_vtm")
}

/// Reads a triangle mesh from `.vtp`, `.vtk` or `.stl` (by extension), returning it in the
/// LPS frame when the file records `SPACE=RAS`.
pub fn read_mesh(path: &Path) -> Result<Mesh> {
    let _ = path;
    unimplemented!("read_mesh")
}

/// STUB: file name of block `index` named `name` inside the `.vtm` folder.
pub fn block_file_name(index: usize, name: &str) -> String {
    format!("{index}_{name}.vtp")
}
