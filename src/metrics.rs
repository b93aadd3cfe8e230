//! Measurements on meshes. STUB — to be implemented.
use crate::mesh::Mesh;
use glam::DVec3;

/// Enclosed volume by signed tetrahedra (f64), mm³.
pub fn enclosed_volume(mesh: &Mesh) -> f64 {
    let mut v = 0.0;
    for f in 0..mesh.num_faces() {
        let [a, b, c] = mesh.tri(f);
        v += a.dot(b.cross(c));
    }
    v / 6.0
}

/// Surface area, mm².
pub fn area(mesh: &Mesh) -> f64 {
    (0..mesh.num_faces())
        .map(|f| {
            let [a, b, c] = mesh.tri(f);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum()
}

/// Topology summary.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Topology {
    /// Vertices referenced by faces.
    pub vertices: usize,
    /// Faces.
    pub faces: usize,
    /// Undirected edges.
    pub edges: usize,
    /// Edges with exactly one face.
    pub boundary_edges: usize,
    /// Edges with three or more faces.
    pub nonmanifold_edges: usize,
    /// Vertices whose incident faces do not form a single fan.
    pub nonmanifold_vertices: usize,
    /// Interior edges traversed in the same direction by both faces (inconsistent winding).
    pub inconsistent_edges: usize,
    /// Euler characteristic V − E + F.
    pub euler: i64,
    /// Connected components (by shared edges).
    pub components: usize,
}

impl Topology {
    /// Closed: no boundary edge.
    pub fn closed(&self) -> bool {
        self.boundary_edges == 0
    }
    /// 2-manifold: no non-manifold edge or vertex, consistently oriented.
    pub fn manifold(&self) -> bool {
        self.nonmanifold_edges == 0 && self.nonmanifold_vertices == 0 && self.inconsistent_edges == 0
    }
}

/// Computes the topology summary.
pub fn topology(mesh: &Mesh) -> Topology {
    let _ = mesh;
    unimplemented!("topology")
}

/// Distance statistics (mm).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DistanceStats {
    /// Mean.
    pub mean: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Maximum.
    pub max: f64,
    /// Number of sample points.
    pub samples: usize,
}

/// One-sided distance from points sampled on `a` (vertices and inside faces) to the
/// surface `b` (exact point-to-triangle).
pub fn distance_mesh_to_mesh(a: &Mesh, b: &Mesh) -> DistanceStats {
    let _ = (a, b);
    unimplemented!()
}

/// |sdf| at points sampled on the mesh.
pub fn distance_to_sdf(mesh: &Mesh, sdf: &(dyn Fn(DVec3) -> f64 + Sync)) -> DistanceStats {
    let _ = (mesh, sdf);
    unimplemented!()
}
