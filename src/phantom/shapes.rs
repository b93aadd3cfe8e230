//! Primitive solids in world LPS mm: exact signed distances, inside tests, bounds,
//! analytic volumes, surface samples and chords along world-z lines.

use glam::{DMat3, DVec3};

/// A closed primitive solid in world coordinates.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Ball `|p − c| ≤ r`.
    Sphere {
        /// Centre.
        c: DVec3,
        /// Radius.
        r: f64,
    },
    /// Ellipsoid with semi-axes `radii` along the columns of `rot`.
    Ellipsoid {
        /// Centre.
        c: DVec3,
        /// Semi-axes (local x, y, z).
        radii: DVec3,
        /// Local → world rotation (columns are the local axes in world).
        rot: DMat3,
    },
    /// Ring torus about the third column of `rot`.
    Torus {
        /// Centre.
        c: DVec3,
        /// Local → world rotation; column z is the symmetry axis.
        rot: DMat3,
        /// Distance from the centre to the tube centre line.
        major: f64,
        /// Tube radius (< major).
        minor: f64,
    },
    /// Box with half-extents along the columns of `rot`.
    Box {
        /// Centre.
        c: DVec3,
        /// Half-extents (local x, y, z).
        half: DVec3,
        /// Local → world rotation.
        rot: DMat3,
    },
    /// Capsule: points within `r` of the segment `ab`.
    Capsule {
        /// First end of the axis.
        a: DVec3,
        /// Second end of the axis.
        b: DVec3,
        /// Radius.
        r: f64,
    },
    /// Concentric ellipsoidal shell: the closed outer ellipsoid minus the open inner one,
    /// both centred at `c` with semi-axes along the columns of `rot`. The inner semi-axes
    /// are strictly smaller than the outer ones on every axis, so the inner ellipsoid lies
    /// strictly inside the outer and the two boundaries are disjoint.
    Shell {
        /// Centre.
        c: DVec3,
        /// Outer semi-axes (local x, y, z).
        outer: DVec3,
        /// Inner semi-axes (local x, y, z), each `<` the outer one.
        inner: DVec3,
        /// Local → world rotation (columns are the local axes in world).
        rot: DMat3,
    },
}

/// Orthonormal frame whose third column is `axis` (normalised).
pub fn frame_from_axis(axis: DVec3) -> DMat3 {
    let z = axis.normalize();
    let helper = if z.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let x = helper.cross(z).normalize();
    let y = z.cross(x);
    DMat3::from_cols(x, y, z)
}

impl Shape {
    /// The same solid rotated by `r` about the world origin.
    pub fn rotated(&self, r: DMat3) -> Shape {
        match *self {
            Shape::Sphere { c, r: rad } => Shape::Sphere { c: r * c, r: rad },
            Shape::Ellipsoid { c, radii, rot } => Shape::Ellipsoid {
                c: r * c,
                radii,
                rot: r * rot,
            },
            Shape::Torus {
                c,
                rot,
                major,
                minor,
            } => Shape::Torus {
                c: r * c,
                rot: r * rot,
                major,
                minor,
            },
            Shape::Box { c, half, rot } => Shape::Box {
                c: r * c,
                half,
                rot: r * rot,
            },
            Shape::Capsule { a, b, r: rad } => Shape::Capsule {
                a: r * a,
                b: r * b,
                r: rad,
            },
            Shape::Shell {
                c,
                outer,
                inner,
                rot,
            } => Shape::Shell {
                c: r * c,
                outer,
                inner,
                rot: r * rot,
            },
        }
    }

    /// Exact signed Euclidean distance to the boundary (negative inside).
    pub fn sdf(&self, p: DVec3) -> f64 {
        match *self {
            Shape::Sphere { c, r } => (p - c).length() - r,
            Shape::Ellipsoid { c, radii, rot } => ellipsoid_sdf(rot.transpose() * (p - c), radii),
            Shape::Torus {
                c,
                rot,
                major,
                minor,
            } => {
                let q = rot.transpose() * (p - c);
                let rho = (q.x * q.x + q.y * q.y).sqrt();
                ((rho - major).powi(2) + q.z * q.z).sqrt() - minor
            }
            Shape::Box { c, half, rot } => {
                let q = (rot.transpose() * (p - c)).abs() - half;
                q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
            }
            Shape::Capsule { a, b, r } => (p - closest_on_segment(p, a, b)).length() - r,
            Shape::Shell {
                c,
                outer,
                inner,
                rot,
            } => {
                // Exact for nested sets with disjoint boundaries (docs/phantoms.md, "Shell").
                let q = rot.transpose() * (p - c);
                ellipsoid_sdf(q, outer).max(-ellipsoid_sdf(q, inner))
            }
        }
    }

    /// Cheap bounds `(lo, hi)` with `lo ≤ sdf(p) ≤ hi` (equal for all but ellipsoids and
    /// shells).
    pub fn sdf_bounds(&self, p: DVec3) -> (f64, f64) {
        match *self {
            Shape::Ellipsoid { c, radii, .. } => {
                // Inscribed ball ⊂ ellipsoid ⊂ circumscribed ball.
                let d = (p - c).length();
                (d - radii.max_element(), d - radii.min_element())
            }
            Shape::Shell {
                c, outer, inner, ..
            } => {
                // max(d_out, −d_in) is increasing in d_out and decreasing in d_in, so the
                // ball bounds of both ellipsoids bound it.
                let d = (p - c).length();
                let (o_lo, o_hi) = (d - outer.max_element(), d - outer.min_element());
                let (i_lo, i_hi) = (d - inner.max_element(), d - inner.min_element());
                (o_lo.max(-i_hi), o_hi.max(-i_lo))
            }
            _ => {
                let d = self.sdf(p);
                (d, d)
            }
        }
    }

    /// Closed inside test (`sdf ≤ 0`), computed without the distance where cheaper.
    pub fn contains(&self, p: DVec3) -> bool {
        match *self {
            Shape::Sphere { c, r } => (p - c).length_squared() <= r * r,
            Shape::Ellipsoid { c, radii, rot } => {
                let q = (rot.transpose() * (p - c)) / radii;
                q.length_squared() <= 1.0
            }
            Shape::Box { c, half, rot } => {
                let q = (rot.transpose() * (p - c)).abs();
                q.x <= half.x && q.y <= half.y && q.z <= half.z
            }
            Shape::Capsule { a, b, r } => {
                (p - closest_on_segment(p, a, b)).length_squared() <= r * r
            }
            Shape::Torus { .. } => self.sdf(p) <= 0.0,
            Shape::Shell {
                c,
                outer,
                inner,
                rot,
            } => {
                let q = rot.transpose() * (p - c);
                (q / outer).length_squared() <= 1.0 && (q / inner).length_squared() >= 1.0
            }
        }
    }

    /// Tight world axis-aligned bounding box `(min, max)`.
    pub fn aabb(&self) -> (DVec3, DVec3) {
        let (c, e) = match *self {
            Shape::Sphere { c, r } => (c, DVec3::splat(r)),
            Shape::Ellipsoid { c, radii, rot }
            | Shape::Shell {
                c,
                outer: radii,
                rot,
                ..
            } => {
                // Extent along world axis i: sqrt(Σ_j (rot_ij · radius_j)²).
                let m = rot * DMat3::from_diagonal(radii);
                let rows = m.transpose();
                (
                    c,
                    DVec3::new(
                        rows.x_axis.length(),
                        rows.y_axis.length(),
                        rows.z_axis.length(),
                    ),
                )
            }
            Shape::Torus {
                c,
                rot,
                major,
                minor,
            } => {
                let n = rot.z_axis;
                let e = DVec3::new(
                    (1.0 - n.x * n.x).max(0.0).sqrt(),
                    (1.0 - n.y * n.y).max(0.0).sqrt(),
                    (1.0 - n.z * n.z).max(0.0).sqrt(),
                );
                (c, e * major + DVec3::splat(minor))
            }
            Shape::Box { c, half, rot } => {
                let m = rot * DMat3::from_diagonal(half);
                let abs = DMat3::from_cols(m.x_axis.abs(), m.y_axis.abs(), m.z_axis.abs());
                (c, abs * DVec3::ONE)
            }
            Shape::Capsule { a, b, r } => {
                return (a.min(b) - DVec3::splat(r), a.max(b) + DVec3::splat(r));
            }
        };
        (c - e, c + e)
    }

    /// Whether this shape provably lies inside `outer` (a sufficient test, never a false
    /// yes). `outer` must be convex with an exact SDF (sphere, ellipsoid, box, capsule;
    /// anything else answers `false`); then a ball `B(c, r)` is inside it when
    /// `outer.sdf(c) ≤ −r`, and so is the convex hull of balls that are. Each shape is
    /// covered by such a hull: a sphere is one ball, an ellipsoid or shell lies in the
    /// ball of its largest semi-axis, a capsule is the hull of its two end balls, a box
    /// the hull of its eight corners, a torus lies in the ball of radius major + minor.
    pub fn within(&self, outer: &Shape) -> bool {
        if !matches!(
            outer,
            Shape::Sphere { .. }
                | Shape::Ellipsoid { .. }
                | Shape::Box { .. }
                | Shape::Capsule { .. }
        ) {
            return false;
        }
        let inside = |c: DVec3, r: f64| outer.sdf(c) <= -r;
        match *self {
            Shape::Sphere { c, r } => inside(c, r),
            Shape::Ellipsoid { c, radii, .. }
            | Shape::Shell {
                c, outer: radii, ..
            } => inside(c, radii.max_element()),
            Shape::Torus {
                c, major, minor, ..
            } => inside(c, major + minor),
            Shape::Capsule { a, b, r } => inside(a, r) && inside(b, r),
            Shape::Box { c, half, rot } => (0..8).all(|n| {
                let s = DVec3::new(
                    if n & 1 == 0 { -1.0 } else { 1.0 },
                    if n & 2 == 0 { -1.0 } else { 1.0 },
                    if n & 4 == 0 { -1.0 } else { 1.0 },
                );
                inside(c + rot * (s * half), 0.0)
            }),
        }
    }

    /// Analytic volume, mm³.
    pub fn volume(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            Shape::Sphere { r, .. } => 4.0 / 3.0 * PI * r.powi(3),
            Shape::Ellipsoid { radii, .. } => 4.0 / 3.0 * PI * radii.x * radii.y * radii.z,
            Shape::Torus { major, minor, .. } => 2.0 * PI * PI * major * minor * minor,
            Shape::Box { half, .. } => 8.0 * half.x * half.y * half.z,
            Shape::Capsule { a, b, r } => {
                PI * r * r * (b - a).length() + 4.0 / 3.0 * PI * r.powi(3)
            }
            Shape::Shell { outer, inner, .. } => {
                4.0 / 3.0 * PI * (outer.x * outer.y * outer.z - inner.x * inner.y * inner.z)
            }
        }
    }

    /// Centroid (all primitives are centrally symmetric).
    pub fn centroid(&self) -> DVec3 {
        match *self {
            Shape::Sphere { c, .. }
            | Shape::Ellipsoid { c, .. }
            | Shape::Torus { c, .. }
            | Shape::Box { c, .. }
            | Shape::Shell { c, .. } => c,
            Shape::Capsule { a, b, .. } => (a + b) * 0.5,
        }
    }

    /// Points exactly on the boundary, at most about `s` mm apart.
    pub fn surface_samples(&self, s: f64) -> Vec<DVec3> {
        use std::f64::consts::PI;
        let cnt = |len: f64| ((len / s).ceil() as usize).max(3);
        match *self {
            Shape::Sphere { c, r } => fibonacci(area_count(4.0 * PI * r * r, s))
                .map(|u| c + u * r)
                .collect(),
            Shape::Ellipsoid { c, radii, rot } => ellipsoid_samples(c, radii, rot, s),
            Shape::Shell {
                c,
                outer,
                inner,
                rot,
            } => {
                // Both boundaries: the outer ellipsoid's, then the inner one's.
                let mut out = ellipsoid_samples(c, outer, rot, s);
                out.extend(ellipsoid_samples(c, inner, rot, s));
                out
            }
            Shape::Torus {
                c,
                rot,
                major,
                minor,
            } => {
                let (nu, nv) = (cnt(2.0 * PI * (major + minor)), cnt(2.0 * PI * minor));
                let mut out = Vec::with_capacity(nu * nv);
                for i in 0..nu {
                    let u = 2.0 * PI * i as f64 / nu as f64;
                    for j in 0..nv {
                        let v = 2.0 * PI * j as f64 / nv as f64;
                        let rr = major + minor * v.cos();
                        out.push(c + rot * DVec3::new(rr * u.cos(), rr * u.sin(), minor * v.sin()));
                    }
                }
                out
            }
            Shape::Box { c, half, rot } => {
                let mut out = Vec::new();
                for axis in 0..3 {
                    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                    let (nu, nv) = (cnt(2.0 * half[u]), cnt(2.0 * half[v]));
                    for sign in [-1.0, 1.0] {
                        for i in 0..=nu {
                            for j in 0..=nv {
                                let mut q = DVec3::ZERO;
                                q[axis] = sign * half[axis];
                                q[u] = half[u] * (2.0 * i as f64 / nu as f64 - 1.0);
                                q[v] = half[v] * (2.0 * j as f64 / nv as f64 - 1.0);
                                out.push(c + rot * q);
                            }
                        }
                    }
                }
                out
            }
            Shape::Capsule { a, b, r } => {
                let len = (b - a).length();
                let f = frame_from_axis(if len > 0.0 { b - a } else { DVec3::Z });
                let (na, nl) = (cnt(2.0 * PI * r), ((len / s).ceil() as usize).max(1));
                let mut out = Vec::new();
                for j in 0..=nl {
                    let t = len * j as f64 / nl as f64;
                    for i in 0..na {
                        let th = 2.0 * PI * i as f64 / na as f64;
                        out.push(
                            a + f.z_axis * t + (f.x_axis * th.cos() + f.y_axis * th.sin()) * r,
                        );
                    }
                }
                for u in fibonacci(area_count(4.0 * PI * r * r, s)) {
                    let side = u.dot(f.z_axis);
                    if side < 0.0 {
                        out.push(a + u * r);
                    } else if side > 0.0 {
                        out.push(b + u * r);
                    }
                }
                out
            }
        }
    }

    /// Inside intervals of the world line `(x, y, t)`, `t` = world z, sorted, disjoint.
    pub fn z_chords(&self, x: f64, y: f64, out: &mut Vec<(f64, f64)>) {
        let o = DVec3::new(x, y, 0.0);
        match *self {
            Shape::Sphere { c, r } => {
                let d2 = (x - c.x).powi(2) + (y - c.y).powi(2);
                if d2 < r * r {
                    let h = (r * r - d2).sqrt();
                    out.push((c.z - h, c.z + h));
                }
            }
            Shape::Ellipsoid { c, radii, rot } => {
                if let Some(iv) = ellipsoid_z_chord(c, radii, rot, o) {
                    out.push(iv);
                }
            }
            Shape::Shell {
                c,
                outer,
                inner,
                rot,
            } => {
                // The outer chord minus the inner one. The inner ellipsoid is strictly
                // inside the outer, so its chord (when there is one) lies strictly inside
                // the outer chord: 0, 1 or 2 intervals.
                if let Some((s0, e0)) = ellipsoid_z_chord(c, outer, rot, o) {
                    match ellipsoid_z_chord(c, inner, rot, o) {
                        Some((s1, e1)) => {
                            out.push((s0, s1.max(s0)));
                            out.push((e1.min(e0), e0));
                        }
                        None => out.push((s0, e0)),
                    }
                }
            }
            Shape::Box { c, half, rot } => {
                let rt = rot.transpose();
                let (q, d) = (rt * (o - c), rt * DVec3::Z);
                let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
                for i in 0..3 {
                    if d[i].abs() < 1e-300 {
                        if q[i].abs() > half[i] {
                            return;
                        }
                    } else {
                        let (t0, t1) = ((-half[i] - q[i]) / d[i], (half[i] - q[i]) / d[i]);
                        lo = lo.max(t0.min(t1));
                        hi = hi.min(t0.max(t1));
                    }
                }
                if lo < hi {
                    out.push((lo, hi));
                }
            }
            Shape::Capsule { a, b, r } => {
                // Convex: the chord is the hull of the cylinder and end-ball chords.
                let mut lo = f64::INFINITY;
                let mut hi = f64::NEG_INFINITY;
                let mut add = |iv: Option<(f64, f64)>| {
                    if let Some((s, e)) = iv {
                        lo = lo.min(s);
                        hi = hi.max(e);
                    }
                };
                for e in [a, b] {
                    let d2 = (x - e.x).powi(2) + (y - e.y).powi(2);
                    if d2 < r * r {
                        let h = (r * r - d2).sqrt();
                        add(Some((e.z - h, e.z + h)));
                    }
                }
                let len = (b - a).length();
                if len > 0.0 {
                    let u = (b - a) / len;
                    let w = o - a;
                    let (wu, uz) = (w.dot(u), u.z);
                    let wp = w - u * wu;
                    let ep = DVec3::Z - u * uz;
                    // Axial range 0 ≤ wu + t·uz ≤ len.
                    let (s_lo, s_hi) = if uz.abs() < 1e-300 {
                        if (0.0..=len).contains(&wu) {
                            (f64::NEG_INFINITY, f64::INFINITY)
                        } else {
                            (1.0, 0.0)
                        }
                    } else {
                        let (t0, t1) = (-wu / uz, (len - wu) / uz);
                        (t0.min(t1), t0.max(t1))
                    };
                    let radial = if ep.length_squared() < 1e-300 {
                        (wp.length_squared() < r * r).then_some((f64::NEG_INFINITY, f64::INFINITY))
                    } else {
                        quadratic_interval(
                            ep.length_squared(),
                            wp.dot(ep),
                            wp.length_squared() - r * r,
                        )
                    };
                    if let Some((t0, t1)) = radial {
                        let (s, e) = (t0.max(s_lo), t1.min(s_hi));
                        if s < e {
                            add(Some((s, e)));
                        }
                    }
                }
                if lo < hi {
                    out.push((lo, hi));
                }
            }
            Shape::Torus { .. } => {
                // No closed form used: march with the exact SDF (steps never skip a
                // surface wider than `min_step`), then bisect each sign change.
                let (mn, mx) = self.aabb();
                let minor = if let Shape::Torus { minor, .. } = *self {
                    minor
                } else {
                    1.0
                };
                let min_step = 1e-4 * minor;
                let f = |t: f64| self.sdf(DVec3::new(x, y, t));
                let mut t = mn.z - 1e-9;
                let mut ft = f(t);
                let mut start = None;
                while t < mx.z + 1e-9 {
                    let tn = t + ft.abs().max(min_step);
                    let fnx = f(tn);
                    if (ft > 0.0) != (fnx > 0.0) {
                        let (mut l, mut h) = (t, tn);
                        for _ in 0..80 {
                            let m = 0.5 * (l + h);
                            if (f(m) > 0.0) == (ft > 0.0) {
                                l = m;
                            } else {
                                h = m;
                            }
                        }
                        let root = 0.5 * (l + h);
                        if ft > 0.0 {
                            start = Some(root);
                        } else if let Some(s) = start.take() {
                            out.push((s, root));
                        }
                    }
                    t = tn;
                    ft = fnx;
                }
            }
        }
    }
}

/// Points on the ellipsoid's boundary, at most about `s` apart (a Fibonacci lattice on the
/// circumscribed sphere's area, mapped onto the ellipsoid).
fn ellipsoid_samples(c: DVec3, radii: DVec3, rot: DMat3, s: f64) -> Vec<DVec3> {
    let e = radii.max_element();
    fibonacci(area_count(4.0 * std::f64::consts::PI * e * e, s))
        .map(|u| c + rot * (u * radii))
        .collect()
}

/// Inside interval of the world line `o + t·z` in the ellipsoid, if any.
fn ellipsoid_z_chord(c: DVec3, radii: DVec3, rot: DMat3, o: DVec3) -> Option<(f64, f64)> {
    let rt = rot.transpose();
    let q = (rt * (o - c)) / radii;
    let d = (rt * DVec3::Z) / radii;
    quadratic_interval(d.length_squared(), q.dot(d), q.length_squared() - 1.0)
}

/// Sample count so each sample owns about `s²` of a surface of area `area`.
fn area_count(area: f64, s: f64) -> usize {
    ((area / (s * s)).ceil() as usize).max(32)
}

/// `n` near-uniform unit vectors (Fibonacci lattice).
fn fibonacci(n: usize) -> impl Iterator<Item = DVec3> {
    let ga = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n).map(move |i| {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = ga * i as f64;
        DVec3::new(r * phi.cos(), r * phi.sin(), z)
    })
}

/// Roots interval of `A t² + 2B t + C < 0` (A > 0), if any.
fn quadratic_interval(a: f64, b: f64, c: f64) -> Option<(f64, f64)> {
    let disc = b * b - a * c;
    if disc <= 0.0 || a <= 0.0 {
        return None;
    }
    let s = disc.sqrt();
    // Stable roots.
    let q = -(b + b.signum() * s);
    let (r0, r1) = if q != 0.0 {
        (q / a, c / q)
    } else {
        (-s / a, s / a)
    };
    Some((r0.min(r1), r0.max(r1)))
}

fn closest_on_segment(p: DVec3, a: DVec3, b: DVec3) -> DVec3 {
    let ab = b - a;
    let l2 = ab.length_squared();
    if l2 == 0.0 {
        return a;
    }
    a + ab * ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
}

/// Exact signed distance from local point `p` to the axis-aligned ellipsoid with
/// semi-axes `e` (Eberly's reduction: the closest point is `x_i = e_i² y_i / (t + e_i²)`
/// for the unique root `t` of `Σ (e_i y_i / (t + e_i²))² = 1`, found by bisection, with
/// the planar cases when coordinates vanish).
pub fn ellipsoid_sdf(p: DVec3, e: DVec3) -> f64 {
    // Sort axes descending, fold to the first octant.
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e[b].total_cmp(&e[a]));
    let ee = [e[idx[0]], e[idx[1]], e[idx[2]]];
    // Coordinates within rounding of a principal plane are on it (keeps the root
    // brackets away from the poles of the secular equation).
    let tiny = 1e-12 * ee[0];
    let fold = |v: f64| if v.abs() <= tiny { 0.0 } else { v.abs() };
    let y = [fold(p[idx[0]]), fold(p[idx[1]]), fold(p[idx[2]])];
    let inside = (y[0] / ee[0]).powi(2) + (y[1] / ee[1]).powi(2) + (y[2] / ee[2]).powi(2) <= 1.0;
    let d = ellipsoid_dist3(ee, y);
    if inside {
        -d
    } else {
        d
    }
}

fn ellipsoid_dist3(e: [f64; 3], y: [f64; 3]) -> f64 {
    if y[2] > 0.0 {
        if y[1] > 0.0 {
            if y[0] > 0.0 {
                let t = root(&e, &y);
                let x: Vec<f64> = (0..3)
                    .map(|i| e[i] * e[i] * y[i] / (t + e[i] * e[i]))
                    .collect();
                return ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2))
                    .sqrt();
            }
            return ellipse_dist2([e[1], e[2]], [y[1], y[2]]).hypot(y[0]);
        }
        if y[0] > 0.0 {
            return ellipse_dist2([e[0], e[2]], [y[0], y[2]]).hypot(y[1]);
        }
        return (y[2] - e[2]).abs();
    }
    // y2 = 0: the closest point may leave the plane when p is deep inside.
    let d0 = e[0] * e[0] - e[2] * e[2];
    let d1 = e[1] * e[1] - e[2] * e[2];
    let n0 = e[0] * y[0];
    let n1 = e[1] * y[1];
    if n0 < d0 && n1 < d1 {
        let (x0, x1) = (n0 / d0, n1 / d1);
        let disc = 1.0 - x0 * x0 - x1 * x1;
        if disc > 0.0 {
            let (px, py, pz) = (e[0] * x0, e[1] * x1, e[2] * disc.sqrt());
            return ((px - y[0]).powi(2) + (py - y[1]).powi(2) + pz * pz).sqrt();
        }
    }
    ellipse_dist2([e[0], e[1]], [y[0], y[1]])
}

/// Distance from `y` (first quadrant) to the ellipse with semi-axes `e0 ≥ e1`.
fn ellipse_dist2(e: [f64; 2], y: [f64; 2]) -> f64 {
    if y[1] > 0.0 {
        if y[0] > 0.0 {
            let t = root(&e, &y);
            let x0 = e[0] * e[0] * y[0] / (t + e[0] * e[0]);
            let x1 = e[1] * e[1] * y[1] / (t + e[1] * e[1]);
            return (x0 - y[0]).hypot(x1 - y[1]);
        }
        return (y[1] - e[1]).abs();
    }
    let d = e[0] * e[0] - e[1] * e[1];
    if e[0] * y[0] < d {
        let x0 = e[0] * e[0] * y[0] / d;
        let x1 = e[1] * (1.0 - (x0 / e[0]).powi(2)).max(0.0).sqrt();
        return (x0 - y[0]).hypot(x1);
    }
    (y[0] - e[0]).abs()
}

/// Root of `F(t) = Σ (e_i y_i / (t + e_i²))² − 1` on `(−e_min², ∞)` (all y_i > 0, e sorted
/// descending). F is strictly decreasing there; bisection to full precision.
fn root(e: &[f64], y: &[f64]) -> f64 {
    let n = e.len();
    let f = |t: f64| {
        (0..n)
            .map(|i| (e[i] * y[i] / (t + e[i] * e[i])).powi(2))
            .sum::<f64>()
            - 1.0
    };
    let (em, ym) = (e[n - 1], y[n - 1]);
    let mut lo = -em * em + em * ym; // F(lo) ≥ 0
    let norm = y.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut hi = e[0] * norm; // F(hi) ≤ 0
    if hi < lo {
        hi = lo;
    }
    for _ in 0..200 {
        let m = 0.5 * (lo + hi);
        if m <= lo || m >= hi || hi - lo <= 1e-16 * (em * em + lo.abs().max(hi.abs())) {
            break;
        }
        if f(m) > 0.0 {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi)
}
