//! Volume of a label's painted region by adaptive quadrature of exact chord lengths.
//!
//! `V = ∫∫ L(x, y) dx dy`, where `L(x, y)` is the length of the label's part of the world
//! line `(x, y, ·)`: every primitive's inside interval on the line is computed in closed
//! form (sphere, ellipsoid, box, capsule; the torus by SDF marching + bisection), and the
//! painting rule (the last listed shape containing a point decides its label) is applied
//! exactly by sweeping the interval endpoints. So the integrand is exact to rounding; the
//! only error is the 2-D quadrature's. `L` is smooth except along silhouette curves, where
//! it has square-root behaviour, so the quadrature is adaptive: 4×4 Gauss–Legendre per
//! cell; a cell's error estimate is |sum of its four children − its own estimate|, and
//! the leaves carrying the largest errors are split (globally greedy, in parallel rounds)
//! until the summed estimate is below `V` times the phantom's `volume_rel_tol` / 100
//! (1e-7 by default).
//! The estimate cannot see footprint slivers that no Gauss point of a coarse cell touches;
//! that error scales with the initial cell size, which is 1/25 of the smallest shape
//! footprint. Measured errors (tests/phantom_truth.rs: three lens cases, oblique and
//! z-aligned capsules, rotated ellipsoid and box) are ≤ 1.2e-6 relative; the documented
//! contract is [`super::UNION_VOLUME_REL_TOL`] = 1e-5. The torus chord uses SDF marching
//! and is slow (tens of seconds); no built-in integrates a torus.

use super::shapes::Shape;
use rayon::prelude::*;

/// The refinement targets this fraction of the contracted relative error (a phantom's
/// `volume_rel_tol`, by default [`super::UNION_VOLUME_REL_TOL`] = 1e-5, so 1e-7).
pub(crate) const CONTRACT_MARGIN: f64 = 100.0;
const MAX_ROUNDS: usize = 200;
const MAX_LEAVES: usize = 3_000_000;
/// Cells are not split below this size (mm).
const MIN_CELL: f64 = 1e-7;
const GL_X: [f64; 4] = [
    -0.861_136_311_594_052_6,
    -0.339_981_043_584_856_3,
    0.339_981_043_584_856_3,
    0.861_136_311_594_052_6,
];
const GL_W: [f64; 4] = [
    0.347_854_845_137_453_8,
    0.652_145_154_862_546_1,
    0.652_145_154_862_546_1,
    0.347_854_845_137_453_8,
];

struct Problem<'a> {
    shapes: &'a [(u16, Shape)],
    /// Whether shape `i` is one of the targets (the measured region is where the last
    /// painter is a target).
    target: Vec<bool>,
    /// Relevant shape ids per xy bucket.
    buckets: Vec<Vec<u32>>,
    aabb_xy: Vec<[f64; 4]>,
    nb: usize,
    x0: f64,
    y0: f64,
    bw: f64,
    bh: f64,
}

impl Problem<'_> {
    fn chord(&self, x: f64, y: f64, scratch: &mut Vec<(f64, f64, u32)>) -> f64 {
        let bi = (((x - self.x0) / self.bw) as isize).clamp(0, self.nb as isize - 1) as usize;
        let bj = (((y - self.y0) / self.bh) as isize).clamp(0, self.nb as isize - 1) as usize;
        scratch.clear();
        let mut tmp = Vec::with_capacity(2);
        let mut all_own = true;
        for &s in &self.buckets[bi + self.nb * bj] {
            let b = self.aabb_xy[s as usize];
            if x < b[0] || x > b[1] || y < b[2] || y > b[3] {
                continue;
            }
            tmp.clear();
            self.shapes[s as usize].1.z_chords(x, y, &mut tmp);
            for &(t0, t1) in &tmp {
                scratch.push((t0, t1, s));
                all_own &= self.target[s as usize];
            }
        }
        if scratch.is_empty() {
            return 0.0;
        }
        if all_own {
            // Plain union length.
            scratch.sort_by(|a, b| a.0.total_cmp(&b.0));
            let (mut len, mut cs, mut ce) = (0.0, scratch[0].0, scratch[0].1);
            for &(s, e, _) in &scratch[1..] {
                if s > ce {
                    len += ce - cs;
                    cs = s;
                    ce = e;
                } else {
                    ce = ce.max(e);
                }
            }
            return len + (ce - cs);
        }
        // Painting sweep: on each elementary segment the last (highest id) active shape
        // decides the label.
        let mut ev: Vec<f64> = scratch.iter().flat_map(|&(s, e, _)| [s, e]).collect();
        ev.sort_by(f64::total_cmp);
        let mut len = 0.0;
        for w in ev.windows(2) {
            let (a, b) = (w[0], w[1]);
            if b <= a {
                continue;
            }
            let m = 0.5 * (a + b);
            let top = scratch
                .iter()
                .filter(|&&(s, e, _)| s <= m && m <= e)
                .map(|&(_, _, id)| id)
                .max();
            if let Some(id) = top {
                if self.target[id as usize] {
                    len += b - a;
                }
            }
        }
        len
    }

    /// 4×4 Gauss–Legendre estimate over the cell.
    fn cell(&self, x: f64, y: f64, h: f64, scratch: &mut Vec<(f64, f64, u32)>) -> f64 {
        let r = 0.5 * h;
        let (cx, cy) = (x + r, y + r);
        let mut s = 0.0;
        for (i, xi) in GL_X.iter().enumerate() {
            for (j, yj) in GL_X.iter().enumerate() {
                s += GL_W[i] * GL_W[j] * self.chord(cx + r * xi, cy + r * yj, scratch);
            }
        }
        s * r * r
    }

    /// A leaf: the cell's own estimate vs the sum of its four children's.
    fn leaf(&self, x: f64, y: f64, h: f64, own: f64, sc: &mut Vec<(f64, f64, u32)>) -> Leaf {
        let hh = 0.5 * h;
        let kids = [(x, y), (x + hh, y), (x, y + hh), (x + hh, y + hh)];
        let mut ests = [0.0; 4];
        for (e, &(a, b)) in ests.iter_mut().zip(&kids) {
            *e = self.cell(a, b, hh, sc);
        }
        let val: f64 = ests.iter().sum();
        Leaf {
            x,
            y,
            h,
            kids: ests,
            val,
            err: (val - own).abs(),
        }
    }
}

#[derive(Clone, Copy)]
struct Leaf {
    x: f64,
    y: f64,
    h: f64,
    kids: [f64; 4],
    val: f64,
    err: f64,
}

/// Volume (mm³) of the region painted with `label`, with the internal refinement target
/// `rel_tol` (relative to the volume; the contract divided by [`CONTRACT_MARGIN`]).
pub(crate) fn painted_volume(shapes: &[(u16, Shape)], label: u16, rel_tol: f64) -> f64 {
    let targets: Vec<usize> = (0..shapes.len())
        .filter(|&i| shapes[i].0 == label)
        .collect();
    last_painter_volume(shapes, &targets, rel_tol)
}

/// Volume (mm³) of the points whose last painter (the highest-index shape containing
/// them) is one of `targets`: the region painted with a label when `targets` are its
/// shapes, the part of one shape left visible when `targets` is that shape alone.
pub(crate) fn last_painter_volume(shapes: &[(u16, Shape)], targets: &[usize], rel_tol: f64) -> f64 {
    // Volume is rotation invariant. Integrating along a fixed generic direction (the
    // world z of a rotated copy) avoids walls parallel to the lines (axis-aligned box
    // faces, capsules along z), where the chord length would jump.
    let r = glam::DMat3::from_axis_angle(glam::DVec3::new(0.31, -0.52, 0.79).normalize(), 0.61);
    let rotated: Vec<(u16, Shape)> = shapes.iter().map(|(l, s)| (*l, s.rotated(r))).collect();
    let shapes = &rotated[..];
    let mut target = vec![false; shapes.len()];
    for &i in targets {
        target[i] = true;
    }
    let own: Vec<usize> = (0..shapes.len()).filter(|&i| target[i]).collect();
    if own.is_empty() {
        return 0.0;
    }
    let boxes: Vec<_> = shapes.iter().map(|(_, s)| s.aabb()).collect();
    let (mut lo, mut hi) = boxes[own[0]];
    for &i in &own {
        lo = lo.min(boxes[i].0);
        hi = hi.max(boxes[i].1);
    }
    let first = own[0];
    // Shapes that can change the label inside the domain: own ones, later others.
    let rel: Vec<u32> = (first..shapes.len())
        .filter(|&i| {
            let (a, b) = boxes[i];
            target[i]
                || (a.x < hi.x
                    && b.x > lo.x
                    && a.y < hi.y
                    && b.y > lo.y
                    && a.z < hi.z
                    && b.z > lo.z)
        })
        .map(|i| i as u32)
        .collect();
    let aabb_xy: Vec<[f64; 4]> = boxes.iter().map(|(a, b)| [a.x, b.x, a.y, b.y]).collect();
    let (wx, wy) = (hi.x - lo.x, hi.y - lo.y);
    let nb = ((rel.len() as f64).sqrt() * 2.0).ceil().clamp(1.0, 128.0) as usize;
    let (bw, bh) = (wx / nb as f64, wy / nb as f64);
    let mut buckets = vec![Vec::new(); nb * nb];
    for &s in &rel {
        let b = aabb_xy[s as usize];
        let i0 = (((b[0] - lo.x) / bw).floor().max(0.0) as usize).min(nb - 1);
        let i1 = (((b[1] - lo.x) / bw).floor().max(0.0) as usize).min(nb - 1);
        let j0 = (((b[2] - lo.y) / bh).floor().max(0.0) as usize).min(nb - 1);
        let j1 = (((b[3] - lo.y) / bh).floor().max(0.0) as usize).min(nb - 1);
        for j in j0..=j1 {
            for i in i0..=i1 {
                buckets[i + nb * j].push(s);
            }
        }
    }
    let pb = Problem {
        shapes,
        target,
        buckets,
        aabb_xy,
        nb,
        x0: lo.x,
        y0: lo.y,
        bw,
        bh,
    };

    // Initial cells: 1/25 of the smallest relevant footprint (so no shape slips between
    // the Gauss points, and slivers of footprint missed near cell corners stay small), at
    // most ~250k cells.
    let min_feat = rel
        .iter()
        .map(|&s| {
            let b = pb.aabb_xy[s as usize];
            (b[1] - b[0]).min(b[3] - b[2])
        })
        .fold(f64::INFINITY, f64::min);
    let mut h = (0.04 * min_feat).min(wx.max(wy));
    while (wx / h).ceil() * (wy / h).ceil() > 250_000.0 {
        h *= 1.5;
    }
    let (nx, ny) = ((wx / h).ceil() as usize, (wy / h).ceil() as usize);
    let cells: Vec<(f64, f64)> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (lo.x + i as f64 * h, lo.y + j as f64 * h)))
        .collect();
    let mut leaves: Vec<Leaf> = cells
        .par_iter()
        .map_init(Vec::new, |sc, &(x, y)| {
            let own = pb.cell(x, y, h, sc);
            pb.leaf(x, y, h, own, sc)
        })
        .collect();
    // Greedy global refinement: while the summed error estimate exceeds the target, split
    // the leaves carrying the largest half of it (in parallel, deterministic order).
    let v0: f64 = leaves.iter().map(|l| l.val).sum();
    let target = rel_tol * v0.abs();
    for _round in 0..MAX_ROUNDS {
        let total: f64 = leaves.iter().map(|l| l.err).sum();
        if total <= target || leaves.len() > MAX_LEAVES {
            break;
        }
        let mut order: Vec<usize> = (0..leaves.len()).collect();
        order.sort_by(|&a, &b| leaves[b].err.total_cmp(&leaves[a].err).then(a.cmp(&b)));
        let mut acc = 0.0;
        let mut split = vec![false; leaves.len()];
        for &i in &order {
            if acc >= 0.5 * total || leaves[i].h < MIN_CELL {
                break;
            }
            acc += leaves[i].err;
            split[i] = true;
        }
        if acc == 0.0 {
            break;
        }
        let kept: Vec<Leaf> = leaves
            .iter()
            .zip(&split)
            .filter(|(_, &s)| !s)
            .map(|(l, _)| *l)
            .collect();
        let new: Vec<Leaf> = leaves
            .par_iter()
            .zip(&split)
            .filter(|(_, &s)| s)
            .flat_map_iter(|(l, _)| {
                let hh = 0.5 * l.h;
                let kids = [
                    (l.x, l.y),
                    (l.x + hh, l.y),
                    (l.x, l.y + hh),
                    (l.x + hh, l.y + hh),
                ];
                let mut sc = Vec::new();
                kids.iter()
                    .zip(l.kids)
                    .map(|(&(a, b), own)| pb.leaf(a, b, hh, own, &mut sc))
                    .collect::<Vec<_>>()
            })
            .collect();
        leaves = kept;
        leaves.extend(new);
    }
    // Deterministic summation order: by cell position and size.
    leaves.sort_by(|a, b| {
        a.y.total_cmp(&b.y)
            .then(a.x.total_cmp(&b.x))
            .then(a.h.total_cmp(&b.h))
    });
    leaves.iter().map(|l| l.val).sum()
}

/// How the visible part of one shape (its points whose last painter it is) is measured.
enum Visible {
    /// No later shape's box meets it: the whole closed-form volume.
    Whole,
    /// Every later shape whose box meets it lies provably inside it
    /// ([`Shape::within`]): its volume minus the visible parts of those shapes.
    Complement(Vec<usize>),
    /// Quadrature.
    Quadrature,
}

fn boxes_overlap(a: (glam::DVec3, glam::DVec3), b: (glam::DVec3, glam::DVec3)) -> bool {
    a.1.x > b.0.x
        && b.1.x > a.0.x
        && a.1.y > b.0.y
        && b.1.y > a.0.y
        && a.1.z > b.0.z
        && b.1.z > a.0.z
}

/// Volume (mm³) of the region painted with `label`, decomposed by last painter.
///
/// A point's label is its last painter's, so the region is the disjoint union of the
/// visible parts `Vᵢ = Sᵢ ∖ ∪_{j>i} Sⱼ` of the label's shapes. When every later shape
/// meeting `Sᵢ` lies inside it (a brain ellipsoid and the cells painted over it), the
/// points of `Sᵢ` painted over are exactly the visible parts of those shapes, so
/// `|Vᵢ| = |Sᵢ| − Σⱼ |Vⱼ|` (each `|Vⱼ|` again by this rule), with absolute error at most
/// `rel_tol · Σⱼ |Vⱼ|`; it is used when that sum is at most `|Sᵢ| / 2`, so the relative
/// error stays below `rel_tol`. The label's other shapes go through one quadrature
/// ([`painted_volume`]'s, restricted to them), exactly as without the decomposition.
pub(crate) fn decomposed_volume(shapes: &[(u16, Shape)], label: u16, rel_tol: f64) -> f64 {
    let n = shapes.len();
    let boxes: Vec<_> = shapes.iter().map(|(_, s)| s.aabb()).collect();
    let plan = |i: usize| -> Visible {
        let later: Vec<usize> = (i + 1..n)
            .filter(|&j| boxes_overlap(boxes[i], boxes[j]))
            .collect();
        if later.is_empty() {
            Visible::Whole
        } else if later.iter().all(|&j| shapes[j].1.within(&shapes[i].1)) {
            Visible::Complement(later)
        } else {
            Visible::Quadrature
        }
    };
    let own: Vec<usize> = (0..n).filter(|&i| shapes[i].0 == label).collect();
    let (mut grouped, mut single) = (Vec::new(), Vec::new());
    for &i in &own {
        match plan(i) {
            Visible::Complement(_) => single.push(i),
            _ => grouped.push(i),
        }
    }
    if single.is_empty() {
        return last_painter_volume(shapes, &grouped, rel_tol);
    }
    // Every shape whose visible volume the complements need, with its plan.
    let mut plans: std::collections::BTreeMap<usize, Visible> = Default::default();
    let mut stack = single.clone();
    while let Some(i) = stack.pop() {
        if plans.contains_key(&i) {
            continue;
        }
        let p = plan(i);
        if let Visible::Complement(later) = &p {
            stack.extend(later.iter().copied().filter(|j| !plans.contains_key(j)));
        }
        plans.insert(i, p);
    }
    let quad: Vec<usize> = plans
        .iter()
        .filter(|(_, p)| matches!(p, Visible::Quadrature))
        .map(|(&i, _)| i)
        .collect();
    let quad_vol: Vec<(usize, f64)> = quad
        .par_iter()
        .map(|&i| (i, last_painter_volume(shapes, &[i], rel_tol)))
        .collect();
    let mut vis: std::collections::BTreeMap<usize, f64> = quad_vol.into_iter().collect();
    // Complements from the last shape back: each needs only later shapes.
    for (&i, p) in plans.iter().rev() {
        let v = match p {
            Visible::Whole => shapes[i].1.volume(),
            Visible::Quadrature => continue,
            Visible::Complement(later) => {
                let covered: f64 = later.iter().map(|j| vis[j]).sum();
                let whole = shapes[i].1.volume();
                if covered <= 0.5 * whole {
                    whole - covered
                } else {
                    last_painter_volume(shapes, &[i], rel_tol)
                }
            }
        };
        vis.insert(i, v);
    }
    let rest = if grouped.is_empty() {
        0.0
    } else {
        last_painter_volume(shapes, &grouped, rel_tol)
    };
    rest + single.iter().map(|i| vis[i]).sum::<f64>()
}
