//! Measurements on meshes. STUB — to be implemented.
use crate::mesh::{EdgeMap, Mesh};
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
pub fn topology(mesh: &Mesh) -> Topology {
    let em = EdgeMap::new(mesh);
    let mut t = Topology {
        faces: mesh.num_faces(),
        edges: em.edges.len(),
        ..Default::default()
    };
    for faces in em.edges.values() {
        match faces.len() {
            1 => t.boundary_edges += 1,
            2 => {
                if faces[0].1 == faces[1].1 {
                    t.inconsistent_edges += 1;
                }
            }
            _ => t.nonmanifold_edges += 1,
        }
    }
    // Vertex fans: per vertex, the incident faces must form one connected fan through
    // shared edges around it (one cycle when closed, one path on a boundary).
    let nv = mesh.num_vertices();
    let mut vf_start = vec![0u32; nv + 1];
    for tri in &mesh.triangles {
        for &v in tri {
            vf_start[v as usize + 1] += 1;
        }
    }
    for i in 0..nv {
        vf_start[i + 1] += vf_start[i];
    }
    let mut fill = vf_start.clone();
    let mut vf = vec![0u32; mesh.num_faces() * 3];
    for (f, tri) in mesh.triangles.iter().enumerate() {
        for &v in tri {
            vf[fill[v as usize] as usize] = f as u32;
            fill[v as usize] += 1;
        }
    }
    let mut uf = UnionFind::new(mesh.num_faces());
    for faces in em.edges.values() {
        if faces.len() == 2 {
            uf.union(faces[0].0 as usize, faces[1].0 as usize);
        }
    }
    for v in 0..nv {
        let fs = &vf[vf_start[v] as usize..vf_start[v + 1] as usize];
        if fs.is_empty() {
            continue;
        }
        t.vertices += 1;
        // Local union-find over this vertex's faces joined through manifold edges at v.
        let mut local: Vec<usize> = (0..fs.len()).collect();
        fn find(l: &mut [usize], mut i: usize) -> usize {
            while l[i] != i {
                l[i] = l[l[i]];
                i = l[i];
            }
            i
        }
        for (a, &fa) in fs.iter().enumerate() {
            let ta = mesh.triangles[fa as usize];
            for &w in &ta {
                if w as usize == v {
                    continue;
                }
                let key = (w.min(v as u32), w.max(v as u32));
                if let Some(ef) = em.edges.get(&key) {
                    if ef.len() == 2 {
                        let other = if ef[0].0 == fa { ef[1].0 } else { ef[0].0 };
                        if let Some(b) = fs.iter().position(|&x| x == other) {
                            let (ra, rb) = (find(&mut local, a), find(&mut local, b));
                            local[ra] = rb;
                        }
                    }
                }
            }
        }
        let roots = (0..fs.len()).filter(|&i| find(&mut local, i) == i).count();
        if roots > 1 {
            t.nonmanifold_vertices += 1;
        }
    }
    t.components = (0..mesh.num_faces()).filter(|&f| uf.find(f) == f).count();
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
