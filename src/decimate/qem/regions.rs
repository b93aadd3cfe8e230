//! Region-parallel driver of the quadric edge collapse.
//!
//! The collapse loop of [`super::decimate_qem`] is bound by memory latency: the cheapest
//! edge can be anywhere in the mesh, so on a million-face surface nearly every candidate's
//! neighbourhood is a cache miss. Splitting the surface into regions that fit in cache
//! and decimating them independently with their shared borders frozen (the usual
//! partition scheme of parallel simplification) makes each region's loop more
//! cache-resident and lets the regions run on all cores; a second phase on crossing cuts
//! and a short global run in strict cost order then finish.
//!
//! # Method
//!
//! 1. **Partition**: the faces are split by recursive median bisection of their
//!    centroids along the longest axis of the centroids' bounding box until a part has
//!    at most [`QemOptions::region_faces`] faces (ties by face index: the partition
//!    depends on the input only).
//! 2. **Borders**: a vertex used by faces of two or more regions is *frozen*: it takes
//!    part in no collapse during the region phase. With only interior vertices
//!    collapsing, every check a region makes (link condition, flips, folds, quality)
//!    sees the vertex's complete neighbourhood, so the region results are what a global
//!    run would accept. An edge that is a boundary of its region's sub-mesh only because
//!    of the cut gets no boundary penalty.
//! 3. **Regions**, in parallel, in rounds under a common cost cap: in each round every
//!    region collapses its cheapest edges while their cost `Q(x)/W` is at most the cap;
//!    the cap doubles from round to round (and is raised to the cheapest remaining
//!    candidate, so every round makes progress) until the regions together are down to
//!    [`REGION_KEEP`] × the target. A shared cap instead of a per-region face count keeps
//!    the error even across regions, as one global cost order would (with per-region
//!    counts the vessel-tree test's largest collapse error rose from 0.17 to 0.46 mm). No
//!    region goes below its share of the target, or past `max_error_mm`.
//! 4. **Stitch**: the surviving faces (in input order) form one mesh; every vertex
//!    carries the quadric and area vector it accumulated (a border vertex the sum over
//!    its regions).
//! 5. **Second phase**: steps 1–4 again on the stitched mesh (quadrics carried, no new
//!    boundary penalties), partitioned in a rotated frame so that its cuts cross the first
//!    phase's frozen strips instead of running along them; its rounds resume the cost
//!    order at the first phase's last cap and stop at [`SECOND_KEEP`] × the target. The
//!    strips the first phase left at full density are coarsened here in parallel, which
//!    was the serial global run's main work (skipped when the stitched mesh is no larger
//!    than two regions).
//! 6. **Global run**: one ordinary run in global cost order on what is left, the
//!    borders no longer frozen, decimates to the target (on blobs-256 it removes the
//!    last 12 faces: 0.02–0.04 s, nearly all of it its setup).
//!
//! The output depends on the input and the options only, not on the number of threads.
//! It differs from the single-run output (a different collapse order) but keeps the same
//! contract: closed stays closed, no non-manifold edge or vertex appears, χ is kept,
//! protected vertices stay, attributes are carried. Accuracy (tests/decimate_qem.rs): on
//! the 0.86 M-face blob surface the distances to the input are within 5 % of the single
//! run's (two-sided max 1.054 / 0.942 mm against 1.199 / 0.963, means 0.6 % above); on
//! the smoothed phantoms cut into 2 048-face regions, within the single run's bounds; raw MC phantoms cut that small (7–10 % of the vertices on a border) come out
//! up to 14 % worse at the worst point (docs/decimate.md).

use super::{
    build_output, compose, follow_merges, run, setup, Carry, Halt, Quadric, Start, State, NONE,
};
use super::{QemOptions, QemStats};
use crate::mesh::Mesh;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// The region phase stops when the regions together keep this many times the face
/// target; the global run removes the rest, the region borders included, in strict cost
/// order. 2 leaves the second phase about a fifth of the input at 90 % reduction.
pub const REGION_KEEP: f64 = 2.0;

/// The second region phase (cuts in a rotated frame, crossing the first phase's) stops
/// when the regions keep at most this many times the target; its last doubled cap
/// usually takes the regions to their floors (blobs-256: 85 586 faces for a target of
/// 85 574), so the global run has little but its setup left.
pub const SECOND_KEEP: f64 = 1.02;

/// Key of the undirected edge (a, b).
fn key(a: u32, b: u32) -> u64 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    ((lo as u64) << 32) | hi as u64
}

/// What a region hands to the global run.
struct RegionOut {
    /// Surviving faces: (input face index, corners as input vertex indices).
    faces: Vec<(u32, [u32; 3])>,
    /// Vertices those faces use: (input index, position, quadric, area vector).
    verts: Vec<(u32, DVec3, Quadric, DVec3)>,
    /// Collapses as (removed vertex, vertex it went into), input indices.
    merges: Vec<(u32, u32)>,
    stats: QemStats,
}

impl<'a, 'f> Region<'a, 'f> {
    /// The region's faces as a sub-mesh (vertices in input order), the border frozen,
    /// the heap filled.
    #[allow(clippy::too_many_arguments)]
    fn new(
        mesh: &Mesh,
        carry: Option<(&[Quadric], &[DVec3])>,
        protected: &[bool],
        opts: &'a QemOptions,
        faces: &'f [u32],
        border: &[bool],
        cut: &[u64],
        keep: f64,
    ) -> Self {
        let mut verts: Vec<u32> = faces
            .iter()
            .flat_map(|&f| mesh.triangles[f as usize])
            .collect();
        verts.sort_unstable();
        verts.dedup();
        let local = |w: u32| verts.binary_search(&w).expect("vertex of a region face") as u32;
        let sub = Mesh {
            positions: verts.iter().map(|&w| mesh.positions[w as usize]).collect(),
            triangles: faces
                .iter()
                .map(|&f| mesh.triangles[f as usize].map(local))
                .collect(),
            ..Default::default()
        };
        let is_cut = |a: u32, b: u32| {
            let (a, b) = (verts[a as usize], verts[b as usize]);
            border[a as usize] && border[b as usize] && cut.binary_search(&key(a, b)).is_ok()
        };
        let start = Start {
            fixed: verts.iter().map(|&w| protected[w as usize]).collect(),
            frozen: verts.iter().map(|&w| border[w as usize]).collect(),
            carry: carry.map(|(q, a)| Carry {
                quadric: verts.iter().map(|&w| q[w as usize]).collect(),
                refn: verts.iter().map(|&w| a[w as usize]).collect(),
            }),
            is_cut: Some(&is_cut),
            passes: false,
        };
        let floor = ((faces.len() as f64 * keep).ceil() as usize + 1).min(faces.len());
        let (st, stats) = setup(&sub, opts, floor, start);
        let mut r = Region {
            faces,
            verts,
            st,
            stats,
            floor,
            done: false,
        };
        // First fill now, so the first round's cap can look at every region's cheapest.
        r.done = r.st.drive(0, f64::NEG_INFINITY, &mut r.stats) != Halt::Cap;
        r
    }

    fn finish(self) -> RegionOut {
        let st = &self.st;
        let mut used = vec![false; self.verts.len()];
        let mut faces = Vec::new();
        for (f, t) in st.tris.iter().enumerate() {
            if st.face_alive[f] {
                for &w in t {
                    used[w as usize] = true;
                }
                faces.push((self.faces[f], t.map(|w| self.verts[w as usize])));
            }
        }
        let verts = (0..self.verts.len())
            .filter(|&i| used[i])
            .map(|i| {
                let v = &st.verts[i];
                (self.verts[i], v.pos, st.quadric[i], v.refn.as_dvec3())
            })
            .collect();
        let merges = (0..self.verts.len())
            .filter(|&i| st.merged_into[i] != NONE)
            .map(|i| (self.verts[i], self.verts[st.merged_into[i] as usize]))
            .collect();
        RegionOut {
            faces,
            verts,
            merges,
            stats: self.stats,
        }
    }
}

/// A region's sub-mesh state between rounds.
struct Region<'a, 'f> {
    /// Input face index of each sub-mesh face.
    faces: &'f [u32],
    /// Input vertex index of each sub-mesh vertex (ascending).
    verts: Vec<u32>,
    st: State<'a>,
    stats: QemStats,
    /// Never below this many faces (the final share of the region's faces).
    floor: usize,
    /// Stopped for good (floor, error bound or no candidate left).
    done: bool,
}

/// Decimates `mesh` to `target` faces by the region-parallel method above.
pub(super) fn decimate_in_regions(
    mesh: &Mesh,
    opts: &QemOptions,
    target: usize,
) -> (Mesh, QemStats, Vec<u32>) {
    let nv = mesh.num_vertices();
    let nf = mesh.num_faces();
    let protected: Vec<bool> = (0..nv)
        .map(|i| opts.protected.get(i).copied().unwrap_or(false))
        .collect();
    let mut acc = QemStats::default();
    let mut first = region_phase(
        mesh,
        None,
        &protected,
        opts,
        target,
        REGION_KEEP,
        Frame::Axes,
        0.0,
        &mut acc,
    );
    // The second phase coarsens the first one's frozen strips in parallel (its cuts
    // cross them); it resumes the cost order at the first phase's last cap.
    let mut ends = std::mem::take(&mut first.map);
    let last = if first.mesh.num_faces() > 2 * opts.region_faces
        && first.mesh.num_faces() as f64 > SECOND_KEEP * target as f64
    {
        let carry = (&first.quadric[..], &first.refn[..]);
        let cap0 = 0.5 * first.cap;
        let (m, p) = (&first.mesh, &first.protected[..]);
        let second = region_phase(
            m,
            Some(carry),
            p,
            opts,
            target,
            SECOND_KEEP,
            Frame::Rotated,
            cap0,
            &mut acc,
        );
        ends = compose(&ends, &second.map);
        second
    } else {
        first
    };
    let start = Start {
        fixed: last.protected,
        frozen: Vec::new(),
        carry: Some(Carry {
            quadric: last.quadric,
            refn: last.refn,
        }),
        is_cut: None,
        passes: false,
    };
    let (st, mut stats) = run(&last.mesh, opts, target, start);
    let (out, global) = build_output(&last.mesh, &st);
    let ends = compose(&ends, &global);
    stats.faces_before = nf;
    stats.vertices_before = nv;
    stats.faces_after = out.num_faces();
    stats.vertices_after = out.num_vertices();
    stats.regions = acc.regions;
    stats.add_counts(&acc);
    (out, stats, ends)
}

/// How a phase's partition is oriented.
#[derive(Clone, Copy)]
enum Frame {
    /// Bisection along the coordinate axes.
    Axes,
    /// Bisection in a rotated frame, so the cuts cross the first phase's cuts.
    Rotated,
}

/// What a region phase hands on: the surviving mesh (attributes carried), the quadrics
/// and area vectors its vertices accumulated, which of them are protected, and the last
/// cost cap used.
struct PhaseOut {
    mesh: Mesh,
    /// Per vertex of the phase's input mesh, the stitched vertex it ended in.
    map: Vec<u32>,
    quadric: Vec<Quadric>,
    refn: Vec<DVec3>,
    protected: Vec<bool>,
    cap: f64,
}

/// One region phase: partition, freeze the borders, decimate the regions in rounds under
/// a common doubling cost cap (starting above `cap0`) until they keep `keep` × `target`
/// faces together, stitch. Statistics are added to `acc`.
#[allow(clippy::too_many_arguments)]
fn region_phase(
    mesh: &Mesh,
    carry: Option<(&[Quadric], &[DVec3])>,
    protected: &[bool],
    opts: &QemOptions,
    target: usize,
    keep_factor: f64,
    frame: Frame,
    cap0: f64,
    acc: &mut QemStats,
) -> PhaseOut {
    let nv = mesh.num_vertices();
    let nf = mesh.num_faces();
    let keep = target as f64 / nf.max(1) as f64;
    let parts = partition(mesh, opts.region_faces.max(1), frame);
    // Border vertices: used by faces of more than one region.
    let mut vreg = vec![NONE; nv];
    let mut border = vec![false; nv];
    for (r, faces) in parts.iter().enumerate() {
        for &f in faces {
            for &w in &mesh.triangles[f as usize] {
                let w = w as usize;
                if vreg[w] == NONE {
                    vreg[w] = r as u32;
                } else if vreg[w] != r as u32 {
                    border[w] = true;
                }
            }
        }
    }
    drop(vreg);
    // Cut edges: edges between two border vertices with faces in two or more regions.
    let border = &border;
    let mut bb: Vec<(u64, u32)> = parts
        .par_iter()
        .enumerate()
        .flat_map_iter(|(r, faces)| {
            faces.iter().flat_map(move |&f| {
                let t = mesh.triangles[f as usize];
                [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]
                    .into_iter()
                    .filter(|&(a, b)| border[a as usize] && border[b as usize])
                    .map(move |(a, b)| (key(a, b), r as u32))
            })
        })
        .collect();
    bb.par_sort_unstable();
    let mut cut: Vec<u64> = Vec::new();
    for w in bb.windows(2) {
        if w[0].0 == w[1].0 && w[0].1 != w[1].1 && cut.last() != Some(&w[0].0) {
            cut.push(w[0].0);
        }
    }
    drop(bb);
    let mut regions: Vec<Region> = parts
        .par_iter()
        .map(|faces| Region::new(mesh, carry, protected, opts, faces, border, &cut, keep))
        .collect();
    // Rounds under a common cost cap, doubled each round (and raised to the cheapest
    // remaining candidate, so every round makes progress), until the regions together
    // are down to `keep_factor` × target faces: every region then spent about the same
    // error, as the global cost order would.
    let goal = (keep_factor * target as f64).round() as usize;
    let mut cap = cap0;
    for _round in 0..200 {
        let cheapest = regions
            .iter()
            .filter(|r| !r.done)
            .filter_map(|r| r.st.queue.peek_cost())
            .fold(f64::INFINITY, f64::min);
        if !cheapest.is_finite() {
            break;
        }
        cap = (2.0 * cap).max(cheapest);
        regions.par_iter_mut().filter(|r| !r.done).for_each(|r| {
            if r.st.drive(r.floor, cap, &mut r.stats) != Halt::Cap {
                r.done = true;
            }
        });
        let total: usize = regions.iter().map(|r| r.st.alive).sum();
        if total <= goal || regions.iter().all(|r| r.done) {
            break;
        }
    }
    let outs: Vec<RegionOut> = regions.into_par_iter().map(Region::finish).collect();
    // The stitched mesh: used vertices in input order, surviving faces in input order.
    let mut ids: Vec<u32> = outs
        .iter()
        .flat_map(|o| o.verts.iter().map(|v| v.0))
        .collect();
    ids.par_sort_unstable();
    ids.dedup();
    let mut vmap = vec![NONE; nv];
    for (i, &w) in ids.iter().enumerate() {
        vmap[w as usize] = i as u32;
    }
    let n = ids.len();
    let mut pos = vec![DVec3::ZERO; n];
    let mut quadric = vec![Quadric::default(); n];
    let mut refn = vec![DVec3::ZERO; n];
    for o in &outs {
        for &(w, p, ref q, a) in &o.verts {
            let i = vmap[w as usize] as usize;
            pos[i] = p;
            quadric[i].add(q);
            refn[i] += a;
        }
    }
    let mut faces: Vec<(u32, [u32; 3])> =
        outs.iter().flat_map(|o| o.faces.iter().copied()).collect();
    faces.par_sort_unstable_by_key(|x| x.0);
    let old_v: Vec<usize> = ids.iter().map(|&w| w as usize).collect();
    let old_f: Vec<usize> = faces.iter().map(|x| x.0 as usize).collect();
    let (point_data, cell_data) = mesh.attributes_at(&old_v, &old_f);
    let stitched = Mesh {
        positions: pos.iter().map(|p| p.as_vec3()).collect::<Vec<Vec3>>(),
        triangles: faces
            .iter()
            .map(|(_, t)| t.map(|w| vmap[w as usize]))
            .collect(),
        point_data,
        cell_data,
    };
    let protected = old_v.iter().map(|&w| protected[w]).collect();
    let mut merged_into = vec![NONE; nv];
    for o in &outs {
        for &(gone, keep) in &o.merges {
            merged_into[gone as usize] = keep;
        }
    }
    let map = follow_merges(&merged_into, &vmap);
    acc.regions += parts.len();
    for o in &outs {
        acc.add_counts(&o.stats);
    }
    PhaseOut {
        mesh: stitched,
        map,
        quadric,
        refn,
        protected,
        cap,
    }
}

/// Face indices per region, each list ascending; regions of at most `max` faces by
/// recursive median bisection of the face centroids.
fn partition(mesh: &Mesh, max: usize, frame: Frame) -> Vec<Vec<u32>> {
    let rot = match frame {
        Frame::Axes => glam::Mat3::IDENTITY,
        Frame::Rotated => glam::Mat3::from_axis_angle(Vec3::ONE.normalize(), 0.6),
    };
    let cent: Vec<Vec3> = mesh
        .triangles
        .par_iter()
        .map(|t| {
            rot * ((mesh.positions[t[0] as usize]
                + mesh.positions[t[1] as usize]
                + mesh.positions[t[2] as usize])
                / 3.0)
        })
        .collect();
    let mut ids: Vec<u32> = (0..mesh.num_faces() as u32).collect();
    split(&cent, &mut ids, max)
}

fn split(cent: &[Vec3], ids: &mut [u32], max: usize) -> Vec<Vec<u32>> {
    if ids.len() <= max {
        let mut v = ids.to_vec();
        v.sort_unstable();
        return vec![v];
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for &f in ids.iter() {
        lo = lo.min(cent[f as usize]);
        hi = hi.max(cent[f as usize]);
    }
    let ext = hi - lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, |&a, &b| {
        cent[a as usize][axis]
            .total_cmp(&cent[b as usize][axis])
            .then(a.cmp(&b))
    });
    let (l, r) = ids.split_at_mut(mid);
    let (mut a, b) = rayon::join(|| split(cent, l, max), || split(cent, r, max));
    a.extend(b);
    a
}
