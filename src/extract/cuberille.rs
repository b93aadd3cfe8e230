//! Cuberille (exposed voxel faces). STUB — to be implemented.
use crate::mesh::Mesh;
use crate::volume::Volume;

/// Options of [`cuberille`].
#[derive(Debug, Clone, Default)]
pub struct CuberilleOptions {}

/// The exposed faces of the voxels where `mask != 0`, closed and 2-manifold.
pub fn cuberille(mask: &Volume<u8>, opts: &CuberilleOptions) -> Mesh {
    let _ = (mask, opts);
    unimplemented!("cuberille")
}
