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

    /// Appends `other` (its vertex ids shifted). `I32` cell arrays are joined by name; a
    /// face without a value for an array (the array is missing on its side) gets 0.
    pub fn append(&mut self, other: &PolyMesh) {
        let base = self.positions.len() as u32;
        let before = self.num_faces();
        self.positions.extend_from_slice(&other.positions);
        for f in 0..other.num_faces() {
            let v: Vec<u32> = other.face(f).iter().map(|&i| i + base).collect();
            self.push_face(&v);
        }
        for (name, a) in &other.cell_data {
            let Attribute::I32(x) = a else { continue };
            match self.cell_data.iter_mut().find(|(n, _)| n == name) {
                Some((_, Attribute::I32(y))) => y.extend_from_slice(x),
                _ => {
                    let mut y = vec![0; before];
                    y.extend_from_slice(x);
                    self.cell_data.push((name.clone(), Attribute::I32(y)));
                }
            }
        }
        let n = self.num_faces();
        for (_, a) in &mut self.cell_data {
            if let Attribute::I32(y) = a {
                y.resize(n, 0);
            }
        }
    }

    /// The per-face attribute named `name`.
    pub fn cell_attribute(&self, name: &str) -> Option<&Attribute> {
        crate::mesh::attribute(&self.cell_data, name)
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
