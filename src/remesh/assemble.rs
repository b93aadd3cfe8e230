//! Junction patches, end caps and assembly of one closed quad-dominant vessel mesh.
//!
//! After the junction and assembly steps of D. Sibbing, H.-C. Ebke, K. I. Esser,
//! L. Kobbelt, "Topology Aware Quad Dominant Meshing for Vascular Structures", MeshMed
//! 2012:
//!
//! - **Junctions**: a three-way junction is rebuilt from its three incident end rings
//!   as three quad sheets ([`pants_layout`], triangles only where a sheet's two half
//!   rings differ in vertex count); a junction of four or more branches by one quad sheet
//!   per edge of the convex hull of the branch directions, meeting at one pole per hull
//!   face ([`hull_layout`]; a fan round the plane's normal when the branches lie near one
//!   plane). A junction whose layout degenerates is meshed from the junction patch of the smoothed triangle surface (from
//!   [`decompose`]): cut by a plane parallel to each incident ring, half an edge short of
//!   it, decimated by quadric edge collapse to the target edge, each planar boundary loop
//!   joined to the end ring of the matching tube by a triangle strip zipped by the angle
//!   about the ring's axis (advance on the loop whose next vertex has the smaller angle);
//!   it is listed in the report's `junction_fallbacks`. A coarsening that folds the
//!   patch is refused for a gentler one (twice, four times the faces), then for none.
//!   When the mesh with a layout fails near a junction (a fold that relaxation does not
//!   undo), that junction alone is meshed this way and the assembly retried; when its
//!   triangle patch cannot be joined either (not one boundary loop per incident tube:
//!   tubes fused past the cut, a small side branch whose cut planes meet), the patch is
//!   clipped a whole edge short of its rings instead of half an edge (its strips get
//!   room where the clipped loop wobbles), and then that junction's cut is grown by
//!   `DecomposeOptions::cut_growth` (at most
//!   `max_cut_growths` times, every incident tube keeping an edge between its cuts) and
//!   its patch is tried again (not its layout: on a long junction a layout bridges
//!   narrow crotches); when the cut can grow no further, the junction absorbs its
//!   shortest branch into its patch (at most `DecomposeOptions::max_absorbed_branches`;
//!   a branch between two junctions makes them one patch, [`junction_groups`]). A
//!   failure blamed on no junction first turns every layout off; the component falls
//!   back to triangles when nothing is left to try.
//! - **Acceptance**: a mesh with a face farther than `TubeMeshOptions::max_deviation_voxels`
//!   from the smoothed surface is refused, blamed on that face's tube or cap (whose
//!   branch is then absorbed into a junction's patch) or junction (its next rung).
//! - **Caps**: each tube end ring at a vessel end is closed by concentric rings of quads
//!   (same vertex count as the ring) and, for an even ring, a quad grid at the tip (an
//!   odd ring: a centre vertex with a triangle fan, paired into quads where they are well
//!   shaped, see [`pair_triangles`]); every cap vertex is moved to the closest point of
//!   the branch's patch of the smoothed surface (the vessel's rounded end).
//! - **Relaxation**: junction and cap vertices are relaxed tangentially and projected
//!   back onto the smoothed surface ([`relax_tangential`]); a fold that stays refuses the
//!   mesh; quads left with a corner outside 30°–150° are split into two triangles.
//! - **Placement**: every vertex (ring vertices included) is then placed on the level set
//!   of the Gaussian-blurred mask with the blur's curvature shift put back, and the chord
//!   error of the flat faces balanced ([`place_on_reference`]; off with
//!   `SnapOptions::sigma_mm <= 0`). Where the placement folds the mesh (the level set
//!   turns faster than the faces can follow: a saddle between fused tubes, a noise
//!   dent), the folded faces' vertices go back to their places on the smoothed surface,
//!   which had no fold, until none is left (at most 8 rounds). On the capsule phantoms the output was 0.34–0.48 mm
//!   from the truth with the vertices left on the smoothed surface, 0.26–0.35 mm with the
//!   placement (docs/remesh.md).
//! - **Assembly**: one [`PolyMesh`] (tube, junction and cap vertices are disjoint sets, the
//!   strips share the ring and loop vertices, so the result is welded by construction);
//!   checked closed, 2-manifold, consistently oriented and enclosing a positive volume
//!   (outward). Any failure is returned as a reason, and [`remesh_tubes`] then falls back
//!   to the triangle surface.
//!
//! Contract: world mm, faces CCW seen from outside. Cell data `region`: branch id `b` for
//! tubes, `branches + j` for junction `j` (as in [`Decomposition`]), `branches +
//! junctions + c` for cap `c`; `cell_type`: 3 or 4 (VTK triangle / quad), by face size.
//!
//! [`decompose`]: super::decompose::decompose
//! [`pants_layout`]: super::pants_layout::pants_layout
//! [`hull_layout`]: super::hull_layout::hull_layout
//! [`relax_tangential`]: super::relax::relax_tangential
//! [`place_on_reference`]: super::snap::place_on_reference

use super::centreline::{
    centreline_graph, short_cycle_branches, CentrelineGraph, CentrelineOptions, NodeKind,
};
use super::decompose::{decompose, decompose_with_cuts, Decomposition};
use super::distance_transform::distance_to_background;
use super::hull_layout::hull_layout;
use super::pants_layout::pants_layout;
use super::relax::{relax_tangential, RelaxOptions};
use super::skeleton::{prune_spurs, skeletonize, PruneOptions};
use super::snap::{place_on_reference, MaskSurface, SnapOptions};
use super::tubes::{median_radius, target_edge, tube_rings_except, TubeOptions};
use crate::components::{label_components, Connectivity};
use crate::mesh::{Attribute, Mesh};
use crate::metrics::{self, TriangleIndex};
use crate::poly_mesh::PolyMesh;
use crate::union_find::UnionFind;
use crate::volume::Volume;
use glam::{DVec3, Vec3};
use std::collections::HashMap;

/// Options of [`remesh_tubes`].
#[derive(Debug, Clone, PartialEq)]
pub struct TubeMeshOptions {
    /// Spur pruning of the skeleton.
    pub prune: PruneOptions,
    /// Centreline graph.
    pub centreline: CentrelineOptions,
    /// Tubes (and the decomposition cuts they use).
    pub tubes: TubeOptions,
    /// Tangential relaxation of the junction and cap vertices.
    pub relax: RelaxOptions,
    /// Final placement of every vertex on the blurred-mask reference.
    pub snap: SnapOptions,
    /// The acceptance check ([`AssemblePlan::max_deviation_mm`]) in voxels (the cube
    /// root of the voxel volume): a face farther than this from the smoothed surface
    /// refuses the mesh and its tube, cap or junction takes the next rung of the fallback
    /// ladder. 0: no check.
    pub max_deviation_voxels: f64,
}

impl Default for TubeMeshOptions {
    fn default() -> Self {
        TubeMeshOptions {
            prune: PruneOptions::default(),
            centreline: CentrelineOptions::default(),
            tubes: TubeOptions::default(),
            relax: RelaxOptions::default(),
            snap: SnapOptions::default(),
            max_deviation_voxels: 1.0,
        }
    }
}

/// What [`remesh_tubes`] produced.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TubeMeshReport {
    /// Faces of the output.
    pub faces: usize,
    /// Quads of the output.
    pub quads: usize,
    /// Closed (no boundary edge).
    pub closed: bool,
    /// Every edge in exactly two faces, every vertex one fan.
    pub manifold: bool,
    /// Every interior edge traversed in opposite directions by its two faces.
    pub oriented: bool,
    /// Tubes, junctions and caps meshed (0 on fallback).
    pub tubes: usize,
    /// Junctions meshed.
    pub junctions: usize,
    /// Caps meshed.
    pub caps: usize,
    /// Why the triangle surface was kept instead, if it was.
    pub fallback: Option<String>,
    /// Junctions meshed from their smoothed triangles instead of the quad layout, with
    /// the reason (empty when every junction got the layout).
    pub junction_fallbacks: Vec<String>,
    /// Components of a multi-component surface that kept their triangles, with why.
    pub component_fallbacks: Vec<String>,
    /// Short skeleton cycles (noise handles) removed before meshing.
    pub handles_removed: usize,
}

impl TubeMeshReport {
    /// Fraction of quads among the faces.
    pub fn quad_share(&self) -> f64 {
        if self.faces == 0 {
            0.0
        } else {
            self.quads as f64 / self.faces as f64
        }
    }
}

/// Counts of the assembled parts.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Parts {
    /// Tubes.
    pub tubes: usize,
    /// Junctions.
    pub junctions: usize,
    /// Caps.
    pub caps: usize,
    /// Junctions meshed with triangles from the smoothed patch instead of the quad layout,
    /// with why.
    pub junction_fallbacks: Vec<String>,
    /// Short skeleton cycles (noise handles) cut before meshing.
    pub handles_removed: usize,
}

/// Why [`assemble`] refused, and the junctions the failure is next to when it is located
/// (for each face that folded, the junction node nearest to it; or the junction whose
/// patch could not be joined): the caller can mesh those junctions alone with triangles
/// and retry.
#[derive(Debug, Clone, PartialEq)]
pub struct AssembleFailure {
    /// What went wrong.
    pub reason: String,
    /// Junction indices (into `Decomposition::junction_nodes`) it is blamed on, ascending;
    /// empty when it is not located.
    pub junctions: Vec<usize>,
    /// Branches whose tube (or cap) it is blamed on, ascending: the caller can absorb
    /// them into a junction's triangle patch and retry (see
    /// [`AssemblePlan::max_deviation_mm`]).
    pub branches: Vec<usize>,
}

impl std::fmt::Display for AssembleFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)?;
        match self.junctions.as_slice() {
            [] => {}
            [j] => write!(f, " (at junction {j})")?,
            js => write!(f, " (at junctions {js:?})")?,
        }
        match self.branches.as_slice() {
            [] => Ok(()),
            bs => write!(f, " (on branches {bs:?})"),
        }
    }
}

impl From<String> for AssembleFailure {
    fn from(reason: String) -> Self {
        AssembleFailure {
            reason,
            junctions: Vec::new(),
            branches: Vec::new(),
        }
    }
}

/// The full chain for one binary mask and its smoothed surface: skeleton, pruning,
/// centreline graph, decomposition, tubes, junctions, caps; on any failure the triangle
/// surface as a [`PolyMesh`] with the reason in the report. Never drops the surface.
///
/// A surface with several connected components is remeshed per component, each from
/// the 6-connected mask component it bounds (the inside connectivity of the
/// extractors); a component that cannot be meshed keeps its triangles and gets an entry
/// in `component_fallbacks`; `fallback` is set only when no component was remeshed.
pub fn remesh_tubes(
    mask: &Volume<u8>,
    surface: &Mesh,
    opts: &TubeMeshOptions,
) -> (PolyMesh, TubeMeshReport) {
    let parts = surface.split_components();
    if parts.len() <= 1 {
        return remesh_component(mask, surface, opts);
    }
    let labels = label_components(mask, Connectivity::Six);
    let to_index = mask.grid.world_to_index();
    let dims = mask.dims();
    let mut all = PolyMesh::default();
    let mut rep = TubeMeshReport::default();
    let mut reasons = Vec::new();
    for (c, part) in parts.iter().enumerate() {
        // The mask component: the most frequent label among the voxels next to the
        // component's vertices.
        let mut votes: HashMap<u32, usize> = HashMap::new();
        for v in &part.positions {
            let q = to_index.transform_point3(v.as_dvec3());
            for d in 0..8 {
                let ijk = [
                    q.x.floor() as i64 + (d & 1),
                    q.y.floor() as i64 + ((d >> 1) & 1),
                    q.z.floor() as i64 + ((d >> 2) & 1),
                ];
                if (0..3).all(|a| ijk[a] >= 0 && (ijk[a] as usize) < dims[a]) {
                    let l = labels.labels.data[[ijk[0] as usize, ijk[1] as usize, ijk[2] as usize]];
                    if l > 0 {
                        *votes.entry(l).or_default() += 1;
                    }
                }
            }
        }
        let label = votes
            .into_iter()
            .max_by_key(|&(l, n)| (n, std::cmp::Reverse(l)));
        let (pm, r) = match label {
            Some((l, _)) => {
                let mut sub = mask.clone();
                sub.data
                    .iter_mut()
                    .zip(labels.labels.data.iter())
                    .for_each(|(m, &x)| *m = u8::from(x == l && *m != 0));
                remesh_component(&sub, part, opts)
            }
            None => {
                let r = TubeMeshReport {
                    fallback: Some("no mask voxel next to the component".into()),
                    ..Default::default()
                };
                (triangles_as_poly(part), r)
            }
        };
        if let Some(reason) = &r.fallback {
            rep.component_fallbacks.push(format!(
                "component {c} ({} triangles): {reason}",
                part.num_faces()
            ));
            reasons.push(reason.clone());
        }
        rep.tubes += r.tubes;
        rep.junctions += r.junctions;
        rep.caps += r.caps;
        rep.handles_removed += r.handles_removed;
        rep.junction_fallbacks.extend(
            r.junction_fallbacks
                .iter()
                .map(|j| format!("component {c}: {j}")),
        );
        all.append(&pm);
    }
    if reasons.len() == parts.len() {
        rep.fallback = Some(reasons.join("; "));
    }
    let topo = metrics::topology(&triangulate(&all));
    rep.faces = all.num_faces();
    rep.quads = (0..all.num_faces())
        .filter(|&f| all.face(f).len() == 4)
        .count();
    rep.closed = topo.closed();
    rep.manifold = topo.manifold();
    rep.oriented = topo.inconsistent_edges == 0;
    (all, rep)
}

/// [`remesh_tubes`] for one connected surface and its mask.
fn remesh_component(
    mask: &Volume<u8>,
    surface: &Mesh,
    opts: &TubeMeshOptions,
) -> (PolyMesh, TubeMeshReport) {
    let dist = distance_to_background(mask);
    let mut skel = skeletonize(mask);
    prune_spurs(&mut skel, &dist, &opts.prune);
    let mut graph = centreline_graph(&skel, &dist, &opts.centreline);
    // Noise handles: short cycles are cut out of the skeleton (their branch voxels) and the
    // graph rebuilt, so a bump bridging a dent does not become a tiny loop of tubes.
    let mut handles_removed = 0;
    for _ in 0..4 {
        let short = short_cycle_branches(&graph, opts.centreline.short_loop_factor);
        let cut: Vec<&[usize; 3]> = short
            .iter()
            .flat_map(|&b| graph.branches[b].voxels.iter())
            .collect();
        if cut.is_empty() {
            break;
        }
        for &[i, j, k] in cut {
            skel.data[[i, j, k]] = 0;
        }
        handles_removed += short.len();
        prune_spurs(&mut skel, &dist, &opts.prune);
        graph = centreline_graph(&skel, &dist, &opts.centreline);
    }
    let mut dec = decompose(surface, &graph, &opts.tubes.decompose);
    let reference = (opts.snap.sigma_mm > 0.0).then(|| {
        let tube = MaskSurface::new(mask, opts.snap.sigma_mm);
        let junction = (opts.snap.junction_sigma_mm > 0.0
            && opts.snap.junction_sigma_mm != opts.snap.sigma_mm)
            .then(|| MaskSurface::new(mask, opts.snap.junction_sigma_mm));
        (tube, junction)
    });
    let snap = reference
        .as_ref()
        .map(|(t, j)| ([t, j.as_ref().unwrap_or(t)], &opts.snap));
    let run = |dec: &Decomposition, plan: &AssemblePlan| {
        assemble(surface, dec, &graph, &opts.tubes, &opts.relax, snap, plan)
    };
    // A failure near a junction with the quad layout (a fold the relaxation does not
    // undo) turns that junction alone into a triangle patch, and the assembly is run
    // again. When the triangle patch fails too (its boundary does not separate into one
    // loop per tube: tubes fused past the cut, or cuts running into each other; its
    // strips fold), it is clipped a whole edge short of its rings, then that junction's
    // cut is grown and the patch and the wider clip are tried again, up to
    // `DecomposeOptions::max_cut_growths` times and as long as every incident tube keeps
    // an edge of length between its cuts. When the cut can grow no further, the
    // junction absorbs its shortest branch into its patch (up to
    // `DecomposeOptions::max_absorbed_branches`; a branch to another junction joins the
    // two into one patch) and its patch is tried again from the first margin. The
    // component keeps its triangles only when no junction is left to blame. The quad
    // layout is not tried again on a grown cut: a layout of a long junction bridges
    // narrow crotches (a flat cross with 57° crotches: a sheet 0.98 mm off the truth
    // across one, where its patch is 0.34).
    let nj = dec.junction_nodes.len();
    let nb = graph.branches.len();
    let edge = target_edge(&graph, &opts.tubes);
    let dopts = &opts.tubes.decompose;
    let sp = mask.grid.spacing;
    let mut plan = AssemblePlan {
        layouts: vec![true; nj],
        margins: vec![PATCH_MARGINS[0]; nj],
        absorbed: vec![false; nb],
        max_deviation_mm: (opts.max_deviation_voxels > 0.0)
            .then(|| opts.max_deviation_voxels * (sp[0] * sp[1] * sp[2]).cbrt()),
    };
    let mut growths = vec![0usize; nj];
    // Branch `b` absorbed into the patch of junction `at`'s group; that group (perhaps
    // now joined with the one at b's other end) starts its patch over at the first
    // margin, with the most cut growths any of its junctions had. Returns its name.
    let absorb = |plan: &mut AssemblePlan,
                  growths: &mut [usize],
                  dec: &Decomposition,
                  b: usize,
                  at: usize| {
        plan.absorbed[b] = true;
        let group = junction_groups(&graph, dec, plan);
        let k = group[at];
        plan.layouts[k] = false;
        plan.margins[k] = PATCH_MARGINS[0];
        growths[k] = (0..nj)
            .filter(|&m| group[m] == k)
            .map(|m| growths[m])
            .max()
            .unwrap_or(0);
        k
    };
    // What was tried, in order (the report's `junction_fallbacks`).
    let mut events: Vec<String> = Vec::new();
    let mut layout_blamed = false;
    let (pm, mut parts, fallback) = loop {
        match run(&dec, &plan) {
            Ok((pm, parts)) => break (pm, parts, None),
            // Every blamed junction (group) takes its next rung, all before one re-run.
            Err(f) if !f.junctions.is_empty() || !f.branches.is_empty() => {
                let mut cuts = dec.cuts_mm.clone();
                let mut regrow = false;
                let mut stuck = false;
                let mut done: Vec<usize> = Vec::new();
                // A tube or cap that cannot follow its surface goes into the patch of a
                // junction at its ends (the group of both when it joins two).
                for &b in &f.branches {
                    let at = graph.branches[b]
                        .nodes
                        .iter()
                        .find_map(|&n| dec.junction_nodes.iter().position(|&x| x == n));
                    let Some(at) = at.filter(|_| !plan.is_absorbed(b)) else {
                        stuck = true;
                        break;
                    };
                    let k = absorb(&mut plan, &mut growths, &dec, b, at);
                    events.push(format!(
                        "branch {b}: absorbed into the patch of junction {k} ({})",
                        f.reason
                    ));
                    done.push(k);
                }
                for &blamed in f.junctions.iter().filter(|_| !stuck) {
                    let group = junction_groups(&graph, &dec, &plan);
                    let j = group[blamed];
                    if done.contains(&j) {
                        continue;
                    }
                    let members: Vec<usize> = (0..nj).filter(|&m| group[m] == j).collect();
                    let why = reason_for(&f, j);
                    if plan.layouts[j] {
                        plan.layouts[j] = false;
                        layout_blamed = true;
                        events.push(format!("junction {j}: the quad layout gave: {}", why));
                        done.push(j);
                        continue;
                    }
                    if plan.margins[j] < PATCH_MARGINS[1] {
                        plan.margins[j] = PATCH_MARGINS[1];
                        events.push(format!(
                            "junction {j}: patch clipped {} edge short of its rings (at {} \
                             edge it gave: {})",
                            PATCH_MARGINS[1], PATCH_MARGINS[0], why
                        ));
                        done.push(j);
                        continue;
                    }
                    // Grow the cut of every junction of the group that can grow.
                    let mut grown = Vec::new();
                    if growths[j] < dopts.max_cut_growths {
                        for &m in &members {
                            let node = dec.junction_nodes[m];
                            let limit = cut_limit(&graph, &dec, &cuts, &plan, node, edge);
                            let next = (cuts[m] * dopts.cut_growth).min(limit);
                            if next > cuts[m] * 1.01 {
                                grown.push(format!("{:.2} to {next:.2} mm", cuts[m]));
                                cuts[m] = next;
                            }
                        }
                    }
                    if !grown.is_empty() {
                        events.push(format!(
                            "junction {j}: cut grown from {} (the triangle patch gave: {})",
                            grown.join(", "),
                            why
                        ));
                        growths[j] += 1;
                        plan.margins[j] = PATCH_MARGINS[0];
                        regrow = true;
                        done.push(j);
                        continue;
                    }
                    // Absorb the group's shortest branch.
                    let swallowed = (0..nb)
                        .filter(|&b| {
                            plan.is_absorbed(b)
                                && graph.branches[b]
                                    .nodes
                                    .iter()
                                    .any(|&n| members.iter().any(|&m| dec.junction_nodes[m] == n))
                        })
                        .count();
                    let shortest = members
                        .iter()
                        .flat_map(|&m| graph.nodes[dec.junction_nodes[m]].branches.iter().copied())
                        .filter(|&b| !plan.is_absorbed(b))
                        .min_by(|&x, &y| {
                            let (lx, ly) = (graph.branches[x].length(), graph.branches[y].length());
                            lx.total_cmp(&ly).then(x.cmp(&y))
                        });
                    match shortest {
                        Some(b) if swallowed < dopts.max_absorbed_branches => {
                            let k = absorb(&mut plan, &mut growths, &dec, b, j);
                            events.push(format!(
                                "junction {j}: branch {b} ({:.2} mm) absorbed into its patch (the \
                                 triangle patch gave: {})",
                                graph.branches[b].length(),
                                why
                            ));
                            done.push(k);
                        }
                        _ => {
                            stuck = true;
                            break;
                        }
                    }
                }
                if stuck {
                    break (triangles_as_poly(surface), Parts::default(), Some(f.reason));
                }
                if regrow {
                    dec = decompose_with_cuts(surface, &graph, &cuts);
                }
            }
            Err(f) => match plan.layouts.iter().position(|&l| l) {
                // Not located: every junction's layout is suspect (as before).
                Some(_) if !layout_blamed => {
                    layout_blamed = true;
                    events.push(format!(
                        "all junctions: the quad layouts gave: {}",
                        f.reason
                    ));
                    plan.layouts.iter_mut().for_each(|l| *l = false);
                }
                _ => {
                    break (triangles_as_poly(surface), Parts::default(), Some(f.reason));
                }
            },
        }
    };
    if fallback.is_none() {
        for b in &events {
            parts.junction_fallbacks.push(b.clone());
        }
    }
    if handles_removed > 0 {
        parts.handles_removed = handles_removed;
    }
    let topo = metrics::topology(&triangulate(&pm));
    let report = TubeMeshReport {
        faces: pm.num_faces(),
        quads: (0..pm.num_faces())
            .filter(|&f| pm.face(f).len() == 4)
            .count(),
        closed: topo.closed(),
        manifold: topo.manifold(),
        oriented: topo.inconsistent_edges == 0,
        tubes: parts.tubes,
        junctions: parts.junctions,
        caps: parts.caps,
        junction_fallbacks: parts.junction_fallbacks.clone(),
        component_fallbacks: Vec::new(),
        handles_removed: parts.handles_removed,
        fallback,
    };
    (pm, report)
}

/// The part of a failure's reason that is junction `j`'s own (the assembly joins one
/// reason per failing patch with "; ", each starting "junction j:"), else all of it.
fn reason_for(f: &AssembleFailure, j: usize) -> &str {
    let own = format!("junction {j}:");
    f.reason
        .split("; ")
        .find(|r| r.starts_with(&own))
        .unwrap_or(&f.reason)
}

/// The largest cut distance (mm) junction node `node` may take: every incident branch
/// not absorbed by `plan` keeps at least `edge` of arc length between its two cuts (a
/// vessel end's cut is the branch radius, as [`tube_rings_except`] places it; a loop
/// branch with both ends at `node` gives half its spare length to each).
fn cut_limit(
    graph: &CentrelineGraph,
    dec: &Decomposition,
    cuts: &[f64],
    plan: &AssemblePlan,
    node: usize,
    edge: f64,
) -> f64 {
    // The other end's cut as it will be (`cuts`, one per junction of `dec`, may already
    // hold this round's growth of a neighbouring junction).
    let cut_at = |n: usize, r: f64| {
        dec.junction_nodes
            .iter()
            .position(|&x| x == n)
            .map_or(r, |j| cuts[j])
    };
    graph.nodes[node]
        .branches
        .iter()
        .filter(|&&b| !plan.is_absorbed(b))
        .map(|&b| {
            let br = &graph.branches[b];
            let r = median_radius(&br.radii);
            // A thousandth of an edge to spare: at the limit exactly, [`tube_rings`]'s own
            // `s1 − s0 < edge` test can fail by rounding (seen: 0.617278 against 0.617279
            // on a 63-capsule tree, which then kept its triangles as a whole).
            let spare = br.length() - 1.001 * edge;
            match (br.nodes[0] == node, br.nodes[1] == node) {
                (true, true) => 0.5 * spare,
                (true, false) => spare - cut_at(br.nodes[1], r),
                (false, true) => spare - cut_at(br.nodes[0], r),
                (false, false) => f64::INFINITY,
            }
        })
        .fold(f64::INFINITY, f64::min)
}

/// The triangle surface as a polygon mesh (`region` 0, `cell_type` 3).
pub fn triangles_as_poly(mesh: &Mesh) -> PolyMesh {
    let mut pm = PolyMesh {
        positions: mesh.positions.clone(),
        ..Default::default()
    };
    for t in &mesh.triangles {
        pm.push_face(t);
    }
    let nf = pm.num_faces();
    pm.cell_data
        .push(("region".into(), Attribute::I32(vec![0; nf])));
    pm.cell_data
        .push(("cell_type".into(), Attribute::I32(vec![3; nf])));
    pm
}

/// Fan triangulation of every polygon (quads split along the diagonal from their first
/// vertex); cell data is repeated per triangle.
pub fn triangulate(pm: &PolyMesh) -> Mesh {
    let mut m = Mesh {
        positions: pm.positions.clone(),
        ..Default::default()
    };
    let mut src = Vec::new();
    for f in 0..pm.num_faces() {
        let v = pm.face(f);
        for i in 1..v.len().saturating_sub(1) {
            m.triangles.push([v[0], v[i], v[i + 1]]);
            src.push(f);
        }
    }
    for (name, a) in &pm.cell_data {
        let b = match a {
            Attribute::I32(x) => Attribute::I32(src.iter().map(|&f| x[f]).collect()),
            Attribute::F32(x) => Attribute::F32(src.iter().map(|&f| x[f]).collect()),
            Attribute::Vec3(x) => Attribute::Vec3(src.iter().map(|&f| x[f]).collect()),
        };
        m.set_cell_data(name, b);
    }
    m
}

fn v3(p: DVec3) -> Vec3 {
    Vec3::new(p.x as f32, p.y as f32, p.z as f32)
}

fn centroid(pm: &PolyMesh, ids: &[u32]) -> DVec3 {
    ids.iter()
        .map(|&i| pm.positions[i as usize].as_dvec3())
        .sum::<DVec3>()
        / ids.len() as f64
}

/// A tube end ring seen from its junction: centroid, unit normal pointing away from the
/// junction node (towards the tube).
struct RingPlane {
    centre: DVec3,
    normal: DVec3,
}

impl RingPlane {
    fn new(pm: &PolyMesh, ring: &[u32], node: DVec3) -> RingPlane {
        let centre = centroid(pm, ring);
        let mut normal = DVec3::ZERO;
        for k in 0..ring.len() {
            let p = pm.positions[ring[k] as usize].as_dvec3() - centre;
            let q = pm.positions[ring[(k + 1) % ring.len()] as usize].as_dvec3() - centre;
            normal += p.cross(q);
        }
        let mut normal = normal.normalize_or_zero();
        if normal.dot(centre - node) < 0.0 {
            normal = -normal;
        }
        RingPlane { centre, normal }
    }
}

/// The junction patch `tris` (of `surface`) cut by each ring's plane moved towards the
/// junction by `margin` (or a quarter `margin` deeper than the patch's own boundary near
/// that ring, when that is deeper). What lies past a plane and is connected to that
/// ring's part of the patch boundary is cut away; triangles crossing the plane are split
/// on it (new vertices shared per edge, an end on the plane reused); vertices within a
/// tenth of `margin` of the plane next to the cut are first moved onto it (no slivers).
/// Returns the largest connected piece (orientation kept, compact vertices).
fn clip_to_rings(surface: &Mesh, tris: &[[u32; 3]], rings: &[RingPlane], margin: f64) -> Mesh {
    let mut patch = Mesh {
        positions: surface.positions.clone(),
        triangles: tris.to_vec(),
        ..Default::default()
    };
    patch.remove_unused_vertices();
    let mut pos: Vec<DVec3> = patch.positions.iter().map(|p| p.as_dvec3()).collect();
    // Each plane goes deeper than the patch's own boundary near that ring (the
    // decomposition cut wobbles about the ring), so the whole loop is the plane's.
    let em = crate::mesh::EdgeMap::new(&patch);
    let mut cur = patch.triangles;
    let mut depth = vec![margin; rings.len()];
    let mut seeds: Vec<Vec<u32>> = vec![Vec::new(); rings.len()];
    for (&(a, b), fs) in &em.edges {
        if fs.len() != 1 {
            continue;
        }
        for v in [a, b] {
            let p = pos[v as usize];
            let nearest = (0..rings.len())
                .min_by(|&x, &y| {
                    let dx = (p - rings[x].centre).length_squared();
                    let dy = (p - rings[y].centre).length_squared();
                    dx.total_cmp(&dy)
                })
                .unwrap_or(0);
            let h = (p - rings[nearest].centre).dot(rings[nearest].normal);
            depth[nearest] = depth[nearest].max(-h + 0.25 * margin);
            seeds[nearest].push(v);
        }
    }
    for ((r, &margin), seeds) in rings.iter().zip(&depth).zip(&seeds) {
        // Signed distance past the cut plane; cut away (`out`) is what is past it and
        // connected to this ring's side of the patch boundary (flood fill from there),
        // so another branch's part of the patch that also lies past the plane is kept.
        let mut sd: Vec<f64> = pos
            .iter()
            .map(|&p| (p - r.centre).dot(r.normal) + margin)
            .collect();
        let mut adj: Vec<Vec<u32>> = vec![Vec::new(); pos.len()];
        for t in &cur {
            for k in 0..3 {
                adj[t[k] as usize].push(t[(k + 1) % 3]);
                adj[t[(k + 1) % 3] as usize].push(t[k]);
            }
        }
        let mut out = vec![false; pos.len()];
        let mut stack: Vec<u32> = seeds
            .iter()
            .copied()
            .filter(|&v| sd[v as usize] > 0.0 && !adj[v as usize].is_empty())
            .collect();
        stack.iter().for_each(|&v| out[v as usize] = true);
        while let Some(v) = stack.pop() {
            for &w in &adj[v as usize] {
                if !out[w as usize] && sd[w as usize] > 0.0 {
                    out[w as usize] = true;
                    stack.push(w);
                }
            }
        }
        // Vertices within a tenth of the margin of the plane, on the cut's front (cut
        // away, or next to what is), go onto it: no sliver between them and the cut.
        let snap = 0.1 * margin;
        for v in 0..pos.len() {
            let near_cut = out[v] || adj[v].iter().any(|&w| out[w as usize]);
            if near_cut && sd[v].abs() < snap {
                pos[v] -= sd[v] * r.normal;
                sd[v] = 0.0;
                out[v] = false;
            }
        }
        let mut on_edge: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(cur.len());
        for t in &cur {
            let out = t.map(|v| out[v as usize]);
            let n_out = out.iter().filter(|&&o| o).count();
            if n_out == 0 {
                next.push(*t);
                continue;
            }
            if n_out == 3 {
                continue;
            }
            // The point where edge (a, b) meets the plane; an end on the plane is that
            // end itself (no duplicate vertex).
            let mut cut = |a: u32, b: u32, pos: &mut Vec<DVec3>| -> u32 {
                let (sa, sb) = (sd[a as usize], sd[b as usize]);
                if sa == 0.0 {
                    return a;
                }
                if sb == 0.0 {
                    return b;
                }
                *on_edge.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let w = sa / (sa - sb);
                    pos.push(pos[a as usize].lerp(pos[b as usize], w));
                    (pos.len() - 1) as u32
                })
            };
            // Rotate so that the lone vertex (the one inside when two are out, the one
            // out when one is out) comes first; orientation is kept.
            let lone = (0..3).find(|&k| out[k] == (n_out == 1)).unwrap_or(0);
            let (a, b, c) = (t[lone], t[(lone + 1) % 3], t[(lone + 2) % 3]);
            let ab = cut(a, b, &mut pos);
            let ca = cut(c, a, &mut pos);
            let mut keep = |f: [u32; 3]| {
                if f[0] != f[1] && f[1] != f[2] && f[2] != f[0] {
                    next.push(f);
                }
            };
            if n_out == 2 {
                // a inside, b and c cut away.
                keep([a, ab, ca]);
            } else {
                // a cut away, b and c inside.
                keep([ab, b, c]);
                keep([ab, c, ca]);
            }
        }
        cur = next;
    }
    let cut = Mesh {
        positions: pos.iter().map(|p| p.as_vec3()).collect(),
        triangles: cur,
        ..Default::default()
    };
    // Largest piece (the first of equal size).
    cut.split_components()
        .into_iter()
        .rev()
        .max_by_key(|m| m.num_faces())
        .unwrap_or_default()
}

/// The kept junction patch (smoothed-surface triangles, ≈ voxel size) decimated by
/// quadric edge collapse to about the triangle count of equilateral triangles of the
/// target `edge` over its area, boundary free to coarsen along itself (the boundary
/// quadrics keep the loops on their planes), so the junction matches the tubes' size.
fn coarsen_patch(mesh: Mesh, edge: f64) -> Mesh {
    let area = metrics::area(&mesh);
    let target = (area / (0.25 * 3f64.sqrt() * edge * edge)).ceil() as usize;
    let folds = |m: &Mesh| folded_edges(&triangles_as_poly(m)).len();
    let before = folds(&mesh);
    // A coarsening that folds the patch (a saddle between fused tubes, a small side
    // branch) is refused for a gentler one (twice, then four times the faces), then for
    // none.
    for t in [target, 2 * target, 4 * target] {
        if t >= mesh.num_faces() {
            break;
        }
        let opts = crate::decimate::QemOptions {
            target_faces: Some(t),
            region_faces: 0,
            ..Default::default()
        };
        let coarse = crate::decimate::decimate_qem(&mesh, &opts).0;
        if folds(&coarse) <= before {
            return coarse;
        }
    }
    mesh
}

/// Angle parameter of a closed loop about a ring's axis, in turns (entry i at vertex i,
/// the closing vertex one turn after the first), measured from `from` (a direction in
/// the ring plane) and in the circulation `sign` (±1); non-decreasing (a loop that
/// doubles back, e.g. a trimmed patch boundary, is held at its furthest angle).
fn angle_params(pm: &PolyMesh, ids: &[u32], plane: &RingPlane, from: DVec3, sign: f64) -> Vec<f64> {
    let v = plane.normal.cross(from);
    let angle = |i: u32| {
        let d = pm.positions[i as usize].as_dvec3() - plane.centre;
        sign * d.dot(v).atan2(d.dot(from))
    };
    let turn = std::f64::consts::TAU;
    let mut t = Vec::with_capacity(ids.len() + 1);
    let mut prev = angle(ids[0]);
    t.push(prev / turn);
    for &id in &ids[1..] {
        let a = angle(id);
        let mut d = a - prev;
        d -= turn * (d / turn).round();
        prev += d;
        let last = *t.last().unwrap_or(&0.0);
        t.push((prev / turn).max(last));
    }
    let close = t[0] + 1.0;
    t.iter_mut().for_each(|x| *x = x.min(close));
    t.push(close);
    t
}

/// Zips the tube end ring `a` (traversed in the direction the strip uses its edges) with
/// the patch boundary loop `b` (same circulation as `a`) into a triangle strip; `b` is
/// rotated to start at the vertex nearest `a[0]`, and the two are walked together by
/// their angle about the ring's axis (so a jagged loop does not drift off the ring).
fn zip(pm: &mut PolyMesh, region: &mut Vec<i32>, id: i32, a: &[u32], b: &[u32], plane: &RingPlane) {
    let p0 = pm.positions[a[0] as usize];
    let start = (0..b.len())
        .min_by(|&x, &y| {
            let dx = pm.positions[b[x] as usize].distance_squared(p0);
            let dy = pm.positions[b[y] as usize].distance_squared(p0);
            dx.total_cmp(&dy)
        })
        .unwrap_or(0);
    let b: Vec<u32> = (0..b.len()).map(|k| b[(start + k) % b.len()]).collect();
    let d0 = p0.as_dvec3() - plane.centre;
    let from = (d0 - d0.dot(plane.normal) * plane.normal).normalize_or_zero();
    // Circulation of `a` about the normal: the sign of its (Newell) area along it.
    let mut area = DVec3::ZERO;
    for k in 0..a.len() {
        let p = pm.positions[a[k] as usize].as_dvec3() - plane.centre;
        let q = pm.positions[a[(k + 1) % a.len()] as usize].as_dvec3() - plane.centre;
        area += p.cross(q);
    }
    let sign = if area.dot(plane.normal) >= 0.0 {
        1.0
    } else {
        -1.0
    };
    let sa = angle_params(pm, a, plane, from, sign);
    let sb = angle_params(pm, &b, plane, from, sign);
    let (n, m) = (a.len(), b.len());
    let (mut i, mut j) = (0, 0);
    while i < n || j < m {
        let advance_a = if i == n {
            false
        } else if j == m {
            true
        } else {
            sa[i + 1] <= sb[j + 1]
        };
        if advance_a {
            pm.push_face(&[a[i], a[(i + 1) % n], b[j % m]]);
            i += 1;
        } else {
            pm.push_face(&[b[(j + 1) % m], b[j % m], a[i % n]]);
            j += 1;
        }
        region.push(id);
    }
}

/// Boundary loops of a triangle patch, each in the direction its triangles use the
/// edges. Errors when a vertex has two outgoing boundary edges.
fn boundary_loops(tris: &[[u32; 3]]) -> Result<Vec<Vec<u32>>, String> {
    let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
    for t in tris {
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
        }
    }
    if directed.values().any(|&c| c > 1) {
        return Err("junction patch is not consistently oriented".into());
    }
    let mut next: HashMap<u32, u32> = HashMap::new();
    for &(u, v) in directed.keys() {
        if !directed.contains_key(&(v, u)) && next.insert(u, v).is_some() {
            return Err(format!("junction patch boundary not simple at vertex {u}"));
        }
    }
    let mut loops = Vec::new();
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    let mut seen = std::collections::HashSet::new();
    for s in starts {
        if seen.contains(&s) {
            continue;
        }
        let mut l = vec![s];
        seen.insert(s);
        let mut u = s;
        loop {
            let v = *next
                .get(&u)
                .ok_or_else(|| "junction patch boundary is open".to_string())?;
            if v == s {
                break;
            }
            if !seen.insert(v) {
                return Err("junction patch boundary loops cross".into());
            }
            l.push(v);
            u = v;
        }
        loops.push(l);
    }
    Ok(loops)
}

/// How far short of its tube rings a triangle junction patch is clipped, in target edges:
/// first half an edge; when the patch cannot be joined at that, a whole edge (the strip
/// between the clipped loop and the ring gets room on a patch whose cut wobbles, a noisy
/// or small one) before the junction's cut is grown.
pub const PATCH_MARGINS: [f64; 2] = [0.5, 1.0];

/// What [`assemble`] is asked to do per junction and per branch: the state of the
/// fallback ladder of [`remesh_tubes`]. A missing entry takes the first rung, so
/// `AssemblePlan::default()` is every junction's quad layout, nothing absorbed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AssemblePlan {
    /// Per junction (index into `Decomposition::junction_nodes`): `false` meshes it with
    /// triangles from its smoothed patch instead of the quad layout; missing: `true`.
    pub layouts: Vec<bool>,
    /// Per junction: how far short of its rings that patch is clipped, in target edges
    /// (one of [`PATCH_MARGINS`]); missing: the first.
    pub margins: Vec<f64>,
    /// Per branch: `true` meshes the branch (its tube, and its cap at a vessel end) as
    /// part of the triangle patch of the junction(s) at its ends instead of as a tube;
    /// two junctions joined by an absorbed branch share one patch ([`junction_groups`]).
    /// Missing: `false`.
    pub absorbed: Vec<bool>,
    /// The acceptance check: a mesh with a face farther than this (mm) from the
    /// smoothed surface it remeshes is refused, blamed on that face's tube (its branch),
    /// cap (its branch) or junction. The remesh places vertices on the blurred mask's
    /// level set, which differs from the smoothed surface by at most 0.35 mm on the 14
    /// phantom cases (measured; docs/remesh.md, Contract); a face farther off is a
    /// tube whose rings cannot follow its cross-section (two fused siblings) or a strip
    /// that spans a crease. `None`: no check.
    pub max_deviation_mm: Option<f64>,
}

impl AssemblePlan {
    fn layout(&self, j: usize) -> bool {
        self.layouts.get(j).copied().unwrap_or(true)
    }

    fn margin(&self, j: usize) -> f64 {
        self.margins.get(j).copied().unwrap_or(PATCH_MARGINS[0])
    }

    /// Whether branch `b` is absorbed into a junction patch.
    pub fn is_absorbed(&self, b: usize) -> bool {
        self.absorbed.get(b).copied().unwrap_or(false)
    }
}

/// The group of each junction (index into `dec.junction_nodes`): junctions joined by an
/// absorbed branch share one triangle patch, named by the smallest junction index of
/// the group (a junction alone is its own group).
pub fn junction_groups(
    graph: &CentrelineGraph,
    dec: &Decomposition,
    plan: &AssemblePlan,
) -> Vec<usize> {
    let nj = dec.junction_nodes.len();
    let junction_of = |n: usize| dec.junction_nodes.iter().position(|&x| x == n);
    let mut uf = UnionFind::new(nj);
    for (b, br) in graph.branches.iter().enumerate() {
        if plan.is_absorbed(b) {
            if let (Some(x), Some(y)) = (junction_of(br.nodes[0]), junction_of(br.nodes[1])) {
                uf.union_min(x, y);
            }
        }
    }
    (0..nj).map(|j| uf.find(j)).collect()
}

/// Tubes, junctions and caps joined into one closed mesh; see the module docs. `Err`
/// carries the reason the vessel cannot be meshed this way, and the junctions (group
/// names, see [`junction_groups`]) it is blamed on when located. `plan` says per
/// junction whether its quad layout is tried and how far short of its rings its triangle
/// patch is clipped, and per branch whether it is absorbed into its junctions' patch
/// (see [`AssemblePlan`]). A group of junctions, or a junction with an absorbed branch,
/// always gets the triangle patch.
/// The graph may have cycles through junctions (a ring): they are meshed like a tree.
#[allow(clippy::too_many_arguments)]
pub fn assemble(
    surface: &Mesh,
    dec: &Decomposition,
    graph: &CentrelineGraph,
    opts: &TubeOptions,
    relax: &RelaxOptions,
    reference: Option<([&MaskSurface; 2], &SnapOptions)>,
    plan: &AssemblePlan,
) -> Result<(PolyMesh, Parts), AssembleFailure> {
    if graph.node_free_loops > 0 {
        return Err(format!(
            "centreline graph has {} loop(s) without a junction (a ring with no branch)",
            graph.node_free_loops
        )
        .into());
    }
    if graph.branches.is_empty() {
        return Err(String::from("no centreline branch (not tubular)").into());
    }
    if let Some(b) = graph.branches.iter().position(|b| b.nodes[0] == b.nodes[1]) {
        return Err(format!("branch {b} starts and ends at the same node").into());
    }
    let (mut pm, tubes) = tube_rings_except(surface, dec, graph, opts, &plan.absorbed);
    // A branch too short for a tube between its cuts is blamed on itself: the ladder
    // absorbs it into the patch of a junction at its ends (a spur that pruning kept, the
    // short branch of a near-trifurcation).
    let missing: Vec<usize> = (0..graph.branches.len())
        .filter(|&b| !plan.is_absorbed(b) && !tubes.iter().any(|t| t.branch == b))
        .collect();
    if !missing.is_empty() {
        return Err(AssembleFailure {
            reason: format!(
                "branch(es) {missing:?} too short for a tube between their cuts (not tubular)"
            ),
            junctions: Vec::new(),
            branches: missing,
        });
    }
    let mut region = match pm.cell_attribute("region") {
        Some(Attribute::I32(r)) => r.clone(),
        _ => return Err(String::from("tube mesh without region").into()),
    };
    pm.cell_data.clear();
    // Ring vertex ids per (branch, end), in ring order (k increasing); none for an
    // absorbed branch.
    let mut base = 0u32;
    let mut rings: Vec<[Vec<u32>; 2]> = vec![[Vec::new(), Vec::new()]; graph.branches.len()];
    // The caps of thin branches are placed on the finer (junction) field, see
    // `SnapOptions::thin_radius_factor`.
    let thin: Vec<bool> = graph
        .branches
        .iter()
        .map(|br| {
            reference.is_some_and(|(_, so)| {
                median_radius(&br.radii) < so.thin_radius_factor * so.sigma_mm
            })
        })
        .collect();
    let mut fine_vertices: Vec<u32> = Vec::new();
    for t in &tubes {
        let n = t.ring_vertices as u32;
        let first: Vec<u32> = (0..n).map(|k| base + k).collect();
        let last: Vec<u32> = (0..n)
            .map(|k| base + (t.rings as u32 - 1) * n + k)
            .collect();
        rings[t.branch] = [first, last];
        base += t.rings as u32 * n;
    }
    // The ring as the strip/cap uses its edges: at end 0 the tube uses k → k+1, so the
    // neighbour uses k+1 → k (reversed order); at end 1 the tube uses k+1 → k.
    let strip_order = |b: usize, end: usize| -> Vec<u32> {
        let mut r = rings[b][end].clone();
        if end == 0 {
            r.reverse();
        }
        r
    };
    let nb = graph.branches.len();
    let nj = dec.junction_nodes.len();
    let edge = target_edge(graph, opts);
    let all_tris: Vec<[DVec3; 3]> = (0..surface.num_faces()).map(|f| surface.tri(f)).collect();
    // The surface's faces per decomposition region (ascending), in one pass.
    let mut faces_by_region: Vec<Vec<usize>> = vec![Vec::new(); nb + nj];
    for (f, &r) in dec.region.iter().enumerate() {
        if let Some(v) = faces_by_region.get_mut(r as usize) {
            v.push(f);
        }
    }
    let mut free: Vec<u32> = Vec::new();
    let mut junction_fallbacks = Vec::new();
    let mut junction_vertices: Vec<u32> = Vec::new();
    // Junctions, one patch per group (a junction alone, or junctions joined by absorbed
    // branches; see `junction_groups`).
    let group = junction_groups(graph, dec, plan);
    let mut patch_failures: Vec<(usize, String)> = Vec::new();
    for (j, &node) in dec.junction_nodes.iter().enumerate() {
        if group[j] != j {
            continue;
        }
        let id = (nb + j) as u32;
        let members: Vec<usize> = (0..nj).filter(|&m| group[m] == j).collect();
        let member_nodes: Vec<usize> = members.iter().map(|&m| dec.junction_nodes[m]).collect();
        // The branches meshed inside this patch, and the tube ends it joins.
        let swallowed: Vec<usize> = (0..nb)
            .filter(|&b| {
                plan.is_absorbed(b)
                    && graph.branches[b]
                        .nodes
                        .iter()
                        .any(|n| member_nodes.contains(n))
            })
            .collect();
        let ends: Vec<(usize, usize)> = member_nodes
            .iter()
            .flat_map(|&n| {
                graph.nodes[n]
                    .branches
                    .iter()
                    .filter(|&&b| !plan.is_absorbed(b))
                    .flat_map(move |&b| {
                        (0..2)
                            .filter(move |&e| graph.branches[b].nodes[e] == n)
                            .map(move |e| (b, e))
                    })
            })
            .collect();
        let end_node = |(b, e): (usize, usize)| &graph.nodes[graph.branches[b].nodes[e]];
        let ring_loops: Vec<Vec<u32>> = ends.iter().map(|&(b, e)| strip_order(b, e)).collect();
        let nv = pm.positions.len();
        let layout = if ring_loops.len() == 3 {
            pants_layout
        } else {
            hull_layout
        };
        let single = member_nodes.len() == 1 && swallowed.is_empty();
        let laid = if !single {
            Err(format!(
                "quad layout off (one patch for junction nodes {member_nodes:?} and \
                 branches {swallowed:?})"
            ))
        } else if plan.layout(j) {
            layout(
                &mut pm,
                &all_tris,
                graph.nodes[node].position,
                &ring_loops,
                edge,
            )
        } else {
            Err("quad layout off".to_string())
        };
        match laid {
            Ok(pants) => {
                for f in &pants.faces {
                    pm.push_face(f);
                    region.push(id as i32);
                }
                junction_vertices.extend(&pants.new_vertices);
                free.extend(pants.new_vertices);
                continue;
            }
            Err(reason) => {
                pm.positions.truncate(nv);
                junction_fallbacks.push(format!(
                    "junction {j}: {reason}; meshed with triangles from the smoothed patch"
                ));
            }
        }
        let mut faces: Vec<usize> = members
            .iter()
            .map(|&m| nb + m)
            .chain(swallowed.iter().copied())
            .flat_map(|r| faces_by_region[r].iter().copied())
            .collect();
        faces.sort_unstable();
        let tris: Vec<[u32; 3]> = faces.iter().map(|&f| surface.triangles[f]).collect();
        // The tube rings stand at the patch's cut, so the patch reaches up to (and past)
        // them; zipped as it is, its strips fold back over it. Cut it by a plane parallel
        // to each ring, half an edge short of it, so each strip joins two parallel loops.
        let ring_planes: Vec<RingPlane> = ends
            .iter()
            .map(|&(b, e)| RingPlane::new(&pm, &rings[b][e], end_node((b, e)).position))
            .collect();
        let margin = plan.margin(j);
        let patch = clip_to_rings(surface, &tris, &ring_planes, margin * edge);
        // Every junction's patch is tried before a failure is returned, so that one
        // re-run of the ladder moves all of them on (a 31-junction tree took one run
        // per failing patch).
        let join = || -> Result<(), String> {
            if patch.triangles.is_empty() {
                return Err(format!("junction {j} has an empty patch"));
            }
            let patch = coarsen_patch(patch, edge);
            let loops = boundary_loops(&patch.triangles)?;
            if loops.len() != ends.len() {
                return Err(format!(
                    "junction {j}: {} boundary loops for {} incident tubes",
                    loops.len(),
                    ends.len()
                ));
            }
            let first = pm.positions.len() as u32;
            pm.positions.extend(&patch.positions);
            // Placed like a layout junction's vertices (the finer reference near crotches).
            junction_vertices.extend(first..pm.positions.len() as u32);
            for t in &patch.triangles {
                pm.push_face(&t.map(|v| first + v));
                region.push(id as i32);
            }
            let loops: Vec<Vec<u32>> = loops
                .iter()
                .map(|l| l.iter().map(|&v| first + v).collect())
                .collect();
            // Match loops to rings by centroid distance (greedy over sorted pairs).
            let mut pairs = Vec::new();
            for (li, l) in loops.iter().enumerate() {
                let cl = centroid(&pm, l);
                for (ei, &(b, e)) in ends.iter().enumerate() {
                    let d = (centroid(&pm, &rings[b][e]) - cl).length();
                    pairs.push((d, li, ei));
                }
            }
            pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
            let (mut lu, mut eu) = (vec![false; loops.len()], vec![false; ends.len()]);
            for (d, li, ei) in pairs {
                if lu[li] || eu[ei] {
                    continue;
                }
                let (b, e) = ends[ei];
                let r = end_node((b, e)).radius;
                if d > 2.0 * r {
                    return Err(format!(
                        "junction {j}: boundary loop {d:.2} mm from the ring of branch {b}"
                    ));
                }
                lu[li] = true;
                eu[ei] = true;
                zip(
                    &mut pm,
                    &mut region,
                    id as i32,
                    &strip_order(b, e),
                    &loops[li],
                    &ring_planes[ei],
                );
            }
            Ok(())
        };
        if let Err(reason) = join() {
            let own = format!("junction {j}:");
            patch_failures.push((
                j,
                if reason.starts_with(&own) {
                    reason
                } else {
                    format!("{own} {reason}")
                },
            ));
        }
    }
    if !patch_failures.is_empty() {
        let reasons: Vec<&str> = patch_failures.iter().map(|(_, r)| r.as_str()).collect();
        return Err(AssembleFailure {
            reason: reasons.join("; "),
            junctions: patch_failures.iter().map(|&(j, _)| j).collect(),
            branches: Vec::new(),
        });
    }
    // Caps.
    let mut caps = 0;
    let mut cap_branch: Vec<usize> = Vec::new();
    for (b, br) in graph.branches.iter().enumerate() {
        for end in 0..2 {
            if graph.nodes[br.nodes[end]].kind != NodeKind::End || plan.is_absorbed(b) {
                continue;
            }
            let id = (nb + nj + caps) as i32;
            let patch: Vec<[DVec3; 3]> = faces_by_region[b].iter().map(|&f| all_tris[f]).collect();
            let new = cap(
                &mut pm,
                &mut region,
                id,
                &patch,
                &strip_order(b, end),
                opts.cap_spacing,
            )
            .map_err(|e| format!("cap of branch {b}: {e}"))?;
            if thin[b] {
                fine_vertices.extend(&new);
            }
            free.extend(new);
            caps += 1;
            cap_branch.push(b);
        }
    }
    // Junction and cap vertices relaxed on the smoothed surface (ring vertices fixed).
    let mut is_free = vec![false; pm.positions.len()];
    free.iter().for_each(|&v| is_free[v as usize] = true);
    // A junction whose cast rows crossed a crotch can start folded (two faces over each
    // other); more passes unfold it, and a fold that stays is refused.
    let index = TriangleIndex::new(surface);
    relax_tangential(&mut pm, &is_free, &index, relax);
    let mut folds = folded_edges(&pm);
    for _ in 0..3 {
        if folds.is_empty() {
            break;
        }
        relax_tangential(&mut pm, &is_free, &index, relax);
        folds = folded_edges(&pm);
    }
    // Blame goes to the group's patch (named by its smallest junction).
    let near = |pm: &PolyMesh, folds: &[usize]| -> Vec<usize> {
        let mut js: Vec<usize> = nearest_junctions(pm, folds, graph, dec)
            .into_iter()
            .map(|j| group[j])
            .collect();
        js.sort_unstable();
        js.dedup();
        js
    };
    if !folds.is_empty() {
        return Err(AssembleFailure {
            reason: format!(
                "{} folded edge(s) (faces turned by more than {FOLD_DEG}°) left after relaxation",
                folds.len() / 2
            ),
            junctions: near(&pm, &folds),
            branches: Vec::new(),
        });
    }
    // Every vertex onto the blurred-mask reference, chord error balanced. Where that
    // folds the mesh (a saddle between fused tubes, a noise dent: the level set turns
    // faster than the faces can follow), the folded faces' vertices go back to their
    // places on the smoothed surface, which had no fold, until none is left.
    if let Some((refs, so)) = reference {
        let mut which = vec![0usize; pm.positions.len()];
        junction_vertices
            .iter()
            .chain(&fine_vertices)
            .for_each(|&v| which[v as usize] = 1);
        let before = pm.positions.clone();
        place_on_reference(&mut pm, &refs, &which, so.reach_mm, so.balance_passes);
        for _ in 0..8 {
            let folds = folded_edges(&pm);
            if folds.is_empty() {
                break;
            }
            let undo: Vec<u32> = folds
                .iter()
                .flat_map(|&f| pm.face(f).iter().copied())
                .collect();
            for v in undo {
                pm.positions[v as usize] = before[v as usize];
            }
        }
    }
    let (pm, region) = split_bad_quads(&pm, &region, 30.0, 150.0);
    let (mut pm, region) = pair_triangles(&pm, &region, opts_pair_max_deviation());
    let folds = folded_edges(&pm);
    if !folds.is_empty() {
        return Err(AssembleFailure {
            reason: format!(
                "{} folded edge(s) (faces turned by more than {FOLD_DEG}°) in the assembled mesh",
                folds.len() / 2
            ),
            junctions: near(&pm, &folds),
            branches: Vec::new(),
        });
    }
    if let Some(tol) = plan.max_deviation_mm {
        check_deviation(&pm, &region, &index, tol, nb, &group, &cap_branch)?;
    }
    let nf = pm.num_faces();
    let cell_type: Vec<i32> = (0..nf).map(|f| pm.face(f).len() as i32).collect();
    pm.cell_data.push(("region".into(), Attribute::I32(region)));
    pm.cell_data
        .push(("cell_type".into(), Attribute::I32(cell_type)));
    // Checks.
    let tri = triangulate(&pm);
    let topo = metrics::topology(&tri);
    if !topo.closed() || !topo.manifold() || topo.inconsistent_edges > 0 {
        return Err(AssembleFailure::from(format!(
            "assembled mesh not closed/manifold/oriented: {} boundary, {} non-manifold edges, \
             {} non-manifold vertices, {} inconsistent edges",
            topo.boundary_edges,
            topo.nonmanifold_edges,
            topo.nonmanifold_vertices,
            topo.inconsistent_edges
        )));
    }
    if metrics::enclosed_volume(&tri) <= 0.0 {
        return Err(String::from("assembled mesh faces inward").into());
    }
    Ok((
        pm,
        Parts {
            tubes: tubes.len(),
            junctions: nj,
            caps,
            junction_fallbacks,
            handles_removed: 0,
        },
    ))
}

/// The acceptance check of [`AssemblePlan::max_deviation_mm`]: every face of `pm`
/// (corners and centroid of each fan triangle's inner points) within `tol` of the
/// smoothed surface (`index`). `Err` names the regions farther off, as the branches of
/// tubes and caps and the groups (`group`) of junctions, with the worst distance of each.
fn check_deviation(
    pm: &PolyMesh,
    region: &[i32],
    index: &TriangleIndex,
    tol: f64,
    nb: usize,
    group: &[usize],
    cap_branch: &[usize],
) -> Result<(), AssembleFailure> {
    use rayon::prelude::*;
    let reach = 2.0 * tol;
    let dev: Vec<f64> = (0..pm.num_faces())
        .into_par_iter()
        .map(|f| {
            let ids = pm.face(f);
            let p = |k: usize| pm.positions[ids[k] as usize].as_dvec3();
            let mut worst = 0.0f64;
            for k in 1..ids.len() - 1 {
                let (a, b, c) = (p(0), p(k), p(k + 1));
                for w in [
                    [1.0, 1.0, 1.0],
                    [4.0, 1.0, 1.0],
                    [1.0, 4.0, 1.0],
                    [1.0, 1.0, 4.0],
                ] {
                    let x = (a * w[0] + b * w[1] + c * w[2]) / (w[0] + w[1] + w[2]);
                    worst = worst.max(index.distance_within(x, reach));
                }
            }
            worst
        })
        .collect();
    let nj = group.len();
    let mut junctions: Vec<(usize, f64)> = Vec::new();
    let mut branches: Vec<(usize, f64)> = Vec::new();
    for (f, &d) in dev.iter().enumerate() {
        if d <= tol {
            continue;
        }
        let r = region[f] as usize;
        let (list, key) = if r < nb {
            (&mut branches, r)
        } else if r < nb + nj {
            (&mut junctions, group[r - nb])
        } else {
            match cap_branch.get(r - nb - nj) {
                Some(&b) => (&mut branches, b),
                None => continue,
            }
        };
        match list.iter_mut().find(|(k, _)| *k == key) {
            Some(e) => e.1 = e.1.max(d),
            None => list.push((key, d)),
        }
    }
    if junctions.is_empty() && branches.is_empty() {
        return Ok(());
    }
    junctions.sort_by_key(|e| e.0);
    branches.sort_by_key(|e| e.0);
    let name = |what: &str, l: &[(usize, f64)]| {
        l.iter()
            .map(|(k, d)| format!("{what} {k} {d:.2} mm"))
            .collect::<Vec<_>>()
    };
    let mut parts = name("branch", &branches);
    parts.extend(name("junction", &junctions));
    Err(AssembleFailure {
        reason: format!(
            "faces farther than {tol:.2} mm from the smoothed surface ({})",
            parts.join(", ")
        ),
        junctions: junctions.iter().map(|e| e.0).collect(),
        branches: branches.iter().map(|e| e.0).collect(),
    })
}

/// For each of `faces`, the junction whose node is nearest to the face's centroid; the
/// distinct ones, ascending (empty without faces or junctions). Per face, not for the
/// faces' common centroid: on a tree with many junctions the folds of one run can lie at
/// several of them, and their centroid is near none (a 31-junction tree blamed all of
/// its 159 folds on one junction and kept its triangles as a whole).
fn nearest_junctions(
    pm: &PolyMesh,
    faces: &[usize],
    graph: &CentrelineGraph,
    dec: &Decomposition,
) -> Vec<usize> {
    let mut out: Vec<usize> = faces
        .iter()
        .filter_map(|&f| {
            let c = centroid(pm, pm.face(f));
            (0..dec.junction_nodes.len()).min_by(|&a, &b| {
                let da = (graph.nodes[dec.junction_nodes[a]].position - c).length_squared();
                let db = (graph.nodes[dec.junction_nodes[b]].position - c).length_squared();
                da.total_cmp(&db)
            })
        })
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// Closes the ring `ring` (in the order the cap uses its edges) with a quad disc on the
/// cap of its branch's patch (`branch_patch`, the branch's smoothed-surface triangles),
/// quads of `spacing` × the ring's edge; returns the new vertex ids.
fn cap(
    pm: &mut PolyMesh,
    region: &mut Vec<i32>,
    id: i32,
    branch_patch: &[[DVec3; 3]],
    ring: &[u32],
    spacing: f64,
) -> Result<Vec<u32>, String> {
    use std::f64::consts::FRAC_PI_2;
    let n = ring.len();
    let pts: Vec<DVec3> = ring
        .iter()
        .map(|&i| pm.positions[i as usize].as_dvec3())
        .collect();
    let c = pts.iter().sum::<DVec3>() / n as f64;
    // Ring normal (Newell), oriented by the cap's use of the ring: the cap's faces use
    // the ring edges CCW seen from outside, i.e. from beyond the end, so the normal of
    // the polygon in this order points out of the vessel end.
    let mut nrm = DVec3::ZERO;
    for k in 0..n {
        let (p, q) = (pts[k] - c, pts[(k + 1) % n] - c);
        nrm += p.cross(q);
    }
    let t = nrm.normalize_or_zero();
    if t == DVec3::ZERO {
        return Err("degenerate end ring".into());
    }
    let tris: Vec<[DVec3; 3]> = branch_patch
        .iter()
        .filter(|tr| tr.iter().any(|p| (*p - c).dot(t) > 0.0))
        .copied()
        .collect();
    let h = tris
        .iter()
        .flat_map(|tr| tr.iter().map(|p| (*p - c).dot(t)))
        .fold(0.0f64, f64::max);
    if tris.is_empty() || h <= 0.0 {
        return Err("no surface beyond the end ring".into());
    }
    let index = TriangleIndex::from_triangles(tris);
    let project = |g: DVec3| -> DVec3 { index.nearest(g).map_or(g, |x| x.point) };
    let mean_r = pts.iter().map(|p| (*p - c).length()).sum::<f64>() / n as f64;
    let edge = spacing
        * (0..n)
            .map(|k| (pts[(k + 1) % n] - pts[k]).length())
            .sum::<f64>()
        / n as f64;
    let mut new = Vec::new();
    let mut add = |pm: &mut PolyMesh, g: DVec3| -> u32 {
        pm.positions.push(v3(project(g)));
        let v = (pm.positions.len() - 1) as u32;
        new.push(v);
        v
    };
    // Quarter-ellipse arc length ≈ π/2 · mean(r, h); one level per `spacing` × the ring's
    // edge, and the tip grid's cells scaled alike.
    let arc = FRAC_PI_2 * 0.5 * (mean_r + h);
    // An even ring closes with an a × b grid (2(a + b) = n boundary vertices) around the
    // tip, reached by concentric quad rings; an odd ring with a triangle fan.
    let grid = (n % 2 == 0 && n >= 4).then(|| (n / 4, n / 2 - n / 4));
    let (levels, phi_end) = match grid {
        Some((a, bb)) => {
            let w = (0.25 * (a + bb) as f64 * edge).min(0.8 * arc);
            let levels = (((arc - w) / edge).round() as usize).max(1);
            (levels, FRAC_PI_2 * (1.0 - w / arc))
        }
        None => (((arc / edge).round() as usize).max(1), FRAC_PI_2),
    };
    let mut prev: Vec<u32> = ring.to_vec();
    for l in 1..levels {
        let phi = phi_end * l as f64 / levels as f64;
        let cur: Vec<u32> = pts
            .iter()
            .map(|p| add(pm, c + (*p - c) * phi.cos() + t * h * phi.sin()))
            .collect();
        for k in 0..n {
            pm.push_face(&[prev[k], prev[(k + 1) % n], cur[(k + 1) % n], cur[k]]);
            region.push(id);
        }
        prev = cur;
    }
    let Some((a, bb)) = grid else {
        let centre = add(pm, c + t * h);
        // A triangle fan at the centre; the pairing pass merges the fan triangles whose
        // quads are well shaped.
        for k in 0..n {
            pm.push_face(&[prev[k], prev[(k + 1) % n], centre]);
            region.push(id);
        }
        return Ok(new);
    };
    // Grid frame: e1 towards the first ring vertex, e2 = t × e1 (the ring runs CCW).
    let e1 = (pts[0] - c - t * (pts[0] - c).dot(t)).normalize_or_zero();
    if e1 == DVec3::ZERO {
        return Err("degenerate end ring".into());
    }
    let e2 = t.cross(e1);
    let half = 0.5 * ((a * a + bb * bb) as f64).sqrt();
    let mut gid = vec![vec![0u32; bb + 1]; a + 1];
    for (i, col) in gid.iter_mut().enumerate() {
        for (j, g) in col.iter_mut().enumerate() {
            let (x, y) = (i as f64 - 0.5 * a as f64, j as f64 - 0.5 * bb as f64);
            let rho = (x * x + y * y).sqrt() / half;
            let phi = FRAC_PI_2 - rho * (FRAC_PI_2 - phi_end);
            let dir = if rho > 0.0 {
                (e1 * x + e2 * y) / (x * x + y * y).sqrt()
            } else {
                e1
            };
            *g = add(pm, c + dir * mean_r * phi.cos() + t * h * phi.sin());
        }
    }
    // Boundary loop CCW about t: (0,0) → (a,0) → (a,b) → (0,b) → (0,0).
    let mut bnd = Vec::with_capacity(n);
    bnd.extend((0..a).map(|i| gid[i][0]));
    bnd.extend((0..bb).map(|j| gid[a][j]));
    bnd.extend((1..=a).rev().map(|i| gid[i][bb]));
    bnd.extend((1..=bb).rev().map(|j| gid[0][j]));
    let ang = |v: u32| {
        let q = pm.positions[v as usize].as_dvec3() - c;
        q.dot(e2).atan2(q.dot(e1))
    };
    let a0 = ang(prev[0]);
    let start = (0..n)
        .min_by(|&x, &y| {
            let dx = (ang(bnd[x]) - a0).sin().abs() + (1.0 - (ang(bnd[x]) - a0).cos());
            let dy = (ang(bnd[y]) - a0).sin().abs() + (1.0 - (ang(bnd[y]) - a0).cos());
            dx.total_cmp(&dy)
        })
        .unwrap_or(0);
    let g: Vec<u32> = (0..n).map(|k| bnd[(start + k) % n]).collect();
    for k in 0..n {
        pm.push_face(&[prev[k], prev[(k + 1) % n], g[(k + 1) % n], g[k]]);
        region.push(id);
    }
    for i in 0..a {
        for j in 0..bb {
            pm.push_face(&[gid[i][j], gid[i + 1][j], gid[i + 1][j + 1], gid[i][j + 1]]);
            region.push(id);
        }
    }
    Ok(new)
}

/// Dihedral turn between two faces sharing an edge above which [`folded_edges`] calls
/// the edge folded, degrees.
const FOLD_DEG: f64 = 120.0;

/// Edges whose two faces' (Newell) normals turn by more than [`FOLD_DEG`]: a face
/// folded back over its neighbour. Returns the two faces of each such edge.
fn folded_edges(pm: &PolyMesh) -> Vec<usize> {
    let normal: Vec<DVec3> = (0..pm.num_faces())
        .map(|f| {
            let v = pm.face(f);
            let mut n = DVec3::ZERO;
            for k in 0..v.len() {
                let p = pm.positions[v[k] as usize].as_dvec3();
                let q = pm.positions[v[(k + 1) % v.len()] as usize].as_dvec3();
                n += p.cross(q);
            }
            n.normalize_or_zero()
        })
        .collect();
    let mut by_edge: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for f in 0..pm.num_faces() {
        let v = pm.face(f);
        for k in 0..v.len() {
            let (a, b) = (v[k], v[(k + 1) % v.len()]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(f);
        }
    }
    let cos_max = FOLD_DEG.to_radians().cos();
    let mut out: Vec<usize> = by_edge
        .values()
        .filter(|fs| fs.len() == 2 && normal[fs[0]].dot(normal[fs[1]]) < cos_max)
        .flat_map(|fs| [fs[0], fs[1]])
        .collect();
    out.sort_unstable();
    out
}

/// Splits every quad with a corner below `min_deg` or above `max_deg` into two
/// triangles, along the diagonal whose triangles have the larger smallest angle (a quad
/// that relaxation could not shape keeps the surface with triangles instead); the
/// diagonal must not already be an edge. Orientation, closedness and manifoldness are
/// kept.
fn split_bad_quads(
    pm: &PolyMesh,
    region: &[i32],
    min_deg: f64,
    max_deg: f64,
) -> (PolyMesh, Vec<i32>) {
    let mut edges = std::collections::HashSet::new();
    for f in 0..pm.num_faces() {
        let v = pm.face(f);
        for k in 0..v.len() {
            let (a, b) = (v[k], v[(k + 1) % v.len()]);
            edges.insert((a.min(b), a.max(b)));
        }
    }
    let p = |i: u32| pm.positions[i as usize].as_dvec3();
    let min_angle = |t: [u32; 3]| {
        (0..3)
            .map(|k| {
                let (x, y, z) = (p(t[(k + 2) % 3]), p(t[k]), p(t[(k + 1) % 3]));
                (x - y).angle_between(z - y).to_degrees()
            })
            .fold(180.0f64, f64::min)
    };
    let mut out = PolyMesh {
        positions: pm.positions.clone(),
        ..Default::default()
    };
    let mut reg = Vec::new();
    for (f, &rf) in region.iter().enumerate().take(pm.num_faces()) {
        let v = pm.face(f);
        let bad = v.len() == 4
            && pm
                .corner_angles(f)
                .iter()
                .any(|&a| a < min_deg || a > max_deg);
        if bad {
            let splits = [
                ([v[0], v[1], v[2]], [v[0], v[2], v[3]], (v[0], v[2])),
                ([v[1], v[2], v[3]], [v[1], v[3], v[0]], (v[1], v[3])),
            ];
            // Both triangles must face the quad's way (on a concave quad the diagonal
            // outside it gives one inverted triangle).
            let newell = |t: &[u32]| {
                (0..t.len()).fold(DVec3::ZERO, |n, k| {
                    n + p(t[k]).cross(p(t[(k + 1) % t.len()]))
                })
            };
            let nq = newell(v);
            let best = splits
                .iter()
                .filter(|(_, _, (a, b))| !edges.contains(&((*a).min(*b), (*a).max(*b))))
                .filter(|(t1, t2, _)| newell(t1).dot(nq) > 0.0 && newell(t2).dot(nq) > 0.0)
                .max_by(|x, y| {
                    let qx = min_angle(x.0).min(min_angle(x.1));
                    let qy = min_angle(y.0).min(min_angle(y.1));
                    qx.total_cmp(&qy)
                });
            if let Some((t1, t2, (a, b))) = best {
                edges.insert(((*a).min(*b), (*a).max(*b)));
                out.push_face(t1);
                out.push_face(t2);
                reg.push(rf);
                reg.push(rf);
                continue;
            }
        }
        out.push_face(v);
        reg.push(rf);
    }
    (out, reg)
}

/// A candidate pair of [`pair_triangles`]: (cost, lower face, higher face, merged quad).
type PairCandidate = (f64, usize, usize, [u32; 4]);

/// The greedy pairing: candidates in the given (increasing cost) order, each taken when
/// both its triangles are free. Per face, the candidate it is paired by.
fn greedy_pairs(cands: &[PairCandidate], nf: usize) -> Vec<Option<usize>> {
    let mut mate = vec![None; nf];
    for (i, &(_, f, g, _)) in cands.iter().enumerate() {
        if mate[f].is_none() && mate[g].is_none() {
            mate[f] = Some(i);
            mate[g] = Some(i);
        }
    }
    mate
}

/// Longest alternating path [`augment_pairs`] follows, in pairs it re-forms.
const AUGMENT_DEPTH: usize = 8;

/// Grows the greedy pairing by augmenting paths (the step of a maximum matching the greedy
/// leaves out): from every unpaired triangle, in index order, a depth-first search walks
/// candidate → current pair → candidate … (each triangle once, candidates in increasing
/// cost) to another unpaired triangle, and flips the path, so two more triangles are
/// paired and every triangle on the path stays paired. Without the blossom contraction
/// of Edmonds' algorithm some paths through odd cycles are missed; every path it takes
/// is simple, so the result is a valid pairing. Deterministic.
fn augment_pairs(cands: &[PairCandidate], mate: &mut [Option<usize>]) {
    let nf = mate.len();
    let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); nf];
    for (i, &(_, f, g, _)) in cands.iter().enumerate() {
        adj[f].push((g, i));
        adj[g].push((f, i));
    }
    let other = |i: usize, x: usize| {
        if cands[i].1 == x {
            cands[i].2
        } else {
            cands[i].1
        }
    };
    fn walk(
        x: usize,
        depth: usize,
        adj: &[Vec<(usize, usize)>],
        mate: &mut [Option<usize>],
        seen: &mut [u32],
        stamp: u32,
        other: &dyn Fn(usize, usize) -> usize,
    ) -> bool {
        for &(y, i) in &adj[x] {
            if seen[y] == stamp {
                continue;
            }
            seen[y] = stamp;
            match mate[y] {
                None => {
                    mate[x] = Some(i);
                    mate[y] = Some(i);
                    return true;
                }
                Some(j) => {
                    let z = other(j, y);
                    if depth == 0 || seen[z] == stamp {
                        continue;
                    }
                    seen[z] = stamp;
                    if walk(z, depth - 1, adj, mate, seen, stamp, other) {
                        mate[x] = Some(i);
                        mate[y] = Some(i);
                        return true;
                    }
                }
            }
        }
        false
    }
    let mut seen = vec![0u32; nf];
    let mut stamp = 0;
    for s in 0..nf {
        if mate[s].is_some() || adj[s].is_empty() {
            continue;
        }
        stamp += 1;
        seen[s] = stamp;
        walk(s, AUGMENT_DEPTH, &adj, mate, &mut seen, stamp, &other);
    }
}

/// Largest |corner angle − 90°| of a quad made by [`pair_triangles`], degrees.
fn opts_pair_max_deviation() -> f64 {
    45.0
}

/// Greedy triangle pairing into quads (a greedy stand-in for the perfect matching of
/// J.-F. Remacle et al., "Blossom-Quad: A non-uniform quadrilateral mesh generator using
/// a minimum-cost perfect-matching algorithm", IJNME 89(9), 2012): every edge shared by
/// two triangles of the same region is a candidate; its cost is the largest |corner angle
/// − 90°| of the merged quad (rejected above `max_dev` degrees, when the quad is not
/// convex, or when the two triangles fold by more than 30°); candidates are taken in
/// increasing cost while both triangles are free; a pair whose other diagonal is already
/// an edge is skipped (its triangulation would be non-manifold). Merging (a, b, c) and (c, b, d) gives
/// (a, b, d, c): orientation, closedness and manifoldness are kept.
pub fn pair_triangles(pm: &PolyMesh, region: &[i32], max_dev: f64) -> (PolyMesh, Vec<i32>) {
    let p = |i: u32| pm.positions[i as usize].as_dvec3();
    let mut edge: HashMap<(u32, u32), usize> = HashMap::new();
    let mut any_edge = std::collections::HashSet::new();
    for f in 0..pm.num_faces() {
        let v = pm.face(f);
        for k in 0..v.len() {
            any_edge.insert((v[k], v[(k + 1) % v.len()]));
        }
        if v.len() == 3 {
            for k in 0..3 {
                edge.insert((v[k], v[(k + 1) % 3]), f);
            }
        }
    }
    let mut cands = Vec::new();
    for (&(b, c), &f) in &edge {
        let Some(&g) = edge.get(&(c, b)) else {
            continue;
        };
        if f >= g || region[f] != region[g] {
            continue;
        }
        let fv = pm.face(f);
        let gv = pm.face(g);
        let a = *fv.iter().find(|&&x| x != b && x != c).unwrap();
        let d = *gv.iter().find(|&&x| x != b && x != c).unwrap();
        // a == d, or a–d already an edge: the quad's other diagonal would double it.
        if a == d || any_edge.contains(&(a, d)) || any_edge.contains(&(d, a)) {
            continue;
        }
        let nf = (p(b) - p(a)).cross(p(c) - p(a)).normalize_or_zero();
        let ng = (p(b) - p(c)).cross(p(d) - p(c)).normalize_or_zero();
        if nf.dot(ng) < 30f64.to_radians().cos() {
            continue;
        }
        let q = [a, b, d, c];
        let n = nf + ng;
        let mut worst = 0.0f64;
        let mut convex = true;
        for k in 0..4 {
            let (x, y, z) = (p(q[(k + 3) % 4]), p(q[k]), p(q[(k + 1) % 4]));
            let (u, w) = (x - y, z - y);
            worst = worst.max((u.angle_between(w).to_degrees() - 90.0).abs());
            convex &= w.cross(u).dot(n) > 0.0;
        }
        if convex && worst <= max_dev {
            cands.push((worst, f, g, q));
        }
    }
    cands.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    let nf = pm.num_faces();
    let mut mate = greedy_pairs(&cands, nf);
    augment_pairs(&cands, &mut mate);
    let mut out = PolyMesh {
        positions: pm.positions.clone(),
        ..Default::default()
    };
    let mut reg = Vec::new();
    // A pair is written at its lower face (as the quad) and dropped at its higher one.
    for f in 0..nf {
        match mate[f] {
            Some(i) if cands[i].1 == f => out.push_face(&cands[i].3),
            Some(_) => continue,
            None => out.push_face(pm.face(f)),
        }
        reg.push(region[f]);
    }
    (out, reg)
}

#[cfg(test)]
mod tests {
    use super::{augment_pairs, greedy_pairs as greedy, PairCandidate as Cand};
    use proptest::prelude::*;

    #[test]
    fn folds_at_two_junctions_blame_both_not_the_one_nearest_their_centroid() {
        use super::super::centreline::{CentrelineGraph, Node, NodeKind};
        use super::super::decompose::Decomposition;
        use crate::poly_mesh::PolyMesh;
        use glam::{DVec3, Vec3};
        // Three junction nodes on a line; one folded face next to each outer one. Their
        // common centroid is at the middle node, which neither fold is near.
        let node = |x: f64| Node {
            kind: NodeKind::Junction,
            position: DVec3::new(x, 0.0, 0.0),
            radius: 1.0,
            branches: Vec::new(),
        };
        let graph = CentrelineGraph {
            nodes: vec![node(-10.0), node(0.0), node(10.0)],
            ..Default::default()
        };
        let dec = Decomposition {
            junction_nodes: vec![0, 1, 2],
            cuts_mm: vec![1.5; 3],
            ..Default::default()
        };
        let mut pm = PolyMesh::default();
        for x in [-10.0f32, 10.0] {
            let b = pm.positions.len() as u32;
            pm.positions.extend([
                Vec3::new(x, 1.0, 0.0),
                Vec3::new(x + 0.5, 1.0, 0.0),
                Vec3::new(x, 1.5, 0.0),
            ]);
            pm.push_face(&[b, b + 1, b + 2]);
        }
        assert_eq!(
            super::nearest_junctions(&pm, &[0, 1], &graph, &dec),
            vec![0, 2]
        );
        assert_eq!(super::nearest_junctions(&pm, &[1], &graph, &dec), vec![2]);
        assert!(super::nearest_junctions(&pm, &[], &graph, &dec).is_empty());
    }

    /// Every pair is held by both its triangles, and each triangle by at most one pair.
    fn valid(cands: &[Cand], mate: &[Option<usize>]) -> Result<usize, String> {
        let mut pairs = 0;
        for (x, m) in mate.iter().enumerate() {
            if let Some(i) = *m {
                let (_, f, g, _) = cands[i];
                if f != x && g != x {
                    return Err(format!("triangle {x} holds pair {i} of {f}, {g}"));
                }
                let y = if f == x { g } else { f };
                if mate[y] != Some(i) {
                    return Err(format!("pair {i}: {x} holds it, {y} does not"));
                }
                pairs += 1;
            }
        }
        Ok(pairs / 2)
    }

    #[test]
    fn a_path_the_greedy_leaves_half_paired_is_paired_whole() {
        // Dual path t0 – t1 – t2 – t3 with the middle pair cheapest: the greedy takes
        // (t1, t2) and strands t0 and t3; the augmenting path t0 – t1 = t2 – t3 pairs all.
        let cands: Vec<Cand> = vec![
            (0.0, 1, 2, [0; 4]),
            (10.0, 0, 1, [0; 4]),
            (10.0, 2, 3, [0; 4]),
        ];
        let mut mate = greedy(&cands, 4);
        assert_eq!(valid(&cands, &mate), Ok(1));
        augment_pairs(&cands, &mut mate);
        assert_eq!(valid(&cands, &mate), Ok(2));
        assert_eq!(mate, vec![Some(1), Some(1), Some(2), Some(2)]);
    }

    proptest! {
        #[test]
        fn augmenting_keeps_a_pairing_never_loses_a_pair_and_leaves_no_free_neighbours(
            nf in 2usize..40,
            raw in proptest::collection::vec((0usize..40, 0usize..40, 0.0f64..45.0), 0..120),
        ) {
            let mut cands: Vec<Cand> = raw
                .into_iter()
                .map(|(a, b, c)| (c, a % nf, b % nf))
                .filter(|&(_, a, b)| a != b)
                .map(|(c, a, b)| (c, a.min(b), a.max(b), [0u32; 4]))
                .collect();
            cands.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
            cands.dedup_by(|x, y| x.1 == y.1 && x.2 == y.2);
            let mut mate = greedy(&cands, nf);
            let before = valid(&cands, &mate).unwrap();
            augment_pairs(&cands, &mut mate);
            let after = valid(&cands, &mate).map_err(TestCaseError::fail)?;
            prop_assert!(after >= before);
            // Maximal: no candidate joins two unpaired triangles.
            for &(_, f, g, _) in &cands {
                prop_assert!(mate[f].is_some() || mate[g].is_some(), "{f} and {g} both free");
            }
        }
    }
}
