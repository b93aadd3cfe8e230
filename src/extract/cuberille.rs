//! Cuberille: the exposed faces of the inside voxels, closed and 2-manifold.
//!
//! # References
//! - G. T. Herman, H. K. Liu, "Three-dimensional display of human organs from computed
//!   tomograms", Computer Graphics and Image Processing 9, 1979 — the cuberille model:
//!   the boundary of the union of voxel cubes, one square per exposed voxel face.
//!
//! # Contract
//! - Voxels with `mask != 0` are inside; voxels outside the volume count as outside, so the
//!   surface is closed even where the object touches the border. Empty input gives an
//!   empty mesh.
//! - Computed in index space (voxel `(i, j, k)` is the cube `[i - ½, i + ½] × …`), mapped to
//!   world with [`crate::volume::Grid::to_world`] in `f64`, stored `f32`. Triangles are
//!   counter-clockwise seen from outside in world (flipped for left-handed grids).
//! - One quad (two triangles) per exposed face; vertices are shared between faces, one per
//!   lattice corner and per *fan* there (see below). The surface is geometrically the
//!   boundary of the union of the inside cubes, so the enclosed volume equals
//!   `voxel count × voxel volume` (up to the `f32` rounding of the stored positions).
//! - Output is deterministic and identical for any number of rayon threads.
//!
//! # Topology (where this departs from the paper)
//! Where voxels touch only along an edge or at a corner, the union of cubes is not a
//! 2-manifold. Here the inside is treated as 6-connected: at a lattice edge with four
//! exposed faces (two diagonally opposite inside voxels) the faces are paired per inside
//! voxel. At each lattice corner the exposed faces then form cycles (each face has two
//! edges at the corner, each paired with exactly one other face); the corner vertex is
//! duplicated per cycle, so every vertex has one fan. A pairing that depends only on the
//! four voxels around an edge cannot always keep the two pairs apart at the edge's ends
//! (e.g. two diagonal *cavities* sharing an edge inside a solid merge both pairs into one
//! fan at both ends). In that case only, the edge is split at its midpoint with one vertex
//! per pair, and the faces along it are fanned from a face-centre vertex. All extra
//! vertices lie on the cube faces, so the geometry (and the volume) is unchanged.
//!
//! Consequences: voxels sharing only an edge or a corner give separate closed surfaces.
//! Cavities sharing an edge are joined through it (the outside is 18-connected there).
//! Cavities sharing only a corner are separate.
//!
//! Implementation: the mask is classified once into a bit volume shared with marching cubes;
//! only corners whose 2×2×2 configuration is neither empty nor full are visited. There are
//! two passes over corner rows, parallel over z-slabs: count vertices and triangles per row,
//! take prefix sums, then generate into disjoint slices of the output.
use super::marching_cubes::{get2, BitVolume};
use crate::mesh::Mesh;
use crate::union_find::UnionFind;
use crate::volume::Volume;
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use std::sync::OnceLock;

#[derive(Default)]
struct LayerIds {
    start: Vec<u32>,
    items: Vec<(u32, u32)>,
}

/// Options of [`cuberille`].
#[derive(Debug, Clone, Default)]
pub struct CuberilleOptions {}

const NONE: u8 = u8::MAX;

/// Per 2×2×2 configuration around a lattice corner (bit `o = ox + 2 oy + 4 oz` set when
/// the voxel at offset `o - 1` is inside).
struct CTab {
    /// Number of fans (vertex copies) at the corner.
    nfans: [u8; 256],
    /// Fan of each local face (`4 a + ubit + 2 vbit`), `NONE` when not exposed.
    fan: [[u8; 12]; 256],
    /// Bit `2 b + d`: the half-edge along axis `b` (direction `d`) has four exposed faces
    /// and both pairs fall in the same fan.
    merged: [u8; 256],
}

fn uv(a: usize) -> (usize, usize) {
    ((a + 1) % 3, (a + 2) % 3)
}

fn build() -> CTab {
    let mut t = CTab {
        nfans: [0; 256],
        fan: [[NONE; 12]; 256],
        merged: [0; 256],
    };
    for g in 0..256usize {
        let ins = |o: usize| (g >> o) & 1 == 1;
        let face_oct = |lf: usize| {
            let a = lf / 4;
            let (u, v) = uv(a);
            let o0 = ((lf & 1) << u) | (((lf >> 1) & 1) << v);
            (o0, o0 | (1 << a))
        };
        let exposed = |lf: usize| {
            let (o0, o1) = face_oct(lf);
            ins(o0) != ins(o1)
        };
        let mut faces = UnionFind::new(12);
        let mut quads: Vec<(usize, [usize; 4])> = Vec::new();
        for b in 0..3 {
            for d in 0..2 {
                let mut around = Vec::new();
                for a in (0..3).filter(|&a| a != b) {
                    let (u, _) = uv(a);
                    for free in 0..2 {
                        let lf = if u == b {
                            4 * a + d + 2 * free
                        } else {
                            4 * a + free + 2 * d
                        };
                        if exposed(lf) {
                            around.push(lf);
                        }
                    }
                }
                let mut pairs = Vec::new();
                match around.len() {
                    0 => {}
                    2 => pairs.push((around[0], around[1])),
                    4 => {
                        let inside_oct = |lf: usize| {
                            let (o0, o1) = face_oct(lf);
                            if ins(o0) {
                                o0
                            } else {
                                o1
                            }
                        };
                        for x in 0..4 {
                            for y in x + 1..4 {
                                if inside_oct(around[x]) == inside_oct(around[y]) {
                                    pairs.push((around[x], around[y]));
                                }
                            }
                        }
                        assert_eq!(pairs.len(), 2);
                        quads.push((2 * b + d, [pairs[0].0, pairs[0].1, pairs[1].0, pairs[1].1]));
                    }
                    n => unreachable!("{n} exposed faces around an edge"),
                }
                for (x, y) in pairs {
                    faces.union(x, y);
                }
            }
        }
        let mut roots: Vec<usize> = Vec::new();
        for lf in 0..12 {
            if exposed(lf) {
                let r = faces.find(lf);
                let id = match roots.iter().position(|&x| x == r) {
                    Some(p) => p,
                    None => {
                        roots.push(r);
                        roots.len() - 1
                    }
                };
                t.fan[g][lf] = id as u8;
            }
        }
        t.nfans[g] = roots.len() as u8;
        for (h, q) in quads {
            if faces.find(q[0]) == faces.find(q[2]) {
                t.merged[g] |= 1 << h;
            }
        }
    }
    t
}

fn table() -> &'static CTab {
    static T: OnceLock<CTab> = OnceLock::new();
    T.get_or_init(build)
}

/// Number of 2×2×2 corner configurations whose exposed faces need more than one vertex
/// copy, and those where some edge's two face pairs fall into one fan (documentation aid).
pub fn corner_table_stats() -> (usize, usize) {
    let t = table();
    (
        t.nfans.iter().filter(|&&n| n > 1).count(),
        t.merged.iter().filter(|&&m| m != 0).count(),
    )
}

struct Ctx<'a> {
    data: &'a [u8],
    bv: BitVolume,
    n: [isize; 3],
    tab: &'static CTab,
}

type C3 = [isize; 3];

fn add(c: C3, a: usize) -> C3 {
    let mut c = c;
    c[a] += 1;
    c
}

impl Ctx<'_> {
    #[inline]
    fn inside(&self, i: isize, j: isize, k: isize) -> bool {
        let [nx, ny, nz] = self.n;
        i >= 0
            && j >= 0
            && k >= 0
            && i < nx
            && j < ny
            && k < nz
            && self.data[(i + nx * (j + ny * k)) as usize] != 0
    }

    /// The 2×2×2 configuration around lattice corner `c` (`0 <= c <= n`).
    #[inline]
    fn cfg(&self, c: C3) -> usize {
        let (i, j, k) = (c[0] as usize, c[1], c[2]);
        get2(self.bv.row(j - 1, k - 1), i)
            | get2(self.bv.row(j, k - 1), i) << 2
            | get2(self.bv.row(j - 1, k), i) << 4
            | get2(self.bv.row(j, k), i) << 6
    }

    /// Calls `f(i)` for the corners of corner row `(j, k)` whose configuration is neither
    /// empty nor full, in increasing `i`.
    #[inline]
    fn active(&self, j: isize, k: isize, mut f: impl FnMut(usize)) {
        let rows = [
            self.bv.row(j - 1, k - 1),
            self.bv.row(j, k - 1),
            self.bv.row(j - 1, k),
            self.bv.row(j, k),
        ];
        for q in 0..self.bv.w - 1 {
            let (mut any, mut all) = (0u64, !0u64);
            for r in rows {
                let sh = (r[q] >> 1) | (r[q + 1] << 63);
                any |= r[q] | sh;
                all &= r[q] & sh;
            }
            let mut act = any & !all;
            while act != 0 {
                f(q * 64 + act.trailing_zeros() as usize);
                act &= act - 1;
            }
        }
    }

    /// True when the lattice edge from corner `c` along `+b` is split at its midpoint.
    #[inline]
    fn split(&self, c: C3, gc: usize, b: usize) -> bool {
        (self.tab.merged[gc] >> (2 * b + 1)) & 1 == 1
            && (self.tab.merged[self.cfg(add(c, b))] >> (2 * b)) & 1 == 1
    }

    /// Split flags of the four edges of the face owned by `c` in plane `a`, in the order
    /// `(c, u)`, `(c + u, v)`, `(c + v, u)`, `(c, v)`.
    fn face_splits(&self, c: C3, gc: usize, a: usize) -> [bool; 4] {
        let (u, v) = uv(a);
        let mut s = [false; 4];
        // Fast path: an edge can only be split where the configuration at its start has a
        // merged half-edge.
        let cu = add(c, u);
        let cv = add(c, v);
        s[0] = self.split(c, gc, u);
        s[3] = self.split(c, gc, v);
        let gu = self.cfg(cu);
        if self.tab.merged[gu] != 0 {
            s[1] = self.split(cu, gu, v);
        }
        let gv = self.cfg(cv);
        if self.tab.merged[gv] != 0 {
            s[2] = self.split(cv, gv, u);
        }
        s
    }

    /// (vertices, triangles) owned by corner `c`.
    fn counts(&self, c: C3) -> (u32, u32) {
        let g = self.cfg(c);
        if g == 0 || g == 255 {
            return (0, 0);
        }
        let mut nv = self.tab.nfans[g] as u32;
        let mut nt = 0;
        if self.tab.merged[g] != 0 {
            for b in 0..3 {
                nv += 2 * self.split(c, g, b) as u32;
            }
        }
        for a in 0..3 {
            if self.tab.fan[g][4 * a + 3] != NONE {
                let k = self.face_splits(c, g, a).iter().filter(|&&x| x).count() as u32;
                if k == 0 {
                    nt += 2;
                } else {
                    nv += 1;
                    nt += 4 + k;
                }
            }
        }
        (nv, nt)
    }
}

/// The exposed faces of the voxels where `mask != 0`, closed and 2-manifold.
pub fn cuberille(mask: &Volume<u8>, opts: &CuberilleOptions) -> Mesh {
    let _ = opts;
    let [nx, ny, nz] = mask.dims();
    if nx == 0 || ny == 0 || nz == 0 {
        return Mesh::default();
    }
    let data = mask.as_fortran_slice();
    let ctx = Ctx {
        data,
        bv: BitVolume::new(data, [nx, ny, nz], |r: &[u8], o: &mut [u8]| {
            for (o, &x) in o.iter_mut().zip(r) {
                *o = (x != 0) as u8;
            }
        }),
        n: [nx as isize, ny as isize, nz as isize],
        tab: table(),
    };
    let (cy, cz) = (ny + 1, nz + 1); // corners along j and k
    let threads = rayon::current_num_threads().max(1);
    let slab = (cz / (8 * threads)).clamp(2, 16);

    // Pass 1: per corner row (j, k): vertices and triangles.
    let mut counts = vec![[0u32; 2]; cy * cz];
    counts.par_chunks_mut(cy).enumerate().for_each(|(k, rows)| {
        for (j, r) in rows.iter_mut().enumerate() {
            ctx.active(j as isize, k as isize, |i| {
                let (v, t) = ctx.counts([i as isize, j as isize, k as isize]);
                r[0] += v;
                r[1] += t;
            });
        }
    });
    let (vbase, tbase) = super::row_bases(
        counts.iter().map(|c| (c[0] as u64, c[1] as u64)),
        "cuberille",
    );
    let (nv, nt) = (*vbase.last().unwrap() as u64, *tbase.last().unwrap() as u64);
    if nt == 0 {
        return Mesh::default();
    }

    let mut positions = vec![Vec3::ZERO; nv as usize];
    let mut triangles = vec![[0u32; 3]; nt as usize];
    let nslabs = cz.div_ceil(slab);
    let mut jobs = Vec::with_capacity(nslabs);
    {
        let (mut prest, mut trest) = (&mut positions[..], &mut triangles[..]);
        for s in 0..nslabs {
            let r0 = s * slab * cy;
            let r1 = ((s + 1) * slab).min(cz) * cy;
            let (p, pr) = prest.split_at_mut((vbase[r1] - vbase[r0]) as usize);
            let (t, tr) = trest.split_at_mut((tbase[r1] - tbase[r0]) as usize);
            prest = pr;
            trest = tr;
            jobs.push((s, p, t));
        }
    }
    let grid = mask.grid;
    let flip = grid.is_left_handed();
    let world = |c: C3, half: [f64; 3]| -> Vec3 {
        let p = DVec3::new(
            c[0] as f64 - 0.5 + half[0],
            c[1] as f64 - 0.5 + half[1],
            c[2] as f64 - 0.5 + half[2],
        );
        grid.to_world(p).as_vec3()
    };
    // First vertex id of the active corners of layer k: per row, sorted (i, id).
    let layer_ids = |k: usize, out: &mut LayerIds| {
        out.start.clear();
        out.items.clear();
        for j in 0..cy {
            out.start.push(out.items.len() as u32);
            if k < cz {
                let mut id = vbase[k * cy + j];
                ctx.active(j as isize, k as isize, |i| {
                    out.items.push((i as u32, id));
                    id += ctx.counts([i as isize, j as isize, k as isize]).0;
                });
            }
        }
        out.start.push(out.items.len() as u32);
    };
    jobs.into_par_iter().for_each(|(s, pos, tris)| {
        let k0 = s * slab;
        let k1 = ((s + 1) * slab).min(cz);
        let (v0, t0) = (vbase[k0 * cy], tbase[k0 * cy]);
        let mut ids0 = LayerIds::default();
        let mut ids1 = LayerIds::default();
        layer_ids(k0, &mut ids0);
        let mut to = 0usize;
        for k in k0..k1 {
            layer_ids(k + 1, &mut ids1);
            let vid = |c: C3| -> u32 {
                let l = if c[2] as usize == k { &ids0 } else { &ids1 };
                let j = c[1] as usize;
                let row = &l.items[l.start[j] as usize..l.start[j + 1] as usize];
                let at = row.binary_search_by_key(&(c[0] as u32), |x| x.0);
                row[at.expect("corner with faces is active")].1
            };
            for j in 0..cy {
                ctx.active(j as isize, k as isize, |i| {
                    let c = [i as isize, j as isize, k as isize];
                    let g = ctx.cfg(c);
                    let base = vid(c);
                    let mut o = (base - v0) as usize;
                    for _ in 0..ctx.tab.nfans[g] {
                        pos[o] = world(c, [0.0; 3]);
                        o += 1;
                    }
                    if ctx.tab.merged[g] != 0 {
                        for b in 0..3 {
                            if ctx.split(c, g, b) {
                                let mut h = [0.0; 3];
                                h[b] = 0.5;
                                pos[o] = world(c, h);
                                pos[o + 1] = world(c, h);
                                o += 2;
                            }
                        }
                    }
                    let mid_id = |m: C3, b: usize, sheet: usize| -> u32 {
                        let gm = ctx.cfg(m);
                        let mut id = vid(m) + ctx.tab.nfans[gm] as u32;
                        for bb in 0..b {
                            id += 2 * ctx.split(m, gm, bb) as u32;
                        }
                        id + sheet as u32
                    };
                    for a in 0..3 {
                        if ctx.tab.fan[g][4 * a + 3] == NONE {
                            continue;
                        }
                        let (u, v) = uv(a);
                        let fs = ctx.face_splits(c, g, a);
                        let q = [c, add(c, u), add(add(c, u), v), add(c, v)];
                        // Inside voxel of the face: low side (c - e_a) or high side (c).
                        let mut lo = c;
                        lo[a] -= 1;
                        let lo_in = ctx.inside(lo[0], lo[1], lo[2]);
                        let ivox = if lo_in { lo } else { c };
                        let corner = |qq: C3| -> u32 {
                            let ub = (qq[u] == c[u]) as usize;
                            let vb = (qq[v] == c[v]) as usize;
                            vid(qq) + ctx.tab.fan[ctx.cfg(qq)][4 * a + ub + 2 * vb] as u32
                        };
                        let mid = |m: C3, b: usize| -> u32 {
                            let ub = (b + 1) % 3;
                            mid_id(m, b, (ivox[ub] - (m[ub] - 1)) as usize)
                        };
                        let mut poly: Vec<u32> = Vec::with_capacity(8);
                        poly.push(corner(q[0]));
                        if fs[0] {
                            poly.push(mid(q[0], u));
                        }
                        poly.push(corner(q[1]));
                        if fs[1] {
                            poly.push(mid(q[1], v));
                        }
                        poly.push(corner(q[2]));
                        if fs[2] {
                            poly.push(mid(q[3], u));
                        }
                        poly.push(corner(q[3]));
                        if fs[3] {
                            poly.push(mid(q[0], v));
                        }
                        if !lo_in {
                            poly.reverse();
                        }
                        let mut emit = |t: [u32; 3]| {
                            tris[to] = if flip { [t[0], t[2], t[1]] } else { t };
                            to += 1;
                        };
                        if poly.len() == 4 {
                            emit([poly[0], poly[1], poly[2]]);
                            emit([poly[0], poly[2], poly[3]]);
                        } else {
                            let mut h = [0.0; 3];
                            h[u] = 0.5;
                            h[v] = 0.5;
                            pos[o] = world(c, h);
                            let ctr = v0 + o as u32;
                            o += 1;
                            for m in 0..poly.len() {
                                emit([ctr, poly[m], poly[(m + 1) % poly.len()]]);
                            }
                        }
                    }
                });
            }
            std::mem::swap(&mut ids0, &mut ids1);
        }
        debug_assert_eq!(to as u32, tbase[k1 * cy] - t0);
    });
    Mesh {
        positions,
        triangles,
        ..Default::default()
    }
}
