//! Binary STL writer. STUB — to be implemented.
use crate::error::Result;
use crate::io::Space;
use crate::mesh::Mesh;
use std::path::Path;

/// Writes binary STL with outward facet normals, header recording `SPACE=LPS|RAS`. Atomic.
pub fn write_stl(path: &Path, mesh: &Mesh, space: Space) -> Result<()> {
    let _ = (path, mesh, space);
    unimplemented!("write_stl")
}
