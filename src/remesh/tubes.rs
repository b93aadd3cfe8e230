//! Quad rings along the tube patches of a vessel tree.
//!
//! After the tube step of D. Sibbing, H.-C. Ebke, K. I. Esser, L. Kobbelt, "Topology
//! Aware Quad Dominant Meshing for Vascular Structures", MeshMed 2012: rings of vertices
//! in planes perpendicular to the centreline, the same vertex count along a branch
//! (from its median circumference and the target edge length, rounded to even by
//! default), ring spacing equal to the
//! target edge so quads are near square, frames carried by parallel transport (double
//! reflection, W. Wang, B. Jüttler, D. Zheng, Y. Liu, "Computation of Rotation Minimizing
//! Frames", ACM TOG 27(1), 2008) so rings do not twist, and every vertex moved to the
//! closest point of the branch's tube patch of the smoothed surface.
//!
//! Contract: input the smoothed triangle surface (world mm), its [`Decomposition`] and the
//! centreline graph; output one open quad tube per branch (a [`PolyMesh`], faces CCW seen
//! from outside, cell data `region` = branch id and `cell_type` = 4), spanning the tube
//! patch between the junction cuts, stopping one radius short of a vessel end (where the
//! cap begins). Junction patches and caps are meshed by [`super::assemble`].

use super::centreline::{CentrelineGraph, NodeKind};
use super::decompose::{DecomposeOptions, Decomposition};
use crate::mesh::{Attribute, Mesh};
use crate::metrics::TriangleIndex;
use crate::poly_mesh::PolyMesh;
use glam::{DVec3, Vec3};

/// Options of [`tube_rings`].
#[derive(Debug, Clone, PartialEq)]
pub struct TubeOptions {
    /// Target edge length in mm; `None` gives `2π · r_min / min_ring_vertices`, with
    /// `r_min` the smallest branch radius.
    pub target_edge_mm: Option<f64>,
    /// Ring vertex count of the thinnest branch when the edge length is derived.
    pub min_ring_vertices: usize,
    /// Round every ring vertex count to an even number, so that caps close with quads
    /// only and junction half rings pair up (see [`super::pants_layout`]).
    pub even_ring_vertices: bool,
    /// Size of a cap's quads relative to its ring's edge (both the spacing of its
    /// concentric rings along the meridian and the cells of the grid at the tip). A
    /// sphere quad of side e sags e² / 4r at its centre, twice a tube quad's e² / 8r,
    /// so caps at the tube's edge were the worst chord error of the mesh (the four-way
    /// cross: 0.314 mm at its caps against 0.216 on its tubes; 0.7 gives 0.208; measured
    /// in docs/remesh.md "Caps"). Below 1 the first cap quads are e × 0.7e (diagonal² 1.49
    /// e² instead of 2 e²).
    pub cap_spacing: f64,
    /// The cuts used by the decomposition (rings start this far from junctions).
    pub decompose: DecomposeOptions,
}

impl Default for TubeOptions {
    fn default() -> Self {
        TubeOptions {
            target_edge_mm: None,
            min_ring_vertices: 8,
            even_ring_vertices: true,
            cap_spacing: 0.7,
            decompose: DecomposeOptions::default(),
        }
    }
}

/// One branch's tube.
#[derive(Debug, Clone)]
pub struct Tube {
    /// Branch id.
    pub branch: usize,
    /// Vertices per ring.
    pub ring_vertices: usize,
    /// Number of rings.
    pub rings: usize,
}

/// Median of the interior radii of a branch.
pub(crate) fn median_radius(r: &[f64]) -> f64 {
    let mut v: Vec<f64> = if r.len() > 2 {
        r[1..r.len() - 1].to_vec()
    } else {
        r.to_vec()
    };
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Point and unit tangent at arc length `s` of a polyline.
fn at_arc(pts: &[DVec3], s: f64) -> (DVec3, DVec3) {
    let mut acc = 0.0;
    for w in pts.windows(2) {
        let l = (w[1] - w[0]).length();
        if acc + l >= s && l > 0.0 {
            let t = (s - acc) / l;
            return (w[0] + (w[1] - w[0]) * t, (w[1] - w[0]) / l);
        }
        acc += l;
    }
    let n = pts.len();
    (pts[n - 1], (pts[n - 1] - pts[n - 2]).normalize_or_zero())
}

/// The target edge length of [`tube_rings`] (mm): the option, or `2π · r_min /
/// min_ring_vertices` with `r_min` the smallest median branch radius.
pub fn target_edge(graph: &CentrelineGraph, opts: &TubeOptions) -> f64 {
    let r_min = graph
        .branches
        .iter()
        .map(|b| median_radius(&b.radii))
        .fold(f64::INFINITY, f64::min);
    opts.target_edge_mm
        .unwrap_or(2.0 * std::f64::consts::PI * r_min / opts.min_ring_vertices as f64)
}

/// Builds the quad tubes; see the module docs.
pub fn tube_rings(
    surface: &Mesh,
    dec: &Decomposition,
    graph: &CentrelineGraph,
    opts: &TubeOptions,
) -> (PolyMesh, Vec<Tube>) {
    tube_rings_except(surface, dec, graph, opts, &[])
}

/// [`tube_rings`] without the branches marked in `absorbed` (a missing entry is
/// `false`): those are meshed as part of a junction's triangle patch (the assembly's
/// last rung for a junction that cannot be joined, see [`super::assemble`]).
pub fn tube_rings_except(
    surface: &Mesh,
    dec: &Decomposition,
    graph: &CentrelineGraph,
    opts: &TubeOptions,
    absorbed: &[bool],
) -> (PolyMesh, Vec<Tube>) {
    let radii: Vec<f64> = graph
        .branches
        .iter()
        .map(|b| median_radius(&b.radii))
        .collect();
    let edge = target_edge(graph, opts);
    let mut out = PolyMesh::default();
    let mut region = Vec::new();
    let mut tubes = Vec::new();
    for (b, br) in graph.branches.iter().enumerate() {
        if absorbed.get(b).copied().unwrap_or(false) {
            continue;
        }
        let r = radii[b];
        let total = br.length();
        let cut = |n: usize| {
            let node = &graph.nodes[br.nodes[n]];
            match node.kind {
                NodeKind::Junction => dec
                    .cut_mm(br.nodes[n])
                    .unwrap_or(opts.decompose.cut_factor * node.radius),
                NodeKind::End => r,
            }
        };
        let (s0, s1) = (cut(0), total - cut(1));
        if s1 - s0 < edge {
            continue;
        }
        let n = if opts.even_ring_vertices {
            2 * ((std::f64::consts::PI * r / edge).round() as usize).max(2)
        } else {
            ((2.0 * std::f64::consts::PI * r / edge).round() as usize).max(4)
        };
        let rings = ((s1 - s0) / edge).round().max(1.0) as usize + 1;
        let tris: Vec<[DVec3; 3]> = (0..surface.num_faces())
            .filter(|&f| dec.region[f] == b as u32)
            .map(|f| surface.tri(f))
            .collect();
        if tris.is_empty() {
            continue;
        }
        let index = TriangleIndex::from_triangles(tris);
        let base = out.positions.len() as u32;
        // Parallel transport of the first ring's reference direction.
        let (_, t0) = at_arc(&br.points, s0);
        let helper = if t0.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
        let mut u = t0.cross(helper).normalize();
        let mut prev: Option<(DVec3, DVec3)> = None;
        for i in 0..rings {
            let s = s0 + (s1 - s0) * i as f64 / (rings - 1) as f64;
            let (c, t) = at_arc(&br.points, s);
            if let Some((pc, pt)) = prev {
                // Double reflection (Wang et al. 2008).
                let v1 = c - pc;
                let c1 = v1.length_squared();
                if c1 > 0.0 {
                    let ul = u - (2.0 / c1) * v1.dot(u) * v1;
                    let tl = pt - (2.0 / c1) * v1.dot(pt) * v1;
                    let v2 = t - tl;
                    let c2 = v2.length_squared();
                    u = if c2 > 0.0 {
                        ul - (2.0 / c2) * v2.dot(ul) * v2
                    } else {
                        ul
                    };
                }
            }
            u = (u - t * u.dot(t)).normalize();
            let w = t.cross(u);
            prev = Some((c, t));
            for k in 0..n {
                let th = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
                let guess = c + r * (th.cos() * u + th.sin() * w);
                let q = index.nearest(guess).map_or(guess, |x| x.point);
                out.positions
                    .push(Vec3::new(q.x as f32, q.y as f32, q.z as f32));
            }
        }
        for i in 0..rings - 1 {
            for k in 0..n {
                let a = base + (i * n + k) as u32;
                let b1 = base + (i * n + (k + 1) % n) as u32;
                let c = base + ((i + 1) * n + (k + 1) % n) as u32;
                let d = base + ((i + 1) * n + k) as u32;
                out.push_face(&[a, b1, c, d]);
                region.push(b as i32);
            }
        }
        tubes.push(Tube {
            branch: b,
            ring_vertices: n,
            rings,
        });
    }
    let nf = out.num_faces();
    out.cell_data
        .push(("region".into(), Attribute::I32(region)));
    out.cell_data
        .push(("cell_type".into(), Attribute::I32(vec![4; nf])));
    (out, tubes)
}
