//! Synthetic phantoms with analytic truth. STUB (API placeholder) — to be implemented.
use crate::error::Result;
use crate::volume::{Grid, LabelMap, Volume};
use glam::DVec3;

/// A phantom.
#[derive(Debug, Clone)]
pub struct Phantom {
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// Grid.
    pub grid: Grid,
}

impl Phantom {
    /// Labels.
    pub fn labels(&self) -> Vec<u16> {
        unimplemented!()
    }
    /// Label name.
    pub fn label_name(&self, _l: u16) -> String {
        unimplemented!()
    }
    /// Exact volume.
    pub fn exact_volume(&self, _l: u16) -> f64 {
        unimplemented!()
    }
    /// SDF.
    pub fn sdf(&self, _l: u16, _p: DVec3) -> f64 {
        unimplemented!()
    }
    /// Surface samples.
    pub fn surface_samples(&self, _l: u16, _s: f64) -> Vec<DVec3> {
        unimplemented!()
    }
    /// Voxelise.
    pub fn voxelise(&self) -> LabelMap {
        unimplemented!()
    }
    /// Intensity.
    pub fn intensity(&self, _l: u16) -> Volume<f32> {
        unimplemented!()
    }
}

/// List.
pub fn list() -> Vec<(String, String)> {
    unimplemented!()
}

/// Load.
pub fn load(_name: &str) -> Result<Phantom> {
    unimplemented!()
}
