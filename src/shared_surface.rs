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
        let faces = faces_by_label(&self.face_labels, &[label]);
        let mut map = vec![u32::MAX; self.positions.len()];
        self.mesh_of_faces(label, &faces[0], &mut map)
    }

    /// [`SharedSurface::label_mesh`] of each of `labels`, in their order: one pass sorts
    /// the faces into the labels' lists ([`faces_by_label`]) and the meshes are built in
    /// parallel, each thread reusing one vertex map (a label at a time cost a scan of
    /// every face and a map the size of all vertices: 121 labels of a 3.4 M-face complex,
    /// 1 s a set).
    pub fn label_meshes_of(&self, labels: &[u16]) -> Vec<(Mesh, Vec<u32>)> {
        self.per_label(labels, |label, faces, map| {
            self.mesh_of_faces(label, faces, map)
        })
    }

    /// The second half of [`SharedSurface::label_meshes_of`] only: per label, the shared
    /// vertex of each of its mesh's vertices, without building the meshes.
    pub fn label_vertices_of(&self, labels: &[u16]) -> Vec<Vec<u32>> {
        self.per_label(labels, |label, faces, map| {
            self.number_faces(label, faces, map, |_, _| {})
        })
    }

    /// `build(label, its faces, vertex map)` for each of `labels`, in parallel, each thread
    /// reusing one map (all `u32::MAX` on entry; reset here from the faces after).
    fn per_label<R: Send>(
        &self,
        labels: &[u16],
        build: impl Fn(u16, &[u32], &mut [u32]) -> R + Sync,
    ) -> Vec<R> {
        let faces = faces_by_label(&self.face_labels, labels);
        let n = self.positions.len();
        labels
            .par_iter()
            .zip(&faces)
            .map_init(
                || vec![u32::MAX; n],
                |map, (&label, fs)| {
                    let out = build(label, fs, map);
                    for &f in fs.iter() {
                        for &v in &self.triangles[f as usize] {
                            map[v as usize] = u32::MAX;
                        }
                    }
                    out
                },
            )
            .collect()
    }

    /// Walks `faces` (ascending, each naming `label`) oriented outward from `label`,
    /// numbering the shared vertices in order of first use through `map` (all `u32::MAX`
    /// on entry, left with the used entries set); calls `each(triangle in the numbering,
    /// label on the other side)` per face and returns the numbered shared vertices.
    fn number_faces(
        &self,
        label: u16,
        faces: &[u32],
        map: &mut [u32],
        mut each: impl FnMut([u32; 3], u16),
    ) -> Vec<u32> {
        let mut back = Vec::new();
        for &f in faces {
            let (t, l) = (self.triangles[f as usize], self.face_labels[f as usize]);
            let (t, other) = if l[0] == label {
                (t, l[1])
            } else {
                ([t[0], t[2], t[1]], l[0])
            };
            let t = t.map(|v| {
                if map[v as usize] == u32::MAX {
                    map[v as usize] = back.len() as u32;
                    back.push(v);
                }
                map[v as usize]
            });
            each(t, other);
        }
        back
    }

    /// The mesh of `label` from the faces `faces` ([`SharedSurface::number_faces`]).
    fn mesh_of_faces(&self, label: u16, faces: &[u32], map: &mut [u32]) -> (Mesh, Vec<u32>) {
        let mut tris = Vec::with_capacity(faces.len());
        let mut neighbour = Vec::with_capacity(faces.len());
        let back = self.number_faces(label, faces, map, |t, other| {
            tris.push(t);
            neighbour.push(other as i32);
        });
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

/// The faces naming each of `labels` (ascending; a face naming a label on both sides once),
/// in one pass over the face labels; a repeated label gets its first occurrence's list.
pub(crate) fn faces_by_label(face_labels: &[[u16; 2]], labels: &[u16]) -> Vec<Vec<u32>> {
    let mut slot = vec![u32::MAX; 1 << 16];
    for (k, &l) in labels.iter().enumerate() {
        if slot[l as usize] == u32::MAX {
            slot[l as usize] = k as u32;
        }
    }
    let mut faces: Vec<Vec<u32>> = vec![Vec::new(); labels.len()];
    for (f, l) in face_labels.iter().enumerate() {
        for (c, &x) in l.iter().enumerate() {
            if c == 1 && l[0] == x {
                continue;
            }
            let k = slot[x as usize];
            if k != u32::MAX {
                faces[k as usize].push(f as u32);
            }
        }
    }
    for (k, &l) in labels.iter().enumerate() {
        let first = slot[l as usize] as usize;
        if first != k {
            faces[k] = faces[first].clone();
        }
    }
    faces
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

    /// The batched meshes are the one-label meshes (same faces, vertex order, map and
    /// cell data), for repeated and absent labels too, and the vertices-only lists are
    /// their maps.
    #[test]
    fn label_meshes_of_equals_label_mesh() {
        let s = two_tets();
        let wanted = [2, 1, 2, 7];
        let batch = s.label_meshes_of(&wanted);
        assert_eq!(batch.len(), wanted.len());
        for (&l, (m, back)) in wanted.iter().zip(&batch) {
            let (m1, back1) = s.label_mesh(l);
            assert_eq!(m.triangles, m1.triangles, "label {l}");
            assert_eq!(m.positions, m1.positions, "label {l}");
            assert_eq!(back, &back1, "label {l}");
            assert_eq!(m.cell_data, m1.cell_data, "label {l}");
        }
        let vertices = s.label_vertices_of(&wanted);
        for (b, v) in batch.iter().zip(&vertices) {
            assert_eq!(&b.1, v);
        }
        assert!(batch[3].0.triangles.is_empty());
        assert!(!batch[0].0.triangles.is_empty());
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
