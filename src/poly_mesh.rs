//! A polygon mesh (quads, triangles, any n-gon) in world millimetres (LPS), for the
//! quad-dominant remesher. Faces are CCW seen from outside; connectivity is flat with end
//! offsets, as in VTK's `Polys` (`faces_of(f)` = `connectivity[offsets[f-1]..offsets[f]]`).

use crate::mesh::Attribute;
use glam::Vec3;

/// A polygon mesh; see the module docs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolyMesh {
    /// Vertex positions, world mm.
    pub positions: Vec<Vec3>,
    /// Vertex indices of all faces, concatenated.
    pub connectivity: Vec<u32>,
    /// End offset of each face in `connectivity`.
    pub offsets: Vec<u32>,
    /// Per-face attributes.
    pub cell_data: Vec<(String, Attribute)>,
}

impl PolyMesh {
    /// Number of faces.
    pub fn num_faces(&self) -> usize {
        self.offsets.len()
    }

    /// The vertex indices of face `f`.
    pub fn face(&self, f: usize) -> &[u32] {
        let start = if f == 0 {
            0
        } else {
            self.offsets[f - 1] as usize
        };
        &self.connectivity[start..self.offsets[f] as usize]
    }

    /// Appends a face.
    pub fn push_face(&mut self, vertices: &[u32]) {
        self.connectivity.extend_from_slice(vertices);
        self.offsets.push(self.connectivity.len() as u32);
    }

    /// Interior angles (degrees) of face `f`, one per corner.
    pub fn corner_angles(&self, f: usize) -> Vec<f64> {
        let v = self.face(f);
        let n = v.len();
        (0..n)
            .map(|i| {
                let p = self.positions[v[i] as usize].as_dvec3();
                let a = self.positions[v[(i + n - 1) % n] as usize].as_dvec3() - p;
                let b = self.positions[v[(i + 1) % n] as usize].as_dvec3() - p;
                a.angle_between(b).to_degrees()
            })
            .collect()
    }
}
