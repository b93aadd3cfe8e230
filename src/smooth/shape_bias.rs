//! Shape-bias removal for the windowed sinc filter: the filter's low-frequency normal
//! displacement is taken back, and concave creases are not filled.
//!
//! # Method
//!
//! A low-pass filter moves a voxel-lattice surface in two ways. It removes the voxel
//! steps: an in/out displacement that alternates over one or two voxels. It also changes
//! the shape wherever the shape itself is close to the cut-off: it shrinks a tube a few
//! voxels in radius and fills the concave crease where two vessels meet. The second
//! motion is smooth along the surface, so it survives a low-pass filter of the
//! displacement field; the first averages out. Taubin's filter analysis names the first
//! (the filter's response below its pass band is its shrinkage; Taubin 1995, §4), and
//! Vollmer et al.'s HC correction pushes smoothed points back by an average of their
//! differences (Vollmer, Mencl & Müller 1999). Here, after the filter:
//!
//! 1. `s_i = n_i · (S(p)_i − p_i)`, the normal displacement, with `n_i` the extracted
//!    surface's area-weighted normal.
//! 2. `b = L^k s`, with `L` one pass of `x_i ← (x_i + mean of the one-ring)/2` and
//!    `k =` [`ShapeBias::passes`] (24: a diffusion length of about four edges, the
//!    low-pass the displacement-weighted volume correction uses).
//! 3. A dead zone of [`ShapeBias::dead_zone`] mean edge lengths: `b' = sign(b)·max(|b| −
//!    z, 0)`. The terraces of a large sphere are wider than the low-pass (on R 40 mm at
//!    1 mm voxels they span 6–9 voxels), so a small part of their removal reads as bias;
//!    without the dead zone sphere-r40 went from 0.293 to 0.314 mm.
//! 4. `S(p)_i − b'_i·n_i` replaces the filtered position: the local mean of the surface
//!    stays where the extraction put it, the steps are still removed.
//! 5. Concave creases: where `L^c s − min(b', 0)` (`c =` [`ShapeBias::crease_passes`], a
//!    narrower window) exceeds [`ShapeBias::crease_threshold`] mean edge lengths, the
//!    filter pushed a whole neighbourhood outwards, counting the push-back step 4 gives a
//!    shrunk neighbourhood: it is filling a crease. Those vertices get a bound for the
//!    rest of the run (volume correction and voxel repair included): it may only move
//!    inwards along `n_i` (not outwards, not sideways), so the crotch stays as sharp as
//!    the extraction made it. The push-back term matters where a crotch joins thin
//!    tubes: their shrinkage cancels the filling inside the crease window, and step 4
//!    then pushes the crotch out with the tubes (vessel-ring: crotch vertices 0.13–0.26
//!    mm outwards, `L^c s` between −0.3 and 0.5 of the threshold at 9 of the 10 vertices
//!    nearest its two worst truth points; with the term vessel-thin 0.494 → 0.399 mm,
//!    vessel-ring 0.372 → 0.316 mm and islands' label 1 0.666 → 0.645 mm, every other
//!    phantom within 0.001 mm; docs/smooth.md gives its margin).
//!
//! # Contract
//!
//! - Applied to the windowed sinc filter's result only (a one-shot filter; Taubin,
//!   Laplace and HC are left as they are), before the constraint layer's weights and
//!   bounds, so every bound, the voxel band and the distance guard still hold.
//! - Off with the staircase-aware constraint (thick-slice grids): there the terraces are
//!   many voxels wide, their removal is itself a low-frequency displacement, and taking
//!   it back restores them (sphere-aniso, 0.8 × 0.8 × 3 mm: Hausdorff 0.807 → 1.047 mm
//!   with the bias alone, 1.390 with the crease bounds; docs/smooth.md).
//! - Thresholds are in mean edge lengths of the extracted surface, so the same options
//!   serve every voxel size.
//! - Connectivity, vertex order and attributes are untouched, like every smoother.
//!
//! Tried and not kept (measured on the phantoms; docs/smooth.md): telling a crease from a
//! convex bulge by the volume-integral concavity of the voxelisation (Pottmann et al.
//! 2007, ball of 2–5 voxels): on the lattice the share varies by ±0.1 between terrace
//! corners, and smoothed enough to be stable it no longer finds the crotches; gating the
//! bias by that curvature (the tube next to a touching one reads as flatter and stays
//! shrunk: vessel-kissing 0.311 → 0.403 mm); clipping the displacement before the
//! low-pass (every vessel worse); the crease test on the displacement left after the bias
//! (vessel-thin 0.500 → 0.448 mm, but the flat terraces of a sphere read as creases:
//! 0.186 → 0.499 mm).

use super::{vertex_normals, Adjacency};
use glam::DVec3;

/// Options of the shape-bias removal (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeBias {
    /// Passes of one-ring averaging that give the bias. Default 24.
    pub passes: usize,
    /// Dead zone of the bias, in mean edge lengths. Default 0.05 (0 leaves sphere-r40 at
    /// 0.314 mm, 0.1 loses a little on the r 20 sphere: 0.189 → 0.206 mm).
    pub dead_zone: f64,
    /// Passes of one-ring averaging that detect a crease. Default 8.
    pub crease_passes: usize,
    /// Crease threshold, in mean edge lengths of outward low-passed displacement.
    /// Default 0.1. Measured (Hausdorff, mm): 0.05 gives vessel-cross 0.252 instead of
    /// 0.259 but reads the r 20 sphere's terraces as creases (0.189 → 0.412); 0.25 lets
    /// the crotches fill (vessel-tree 0.315 → 0.332, vessel-cross 0.259 → 0.346).
    pub crease_threshold: f64,
}

impl Default for ShapeBias {
    fn default() -> Self {
        ShapeBias {
            passes: 24,
            dead_zone: 0.05,
            crease_passes: 8,
            crease_threshold: 0.1,
        }
    }
}

/// What the shape-bias removal did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ShapeBiasStats {
    /// Largest normal bias taken back, mm.
    pub max_bias_mm: f64,
    /// Vertices bounded as concave-crease vertices (inward motion along the normal only).
    pub crease_vertices: usize,
}

/// The result of [`remove`]: per crease vertex its outward normal (others `None`).
pub(crate) type Creases = Vec<Option<DVec3>>;

/// Takes the shape bias out of the filtered positions `filtered` of the original
/// positions `orig` (module docs, steps 1–4) and returns the concave-crease vertices with
/// their normals (step 5).
pub(crate) fn remove(
    tris: &[[u32; 3]],
    adj: &Adjacency,
    orig: &[DVec3],
    filtered: &mut [DVec3],
    o: &ShapeBias,
) -> (Creases, ShapeBiasStats) {
    use super::volume_correction::low_pass_n;
    let nrm = vertex_normals(tris, orig);
    let s: Vec<f64> = filtered
        .iter()
        .zip(orig)
        .zip(&nrm)
        .map(|((f, p), n)| (*f - *p).dot(*n))
        .collect();
    let edge = mean_edge_length(adj, orig);
    // L^passes = L^(passes − crease) · L^crease: the crease window is a step on the way.
    let (fill, bias) = if o.crease_passes <= o.passes {
        let fill = low_pass_n(adj, s, o.crease_passes);
        let bias = low_pass_n(adj, fill.clone(), o.passes - o.crease_passes);
        (fill, bias)
    } else {
        (
            low_pass_n(adj, s.clone(), o.crease_passes),
            low_pass_n(adj, s, o.passes),
        )
    };
    let dead = o.dead_zone * edge;
    let mut st = ShapeBiasStats::default();
    // Step 5's evidence: the crease window's displacement plus the push-back a shrunk
    // neighbourhood gets in step 4 (the part of `-b'` that moves outwards).
    let mut evidence = fill;
    for (((f, b), n), e) in filtered.iter_mut().zip(&bias).zip(&nrm).zip(&mut evidence) {
        let b = b.signum() * (b.abs() - dead).max(0.0);
        *f -= b * *n;
        *e -= b.min(0.0);
        st.max_bias_mm = st.max_bias_mm.max(b.abs());
    }
    let limit = o.crease_threshold * edge;
    let creases: Creases = evidence
        .iter()
        .zip(&nrm)
        .map(|(c, n)| (*c > limit && *n != DVec3::ZERO).then_some(*n))
        .collect();
    st.crease_vertices = creases.iter().filter(|c| c.is_some()).count();
    (creases, st)
}

/// Mean length of the edges of `adj` (each counted from both ends), mm.
fn mean_edge_length(adj: &Adjacency, p: &[DVec3]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (i, q) in p.iter().enumerate() {
        for &j in adj.of(i) {
            sum += (*q - p[j as usize]).length();
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

/// The crease bound of a displacement `d`: only its inward part along `n` is kept. A
/// one-sided bound on `n · d` alone is not enough: a concave crease vertex that slides
/// sideways leaves the crease line and rounds it as surely as one pushed outwards (on
/// vessel-cross the crotch vertices kept `n · d ≈ 0` and moved 0.2–0.3 mm sideways:
/// Hausdorff 0.280 mm; pinned, 0.259 mm). Idempotent, as a bound applied to the whole
/// displacement at every step must be.
pub(crate) fn clamp_outward(d: DVec3, n: DVec3) -> DVec3 {
    d.dot(n).min(0.0) * n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;

    /// A unit-spaced cylinder of radius `r` (closed by two fans), positions in mm.
    fn cylinder(r: f64, rings: usize, seg: usize) -> (Vec<[u32; 3]>, Vec<DVec3>) {
        let mut p = Vec::new();
        for k in 0..rings {
            for j in 0..seg {
                let a = j as f64 / seg as f64 * std::f64::consts::TAU;
                p.push(DVec3::new(r * a.cos(), r * a.sin(), k as f64 * 0.7));
            }
        }
        let mut t = Vec::new();
        for k in 0..rings - 1 {
            for j in 0..seg {
                let a = (k * seg + j) as u32;
                let b = (k * seg + (j + 1) % seg) as u32;
                let c = a + seg as u32;
                let d = b + seg as u32;
                t.push([a, b, d]);
                t.push([a, d, c]);
            }
        }
        let bot = p.len() as u32;
        p.push(DVec3::new(0.0, 0.0, 0.0));
        let top = p.len() as u32;
        p.push(DVec3::new(0.0, 0.0, (rings - 1) as f64 * 0.7));
        for j in 0..seg {
            let a = j as u32;
            let b = ((j + 1) % seg) as u32;
            t.push([bot, b, a]);
            let o = ((rings - 1) * seg) as u32;
            t.push([top, o + a, o + b]);
        }
        (t, p)
    }

    /// The r 3 mm cylinder of 30 rings × 24 with its adjacency and vertex normals.
    fn fixture() -> (Vec<[u32; 3]>, Vec<DVec3>, Adjacency, Vec<DVec3>) {
        let (t, p) = cylinder(3.0, 30, 24);
        let mesh = Mesh {
            triangles: t.clone(),
            positions: p.iter().map(|q| q.as_vec3()).collect(),
            ..Default::default()
        };
        let adj = Adjacency::new(&mesh);
        let nrm = vertex_normals(&t, &p);
        (t, p, adj, nrm)
    }

    #[test]
    fn a_uniform_shrink_is_taken_back_and_alternation_is_kept() {
        let (t, p, adj, nrm) = fixture();
        // A filter that shrinks by 0.2 mm everywhere and adds an alternating ±0.1 mm.
        let mut f: Vec<DVec3> = p
            .iter()
            .zip(&nrm)
            .enumerate()
            .map(|(i, (q, n))| *q + (-0.2 + if i % 2 == 0 { 0.1 } else { -0.1 }) * *n)
            .collect();
        let (creases, st) = remove(&t, &adj, &p, &mut f, &ShapeBias::default());
        // Mid-cylinder vertices (away from the caps): the mean shrink is gone but for the
        // dead zone, the alternation stays (one-ring averaging of an alternating sign does
        // not vanish exactly on this mesh, so a tolerance of a quarter of it).
        let dead = ShapeBias::default().dead_zone * mean_edge_length(&adj, &p);
        for k in 10..20 {
            for j in 0..24 {
                let i = k * 24 + j;
                let a = (f[i] - p[i]).dot(nrm[i]);
                let want = if i % 2 == 0 { 0.1 } else { -0.1 } - dead;
                assert!((a - want).abs() < 0.025, "vertex {i}: {a} vs {want}");
            }
        }
        assert!(st.max_bias_mm > 0.15);
        // A shrink is no crease.
        assert_eq!(st.crease_vertices, 0);
        assert!(creases.iter().all(|c| c.is_none()));
    }

    #[test]
    fn a_crease_inside_a_shrunk_tube_is_a_crease() {
        let (t, p, adj, nrm) = fixture();
        // The filter shrinks the tube by 0.8 mm but leaves rings 12..18 where they were: a
        // crotch it filled relative to the tube around it. The crease window alone sees
        // the surrounding shrinkage; the push-back of step 4 is what moves it out.
        let bump = |i: usize| i < 30 * 24 && (12..18).contains(&(i / 24));
        let mut f: Vec<DVec3> = p
            .iter()
            .zip(&nrm)
            .enumerate()
            .map(|(i, (q, n))| *q + if bump(i) { 0.0 } else { -0.8 } * *n)
            .collect();
        let o = ShapeBias::default();
        let s: Vec<f64> = f
            .iter()
            .zip(&p)
            .zip(&nrm)
            .map(|((f, p), n)| (*f - *p).dot(*n))
            .collect();
        let fill = super::super::volume_correction::low_pass_n(&adj, s, o.crease_passes);
        let limit = o.crease_threshold * mean_edge_length(&adj, &p);
        assert!(
            fill[15 * 24] < limit,
            "the plain test would find it: {}",
            fill[15 * 24]
        );
        let (creases, st) = remove(&t, &adj, &p, &mut f, &o);
        assert!(creases[15 * 24].is_some(), "{st:?}");
        assert!(creases[4 * 24].is_none() && creases[26 * 24].is_none());
    }

    #[test]
    fn a_filled_neighbourhood_is_a_crease() {
        let (t, p, adj, nrm) = fixture();
        // The filter pushes rings 12..18 outwards by 0.3 mm (a filled crease line).
        let mut f: Vec<DVec3> = p
            .iter()
            .zip(&nrm)
            .enumerate()
            .map(|(i, (q, n))| {
                let k = i / 24;
                *q + if (12..18).contains(&k) && i < 30 * 24 {
                    0.3
                } else {
                    0.0
                } * *n
            })
            .collect();
        let (creases, st) = remove(&t, &adj, &p, &mut f, &ShapeBias::default());
        assert!(st.crease_vertices >= 4 * 24, "{}", st.crease_vertices);
        assert!(creases[15 * 24].is_some() && creases[2 * 24].is_none());
        let n = creases[15 * 24].unwrap();
        let side = DVec3::new(0.3, 0.1, 0.0);
        let side = side - side.dot(n) * n;
        assert_eq!(clamp_outward(side + 0.5 * n, n), DVec3::ZERO);
        let inward = clamp_outward(side - 0.5 * n, n);
        assert!((inward + 0.5 * n).length() < 1e-12, "{inward}");
        assert!((clamp_outward(inward, n) - inward).length() < 1e-12);
    }
}
