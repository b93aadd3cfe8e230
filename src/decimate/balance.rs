//! Chord balancing of a decimated mesh against its input: a minimax (L∞) vertex
//! refinement after the collapses.
//!
//! # Method
//!
//! Quadric placement puts each surviving vertex where the squared distances to the planes
//! it inherited are smallest, which on a curved surface is about *on* the surface; the
//! flat faces between such vertices then lie inside a convex part (outside a concave
//! one) by their chord sag, and the two-sided Hausdorff distance to the input is that
//! whole sag. Moving every vertex along its normal by minus the mid-range of the signed
//! distances (to the input surface) of itself and of the sample points of its faces
//! (edge midpoints and centroids) centres that range on the input: on a convex part the
//! vertex goes about half a sag outside and its faces' interiors half a sag inside, so
//! the worst deviation drops and most of the volume lost to the sag comes back (smoothed
//! sphere / vessel tree at 90 %: 0.101 → 0.083 / 0.126 → 0.093 mm, volume change
//! −0.26 → −0.15 % / −0.58 → −0.15 %; tests/decimate_qem.rs). This
//! is the L∞ counterpart of the quadric (L2) placement, evaluated against the input
//! instead of the accumulated planes; the same balancing places the remesher's
//! vertices (`remesh::snap`). One Jacobi pass (all vertices from the same positions).
//!
//! # Contract
//!
//! Distances in the mesh's units (mm), signed by the input face normal at the closest
//! point (outside positive). Protected vertices (`fixed`), boundary vertices (edges with
//! one face), vertices of non-manifold edges and non-manifold vertices never move. A
//! vertex moves at most a tenth of its shortest incident edge; a move that would turn any incident face's normal by more than
//! `max_normal_change_deg` (measured with the neighbours' moves applied) is undone,
//! until none does, so no face flips. With a voxel `lattice` (the mask's grid), a move
//! that carries a voxel centre to the other side of the surface is undone as well (the
//! moves of every face whose box before and after holds such a centre, until none is
//! left; `RowCrossings` of the mesh before and after decide it, on the f32 positions
//! that are written). Connectivity is untouched: closed stays closed, manifold stays
//! manifold. Deterministic (parallel queries, order kept).

use crate::mesh::Mesh;
use crate::metrics::voxel::{Lattice, RowCrossings};
use crate::metrics::SurfaceGrid;
use glam::DVec3;
use rayon::prelude::*;

/// What [`balance_to_input`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BalanceStats {
    /// Vertices moved.
    pub moved: usize,
    /// Moves undone because a face would have turned too far.
    pub undone: usize,
    /// Moves undone because a voxel centre would have changed side (with a lattice).
    pub undone_voxel: usize,
    /// Largest move, mm.
    pub max_shift_mm: f64,
}

fn face_normal(pos: &[DVec3], t: [u32; 3]) -> DVec3 {
    let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
    (b - a).cross(c - a)
}

/// Moves the vertices of `out` (a decimation of `input`) to centre the signed distances
/// of their 1-ring samples on `input`; `fixed[v]` (indexed like `out.positions`; shorter
/// = the rest free) never move. See the module docs.
pub fn balance_to_input(
    input: &Mesh,
    out: &mut Mesh,
    fixed: &[bool],
    max_normal_change_deg: f64,
    lattice: Option<&Lattice>,
) -> BalanceStats {
    let mut stats = BalanceStats::default();
    let nv = out.num_vertices();
    if nv == 0 || input.num_faces() == 0 {
        return stats;
    }
    let pos: Vec<DVec3> = out.positions.iter().map(|p| p.as_dvec3()).collect();
    // Free vertices: not fixed, not on a boundary or non-manifold edge.
    let mut free: Vec<bool> = (0..nv)
        .map(|v| !fixed.get(v).copied().unwrap_or(false))
        .collect();
    let edges = Edges::of(&out.triangles);
    let mut shortest = vec![f64::INFINITY; nv];
    for (r, &(a, b)) in edges.keys.iter().enumerate() {
        if edges.faces(r).len() != 2 {
            free[a as usize] = false;
            free[b as usize] = false;
        }
        let l = (pos[a as usize] - pos[b as usize]).length();
        shortest[a as usize] = shortest[a as usize].min(l);
        shortest[b as usize] = shortest[b as usize].min(l);
    }
    // Per vertex its faces (once per corner it holds), ascending, as CSR.
    let (fat, fitems) = crate::metrics::vertex_face_table(nv, &out.triangles);
    let mut normal = vec![DVec3::ZERO; nv];
    for &t in &out.triangles {
        let n = face_normal(&pos, t);
        for &v in &t {
            normal[v as usize] += n;
        }
    }
    let faces_of = |v: usize| &fitems[fat[v] as usize..fat[v + 1] as usize];
    // A vertex whose faces are not one edge-connected fan (e.g. two surfaces glued at a
    // point) is non-manifold: it stays, like the decimator's locked vertices.
    for (v, f) in free.iter_mut().enumerate() {
        if *f && !one_fan(out, &edges, v as u32, faces_of(v)) {
            *f = false;
        }
    }
    // Nearest input points from a uniform grid of the input's faces binned by bounding
    // box (`SurfaceGrid`): the query points lie within the decimation error of the input,
    // so a query reads its own cell and seldom a neighbour. (Binned by centroid, as the
    // guard's `FaceGrid`, every query read the 125 cells within the largest triangle's
    // radius; perf on the atlas-like default run: 15.6 % of the samples in this function
    // then, 10.9 % now, same output.)
    let tris: Vec<[DVec3; 3]> = (0..input.num_faces()).map(|f| input.tri(f)).collect();
    // Cells of one mean edge and up to 8 cells a face (the default 2 edges / 1 cell a
    // face coarsened the grid of a patch spanning a large box, and each query scanned
    // more faces): on atlas-like 17 % less time in the balancing, same answers.
    let index = SurfaceGrid::with_mean_edge_cells(tris, 1.0, 8.0);
    let signed = |x: DVec3| -> Option<f64> {
        let n = index.nearest(x)?;
        let [a, b, c] = index.tri(n.triangle);
        let side = (x - n.point).dot((b - a).cross(c - a));
        Some(if side >= 0.0 { n.distance } else { -n.distance })
    };
    // Signed offsets of the vertices, the edge midpoints (each shared by two faces, so
    // queried once) and the face centroids, computed once.
    let at_vertex: Vec<Option<f64>> = (0..nv)
        .into_par_iter()
        .map(|v| if free[v] { signed(pos[v]) } else { None })
        .collect();
    let at_edge: Vec<Option<f64>> = edges
        .keys
        .par_iter()
        .map(|&(a, b)| signed((pos[a as usize] + pos[b as usize]) * 0.5))
        .collect();
    let at_faces: Vec<(f64, f64)> = out
        .triangles
        .par_iter()
        .zip(&edges.of_face)
        .map(|(t, ids)| {
            let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            let centre = signed((a + b + c) / 3.0);
            let mids = ids.iter().map(|&e| at_edge[e as usize]);
            for s in mids.chain([centre]).flatten() {
                lo = lo.min(s);
                hi = hi.max(s);
            }
            (lo, hi)
        })
        .collect();
    let shift: Vec<DVec3> = (0..nv)
        .map(|v| {
            let Some(s) = at_vertex[v] else {
                return DVec3::ZERO;
            };
            let (mut lo, mut hi) = (s, s);
            for &f in faces_of(v) {
                let (a, b) = at_faces[f as usize];
                lo = lo.min(a);
                hi = hi.max(b);
            }
            let limit = 0.1 * shortest[v];
            let d = (-0.5 * (lo + hi)).clamp(-limit, limit);
            normal[v].normalize_or_zero() * d
        })
        .collect();
    // Apply; undo the moves that turn a face too far (checked with all moves applied),
    // until none does (an undone vertex changes its neighbours' faces; every round undoes
    // at least one move, so this ends).
    let cos_max = max_normal_change_deg.to_radians().cos();
    let mut moved: Vec<bool> = shift.iter().map(|s| *s != DVec3::ZERO).collect();
    // The written positions (f32), which the voxel check must see.
    let moved_to = |v: usize| (pos[v] + shift[v]).as_vec3().as_dvec3();
    let before = lattice.map(|l| {
        let u: Vec<DVec3> = pos.iter().map(|&p| l.to_index(p)).collect();
        RowCrossings::from_index_positions(&out.triangles, &u, l.dims())
    });
    loop {
        let new_pos: Vec<DVec3> = (0..nv)
            .map(|v| if moved[v] { moved_to(v) } else { pos[v] })
            .collect();
        let bad: Vec<bool> = out
            .triangles
            .iter()
            .map(|&t| {
                let (n0, n1) = (face_normal(&pos, t), face_normal(&new_pos, t));
                n1.dot(n0) < cos_max * n0.length() * n1.length()
            })
            .collect();
        let mut any = false;
        for (v, m) in moved.iter_mut().enumerate() {
            if *m && faces_of(v).iter().any(|&f| bad[f as usize]) {
                *m = false;
                stats.undone += 1;
                any = true;
            }
        }
        if any {
            continue;
        }
        // Voxel centres the moves carried to the other side: undo the moves of every
        // face whose swept box (before and after) holds one, until none is left.
        if let (Some(l), Some(before)) = (lattice, &before) {
            let u: Vec<DVec3> = new_pos.iter().map(|&p| l.to_index(p)).collect();
            let after = RowCrossings::from_index_positions(&out.triangles, &u, l.dims());
            let wrong: std::collections::HashSet<[u32; 3]> =
                before.differences(&after).into_iter().collect();
            if !wrong.is_empty() {
                for &t in &out.triangles {
                    if !t.iter().any(|&v| moved[v as usize]) {
                        continue;
                    }
                    let (mut lo, mut hi) =
                        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
                    for &v in &t {
                        for q in [l.to_index(pos[v as usize]), u[v as usize]] {
                            lo = lo.min(q);
                            hi = hi.max(q);
                        }
                    }
                    let (lo, hi) = (lo.ceil().max(DVec3::ZERO), hi.floor());
                    let mut hit = false;
                    let mut k = lo.z;
                    'search: while k <= hi.z {
                        let mut j = lo.y;
                        while j <= hi.y {
                            let mut i = lo.x;
                            while i <= hi.x {
                                if wrong.contains(&[i as u32, j as u32, k as u32]) {
                                    hit = true;
                                    break 'search;
                                }
                                i += 1.0;
                            }
                            j += 1.0;
                        }
                        k += 1.0;
                    }
                    if hit {
                        for &v in &t {
                            if moved[v as usize] {
                                moved[v as usize] = false;
                                stats.undone_voxel += 1;
                                any = true;
                            }
                        }
                    }
                }
                if !any {
                    // No moved face covers a wrong centre (cannot happen: a centre changes
                    // side only inside a moved face's swept box); undo everything.
                    for m in moved.iter_mut().filter(|m| **m) {
                        *m = false;
                        stats.undone_voxel += 1;
                    }
                }
                continue;
            }
        }
        break;
    }
    for v in 0..nv {
        if moved[v] {
            out.positions[v] = moved_to(v).as_vec3();
            stats.moved += 1;
            stats.max_shift_mm = stats.max_shift_mm.max(shift[v].length());
        }
    }
    stats
}

/// The undirected edges of a triangle list: keys `(min, max)` sorted, the faces of each
/// (CSR, once per face side that uses the edge, ascending), and each face's three edges
/// (`of_face[f][k]`: the edge from corner `k` to corner `k + 1`). One parallel sort of
/// the corner edges instead of a hash map of face vectors.
struct Edges {
    keys: Vec<(u32, u32)>,
    start: Vec<u32>,
    items: Vec<u32>,
    of_face: Vec<[u32; 3]>,
}

impl Edges {
    fn of(tris: &[[u32; 3]]) -> Edges {
        let mut corner: Vec<(u64, u32)> = tris
            .par_iter()
            .enumerate()
            .flat_map_iter(|(f, t)| {
                (0..3).map(move |k| {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    let key = (a.min(b) as u64) << 32 | a.max(b) as u64;
                    (key, (3 * f + k) as u32)
                })
            })
            .collect();
        corner.par_sort_unstable();
        let mut keys = Vec::new();
        let mut start = Vec::new();
        let mut items = Vec::with_capacity(corner.len());
        let mut of_face = vec![[0u32; 3]; tris.len()];
        for (i, &(key, fk)) in corner.iter().enumerate() {
            if i == 0 || corner[i - 1].0 != key {
                start.push(items.len() as u32);
                keys.push(((key >> 32) as u32, key as u32));
            }
            items.push(fk / 3);
            of_face[(fk / 3) as usize][(fk % 3) as usize] = (keys.len() - 1) as u32;
        }
        start.push(items.len() as u32);
        Edges {
            keys,
            start,
            items,
            of_face,
        }
    }

    /// The faces of edge `e`.
    fn faces(&self, e: usize) -> &[u32] {
        &self.items[self.start[e] as usize..self.start[e + 1] as usize]
    }
}

/// Whether the faces `fs` around `v` are reached from the first across edges at `v`.
fn one_fan(mesh: &Mesh, edges: &Edges, v: u32, fs: &[u32]) -> bool {
    let Some(&first) = fs.first() else {
        return true;
    };
    let mut seen = vec![first];
    let mut stack = vec![first];
    while let Some(f) = stack.pop() {
        let t = mesh.triangles[f as usize];
        // The face's edges at v (exactly one end is v).
        for k in 0..3 {
            if (t[k] == v) == (t[(k + 1) % 3] == v) {
                continue;
            }
            for &g in edges.faces(edges.of_face[f as usize][k] as usize) {
                if !seen.contains(&g) {
                    seen.push(g);
                    stack.push(g);
                }
            }
        }
    }
    seen.len() == fs.len()
}
