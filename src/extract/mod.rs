//! Surface extractors. Each works in index space and maps its vertices to world (LPS mm)
//! through the grid; triangles are wound so normals point outward in world even when the
//! grid is left-handed. Samples outside the volume count as outside (the volume is padded
//! virtually), so every output surface is closed.

pub mod cuberille;
pub mod marching_cubes;
