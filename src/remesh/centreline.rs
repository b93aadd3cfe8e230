//! Centreline graph of a curve skeleton: junction and end-point nodes, branches as
//! ordered voxel paths, smoothed curves in world millimetres and radii from the distance
//! transform.
//!
//! Construction (after the centreline stage of D. Sibbing et al., "Topology Aware Quad
//! Dominant Meshing for Vascular Structures", MeshMed 2012): skeleton voxels with three or
//! more 26-neighbours are grouped into 26-connected junction clusters; voxels with one
//! neighbour are end points; branches are traced between them through the voxels with
//! two neighbours. A cluster with exactly two incident branches is not a junction (a
//! diagonal kink of a thin curve) and its branches are joined; junction nodes closer than
//! `merge_factor` × the sum of their radii are merged (their connecting branch removed).
//! Each branch polyline (node position, voxel centres, node position) is smoothed with
//! the binomial filter (¼, ½, ¼), end points fixed.
//!
//! Contract:
//! - Input: a curve skeleton (e.g. [`super::skeleton::skeletonize`], pruned) and a
//!   distance field in mm on the same grid ([`super::distance_transform`] of the mask).
//! - Positions are world LPS mm (`Grid::to_world`); `radii[i]` is the exact distance from
//!   the smoothed point `points[i]` (closer to the true axis than the voxel centres) to
//!   the nearest background voxel centre (voxels where the distance field is 0), found by
//!   a local search bounded by the field at the nearest voxel; interpolating the field
//!   instead would cut the ridge and underestimate radii off the lattice. Node radii
//!   (the largest field value over the node's voxels) at the ends.
//! - `loops` counts independent cycles (skeleton loops): a tree has 0, a ring 1. Cycles
//!   through junctions are meshed like a tree; the remesher falls back to triangles only
//!   for loops without any node (`node_free_loops`, a torus). Short cycles
//!   ([`short_cycle_branches`]) are noise handles, removed by the remesher before meshing.

use super::skeleton::Padded;
use crate::volume::Volume;
use glam::DVec3;
use std::collections::HashSet;

/// Options of [`centreline_graph`].
#[derive(Debug, Clone, PartialEq)]
pub struct CentrelineOptions {
    /// Passes of the (¼, ½, ¼) filter over each branch polyline.
    pub smoothing_iterations: usize,
    /// Junctions closer than `merge_factor` × (r_a + r_b) are merged.
    pub merge_factor: f64,
    /// A branch on a cycle shorter than `short_loop_factor` × (r_a + r_b) of its two nodes
    /// is a noise handle and is removed ([`short_cycle_branches`]; 0 keeps every cycle).
    pub short_loop_factor: f64,
}

impl Default for CentrelineOptions {
    fn default() -> Self {
        CentrelineOptions {
            smoothing_iterations: 10,
            merge_factor: 1.0,
            short_loop_factor: 1.5,
        }
    }
}

/// Kind of a graph node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeKind {
    /// Three or more incident branches.
    Junction,
    /// One incident branch (a vessel end).
    End,
}

/// A node of the centreline graph.
#[derive(Debug, Clone)]
pub struct Node {
    /// Junction or end point.
    pub kind: NodeKind,
    /// World position (mm): the centroid of the node's voxels.
    pub position: DVec3,
    /// Largest distance-transform value (mm) over its voxels.
    pub radius: f64,
    /// Incident branches.
    pub branches: Vec<usize>,
}

/// A branch between two nodes.
#[derive(Debug, Clone)]
pub struct Branch {
    /// Start and end node.
    pub nodes: [usize; 2],
    /// Interior skeleton voxels `(i, j, k)` in order from `nodes[0]` to `nodes[1]`.
    pub voxels: Vec<[usize; 3]>,
    /// Smoothed polyline in world mm: start node, one point per voxel, end node.
    pub points: Vec<DVec3>,
    /// Radius (mm) at each point.
    pub radii: Vec<f64>,
}

impl Branch {
    /// Polyline length (mm).
    pub fn length(&self) -> f64 {
        self.points.windows(2).map(|w| (w[1] - w[0]).length()).sum()
    }
}

/// The centreline graph; see the module docs.
#[derive(Debug, Clone, Default)]
pub struct CentrelineGraph {
    /// Junctions and end points.
    pub nodes: Vec<Node>,
    /// Branches.
    pub branches: Vec<Branch>,
    /// Independent cycles (0 for a tree).
    pub loops: usize,
    /// Of those, skeleton loops without any node (a torus-like closed curve: no junction
    /// to start a branch from, so no branch represents them).
    pub node_free_loops: usize,
    /// 26-connected skeleton components.
    pub components: usize,
}

impl CentrelineGraph {
    /// Number of nodes of a kind.
    pub fn count(&self, kind: NodeKind) -> usize {
        self.nodes.iter().filter(|n| n.kind == kind).count()
    }
}

const NONE: u32 = u32::MAX;

/// Builds the centreline graph of a skeleton; see the module docs.
pub fn centreline_graph(
    skel: &Volume<u8>,
    dist: &Volume<f64>,
    opts: &CentrelineOptions,
) -> CentrelineGraph {
    assert_eq!(
        skel.dims(),
        dist.dims(),
        "distance grid must match the skeleton"
    );
    let p = Padded::new(skel);
    let [nx, ny, _] = p.dims;
    let g = skel.grid;
    let ijk = |q: usize| {
        let (k, r) = (q / p.sz - 1, q % p.sz);
        [r % p.sy - 1, r / p.sy - 1, k]
    };
    let world = |q: usize| {
        let [i, j, k] = ijk(q);
        g.to_world(DVec3::new(i as f64, j as f64, k as f64))
    };
    let d = dist.as_fortran_slice();
    let rad = |q: usize| {
        let [i, j, k] = ijk(q);
        d[i + nx * (j + ny * k)]
    };
    let nbrs = |q: usize| -> Vec<usize> {
        (0..27)
            .filter(|&s| s != 13)
            .map(|s| (q as isize + p.offsets[s]) as usize)
            .filter(|&t| p.v[t] != 0)
            .collect()
    };
    let vox: Vec<usize> = p.interior().filter(|&q| p.v[q] != 0).collect();
    let deg: std::collections::HashMap<usize, usize> =
        vox.iter().map(|&q| (q, nbrs(q).len())).collect();

    // Nodes: junction clusters and end voxels.
    let mut node_of = vec![NONE; p.v.len()];
    let mut node_voxels: Vec<Vec<usize>> = Vec::new();
    for &q in &vox {
        if node_of[q] != NONE || deg[&q] == 2 || deg[&q] == 0 {
            continue;
        }
        let id = node_voxels.len() as u32;
        let mut members = vec![q];
        node_of[q] = id;
        if deg[&q] >= 3 {
            let mut stack = vec![q];
            while let Some(c) = stack.pop() {
                for t in nbrs(c) {
                    if node_of[t] == NONE && deg[&t] >= 3 {
                        node_of[t] = id;
                        members.push(t);
                        stack.push(t);
                    }
                }
            }
        }
        node_voxels.push(members);
    }

    // Trace branches.
    let mut interior = vec![false; p.v.len()];
    let mut raw: Vec<([usize; 2], Vec<usize>)> = Vec::new();
    let mut direct: HashSet<(usize, usize)> = HashSet::new();
    for (n, members) in node_voxels.iter().enumerate() {
        for &v in members {
            for w in nbrs(v) {
                let m = node_of[w];
                if m != NONE {
                    let m = m as usize;
                    if m != n && direct.insert((n.min(m), n.max(m))) {
                        raw.push(([n, m], Vec::new()));
                    }
                    continue;
                }
                if interior[w] {
                    continue;
                }
                let mut path = vec![w];
                interior[w] = true;
                let (mut prev, mut cur) = (v, w);
                let end = loop {
                    let cand: Vec<usize> = nbrs(cur)
                        .into_iter()
                        .filter(|&t| t != prev && !path.iter().rev().take(3).any(|&r| r == t))
                        .collect();
                    if let Some(&t) = cand
                        .iter()
                        .find(|&&t| node_of[t] != NONE && !(node_of[t] as usize == n && t == v))
                    {
                        break Some(node_of[t] as usize);
                    }
                    match cand.iter().find(|&&t| !interior[t]) {
                        Some(&t) => {
                            interior[t] = true;
                            path.push(t);
                            prev = cur;
                            cur = t;
                        }
                        None => break None,
                    }
                };
                if let Some(m) = end {
                    // A two-voxel detour back into the same cluster is part of it.
                    if m == n && path.len() < 3 {
                        continue;
                    }
                    raw.push(([n, m], path));
                }
            }
        }
    }
    // Skeleton loops with no node at all (e.g. a torus).
    let mut loops = 0;
    let mut seen = interior.clone();
    for &q in &vox {
        if node_of[q] == NONE && !seen[q] {
            loops += 1;
            let mut stack = vec![q];
            seen[q] = true;
            while let Some(c) = stack.pop() {
                for t in nbrs(c) {
                    if !seen[t] && node_of[t] == NONE {
                        seen[t] = true;
                        stack.push(t);
                    }
                }
            }
        }
    }

    // Node records.
    let mut nodes: Vec<Node> = node_voxels
        .iter()
        .map(|m| Node {
            kind: NodeKind::Junction,
            position: m.iter().map(|&q| world(q)).sum::<DVec3>() / m.len() as f64,
            radius: m.iter().map(|&q| rad(q)).fold(0.0, f64::max),
            branches: Vec::new(),
        })
        .collect();
    let mut alive_node = vec![true; nodes.len()];
    let mut branches: Vec<Option<([usize; 2], Vec<usize>)>> = raw.into_iter().map(Some).collect();
    let rebuild_incidence =
        |nodes: &mut Vec<Node>, branches: &[Option<([usize; 2], Vec<usize>)>]| {
            for n in nodes.iter_mut() {
                n.branches.clear();
            }
            for (b, br) in branches.iter().enumerate() {
                if let Some((e, _)) = br {
                    nodes[e[0]].branches.push(b);
                    nodes[e[1]].branches.push(b);
                }
            }
        };
    rebuild_incidence(&mut nodes, &branches);
    // Join branches through clusters of degree 2 (not junctions).
    while let Some(n) = (0..nodes.len()).find(|&n| {
        alive_node[n]
            && nodes[n].branches.len() == 2
            && nodes[n].branches[0] != nodes[n].branches[1]
    }) {
        let (a, b) = (nodes[n].branches[0], nodes[n].branches[1]);
        let (ea, mut pa) = branches[a].take().expect("live branch");
        let (eb, mut pb) = branches[b].take().expect("live branch");
        // Orient a to end at n and b to start at n.
        let sa = if ea[1] == n {
            ea[0]
        } else {
            pa.reverse();
            ea[1]
        };
        let tb = if eb[0] == n {
            eb[1]
        } else {
            pb.reverse();
            eb[0]
        };
        let mut centre = node_voxels[n].clone();
        if let Some(&last) = pa.last() {
            let lw = world(last);
            centre.sort_by(|&x, &y| {
                (world(x) - lw)
                    .length()
                    .total_cmp(&(world(y) - lw).length())
            });
        }
        pa.extend(centre);
        pa.extend(pb);
        branches[a] = Some(([sa, tb], pa));
        alive_node[n] = false;
        rebuild_incidence(&mut nodes, &branches);
    }
    for (n, node) in nodes.iter_mut().enumerate() {
        if alive_node[n] && node.branches.len() <= 1 {
            node.kind = NodeKind::End;
        }
        if alive_node[n] && node.branches.is_empty() {
            alive_node[n] = false;
        }
    }
    // Merge junctions closer than the sum of their radii.
    loop {
        let found = branches.iter().enumerate().find_map(|(b, br)| {
            let (e, _) = br.as_ref()?;
            let (x, y) = (&nodes[e[0]], &nodes[e[1]]);
            let close =
                (x.position - y.position).length() < opts.merge_factor * (x.radius + y.radius);
            (e[0] != e[1] && x.kind == NodeKind::Junction && y.kind == NodeKind::Junction && close)
                .then_some((b, e[0], e[1]))
        });
        let Some((b, keep, gone)) = found else { break };
        branches[b] = None;
        let (wk, wg) = (nodes[keep].radius, nodes[gone].radius);
        nodes[keep].position =
            (nodes[keep].position * wk + nodes[gone].position * wg) / (wk + wg).max(1e-12);
        nodes[keep].radius = wk.max(wg);
        for (e, _) in branches.iter_mut().flatten() {
            for x in e.iter_mut() {
                if *x == gone {
                    *x = keep;
                }
            }
        }
        alive_node[gone] = false;
        rebuild_incidence(&mut nodes, &branches);
    }

    // Compact and build polylines.
    let mut remap = vec![usize::MAX; nodes.len()];
    let mut out_nodes = Vec::new();
    for (n, node) in nodes.into_iter().enumerate() {
        if alive_node[n] {
            remap[n] = out_nodes.len();
            out_nodes.push(Node {
                branches: Vec::new(),
                ..node
            });
        }
    }
    let mut out_branches = Vec::new();
    for (e, path) in branches.into_iter().flatten() {
        let e = [remap[e[0]], remap[e[1]]];
        let mut pts = vec![out_nodes[e[0]].position];
        pts.extend(path.iter().map(|&q| world(q)));
        pts.push(out_nodes[e[1]].position);
        for _ in 0..opts.smoothing_iterations {
            let prev = pts.clone();
            for i in 1..pts.len().saturating_sub(1) {
                pts[i] = 0.25 * prev[i - 1] + 0.5 * prev[i] + 0.25 * prev[i + 1];
            }
        }
        let last = pts.len() - 1;
        let radii = (0..pts.len())
            .map(|i| match i {
                0 => out_nodes[e[0]].radius,
                _ if i == last => out_nodes[e[1]].radius,
                _ => distance_at(dist, pts[i]),
            })
            .collect();
        let b = out_branches.len();
        out_nodes[e[0]].branches.push(b);
        out_nodes[e[1]].branches.push(b);
        out_branches.push(Branch {
            nodes: e,
            voxels: path.iter().map(|&q| ijk(q)).collect(),
            points: pts,
            radii,
        });
    }
    // Cycle rank of the graph: E − V + C, plus node-free loops.
    let components = super::skeleton::topology(skel).components;
    let node_free = loops;
    let graph_components = components.saturating_sub(node_free);
    let cycles = (out_branches.len() + graph_components).saturating_sub(out_nodes.len());
    CentrelineGraph {
        nodes: out_nodes,
        branches: out_branches,
        loops: cycles + node_free,
        node_free_loops: node_free,
        components,
    }
}

/// Branches that close a cycle of the graph (removing one keeps its component connected:
/// a self-loop, or an edge of a cycle) and are short for their nodes: length below
/// `factor` × (r_a + r_b). A noise handle on the mask (two flipped voxels bridging a dent)
/// thins to such a short loop beside the true centreline; a real ring (an anastomosis)
/// has branches many radii long. Of the branches of one short cycle the one with the
/// smallest median radius is returned first; at most one per independent cycle, chosen
/// greedily (each removal is checked to leave the graph connected).
pub fn short_cycle_branches(graph: &CentrelineGraph, factor: f64) -> Vec<usize> {
    let nn = graph.nodes.len();
    let median = |b: &Branch| {
        let mut r = b.radii.clone();
        r.sort_by(f64::total_cmp);
        r.get(r.len() / 2).copied().unwrap_or(0.0)
    };
    let mut cand: Vec<(f64, usize)> = graph
        .branches
        .iter()
        .enumerate()
        .filter(|(_, b)| {
            let [a, c] = b.nodes;
            b.length() < factor * (graph.nodes[a].radius + graph.nodes[c].radius)
        })
        .map(|(i, b)| (median(b), i))
        .collect();
    cand.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    let mut removed: Vec<usize> = Vec::new();
    for (_, b) in cand {
        // Still on a cycle once the earlier removals are made: its ends stay connected
        // without it.
        let [a, c] = graph.branches[b].nodes;
        let mut seen = vec![false; nn];
        let mut stack = vec![a];
        seen[a] = true;
        while let Some(n) = stack.pop() {
            for &e in &graph.nodes[n].branches {
                if e == b || removed.contains(&e) {
                    continue;
                }
                for &m in &graph.branches[e].nodes {
                    if !seen[m] {
                        seen[m] = true;
                        stack.push(m);
                    }
                }
            }
        }
        if seen[c] {
            removed.push(b);
        }
    }
    removed
}

/// Exact distance (mm) from a world point to the nearest voxel centre where `dist` is 0,
/// searching the box the field at the nearest voxel bounds (∞ when there is none).
pub fn distance_at(dist: &Volume<f64>, world: DVec3) -> f64 {
    let [nx, ny, nz] = dist.dims();
    let g = dist.grid;
    let x = g.world_to_index().transform_point3(world);
    let near = [
        x.x.round().clamp(0.0, (nx - 1) as f64) as usize,
        x.y.round().clamp(0.0, (ny - 1) as f64) as usize,
        x.z.round().clamp(0.0, (nz - 1) as f64) as usize,
    ];
    let d = dist.as_fortran_slice();
    let q = g.to_world(DVec3::new(near[0] as f64, near[1] as f64, near[2] as f64));
    let bound = d[near[0] + nx * (near[1] + ny * near[2])] + (q - world).length();
    if !bound.is_finite() {
        return f64::INFINITY;
    }
    let range = |c: f64, h: f64, n: usize| {
        let r = bound / h + 1.0;
        let lo = (c - r).floor().max(0.0) as usize;
        let hi = ((c + r).ceil().max(0.0) as usize).min(n - 1);
        lo..=hi
    };
    let sp = g.spacing;
    let mut best = bound * bound;
    for k in range(x.z, sp[2], nz) {
        let dz = (k as f64 - x.z) * sp[2];
        for j in range(x.y, sp[1], ny) {
            let dy = (j as f64 - x.y) * sp[1];
            let row = nx * (j + ny * k);
            for i in range(x.x, sp[0], nx) {
                if d[row + i] == 0.0 {
                    let dx = (i as f64 - x.x) * sp[0];
                    best = best.min(dx * dx + dy * dy + dz * dz);
                }
            }
        }
    }
    best.sqrt()
}
