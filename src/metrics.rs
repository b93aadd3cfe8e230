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
        self.nonmanifold_edges == 0
            && self.nonmanifold_vertices == 0
            && self.inconsistent_edges == 0
    }
}

/// Computes the topology summary.
///
/// Sort-based (no hashing): the 3F half-edges are sorted by undirected key, so a mesh of
/// millions of triangles is checked in well under a second. Vertex manifoldness uses a
/// union-find over corners: the two corners of a vertex in the faces on either side of a
/// two-face edge are joined; a vertex whose corners form more than one set has several
/// fans (a bow-tie or a pinch).
pub fn topology(mesh: &Mesh) -> Topology {
    use rayon::prelude::*;
    let nf = mesh.num_faces();
    let nv = mesh.num_vertices();
    // (key, face * 3 + corner index of the edge's start, forward?)
    let mut he: Vec<(u64, u32, bool)> = Vec::with_capacity(nf * 3);
    for (f, t) in mesh.triangles.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
            he.push((key, (f * 3 + e) as u32, a < b));
        }
    }
    he.par_sort_unstable_by_key(|h| (h.0, h.1));
    let mut t = Topology {
        faces: nf,
        ..Default::default()
    };
    let mut corners = UnionFind::new(nf * 3);
    let mut faces = UnionFind::new(nf);
    let corner_of = |f: usize, v: u32| -> usize {
        let tri = mesh.triangles[f];
        f * 3 + tri.iter().position(|&x| x == v).expect("vertex of face")
    };
    let mut i = 0;
    while i < he.len() {
        let mut j = i + 1;
        while j < he.len() && he[j].0 == he[i].0 {
            j += 1;
        }
        t.edges += 1;
        let n = j - i;
        match n {
            1 => t.boundary_edges += 1,
            2 => {
                let (f1, f2) = ((he[i].1 / 3) as usize, (he[i + 1].1 / 3) as usize);
                if he[i].2 == he[i + 1].2 {
                    t.inconsistent_edges += 1;
                }
                let (a, b) = ((he[i].0 >> 32) as u32, he[i].0 as u32);
                corners.union(corner_of(f1, a), corner_of(f2, a));
                corners.union(corner_of(f1, b), corner_of(f2, b));
                faces.union(f1, f2);
            }
            _ => {
                t.nonmanifold_edges += 1;
                for k in i + 1..j {
                    faces.union((he[i].1 / 3) as usize, (he[k].1 / 3) as usize);
                }
            }
        }
        i = j;
    }
    let mut fans = vec![0u32; nv];
    for c in 0..nf * 3 {
        let v = mesh.triangles[c / 3][c % 3] as usize;
        if corners.find(c) == c {
            fans[v] += 1;
        }
    }
    t.vertices = fans.iter().filter(|&&k| k > 0).count();
    t.nonmanifold_vertices = fans.iter().filter(|&&k| k > 1).count();
    t.components = (0..nf).filter(|&f| faces.find(f) == f).count();
    t.euler = t.vertices as i64 - t.edges as i64 + t.faces as i64;
    t
}

/// Minimal union-find with path halving.
struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n).collect(),
        }
    }
    fn find(&mut self, mut i: usize) -> usize {
        while self.parent[i] != i {
            self.parent[i] = self.parent[self.parent[i]];
            i = self.parent[i];
        }
        i
    }
    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra] = rb;
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn tetra() -> Mesh {
        Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            ..Default::default()
        }
    }

    #[test]
    fn tetrahedron_volume_and_topology() {
        let m = tetra();
        assert!((enclosed_volume(&m) - 1.0 / 6.0).abs() < 1e-12);
        let t = topology(&m);
        assert_eq!((t.vertices, t.edges, t.faces, t.euler), (4, 6, 4, 2));
        assert!(t.closed() && t.manifold());
        assert_eq!(t.components, 1);
    }

    #[test]
    fn detects_boundary_flip_and_bowtie() {
        let mut m = tetra();
        m.triangles.pop();
        let t = topology(&m);
        assert_eq!(t.boundary_edges, 3);
        let mut m = tetra();
        m.triangles[3] = [1, 3, 2];
        assert_eq!(topology(&m).inconsistent_edges, 3);
        // Two tetrahedra sharing one vertex: a non-manifold vertex.
        let mut a = tetra();
        let mut b = tetra();
        for p in &mut b.positions {
            *p = -*p;
        }
        for t in &mut b.triangles {
            t.swap(1, 2);
        }
        let off = a.positions.len() as u32;
        a.append(&b);
        for t in a.triangles.iter_mut().skip(4) {
            for v in t.iter_mut() {
                if *v == off {
                    *v = 0;
                }
            }
        }
        let t = topology(&a);
        assert_eq!(t.nonmanifold_vertices, 1);
        assert_eq!(t.nonmanifold_edges, 0);
    }
}

/// STUB: distance from points to the mesh surface.
pub fn distance_points_to_mesh(points: &[DVec3], mesh: &Mesh) -> DistanceStats {
    let _ = (points, mesh);
    unimplemented!()
}

/// STUB: two-sided distances.
pub fn hausdorff(a: &Mesh, b: &Mesh) -> (DistanceStats, DistanceStats) {
    (distance_mesh_to_mesh(a, b), distance_mesh_to_mesh(b, a))
}
