//! [`SharedSurface`]: the surfaces of many labels as ONE set of vertices and faces, where
//! the interface between two touching labels is stored once and referenced by both.
//!
//! This is the data type of multi-label extraction (`extract::multilabel`); it knows no
//! algorithm. It is the idea of VTK's `BoundaryLabels` cell array (each face names the two
//! labels it separates), with the vertices deduplicated so that a later stage (smoothing,
//! decimation) moves a shared vertex once, for every label that holds it, and cannot open
//! gaps or overlaps between neighbours.
//!
//! # Contract
//! - `positions`: world LPS millimetres, `f32`, like [`Mesh`]. Every vertex is referenced by
//!   at least one face; a vertex on an interface is stored once for all its labels.
//! - `triangles[f]` with `face_labels[f] = [inside, outside]`: **canonical rule
//!   `inside > outside`** (so `0` = background is always `outside`), and the face is
//!   counter-clockwise seen from `outside`, i.e. its normal points out of label `inside`
//!   into label `outside`. Each interface face is stored exactly once.
//! - A label's surface ([`SharedSurface::label_mesh`]) is the set of faces naming it, with
//!   the faces where it is `outside` reversed; for the extractors in medsurf it is closed,
//!   2-manifold and outward-oriented (their tests check it).
//! - Indices are stable: stages that only move vertices (`positions`) keep every label's
//!   surface and every interface consistent by construction.

use crate::error::{Error, Result};
use crate::mesh::{Attribute, Mesh};
use glam::Vec3;
use rayon::prelude::*;

/// Surfaces of several labels sharing their common interfaces (see the module docs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SharedSurface {
    /// Vertex positions, world LPS mm.
    pub positions: Vec<Vec3>,
    /// Triangles as vertex indices; `triangles[f]` is counter-clockwise seen from
    /// `face_labels[f][1]`.
    pub triangles: Vec<[u32; 3]>,
    /// Per face `[inside, outside]` with `inside > outside` (0 = background): the normal
    /// points out of `inside` into `outside`.
    pub face_labels: Vec<[u16; 2]>,
}

impl SharedSurface {
    /// Builds a surface from its parts, checking the contract: equal lengths, vertex
    /// indices in range, `inside > outside` for every face.
    pub fn from_parts(
        positions: Vec<Vec3>,
        triangles: Vec<[u32; 3]>,
        face_labels: Vec<[u16; 2]>,
    ) -> Result<Self> {
        if triangles.len() != face_labels.len() {
            return Err(Error::Usage(format!(
                "shared surface: {} triangles but {} face_labels; expected equal lengths",
                triangles.len(),
                face_labels.len()
            )));
        }
        let nv = positions.len();
        if let Some(f) = triangles
            .iter()
            .position(|t| t.iter().any(|&v| v as usize >= nv))
        {
            return Err(Error::Usage(format!(
                "shared surface: triangle {f} = {:?} indexes past the {nv} vertices",
                triangles[f]
            )));
        }
        if let Some(f) = face_labels.iter().position(|l| l[0] <= l[1]) {
            return Err(Error::Usage(format!(
                "shared surface: face_labels[{f}] = {:?}; expected [inside, outside] with \
                 inside > outside",
                face_labels[f]
            )));
        }
        Ok(SharedSurface {
            positions,
            triangles,
            face_labels,
        })
    }

    /// Number of faces (each interface face counted once).
    pub fn num_faces(&self) -> usize {
        self.triangles.len()
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    /// The non-zero labels that own at least one face, sorted.
    pub fn labels(&self) -> Vec<u16> {
        let mut seen = vec![false; 65536];
        for l in &self.face_labels {
            seen[l[0] as usize] = true;
            seen[l[1] as usize] = true;
        }
        (1..65536usize)
            .filter(|&l| seen[l])
            .map(|l| l as u16)
            .collect()
    }

    /// The closed surface of `label`: every face naming it, oriented outward from the label
    /// (faces where it is `outside` are reversed), with compact vertices. Cell data: I32
    /// `label` (= `label`) and `neighbour_label` (the label on the other side, 0 =
    /// background). Also returns, per mesh vertex, its index in `self.positions`, so
    /// results computed on the mesh can be written back to the shared vertices.
    pub fn label_mesh(&self, label: u16) -> (Mesh, Vec<u32>) {
        let mut map = vec![u32::MAX; self.positions.len()];
        let mut back = Vec::new();
        let mut tris = Vec::new();
        let mut neighbour = Vec::new();
        for (t, l) in self.triangles.iter().zip(&self.face_labels) {
            let (t, other) = if l[0] == label {
                (*t, l[1])
            } else if l[1] == label {
                ([t[0], t[2], t[1]], l[0])
            } else {
                continue;
            };
            let t = t.map(|v| {
                if map[v as usize] == u32::MAX {
                    map[v as usize] = back.len() as u32;
                    back.push(v);
                }
                map[v as usize]
            });
            tris.push(t);
            neighbour.push(other as i32);
        }
        let mut mesh = Mesh {
            positions: back.iter().map(|&v| self.positions[v as usize]).collect(),
            triangles: tris,
            ..Default::default()
        };
        mesh.set_cell_data("label", Attribute::I32(vec![label as i32; neighbour.len()]));
        mesh.set_cell_data("neighbour_label", Attribute::I32(neighbour));
        (mesh, back)
    }

    /// Every face once, as stored (normal out of `label_inside` into `label_outside`), on
    /// the shared vertices; cell data I32 `label_inside` and `label_outside` (VTK's
    /// `BoundaryLabels` idea, with the orientation made explicit).
    pub fn interface_mesh(&self) -> Mesh {
        let mut mesh = Mesh {
            positions: self.positions.clone(),
            triangles: self.triangles.clone(),
            ..Default::default()
        };
        let col = |c: usize| Attribute::I32(self.face_labels.iter().map(|l| l[c] as i32).collect());
        mesh.set_cell_data("label_inside", col(0));
        mesh.set_cell_data("label_outside", col(1));
        mesh
    }

    /// Per vertex: true when it lies on an edge with more than two incident faces, i.e. on
    /// a line where three or more labels (background included) meet.
    pub fn junction_vertices(&self) -> Vec<bool> {
        let mut out = vec![false; self.positions.len()];
        for (a, b) in junction_edges(&self.triangles) {
            out[a as usize] = true;
            out[b as usize] = true;
        }
        out
    }

    /// Faces grouped by the unordered label pair they separate (the stored
    /// `[inside, outside]`, which is canonical), sorted by pair; face indices ascending.
    pub fn patches(&self) -> Vec<([u16; 2], Vec<u32>)> {
        let mut order: Vec<u32> = (0..self.face_labels.len() as u32).collect();
        order.par_sort_by_key(|&f| self.face_labels[f as usize]);
        let mut out: Vec<([u16; 2], Vec<u32>)> = Vec::new();
        for run in
            order.chunk_by(|&a, &b| self.face_labels[a as usize] == self.face_labels[b as usize])
        {
            out.push((self.face_labels[run[0] as usize], run.to_vec()));
        }
        out
    }
}

/// The edges of `tris` held by more than two faces (the junction lines, where three or
/// more labels meet), as `(min, max)` in increasing order: every edge's key sorted once
/// and counted by runs (a hash map of the ~5 M edges of the atlas-like complex took 4 %
/// of its default run's samples).
pub(crate) fn junction_edges(tris: &[[u32; 3]]) -> Vec<(u32, u32)> {
    let mut keys: Vec<u64> = tris
        .par_iter()
        .flat_map_iter(|t| {
            (0..3).map(move |e| {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                ((a.min(b) as u64) << 32) | a.max(b) as u64
            })
        })
        .collect();
    keys.par_sort_unstable();
    keys.chunk_by(|a, b| a == b)
        .filter(|run| run.len() > 2)
        .map(|run| ((run[0] >> 32) as u32, run[0] as u32))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two unit tetrahedra-like shells glued on a shared triangle: labels 2 and 1 share
    /// the face (0,1,2); both are closed.
    fn two_tets() -> SharedSurface {
        let positions = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.0, 0.0, -1.0),
        ];
        // Label 2 above z = 0 (apex 3), label 1 below (apex 4). The shared face points
        // out of 2 (down, -z) into 1: CCW seen from below.
        let triangles = vec![
            [0, 2, 1], // shared: normal -z, out of 2 into 1
            [0, 1, 3],
            [1, 2, 3],
            [2, 0, 3],
            [1, 0, 4],
            [2, 1, 4],
            [0, 2, 4],
        ];
        SharedSurface {
            positions,
            triangles,
            face_labels: vec![[2, 1], [2, 0], [2, 0], [2, 0], [1, 0], [1, 0], [1, 0]],
        }
    }

    #[test]
    fn label_meshes_are_closed_and_share_the_interface() {
        let s = two_tets();
        assert_eq!(s.labels(), vec![1, 2]);
        for l in [1, 2] {
            let (m, back) = s.label_mesh(l);
            let t = crate::metrics::topology(&m);
            assert!(t.closed() && t.manifold(), "{l}: {t:?}");
            assert!(
                crate::metrics::enclosed_volume(&m) > 0.0,
                "label {l} inward"
            );
            assert_eq!(back.len(), 4);
        }
        let j = s.junction_vertices();
        assert_eq!(j, vec![true, true, true, false, false]);
        let p = s.patches();
        assert_eq!(p.len(), 3);
        assert_eq!(p[2], ([2, 1], vec![0]));
        let im = s.interface_mesh();
        assert_eq!(im.num_faces(), 7);
    }

    #[test]
    fn from_parts_rejects_bad_labels() {
        let s = two_tets();
        let mut fl = s.face_labels.clone();
        fl[3] = [0, 2];
        let e = SharedSurface::from_parts(s.positions.clone(), s.triangles.clone(), fl)
            .unwrap_err()
            .to_string();
        assert!(e.contains("face_labels[3]"), "{e}");
        assert!(SharedSurface::from_parts(s.positions, s.triangles, s.face_labels).is_ok());
    }
}
