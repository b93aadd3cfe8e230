//! Marching cubes. STUB — to be implemented.
use crate::mesh::Mesh;
use crate::volume::Volume;

/// A sample type marching cubes can read.
pub trait Sample: Copy + Send + Sync {
    /// The sample as f32.
    fn to_f32(self) -> f32;
}
impl Sample for u8 {
    fn to_f32(self) -> f32 {
        self as f32
    }
}
impl Sample for u16 {
    fn to_f32(self) -> f32 {
        self as f32
    }
}
impl Sample for f32 {
    fn to_f32(self) -> f32 {
        self
    }
}

/// Options of [`marching_cubes`].
#[derive(Debug, Clone)]
pub struct McOptions {
    /// Isovalue; samples `>= iso` are inside. Default 0.5 (a binary mask).
    pub iso: f32,
}

impl Default for McOptions {
    fn default() -> Self {
        McOptions { iso: 0.5 }
    }
}

/// The iso-surface `{f = iso}`, closed and 2-manifold for any input.
pub fn marching_cubes<T: Sample>(vol: &Volume<T>, opts: &McOptions) -> Mesh {
    let _ = (vol, opts);
    unimplemented!("marching_cubes")
}
