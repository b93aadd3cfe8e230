//! Quad-dominant meshing of a three-way vessel junction from its three end rings (a
//! "pair of pants" patch layout).
//!
//! The junction step of D. Sibbing, H.-C. Ebke, K. I. Esser, L. Kobbelt, "Topology Aware
//! Quad Dominant Meshing for Vascular Structures", MeshMed 2012 (junctions first, tubes
//! after: the junction is rebuilt from its incident end rings), with the bifurcation
//! layout used for vessel hexahedral/quad templates (three bent "half-tube" sheets, e.g.
//! Y. Zhang, Y. Bazilevs, S. Goswami, C. Bajaj, T. J. R. Hughes, "Patient-specific
//! vascular NURBS modeling for isogeometric analysis of blood flow", CMAME 196, 2007):
//!
//! - Branch directions `d_i` (junction centre → ring centroid), ordered so that `N =
//!   (d_1 − d_0) × (d_2 − d_0)` sees them counter-clockwise. The front and back poles `F`,
//!   `B` are the surface points hit by rays from the centre along `±N`.
//! - Each ring is split at its extreme vertices along `±N` into the half facing its
//!   next branch and the half facing its previous one.
//! - Front paths `p_i^F → F` and back paths `p_i^B → B` (directions slerped from the
//!   centre, `a_i` edges each, the same on front and back) cut the surface into three
//!   sheets; sheet `(i, i+1)` is bounded by the half ring of `i` facing `i+1`, the half
//!   ring of `i+1` facing `i`, the front path `i → F → i+1` and the back path.
//! - Each sheet is a grid of `a_i + a_{i+1}` rows from ring `i` to ring `i+1`; row `r`
//!   runs from the back path to the front path with a vertex count interpolated between
//!   the two half rings; rows are placed by a Coons patch (transfinite interpolation of
//!   the four sides) and ray-cast from the centre onto the surface. Consecutive rows are
//!   joined by quads; where their counts differ by one, one triangle (so a sheet has
//!   exactly `|h_i − h_{i+1}|` triangles, none when its two half rings match).
//!
//! The new vertices are then relaxed tangentially on the surface
//! ([`super::relax::relax_tangential`], by the caller).
//!
//! Contract: `rings` are the three end rings as the junction must use their edges
//! (vertex ids into `pm`, consecutive pairs are edges the junction faces traverse in
//! that direction); new vertices are appended to `pm`, faces are returned (with the
//! orientation the rings impose) together with the new vertex ids. Errors (never
//! panics) when the junction is not three-way or the layout degenerates (a ring with no
//! vertex strictly between its poles, a missing pole hit).

use crate::poly_mesh::PolyMesh;
use glam::{DVec3, Vec3};

/// Ray `o + t d` (t > 0) against a triangle soup: smallest `t`, Möller–Trumbore.
pub fn first_hit(tris: &[[DVec3; 3]], o: DVec3, d: DVec3) -> Option<f64> {
    let mut best: Option<f64> = None;
    for t in tris {
        let e1 = t[1] - t[0];
        let e2 = t[2] - t[0];
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-14 {
            continue;
        }
        let inv = 1.0 / det;
        let s = o - t[0];
        let u = s.dot(p) * inv;
        if !(-1e-9..=1.0 + 1e-9).contains(&u) {
            continue;
        }
        let q = s.cross(e1);
        let v = d.dot(q) * inv;
        if v < -1e-9 || u + v > 1.0 + 1e-9 {
            continue;
        }
        let tt = e2.dot(q) * inv;
        if tt > 1e-9 && best.is_none_or(|b| tt < b) {
            best = Some(tt);
        }
    }
    best
}

/// The junction mesh of [`pants_layout`].
#[derive(Debug, Clone, Default)]
pub struct PantsMesh {
    /// Faces (vertex ids into the polygon mesh), oriented as the rings impose.
    pub faces: Vec<Vec<u32>>,
    /// The vertices added to the polygon mesh.
    pub new_vertices: Vec<u32>,
    /// Triangles among the faces.
    pub triangles: usize,
}

pub(super) struct Ctx<'a> {
    pub(super) pm: &'a mut PolyMesh,
    pub(super) tris: &'a [[DVec3; 3]],
    pub(super) c: DVec3,
    pub(super) new: Vec<u32>,
    /// The triangles with a point within `near_radius` of the centre (a superset, by
    /// bounding spheres): a ray's first hit closer than that radius is among them, so
    /// [`Ctx::cast`] looks there first and at every triangle only when it finds none.
    near: Vec<[DVec3; 3]>,
    near_radius: f64,
}

impl<'a> Ctx<'a> {
    /// The context of a junction layout, the rings' centroids and the unit directions
    /// from the centre to them; `Err` for a ring of fewer than 4 vertices.
    #[allow(clippy::type_complexity)]
    pub(super) fn for_rings(
        pm: &'a mut PolyMesh,
        tris: &'a [[DVec3; 3]],
        centre: DVec3,
        rings: &[Vec<u32>],
    ) -> Result<(Self, Vec<DVec3>, Vec<DVec3>), String> {
        if rings.iter().any(|r| r.len() < 4) {
            return Err("end ring with fewer than 4 vertices".into());
        }
        // Twice the farthest ring vertex: the layouts cast towards points between the
        // rings, whose surface hits lie about that far.
        let near_radius = 2.0
            * rings
                .iter()
                .flatten()
                .map(|&i| (pm.positions[i as usize].as_dvec3() - centre).length())
                .fold(0.0, f64::max);
        let near = tris
            .iter()
            .filter(|t| {
                let m = (t[0] + t[1] + t[2]) / 3.0;
                let r = t.iter().map(|v| (*v - m).length()).fold(0.0, f64::max);
                (m - centre).length() - r <= near_radius
            })
            .copied()
            .collect();
        let ctx = Ctx {
            pm,
            tris,
            c: centre,
            new: Vec::new(),
            near,
            near_radius,
        };
        let cen: Vec<DVec3> = rings
            .iter()
            .map(|r| r.iter().map(|&i| ctx.p(i)).sum::<DVec3>() / r.len() as f64)
            .collect();
        let d = cen
            .iter()
            .map(|x| (*x - centre).normalize_or_zero())
            .collect();
        Ok((ctx, cen, d))
    }

    pub(super) fn p(&self, i: u32) -> DVec3 {
        self.pm.positions[i as usize].as_dvec3()
    }
    /// The surface point seen from the centre in the direction of `g`.
    pub(super) fn cast(&self, g: DVec3) -> DVec3 {
        let d = (g - self.c).normalize_or_zero();
        // A hit at t ≤ near_radius lies within the ball, so its triangle is in `near`
        // and no triangle outside can be hit earlier: the same t as over every triangle.
        let hit = match first_hit(&self.near, self.c, d) {
            Some(t) if t <= self.near_radius => Some(t),
            _ => first_hit(self.tris, self.c, d),
        };
        match hit {
            Some(t) => self.c + d * t,
            None => g,
        }
    }
    pub(super) fn add(&mut self, p: DVec3) -> u32 {
        self.pm
            .positions
            .push(Vec3::new(p.x as f32, p.y as f32, p.z as f32));
        let id = (self.pm.positions.len() - 1) as u32;
        self.new.push(id);
        id
    }
    /// Path from vertex `a` to vertex `b` with `n` edges, directions slerped around the
    /// centre, radii interpolated, then cast onto the surface.
    pub(super) fn path(&mut self, a: u32, b: u32, n: usize) -> Vec<u32> {
        let (pa, pb) = (self.p(a) - self.c, self.p(b) - self.c);
        let (ra, rb) = (pa.length(), pb.length());
        let (ua, ub) = (pa / ra, pb / rb);
        let ang = ua.angle_between(ub);
        let mut out = vec![a];
        for s in 1..n {
            let t = s as f64 / n as f64;
            let dir = if ang < 1e-6 {
                ua
            } else {
                (ua * ((1.0 - t) * ang).sin() + ub * (t * ang).sin()) / ang.sin()
            };
            let g = self.c + dir * (ra + (rb - ra) * t);
            let q = self.cast(g);
            out.push(self.add(q));
        }
        out.push(b);
        out
    }
}

/// Point at normalised arc length `u` of a polyline.
fn at(poly: &[DVec3], u: f64) -> DVec3 {
    let len: Vec<f64> = poly.windows(2).map(|w| (w[1] - w[0]).length()).collect();
    let total: f64 = len.iter().sum();
    if total <= 0.0 {
        return poly[0];
    }
    let mut s = u.clamp(0.0, 1.0) * total;
    for (k, &l) in len.iter().enumerate() {
        if s <= l && l > 0.0 {
            return poly[k] + (poly[k + 1] - poly[k]) * (s / l);
        }
        s -= l;
    }
    poly[poly.len() - 1]
}

/// Joins rows `a` (n edges) and `b` (m edges), both running the same way, with
/// `min(n, m)` quads and `|n − m|` triangles spread evenly. Faces use `a`'s edges
/// forwards.
fn zip_rows(a: &[u32], b: &[u32], faces: &mut Vec<Vec<u32>>) -> usize {
    let (n, m) = (a.len() - 1, b.len() - 1);
    let (mut s, mut t) = (0usize, 0usize);
    let mut tri = 0;
    let steps = n.max(m);
    for k in 0..steps {
        let (adv_a, adv_b) = if n >= m {
            (true, (k + 1) * m / n > k * m / n)
        } else {
            ((k + 1) * n / m > k * n / m, true)
        };
        match (adv_a, adv_b) {
            (true, true) => faces.push(vec![a[s], a[s + 1], b[t + 1], b[t]]),
            (true, false) => {
                faces.push(vec![a[s], a[s + 1], b[t]]);
                tri += 1;
            }
            (false, true) => {
                faces.push(vec![a[s], b[t + 1], b[t]]);
                tri += 1;
            }
            (false, false) => unreachable!("one side always advances"),
        }
        s += adv_a as usize;
        t += adv_b as usize;
    }
    tri
}

/// Meshes a three-way junction; see the module docs. `tris` is the reference surface
/// (rays from `centre` are cast onto it), `edge` the target edge length in mm.
pub fn pants_layout(
    pm: &mut PolyMesh,
    tris: &[[DVec3; 3]],
    centre: DVec3,
    rings: &[Vec<u32>],
    edge: f64,
) -> Result<PantsMesh, String> {
    if rings.len() != 3 {
        return Err(format!(
            "{}-way junction (layout is three-way)",
            rings.len()
        ));
    }
    let (mut ctx, cen, d) = Ctx::for_rings(pm, tris, centre, rings)?;
    let nrm = (d[1] - d[0]).cross(d[2] - d[0]);
    if nrm.length() < 1e-3 || d.contains(&DVec3::ZERO) {
        return Err("degenerate branch directions".into());
    }
    let nrm = nrm.normalize();
    let fpos = ctx.cast(centre + nrm);
    let bpos = ctx.cast(centre - nrm);
    if fpos == centre + nrm || bpos == centre - nrm {
        return Err("no surface hit along the junction normal".into());
    }
    let f_id = ctx.add(fpos);
    let b_id = ctx.add(bpos);
    // Per ring: (half facing next, half facing previous), each from the back pole vertex
    // to the front pole vertex; and the ring's pole vertices.
    let mut halves: Vec<[Vec<u32>; 2]> = Vec::new();
    for (i, r) in rings.iter().enumerate() {
        let n = r.len();
        let h = |k: usize| (ctx.p(r[k]) - cen[i]).dot(nrm);
        let kf = (0..n).max_by(|&x, &y| h(x).total_cmp(&h(y))).unwrap_or(0);
        let kb = (0..n).min_by(|&x, &y| h(x).total_cmp(&h(y))).unwrap_or(0);
        let fwd: Vec<u32> = (0..n)
            .map(|s| r[(kb + s) % n])
            .take((kf + n - kb) % n + 1)
            .collect();
        let bwd: Vec<u32> = (0..n)
            .map(|s| r[(kb + n - s) % n])
            .take((kb + n - kf) % n + 1)
            .collect();
        if fwd.len() < 3 || bwd.len() < 3 {
            return Err(format!("end ring {i} has no vertex between its poles"));
        }
        let side = nrm.cross(d[i]);
        let score = |half: &[u32]| {
            half[1..half.len() - 1]
                .iter()
                .map(|&v| (ctx.p(v) - cen[i]).dot(side))
                .sum::<f64>()
                / (half.len() - 2) as f64
        };
        if score(&fwd) >= score(&bwd) {
            halves.push([fwd, bwd]);
        } else {
            halves.push([bwd, fwd]);
        }
    }
    // Front and back paths, `a_i` edges each.
    let mut front = Vec::new();
    let mut back = Vec::new();
    for h in &halves {
        let (pf, pb) = (*h[0].last().unwrap(), h[0][0]);
        let lf = (ctx.p(pf) - fpos).length();
        let lb = (ctx.p(pb) - bpos).length();
        let a = ((0.5 * (lf + lb) / edge).round() as usize).max(1);
        front.push(ctx.path(pf, f_id, a));
        back.push(ctx.path(pb, b_id, a));
    }
    let mut out = PantsMesh::default();
    for i in 0..3 {
        let j = (i + 1) % 3;
        let side = |paths: &Vec<Vec<u32>>| -> Vec<u32> {
            let mut s = paths[i].clone();
            s.extend(paths[j].iter().rev().skip(1));
            s
        };
        let (bs, fs) = (side(&back), side(&front));
        let (faces, tri) = sheet(&mut ctx, &halves[i][0], &halves[j][1], &bs, &fs, &rings[i]);
        out.triangles += tri;
        out.faces.extend(faces);
    }
    out.new_vertices = ctx.new;
    Ok(out)
}

/// One sheet: the grid from `row0` (an arc of `ring`, running from the start of side
/// `bs` to the start of side `fs`) to `row_r` (the facing arc of the other ring, running
/// from the end of `bs` to the end of `fs`), rows placed by a Coons patch of the four
/// sides and cast onto the surface, consecutive rows zipped. Faces oriented so that they
/// traverse `ring`'s edges as given. Returns the faces and their triangle count.
pub(super) fn sheet(
    ctx: &mut Ctx,
    row0: &[u32],
    row_r: &[u32],
    bs: &[u32],
    fs: &[u32],
    ring: &[u32],
) -> (Vec<Vec<u32>>, usize) {
    let rr = bs.len() - 1;
    let c0: Vec<DVec3> = row0.iter().map(|&v| ctx.p(v)).collect();
    let c1: Vec<DVec3> = row_r.iter().map(|&v| ctx.p(v)).collect();
    let (h0, h1) = ((row0.len() - 1) as f64, (row_r.len() - 1) as f64);
    let mut rows: Vec<Vec<u32>> = vec![row0.to_vec()];
    for r in 1..rr {
        let v = r as f64 / rr as f64;
        let cnt = ((h0 + (h1 - h0) * v).round() as usize).max(2);
        let (d0, d1) = (ctx.p(bs[r]), ctx.p(fs[r]));
        let mut row = vec![bs[r]];
        for s in 1..cnt {
            let u = s as f64 / cnt as f64;
            let g = (1.0 - v) * at(&c0, u) + v * at(&c1, u) + (1.0 - u) * d0 + u * d1
                - ((1.0 - u) * (1.0 - v) * c0[0]
                    + u * (1.0 - v) * c0[c0.len() - 1]
                    + (1.0 - u) * v * c1[0]
                    + u * v * c1[c1.len() - 1]);
            let q = ctx.cast(g);
            row.push(ctx.add(q));
        }
        row.push(fs[r]);
        rows.push(row);
    }
    rows.push(row_r.to_vec());
    let mut faces = Vec::new();
    let mut tri = 0;
    for w in rows.windows(2) {
        tri += zip_rows(&w[0], &w[1], &mut faces);
    }
    // Orientation from the ring: the junction must traverse its edges as given.
    let n = ring.len();
    let forward = (0..n).any(|k| ring[k] == row0[0] && ring[(k + 1) % n] == row0[1]);
    if !forward {
        faces.iter_mut().for_each(|f| f.reverse());
    }
    (faces, tri)
}
