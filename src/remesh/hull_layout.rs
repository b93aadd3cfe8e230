//! Quad-dominant meshing of an n-way vessel junction (n ≥ 4) from its end rings: the
//! layout of the three-way "pair of pants" ([`super::pants_layout`]) generalised by the
//! convex hull of the branch directions.
//!
//! D. Sibbing, H.-C. Ebke, K. I. Esser, L. Kobbelt, "Topology Aware Quad Dominant Meshing
//! for Vascular Structures", MeshMed 2012, build the junction elements from the convex
//! hull of the incident tubes' end points seen from the junction; here the hull is taken
//! of the branch directions and each of its parts becomes one piece of the layout:
//!
//! - Branch directions `d_i` (junction centre → ring centroid, unit). Their convex hull
//!   must contain the centre strictly (no hemisphere holds all branches) and be
//!   simplicial: `2n − 4` triangles, every other direction strictly behind each
//!   triangle's plane. Then the hull's triangles, seen from the centre, tile the sphere of
//!   directions (a spherical triangulation; for three branches the two "triangles" are
//!   the front and back of the pants' plane, which is [`super::pants_layout`]).
//!   Neighbouring triangles within 10° of each other are merged into one polygon face
//!   (branches on a near-regular cone); directions within 10° of one plane give two
//!   faces, the front and back n-gon (a fan, as the pants with more legs).
//! - **Poles**: each hull face `t` gets the surface point hit by the ray from the
//!   centre along its outward normal (on the unit sphere the circumcentre direction of
//!   its three directions): where the three branches of `t` meet, as the pants' front and
//!   back poles.
//! - **Split vertices**: ring `i` is split at one vertex per incident hull face, the
//!   one farthest towards that face's pole (in the ring's plane); the arc between the
//!   split vertices of two consecutive faces `t`, `t'` around `d_i` faces the branch `j`
//!   the two faces share with `i`.
//! - **Paths**: from every split vertex of ring `i` to its face's pole, `a_i` edges
//!   (the mean path length over the ring's faces / target edge, rounded, at least
//!   1), directions slerped from the centre and cast onto the surface.
//! - **Sheets**: each hull edge `(i, j)` is a sheet bounded by the facing arcs of rings
//!   `i` and `j` and the two side paths `i → pole(t) → j` through its two faces: a
//!   grid of `a_i + a_j` rows from ring `i` to ring `j`, rows placed by a Coons patch and
//!   cast onto the surface, consecutive rows zipped with quads and, where their vertex
//!   counts differ, triangles ([`super::pants_layout::sheet`], shared with the pants).
//!
//! A pole's valence is its face's corner count; the rings keep their vertices and edges.
//! The new vertices are relaxed tangentially and placed by the caller, as for the pants.
//!
//! Contract: `rings` are the end rings as the junction must use their edges (vertex ids
//! into `pm`, consecutive pairs are edges the junction faces traverse in that
//! direction); new vertices are appended to `pm` (and removed again by the caller on
//! `Err`). Errors (never panics) when fewer than four rings are given, the hull is
//! degenerate (coplanar directions, the centre not strictly inside, four directions on
//! one plane) or a ring cannot be split (two faces' split vertices coincide or an
//! arc is empty); the caller then meshes the junction another way.

use super::pants_layout::{sheet, Ctx, PantsMesh};
use crate::poly_mesh::PolyMesh;
use crate::union_find::UnionFind;
use glam::DVec3;

/// A face of the hull of the branch directions: branch indices counter-clockwise seen
/// from outside, outward unit normal. Triangles in general; for coplanar directions the
/// two faces are the n-gon's front and back.
#[derive(Debug, Clone)]
struct HullFace {
    v: Vec<usize>,
    n: DVec3,
}

impl HullFace {
    /// The face's directed edges (consecutive corners, cyclic).
    fn edges(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let n = self.v.len();
        (0..n).map(move |k| (self.v[k], self.v[(k + 1) % n]))
    }
}

/// Directions within this angle of a common plane through the centre are laid out as a
/// flat fan (front and back pole, as the pants), not by their (thin) hull triangles.
const FLAT_DEG: f64 = 10.0;

/// The plane normal the directions `d` lie closest to, and the largest angle (as a
/// sine) of a direction off that plane; over the normals of all pairs' planes.
fn best_plane(d: &[DVec3]) -> (DVec3, f64) {
    let mut best = (DVec3::Z, f64::INFINITY);
    for i in 0..d.len() {
        for j in i + 1..d.len() {
            let c = d[i].cross(d[j]);
            if c.length() < 0.3 {
                continue;
            }
            let n = c.normalize();
            let off = d.iter().map(|x| x.dot(n).abs()).fold(0.0, f64::max);
            if off < best.1 {
                best = (n, off);
            }
        }
    }
    best
}

/// The two faces of directions lying near one plane with normal `nrm`: the front n-gon
/// (counter-clockwise about `nrm`) and the back one.
fn flat_faces(d: &[DVec3], nrm: DVec3) -> Result<Vec<HullFace>, String> {
    let u = if nrm.x.abs() < 0.9 {
        DVec3::X
    } else {
        DVec3::Y
    };
    let e1 = (u - nrm * u.dot(nrm)).normalize();
    let e2 = nrm.cross(e1);
    let ang = |x: DVec3| x.dot(e2).atan2(x.dot(e1));
    let mut order: Vec<usize> = (0..d.len()).collect();
    order.sort_by(|&a, &b| ang(d[a]).total_cmp(&ang(d[b])));
    for k in 0..order.len() {
        let (a, b) = (order[k], order[(k + 1) % order.len()]);
        let gap = (ang(d[b]) - ang(d[a])).rem_euclid(std::f64::consts::TAU);
        if gap >= std::f64::consts::PI - 1e-3 {
            return Err("the branch directions lie in one half-plane".into());
        }
    }
    let mut back = order.clone();
    back.reverse();
    Ok(vec![
        HullFace { v: order, n: nrm },
        HullFace { v: back, n: -nrm },
    ])
}

/// The convex hull of unit directions `d` as triangles, when it is simplicial and holds
/// the origin strictly inside; `Err` with the reason otherwise.
fn direction_hull(d: &[DVec3]) -> Result<Vec<HullFace>, String> {
    let n = d.len();
    let mut out = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                let nrm = (d[j] - d[i]).cross(d[k] - d[i]);
                let len = nrm.length();
                if len < 1e-6 {
                    return Err(format!("branch directions {i}, {j}, {k} are collinear"));
                }
                let mut nrm = nrm / len;
                let mut v = [i, j, k];
                if nrm.dot(d[i]) < 0.0 {
                    nrm = -nrm;
                    v.swap(1, 2);
                }
                let off = nrm.dot(d[i]);
                let mut behind = true;
                for (l, dl) in d.iter().enumerate() {
                    if l == i || l == j || l == k {
                        continue;
                    }
                    let s = nrm.dot(*dl) - off;
                    if s.abs() < 1e-6 {
                        return Err(format!(
                            "four branch directions on one plane ({i}, {j}, {k}, {l})"
                        ));
                    }
                    if s > 0.0 {
                        behind = false;
                        break;
                    }
                }
                if behind {
                    if off < 1e-3 {
                        return Err("the branch directions lie in one hemisphere".into());
                    }
                    out.push(HullFace {
                        v: v.to_vec(),
                        n: nrm,
                    });
                }
            }
        }
    }
    if out.len() != 2 * n - 4 {
        return Err(format!(
            "hull of {n} branch directions has {} triangles (expected {})",
            out.len(),
            2 * n - 4
        ));
    }
    merge_coplanar(out)
}

/// Merges hull triangles sharing an edge whose normals are within [`FLAT_DEG`] of each
/// other into polygon faces (four branches on a near-square would otherwise give two
/// thin triangles with one split vertex); a merged face's normal is the normalised sum.
fn merge_coplanar(tris: Vec<HullFace>) -> Result<Vec<HullFace>, String> {
    let m = tris.len();
    let mut groups = UnionFind::new(m);
    let cos = FLAT_DEG.to_radians().cos();
    for a in 0..m {
        for b in a + 1..m {
            let shared = tris[a]
                .edges()
                .any(|(x, y)| tris[b].edges().any(|e| e == (y, x)));
            if shared && tris[a].n.dot(tris[b].n) > cos {
                groups.union(a, b);
            }
        }
    }
    let mut out = Vec::new();
    for g in 0..m {
        if groups.find(g) != g {
            continue;
        }
        let members: Vec<usize> = (0..m).filter(|&t| groups.find(t) == g).collect();
        if members.len() == 1 {
            out.push(tris[g].clone());
            continue;
        }
        // Boundary of the group: its directed edges whose reverse is not in it, chained.
        let all: Vec<(usize, usize)> = members.iter().flat_map(|&t| tris[t].edges()).collect();
        let bnd: Vec<(usize, usize)> = all
            .iter()
            .copied()
            .filter(|&(x, y)| !all.contains(&(y, x)))
            .collect();
        let Some(&(first, second)) = bnd.first() else {
            return Err("merged hull face without a boundary".into());
        };
        let mut v = vec![first];
        let mut cur = second;
        while cur != v[0] {
            if v.len() > bnd.len() {
                return Err("merged hull face without a simple boundary".into());
            }
            v.push(cur);
            cur = bnd
                .iter()
                .find(|e| e.0 == cur)
                .ok_or_else(|| "merged hull face with an open boundary".to_string())?
                .1;
        }
        if v.len() != bnd.len() {
            return Err("merged hull face with more than one boundary loop".into());
        }
        let n = members
            .iter()
            .map(|&t| tris[t].n)
            .sum::<DVec3>()
            .normalize();
        out.push(HullFace { v, n });
    }
    Ok(out)
}

/// Meshes an n-way junction (n ≥ 4); see the module docs. `tris` is the reference
/// surface (rays from `centre` are cast onto it), `edge` the target edge length in mm.
pub fn hull_layout(
    pm: &mut PolyMesh,
    tris: &[[DVec3; 3]],
    centre: DVec3,
    rings: &[Vec<u32>],
    edge: f64,
) -> Result<PantsMesh, String> {
    let nr = rings.len();
    if nr < 4 {
        return Err(format!(
            "{nr}-way junction (the hull layout is for four or more)"
        ));
    }
    let (mut ctx, cen, d) = Ctx::for_rings(pm, tris, centre, rings)?;
    if d.contains(&DVec3::ZERO) {
        return Err("a ring centred on the junction centre".into());
    }
    let (nrm, off) = best_plane(&d);
    let hull = if off < FLAT_DEG.to_radians().sin() {
        flat_faces(&d, nrm)?
    } else {
        direction_hull(&d)?
    };
    // Poles.
    let mut pole = Vec::with_capacity(hull.len());
    for (t, h) in hull.iter().enumerate() {
        let g = centre + h.n;
        let p = ctx.cast(g);
        if p == g {
            return Err(format!("no surface hit towards the pole of hull face {t}"));
        }
        pole.push(ctx.add(p));
    }
    // Per ring: split vertex (ring position) per incident face.
    let mut split: Vec<Vec<(usize, usize)>> = vec![Vec::new(); nr]; // (face, ring index)
    for (t, h) in hull.iter().enumerate() {
        for &i in &h.v {
            let r = &rings[i];
            let dir = h.n - d[i] * h.n.dot(d[i]);
            let k = (0..r.len())
                .max_by(|&x, &y| {
                    let px = (ctx.p(r[x]) - cen[i]).dot(dir);
                    let py = (ctx.p(r[y]) - cen[i]).dot(dir);
                    px.total_cmp(&py).then(y.cmp(&x))
                })
                .unwrap_or(0);
            split[i].push((t, k));
        }
    }
    for (i, s) in split.iter_mut().enumerate() {
        s.sort_by_key(|&(_, k)| k);
        if s.windows(2).any(|w| w[0].1 == w[1].1) {
            return Err(format!(
                "end ring {i}: two hull faces split it at one vertex"
            ));
        }
    }
    // Paths: a_i edges from each split vertex to its pole.
    let mut a = vec![0usize; nr];
    for i in 0..nr {
        let mean = split[i]
            .iter()
            .map(|&(t, k)| (ctx.p(rings[i][k]) - ctx.p(pole[t])).length())
            .sum::<f64>()
            / split[i].len() as f64;
        a[i] = ((mean / edge).round() as usize).max(1);
    }
    let mut path: std::collections::HashMap<(usize, usize), Vec<u32>> = Default::default();
    for i in 0..nr {
        for &(t, k) in &split[i] {
            let p = ctx.path(rings[i][k], pole[t], a[i]);
            path.insert((i, t), p);
        }
    }
    // The arc of ring i between the split vertices of faces ta and tb that holds no
    // other split vertex, from ta's to tb's; of two such arcs (a ring split only twice)
    // the one facing branch j.
    let arc = |ctx: &Ctx, i: usize, j: usize, ta: usize, tb: usize| -> Option<Vec<u32>> {
        let r = &rings[i];
        let n = r.len();
        let ka = split[i].iter().find(|s| s.0 == ta)?.1;
        let kb = split[i].iter().find(|s| s.0 == tb)?.1;
        let others: Vec<usize> = split[i]
            .iter()
            .filter(|s| s.0 != ta && s.0 != tb)
            .map(|s| s.1)
            .collect();
        let toward = d[j] - d[i] * d[j].dot(d[i]);
        let mut best: Option<(f64, Vec<u32>)> = None;
        for step in [1, n - 1] {
            let mut out = vec![r[ka]];
            let mut k = ka;
            let mut clean = true;
            while k != kb {
                k = (k + step) % n;
                if k != kb && others.contains(&k) {
                    clean = false;
                    break;
                }
                out.push(r[k]);
            }
            if !clean || out.len() < 2 {
                continue;
            }
            let inner = &out[1..out.len() - 1];
            let score = if inner.is_empty() {
                f64::NEG_INFINITY
            } else {
                inner
                    .iter()
                    .map(|&v| (ctx.p(v) - cen[i]).dot(toward))
                    .sum::<f64>()
                    / inner.len() as f64
            };
            if best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, out));
            }
        }
        best.map(|b| b.1)
    };
    let mut out = PantsMesh::default();
    // Sheets: one per hull edge (i, j), between its two faces.
    let mut edges: Vec<(usize, usize)> = hull
        .iter()
        .flat_map(|h| h.edges().map(|(i, j)| (i.min(j), i.max(j))))
        .collect();
    edges.sort_unstable();
    edges.dedup();
    for (i, j) in edges {
        let ts: Vec<usize> = (0..hull.len())
            .filter(|&t| hull[t].edges().any(|e| e == (i, j) || e == (j, i)))
            .collect();
        if ts.len() != 2 {
            return Err(format!("hull edge ({i}, {j}) has {} faces", ts.len()));
        }
        let (tb, tf) = (ts[0], ts[1]);
        let row0 = arc(&ctx, i, j, tb, tf)
            .ok_or_else(|| format!("end ring {i}: no arc facing branch {j}"))?;
        let row_r = arc(&ctx, j, i, tb, tf)
            .ok_or_else(|| format!("end ring {j}: no arc facing branch {i}"))?;
        let side = |t: usize| -> Vec<u32> {
            let mut s = path[&(i, t)].clone();
            s.extend(path[&(j, t)].iter().rev().skip(1));
            s
        };
        let (bs, fs) = (side(tb), side(tf));
        let (faces, tri) = sheet(&mut ctx, &row0, &row_r, &bs, &fs, &rings[i]);
        out.triangles += tri;
        out.faces.extend(faces);
    }
    out.new_vertices = ctx.new;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_tetrahedral_star_has_four_triangles() {
        let d: Vec<DVec3> = [
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(14.0, 0.0, 9.0),
            DVec3::new(-7.0, 12.0, 9.0),
            DVec3::new(-7.0, -12.0, 9.0),
        ]
        .iter()
        .map(|v| v.normalize())
        .collect();
        let h = direction_hull(&d).unwrap();
        assert_eq!(h.len(), 4);
        for t in &h {
            // Outward and counter-clockwise from outside.
            let [a, b, c] = t.v[..] else {
                panic!("hull faces are triangles")
            };
            assert!(t.n.dot(d[a]) > 0.0);
            assert!((d[b] - d[a]).cross(d[c] - d[a]).dot(t.n) > 0.0);
        }
    }

    #[test]
    fn directions_in_one_hemisphere_or_on_one_plane_are_refused() {
        let up: Vec<DVec3> = [
            DVec3::new(1.0, 0.0, 1.0),
            DVec3::new(-1.0, 0.0, 1.0),
            DVec3::new(0.0, 1.0, 1.0),
            DVec3::new(0.0, -1.0, 1.0),
        ]
        .iter()
        .map(|v| v.normalize())
        .collect();
        assert!(direction_hull(&up).is_err());
        let flat = [DVec3::X, DVec3::Y, -DVec3::X, -DVec3::Y];
        assert!(direction_hull(&flat).is_err());
    }

    #[test]
    fn four_branches_on_a_near_square_make_one_hull_face() {
        // A trunk and four children on a cone (slightly uneven, as measured directions
        // are): the children's face is one quadrilateral, not two thin triangles.
        let d: Vec<DVec3> = [
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(14.0, 0.1, 8.0),
            DVec3::new(0.0, 14.0, 8.1),
            DVec3::new(-14.0, 0.0, 7.9),
            DVec3::new(0.1, -14.0, 8.0),
        ]
        .iter()
        .map(|v| v.normalize())
        .collect();
        let h = direction_hull(&d).unwrap();
        assert_eq!(h.len(), 5, "{h:?}");
        let quad = h
            .iter()
            .find(|f| f.v.len() == 4)
            .expect("a four-sided face");
        assert!(!quad.v.contains(&0));
        assert!(quad.n.z > 0.99);
        assert_eq!(h.iter().filter(|f| f.v.len() == 3).count(), 4);
    }

    #[test]
    fn flat_directions_get_a_front_and_a_back_fan() {
        let flat = [
            DVec3::X,
            -DVec3::X,
            DVec3::Y,
            -DVec3::Y,
            DVec3::new(1.0, 1.0, 0.1).normalize(),
        ];
        let (n, off) = best_plane(&flat);
        assert!(off < FLAT_DEG.to_radians().sin(), "{off}");
        let f = flat_faces(&flat, n).unwrap();
        assert_eq!(f.len(), 2);
        // The front fan goes round the normal counter-clockwise: X, (1,1), Y, −X, −Y.
        let front = &f[0].v;
        let k = front.iter().position(|&i| i == 0).unwrap();
        let rot: Vec<usize> = (0..5).map(|s| front[(k + s) % 5]).collect();
        let expect = if n.z > 0.0 {
            vec![0, 4, 2, 1, 3]
        } else {
            vec![0, 3, 1, 2, 4]
        };
        assert_eq!(rot, expect);
        assert_eq!(f[1].v.iter().rev().copied().collect::<Vec<_>>(), *front);
        // Branches all on one side of a line: no fan.
        let half = [
            DVec3::X,
            DVec3::new(1.0, 1.0, 0.0).normalize(),
            DVec3::Y,
            DVec3::new(0.9, 0.1, 0.0).normalize(),
        ];
        let (n, _) = best_plane(&half);
        assert!(flat_faces(&half, n).is_err());
    }
}
