//! Core mesh types: [`Mesh`] (an indexed triangle mesh in world mm with named attributes)
//! and [`Surface`] (a mesh plus what it came from).
//!
//! Contract:
//! - `positions` are world coordinates, LPS millimetres, `f32` (accumulations over them —
//!   volume, area, quadrics — are done in `f64` by the code that needs them).
//! - Triangles are counter-clockwise seen from outside: normals point out of the structure.
//! - Adjacency is not stored; [`EdgeMap`] builds it on demand.

use crate::union_find::UnionFind;
use glam::{DVec3, Vec3};
use std::collections::HashMap;

/// Named per-vertex or per-face attribute data.
#[derive(Debug, Clone, PartialEq)]
pub enum Attribute {
    /// One `f32` per element.
    F32(Vec<f32>),
    /// One `i32` per element (labels, ids).
    I32(Vec<i32>),
    /// Three `f32` per element (vectors).
    Vec3(Vec<[f32; 3]>),
}

impl Attribute {
    /// Number of elements (not scalars).
    pub fn len(&self) -> usize {
        match self {
            Attribute::F32(v) => v.len(),
            Attribute::I32(v) => v.len(),
            Attribute::Vec3(v) => v.len(),
        }
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The values when the attribute is [`Attribute::I32`].
    pub fn as_i32(&self) -> Option<&[i32]> {
        match self {
            Attribute::I32(v) => Some(v),
            _ => None,
        }
    }

    /// The values when the attribute is [`Attribute::F32`].
    pub fn as_f32(&self) -> Option<&[f32]> {
        match self {
            Attribute::F32(v) => Some(v),
            _ => None,
        }
    }

    /// The elements at `idx`, in that order.
    pub fn pick(&self, idx: &[usize]) -> Attribute {
        match self {
            Attribute::F32(v) => Attribute::F32(idx.iter().map(|&i| v[i]).collect()),
            Attribute::I32(v) => Attribute::I32(idx.iter().map(|&i| v[i]).collect()),
            Attribute::Vec3(v) => Attribute::Vec3(idx.iter().map(|&i| v[i]).collect()),
        }
    }
}

/// Named per-vertex or per-face arrays of a [`Mesh`].
pub type Attributes = Vec<(String, Attribute)>;

/// An indexed triangle mesh in world millimetres (LPS).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, world LPS mm.
    pub positions: Vec<Vec3>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Named per-vertex arrays (each `positions.len()` long).
    pub point_data: Vec<(String, Attribute)>,
    /// Named per-face arrays (each `triangles.len()` long).
    pub cell_data: Vec<(String, Attribute)>,
}

impl Mesh {
    /// The point arrays at the vertices `old_v` and the cell arrays at the faces `old_f`
    /// (in those orders; arrays of another length than the mesh's are dropped): the
    /// attributes of a mesh made of a subset of this one's vertices and faces.
    pub fn attributes_at(&self, old_v: &[usize], old_f: &[usize]) -> (Attributes, Attributes) {
        let at = |data: &Attributes, n: usize, idx: &[usize]| {
            data.iter()
                .filter(|(_, a)| a.len() == n)
                .map(|(name, a)| (name.clone(), a.pick(idx)))
                .collect()
        };
        (
            at(&self.point_data, self.num_vertices(), old_v),
            at(&self.cell_data, self.num_faces(), old_f),
        )
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn num_faces(&self) -> usize {
        self.triangles.len()
    }

    /// The three corners of triangle `f` in f64.
    pub fn tri(&self, f: usize) -> [DVec3; 3] {
        let t = self.triangles[f];
        [
            self.positions[t[0] as usize].as_dvec3(),
            self.positions[t[1] as usize].as_dvec3(),
            self.positions[t[2] as usize].as_dvec3(),
        ]
    }

    /// Appends `other` (indices shifted), dropping attributes not present in both. An
    /// empty mesh (no vertex, no face) takes `other`'s attributes.
    pub fn append(&mut self, other: &Mesh) {
        if self.positions.is_empty() && self.triangles.is_empty() {
            *self = other.clone();
            return;
        }
        let off = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + off, t[1] + off, t[2] + off]),
        );
        merge_attrs(&mut self.point_data, &other.point_data);
        merge_attrs(&mut self.cell_data, &other.cell_data);
    }

    /// Adds (or replaces) a per-face attribute. Panics if the length is wrong.
    pub fn set_cell_data(&mut self, name: &str, a: Attribute) {
        assert_eq!(
            a.len(),
            self.triangles.len(),
            "cell attribute {name} has wrong length"
        );
        self.cell_data.retain(|(n, _)| n != name);
        self.cell_data.push((name.to_string(), a));
    }

    /// Adds (or replaces) a per-vertex attribute. Panics if the length is wrong.
    pub fn set_point_data(&mut self, name: &str, a: Attribute) {
        assert_eq!(
            a.len(),
            self.positions.len(),
            "point attribute {name} has wrong length"
        );
        self.point_data.retain(|(n, _)| n != name);
        self.point_data.push((name.to_string(), a));
    }

    /// Checks that every triangle index names a vertex and every attribute has one value
    /// per vertex (point data) or per face (cell data): the mesh a writer can write and a
    /// reader would accept. The error says what is inconsistent.
    pub fn check(&self) -> Result<(), String> {
        let nv = self.positions.len();
        if let Some((f, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&v| v as usize >= nv))
        {
            return Err(format!(
                "triangle {f} {t:?} references a vertex beyond the mesh's {nv} vertices"
            ));
        }
        for (kind, attrs, n) in [
            ("point", &self.point_data, nv),
            ("cell", &self.cell_data, self.triangles.len()),
        ] {
            for (name, a) in attrs {
                if a.len() != n {
                    return Err(format!(
                        "{kind} attribute `{name}` has {} values, expected {n}",
                        a.len()
                    ));
                }
            }
        }
        Ok(())
    }

    /// The per-vertex attribute named `name`.
    pub fn point_attribute(&self, name: &str) -> Option<&Attribute> {
        attribute(&self.point_data, name)
    }

    /// The per-face attribute named `name`.
    pub fn cell_attribute(&self, name: &str) -> Option<&Attribute> {
        attribute(&self.cell_data, name)
    }

    /// Component id per face (0-based, ordered by first face): faces sharing a vertex
    /// index (hence also those sharing an edge) are in the same component. Vertices that
    /// coincide in space under different indices do not join faces.
    pub fn face_components(&self) -> Vec<u32> {
        let nv = self.positions.len();
        let mut sets = UnionFind::new(nv);
        for t in &self.triangles {
            sets.union_min(t[0] as usize, t[1] as usize);
            sets.union_min(t[0] as usize, t[2] as usize);
        }
        let mut comp_of_root = vec![u32::MAX; nv];
        let mut next = 0u32;
        self.triangles
            .iter()
            .map(|t| {
                let r = sets.find(t[0] as usize);
                if comp_of_root[r] == u32::MAX {
                    comp_of_root[r] = next;
                    next += 1;
                }
                comp_of_root[r]
            })
            .collect()
    }

    /// The connected components ([`Mesh::face_components`]) as meshes of their own, in
    /// component order, each with its vertices in order of first use by its faces; point
    /// and cell data are dropped.
    pub fn split_components(&self) -> Vec<Mesh> {
        let comp = self.face_components();
        let n = comp.iter().map(|&c| c as usize + 1).max().unwrap_or(0);
        let mut out: Vec<(Mesh, HashMap<u32, u32>)> = vec![Default::default(); n];
        for (t, &c) in self.triangles.iter().zip(&comp) {
            let (m, map) = &mut out[c as usize];
            let f = t.map(|v| {
                *map.entry(v).or_insert_with(|| {
                    m.positions.push(self.positions[v as usize]);
                    (m.positions.len() - 1) as u32
                })
            });
            m.triangles.push(f);
        }
        out.into_iter().map(|(m, _)| m).collect()
    }

    /// Removes vertices no triangle uses (attributes follow).
    pub fn remove_unused_vertices(&mut self) {
        let mut map = vec![u32::MAX; self.positions.len()];
        let mut next = 0u32;
        for t in &mut self.triangles {
            for v in t.iter_mut() {
                if map[*v as usize] == u32::MAX {
                    map[*v as usize] = next;
                    next += 1;
                }
                *v = map[*v as usize];
            }
        }
        if next as usize == self.positions.len()
            && map.iter().enumerate().all(|(i, &m)| m == i as u32)
        {
            return;
        }
        let mut pos = vec![Vec3::ZERO; next as usize];
        for (old, &m) in map.iter().enumerate() {
            if m != u32::MAX {
                pos[m as usize] = self.positions[old];
            }
        }
        self.positions = pos;
        for (_, a) in &mut self.point_data {
            *a = remap_attr(a, &map, next as usize);
        }
    }
}

/// The attribute named `name` in `data` (a mesh's point or cell data): the one lookup by
/// name, for every mesh type.
pub fn attribute<'a>(data: &'a [(String, Attribute)], name: &str) -> Option<&'a Attribute> {
    data.iter().find(|(n, _)| n == name).map(|(_, a)| a)
}

fn remap_attr(a: &Attribute, map: &[u32], n: usize) -> Attribute {
    fn go<T: Copy + Default>(v: &[T], map: &[u32], n: usize) -> Vec<T> {
        let mut out = vec![T::default(); n];
        for (old, &m) in map.iter().enumerate() {
            if m != u32::MAX {
                out[m as usize] = v[old];
            }
        }
        out
    }
    match a {
        Attribute::F32(v) => Attribute::F32(go(v, map, n)),
        Attribute::I32(v) => Attribute::I32(go(v, map, n)),
        Attribute::Vec3(v) => Attribute::Vec3(go(v, map, n)),
    }
}

fn merge_attrs(dst: &mut Vec<(String, Attribute)>, src: &[(String, Attribute)]) {
    dst.retain_mut(|(name, a)| {
        match (a, src.iter().find(|(n, _)| n == name).map(|(_, b)| b)) {
            (Attribute::F32(x), Some(Attribute::F32(y))) => x.extend_from_slice(y),
            (Attribute::I32(x), Some(Attribute::I32(y))) => x.extend_from_slice(y),
            (Attribute::Vec3(x), Some(Attribute::Vec3(y))) => x.extend_from_slice(y),
            _ => return false,
        }
        true
    });
}

/// Undirected edge → incident faces, built on demand.
#[derive(Debug, Clone)]
pub struct EdgeMap {
    /// For each undirected edge `(min, max)`: the faces using it and, per face, whether the
    /// face traverses it as `min → max`.
    pub edges: HashMap<(u32, u32), Vec<(u32, bool)>>,
}

impl EdgeMap {
    /// Builds the map from a mesh's triangles.
    pub fn new(mesh: &Mesh) -> Self {
        let mut edges: HashMap<(u32, u32), Vec<(u32, bool)>> =
            HashMap::with_capacity(mesh.triangles.len() * 3 / 2 + 1);
        for (f, t) in mesh.triangles.iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                let key = (a.min(b), a.max(b));
                edges.entry(key).or_default().push((f as u32, a < b));
            }
        }
        EdgeMap { edges }
    }
}

/// A mesh plus what it came from, as the constraint layer needs it.
#[derive(Debug, Clone)]
pub struct Surface {
    /// The mesh (world LPS mm).
    pub mesh: Mesh,
    /// The label value it was extracted from (1 for a binary mask).
    pub label: u16,
    /// The label's name.
    pub name: String,
    /// Unit slice normal of the source grid, world frame.
    pub slice_normal: DVec3,
    /// Slice spacing of the source grid along the normal, mm.
    pub slice_spacing: f64,
    /// Number of voxels of the label in the source (after component filtering).
    pub voxel_count: usize,
    /// Voxel volume of the source grid, mm³.
    pub voxel_volume: f64,
}
