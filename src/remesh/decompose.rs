//! Decomposition of a vessel surface into tube and junction patches.
//!
//! After the decomposition step of D. Sibbing, H.-C. Ebke, K. I. Esser, L. Kobbelt,
//! "Topology Aware Quad Dominant Meshing for Vascular Structures", MeshMed 2012: each
//! junction node owns the part of the surface around it bounded by cross-section cuts at
//! `cut_factor` × its radius along each incident branch; the rest of each branch's
//! surface (including the cap at a vessel end) is that branch's tube patch.
//!
//! A face goes to the centreline point nearest to its centroid (nearest point on the
//! branch polylines); when that point lies within `cut_factor · r` of arc length from a
//! junction node at the end of its branch, the face belongs to that junction, else to the
//! branch. Cuts are therefore the surface curves equidistant (in the nearest-point sense)
//! from the cut point, close to planes perpendicular to the centreline.
//!
//! Contract: input a triangle surface in world mm (the smoothed surface) and the
//! centreline graph of the same mask; output one region id per face: `b` for the tube
//! patch of branch `b` (0 ≤ b < branches), `branches + j` for the `j`-th junction node
//! (in node order). Cost: faces × polyline segments (brute force).
//!
//! The cut distance is per junction ([`Decomposition::cuts_mm`]): [`decompose`] puts
//! every junction's at `cut_factor` × its radius, [`decompose_with_cuts`] takes them
//! given. The assembly grows one junction's cut when its patch does not separate into
//! one boundary loop per incident tube at the default distance (tubes fused past the
//! node, a side branch whose cuts run into each other), so only that junction's patch
//! gets longer.

use super::centreline::{CentrelineGraph, NodeKind};
use crate::mesh::{Attribute, Mesh};
use crate::metrics::closest_point_on_segment;

/// Options of [`decompose`].
#[derive(Debug, Clone, PartialEq)]
pub struct DecomposeOptions {
    /// Cut distance from a junction node along each branch, in units of its radius.
    pub cut_factor: f64,
    /// Factor by which the assembly grows one junction's cut when that junction's patch
    /// cannot be joined to its tubes (see the module docs).
    pub cut_growth: f64,
    /// How many times one junction's cut may be grown.
    pub max_cut_growths: usize,
    /// How many of its branches a junction may absorb into its triangle patch when its
    /// cut can grow no further and the patch still cannot be joined (the shortest
    /// incident branch first: a stub of fused siblings, or the short branch of a
    /// near-trifurcation, whose two junctions then share one patch); the component keeps
    /// its triangles only after that.
    pub max_absorbed_branches: usize,
}

impl Default for DecomposeOptions {
    fn default() -> Self {
        DecomposeOptions {
            cut_factor: 1.5,
            cut_growth: 1.5,
            max_cut_growths: 5,
            max_absorbed_branches: 2,
        }
    }
}

/// Result of [`decompose`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Decomposition {
    /// Region id per face (see the module docs).
    pub region: Vec<u32>,
    /// Number of tube patches (= branches).
    pub tubes: usize,
    /// Node index of each junction patch (region `tubes + j` ↔ `junction_nodes[j]`).
    pub junction_nodes: Vec<usize>,
    /// Cut distance of each junction patch along its branches (arc length from the
    /// node, mm), in the order of `junction_nodes`.
    pub cuts_mm: Vec<f64>,
}

impl Decomposition {
    /// Writes the regions as the `region` cell array of `mesh`.
    pub fn label(&self, mesh: &mut Mesh) {
        let r = self.region.iter().map(|&x| x as i32).collect();
        mesh.set_cell_data("region", Attribute::I32(r));
    }

    /// The cut distance (mm) of the junction at graph node `node`; `None` when the node
    /// is not a junction.
    pub fn cut_mm(&self, node: usize) -> Option<f64> {
        self.junction_nodes
            .iter()
            .position(|&n| n == node)
            .map(|j| self.cuts_mm[j])
    }
}

/// The junction nodes of `graph` (node order) and their default cut distances
/// (`cut_factor` × the node's radius, mm).
pub fn default_cuts(graph: &CentrelineGraph, opts: &DecomposeOptions) -> (Vec<usize>, Vec<f64>) {
    graph
        .nodes
        .iter()
        .enumerate()
        .filter(|(_, node)| node.kind == NodeKind::Junction)
        .map(|(n, node)| (n, opts.cut_factor * node.radius))
        .unzip()
}

/// Splits `mesh` into tube and junction patches; see the module docs.
pub fn decompose(mesh: &Mesh, graph: &CentrelineGraph, opts: &DecomposeOptions) -> Decomposition {
    let (_, cuts) = default_cuts(graph, opts);
    decompose_with_cuts(mesh, graph, &cuts)
}

/// [`decompose`] with the cut distance of each junction given (mm, one per junction node
/// in node order, as [`default_cuts`] lists them).
///
/// # Panics
/// When `cuts_mm` does not have one entry per junction node.
pub fn decompose_with_cuts(mesh: &Mesh, graph: &CentrelineGraph, cuts_mm: &[f64]) -> Decomposition {
    let junctions = graph
        .nodes
        .iter()
        .filter(|n| n.kind == NodeKind::Junction)
        .count();
    assert_eq!(cuts_mm.len(), junctions, "one cut per junction node");
    let tubes = graph.branches.len();
    let mut junction_of = vec![u32::MAX; graph.nodes.len()];
    let mut cut_of = vec![0.0; graph.nodes.len()];
    let mut junction_nodes = Vec::new();
    for (n, node) in graph.nodes.iter().enumerate() {
        if node.kind == NodeKind::Junction {
            junction_of[n] = (tubes + junction_nodes.len()) as u32;
            cut_of[n] = cuts_mm[junction_nodes.len()];
            junction_nodes.push(n);
        }
    }
    // Segments with their branch, arc length at their start and length.
    let mut segs = Vec::new();
    for (b, br) in graph.branches.iter().enumerate() {
        let total = br.length();
        let mut s = 0.0;
        for w in br.points.windows(2) {
            let l = (w[1] - w[0]).length();
            segs.push((b, w[0], w[1], s, l, total));
            s += l;
        }
    }
    let region = (0..mesh.num_faces())
        .map(|f| {
            let [a, b, c] = mesh.tri(f);
            let x = (a + b + c) / 3.0;
            let mut best = (f64::INFINITY, 0usize, 0.0f64, 0.0f64);
            for &(br, p, q, s0, l, total) in &segs {
                let y = closest_point_on_segment(x, p, q);
                let d = (y - x).length_squared();
                if d < best.0 {
                    best = (d, br, s0 + (y - p).length().min(l), total);
                }
            }
            let (_, br, s, total) = best;
            if best.0.is_infinite() {
                return 0;
            }
            let nodes = graph.branches[br].nodes;
            for (end, arc) in [(0usize, s), (1, total - s)] {
                let n = nodes[end];
                if junction_of[n] != u32::MAX && arc < cut_of[n] {
                    return junction_of[n];
                }
            }
            br as u32
        })
        .collect();
    Decomposition {
        region,
        tubes,
        junction_nodes,
        cuts_mm: cuts_mm.to_vec(),
    }
}
