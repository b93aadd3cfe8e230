//! Marching cubes, topologically consistent: the output is closed and 2-manifold for any
//! input.
//!
//! # References
//! - W. E. Lorensen, H. E. Cline, "Marching cubes: a high resolution 3D surface
//!   construction algorithm", SIGGRAPH 1987 — the cell-by-cell method.
//! - G. M. Nielson, B. Hamann, "The asymptotic decider: resolving the ambiguity in marching
//!   cubes", IEEE Visualization 1991 — how ambiguous faces are decided here.
//! - E. V. Chernyaev, "Marching cubes 33: construction of topologically correct
//!   isosurfaces", CERN CN/95-17, 1995 — reference for the interior ambiguity, which is
//!   *not* resolved here (future work).
//! - W. Schroeder, R. Maynard, B. Geveci, "Flying edges: a high-performance scalable
//!   isocontouring algorithm", IEEE LDAV 2015 — the pass structure (count, prefix sums,
//!   generate into preallocated output).
//!
//! # Contract
//! - Samples `>= iso` are inside (`NaN` is outside). Computed in index space: cell `(i, j,
//!   k)` spans samples `i..=i + 1` etc.; samples outside the volume count as outside
//!   (virtual padding of one sample on each side), so the surface is closed even where the
//!   object touches the border.
//! - One vertex per intersected lattice edge, shared by the four cells around it, placed
//!   by linear interpolation of the two samples (for a 0/1 mask at iso 0.5: the edge
//!   midpoint). An edge to a virtual padding sample gets its midpoint. Vertices are mapped
//!   to world with [`crate::volume::Grid::to_world`] in `f64`, then stored as `f32`; on a
//!   rectilinear k axis (slices at their measured positions) that map is linear within
//!   each cell, so a z-edge vertex is interpolated between the two slices' true positions.
//! - Triangles are counter-clockwise seen from outside (lower values) in world; the
//!   winding is flipped when the grid is left-handed.
//! - Output is deterministic and identical for any number of rayon threads.
//!
//! # Topology (where this departs from Lorensen & Cline)
//! Every cell face with two diagonally opposite inside corners (an *ambiguous* face) is
//! decided once from its four values with the asymptotic decider: with `a, c` the inside
//! and `b, d` the outside diagonal (values minus iso), the inside corners are *joined*
//! across the face iff `a c > b d` (i.e. the bilinear saddle value is strictly above iso);
//! a tie separates them. Both cells sharing the face read the same four samples in the same
//! order, so they agree. A cell's surface is then the set of closed loops obtained by
//! chaining the segments of its six faces, and each loop is triangulated as a disk with
//! diagonals whose endpoints do **not** lie on a common cube face (a minimum-length
//! triangulation among those); when no such triangulation exists the loop gets an extra
//! vertex at its mean and is fanned from it. The interior (cell-centre) ambiguity is left
//! at this face-consistent "separated loops" choice (no tunnels inside a cell); MC33 is
//! future work.
//!
//! Why this is closed and 2-manifold: each crossed lattice edge is an endpoint of exactly
//! one segment on each of its (up to) four incident faces, segments of a face are shared
//! with opposite orientation by its two cells, so every loop side has exactly two
//! triangles; a diagonal joins two edges that are not on a common face, hence belong to
//! this cell only, so it has exactly two triangles of the same loop; and around a vertex
//! the four cells' fans chain through the four faces into one cycle.
//!
//! The cases are a table keyed by (8-bit corner case, 6-bit face decisions) built once by
//! the loop-chaining algorithm ([`table_stats`] reports on it).
//!
//! # Implementation
//! Flying-edges style, parallel over z-slabs. The samples are classified once into a bit
//! volume (one bit per sample plus the virtual padding, 1/8 of a `u8` volume;
//! [`Sample::classify`] uses an exact integer threshold for `u8`/`u16`). x/y/z edge crossings
//! are XORs of bit rows, and only cells with a crossing are visited (64 cells per word test,
//! so empty and full regions cost nothing per cell). Pass 1 counts per row the crossed x-,
//! y-, z-edges and the triangles. Prefix sums over rows give each row's first vertex and
//! triangle. Pass 2 writes vertices and triangles into disjoint slices of the preallocated
//! output; an edge's vertex id is its row base plus a popcount rank in the row. Memory: the
//! bit volume, one counter per row, and the output.
#[path = "mc_tables.rs"]
pub(crate) mod mc_tables;

use crate::mesh::Mesh;
use crate::volume::Volume;
use glam::{DMat3, DVec3, Vec3};
use mc_tables::CENTRE_SLOT;
use rayon::prelude::*;

/// A sample type marching cubes can read.
pub trait Sample: Copy + Send + Sync {
    /// The sample as f32.
    fn to_f32(self) -> f32;

    /// Writes `1` to `out[n]` when `row[n].to_f32() >= iso` (inside), else `0`.
    /// Integer types override this with an exact integer threshold (vectorises well).
    fn classify(row: &[Self], iso: f32, out: &mut [u8]) {
        for (o, &x) in out.iter_mut().zip(row) {
            *o = (x.to_f32() >= iso) as u8;
        }
    }
}

/// `x >= iso` for integers `x` in `0..=max` as `x >= t`; `None`: nothing is inside.
fn int_threshold(iso: f32, max: u32) -> Option<u32> {
    if iso.is_nan() || iso > max as f32 {
        None
    } else {
        Some(iso.max(0.0).ceil() as u32)
    }
}

impl Sample for u8 {
    fn to_f32(self) -> f32 {
        self as f32
    }
    fn classify(row: &[Self], iso: f32, out: &mut [u8]) {
        match int_threshold(iso, u8::MAX as u32) {
            None => out.fill(0),
            Some(t) => {
                let t = t as u8;
                for (o, &x) in out.iter_mut().zip(row) {
                    *o = (x >= t) as u8;
                }
            }
        }
    }
}
impl Sample for u16 {
    fn to_f32(self) -> f32 {
        self as f32
    }
    fn classify(row: &[Self], iso: f32, out: &mut [u8]) {
        match int_threshold(iso, u16::MAX as u32) {
            None => out.fill(0),
            Some(t) => {
                let t = t as u16;
                for (o, &x) in out.iter_mut().zip(row) {
                    *o = (x >= t) as u8;
                }
            }
        }
    }
}
impl Sample for f32 {
    fn to_f32(self) -> f32 {
        self
    }
}

/// Options of [`marching_cubes`].
#[derive(Debug, Clone)]
pub struct McOptions {
    /// Isovalue; samples `>= iso` are inside. Default 0.5 (a binary mask).
    pub iso: f32,
}

impl Default for McOptions {
    fn default() -> Self {
        McOptions { iso: 0.5 }
    }
}

/// Facts about the generated case table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct McTableStats {
    /// Number of (corner case, face decision) entries: 256 × 64.
    pub entries: usize,
    /// Entries where some loop had no triangulation avoiding same-face diagonals and got
    /// a centre vertex.
    pub entries_with_centre: usize,
    /// Largest number of triangles in one cell.
    pub max_triangles: usize,
}

/// Statistics of the case table (builds it on first call).
pub fn table_stats() -> McTableStats {
    let t = mc_tables::table();
    McTableStats {
        entries: t.off.len() - 1,
        entries_with_centre: t.entries_with_centre,
        max_triangles: t.max_tris,
    }
}

/// One bit per sample (set = inside) with one virtual empty sample of padding on every
/// side: row `(j, k)` for `j in -1..=ny`, `k in -1..=nz`, bit `i + 1` for `i in -1..=nx`,
/// plus one spare zero word per row. Shared by both extractors; 1/8 of a `u8` volume.
pub(crate) struct BitVolume {
    /// Words per row.
    pub w: usize,
    ny: usize,
    bits: Vec<u64>,
}

impl BitVolume {
    /// Classifies `data` (Fortran order, `dims`) with `inside`, in parallel over slices.
    pub(crate) fn new<T: Copy + Sync>(
        data: &[T],
        dims: [usize; 3],
        classify: impl Fn(&[T], &mut [u8]) + Sync,
    ) -> Self {
        let [nx, ny, nz] = dims;
        let w = (nx + 2).div_ceil(64) + 1;
        let per_layer = (ny + 2) * w;
        let mut bits = vec![0u64; (nz + 2) * per_layer];
        bits.par_chunks_mut(per_layer)
            .enumerate()
            .for_each(|(kk, layer)| {
                if kk == 0 || kk > nz {
                    return;
                }
                let k = kk - 1;
                let mut cls = vec![0u8; nx.div_ceil(64) * 64];
                for j in 0..ny {
                    let s = nx * (j + ny * k);
                    let out = &mut layer[(j + 1) * w..(j + 2) * w];
                    classify(&data[s..s + nx], &mut cls[..nx]);
                    for (c, tmp) in cls.chunks_exact(64).enumerate() {
                        let mut word = 0u64;
                        for m in 0..8 {
                            let b = u64::from_le_bytes(tmp[8 * m..8 * m + 8].try_into().unwrap());
                            // Gathers the low bit of each byte into one byte (no carries: all
                            // partial products land on distinct bits).
                            word |= (b.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * m);
                        }
                        out[c] |= word << 1;
                        out[c + 1] |= word >> 63;
                    }
                }
            });
        BitVolume { w, ny, bits }
    }

    /// The bit row of samples `(·, j, k)`, `j in -1..=ny`, `k in -1..=nz`.
    #[inline]
    pub(crate) fn row(&self, j: isize, k: isize) -> &[u64] {
        let r = ((k + 1) as usize * (self.ny + 2) + (j + 1) as usize) * self.w;
        &self.bits[r..r + self.w]
    }

    /// The rows of layer `k` (`ny + 2` rows, `j = -1` first).
    #[inline]
    pub(crate) fn layer(&self, k: isize) -> &[u64] {
        let n = (self.ny + 2) * self.w;
        let r = (k + 1) as usize * n;
        &self.bits[r..r + n]
    }
}

/// The two bits `p, p + 1` of a bit row.
#[inline]
pub(crate) fn get2(row: &[u64], p: usize) -> usize {
    let q = p >> 6;
    let lo = row[q] as u128 | ((row[q + 1] as u128) << 64);
    ((lo >> (p & 63)) & 3) as usize
}

/// The x/y crossings of one z-layer. Rows are indexed `j + 1` for `j in -1..=ny`.
struct Layer<'b> {
    r: &'b [u64],
    xd: Vec<u64>,
    xp: Vec<u32>,
    yd: Vec<u64>,
    yp: Vec<u32>,
}

struct Ctx<'a, T> {
    data: &'a [T],
    bv: BitVolume,
    nx: usize,
    ny: usize,
    nz: usize,
    iso: f32,
    /// Words per bit row (one spare zero word at the end).
    w: usize,
    /// Flat offsets of the 8 cell corners.
    cofs: [isize; 8],
}

#[inline]
fn rank(row: &[u64], pre: &[u32], p: usize) -> u32 {
    let q = p >> 6;
    let m = (1u64 << (p & 63)) - 1;
    pre[q] + (row[q] & m).count_ones()
}

fn prefix(rows: &[u64], pre: &mut [u32], w: usize) {
    for (rw, pw) in rows.chunks(w).zip(pre.chunks_mut(w)) {
        let mut s = 0u32;
        for (x, p) in rw.iter().zip(pw.iter_mut()) {
            *p = s;
            s += x.count_ones();
        }
    }
}

impl<'a, T: Sample> Ctx<'a, T> {
    fn new_layer(&self) -> Layer<'_> {
        let n = (self.ny + 2) * self.w;
        Layer {
            r: self.bv.layer(-1),
            xd: vec![0; n],
            xp: vec![0; n],
            yd: vec![0; n],
            yp: vec![0; n],
        }
    }

    /// Derives the crossings of layer `k`.
    fn fill_layer<'s>(&'s self, k: isize, l: &mut Layer<'s>) {
        let w = self.w;
        l.r = self.bv.layer(k);
        let rows = self.ny + 2;
        for jj in 0..rows {
            let r = &l.r[jj * w..(jj + 1) * w];
            for q in 0..w {
                let nxt = if q + 1 < w { r[q + 1] } else { 0 };
                l.xd[jj * w + q] = r[q] ^ ((r[q] >> 1) | (nxt << 63));
                l.yd[jj * w + q] = if jj + 1 < rows {
                    r[q] ^ l.r[(jj + 1) * w + q]
                } else {
                    0
                };
            }
        }
        prefix(&l.xd, &mut l.xp, w);
        prefix(&l.yd, &mut l.yp, w);
    }

    fn fill_z(&self, a: &Layer, b: &Layer, zd: &mut [u64], zp: &mut [u32]) {
        for ((z, x), y) in zd.iter_mut().zip(a.r).zip(b.r) {
            *z = x ^ y;
        }
        prefix(zd, zp, self.w);
    }

    #[inline]
    fn val(&self, i: isize, j: isize, k: isize) -> Option<f32> {
        if i < 0 || j < 0 || k < 0 {
            return None;
        }
        let (i, j, k) = (i as usize, j as usize, k as usize);
        if i >= self.nx || j >= self.ny || k >= self.nz {
            return None;
        }
        Some(self.data[i + self.nx * (j + self.ny * k)].to_f32())
    }

    /// Index-space position of the vertex on the edge from `lo` along `axis`.
    fn edge_pos(&self, lo: [isize; 3], axis: usize) -> DVec3 {
        let mut hi = lo;
        hi[axis] += 1;
        let t = match (self.val(lo[0], lo[1], lo[2]), self.val(hi[0], hi[1], hi[2])) {
            (Some(a), Some(b)) => {
                let (a, b) = (a as f64, b as f64);
                let t = (self.iso as f64 - a) / (b - a);
                if t.is_finite() {
                    t.clamp(0.0, 1.0)
                } else {
                    0.5
                }
            }
            _ => 0.5,
        };
        let mut p = DVec3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64);
        p[axis] += t;
        p
    }

    /// Face decisions (bit set = joined) of the ambiguous faces `am` of the cell whose
    /// corner 0 has flat index `base` (all corners of an ambiguous face are real samples).
    #[inline(never)]
    fn decide(&self, base: isize, am: u8) -> usize {
        let mut fm = 0usize;
        let iso = self.iso as f64;
        for f in 0..6 {
            if (am >> f) & 1 == 0 {
                continue;
            }
            let cc = mc_tables::face_corners_canonical(f);
            let v = cc.map(|c| self.data[(base + self.cofs[c]) as usize].to_f32() as f64 - iso);
            // v[0] and v[2] are one diagonal, v[1] and v[3] the other.
            let (inn, out) = if self.data[(base + self.cofs[cc[0]]) as usize].to_f32() >= self.iso {
                (v[0] * v[2], v[1] * v[3])
            } else {
                (v[1] * v[3], v[0] * v[2])
            };
            if inn > out {
                fm |= 1 << f;
            }
        }
        fm
    }

    /// Calls `f(p, key)` for every cell with a crossing in cell row `(j, k)`; `p = i + 1`.
    #[inline]
    fn cells(
        &self,
        l0: &Layer,
        l1: &Layer,
        zd: &[u64],
        j: isize,
        k: isize,
        mut f: impl FnMut(usize, usize),
    ) {
        let w = self.w;
        let jj = (j + 1) as usize;
        let (a, b) = (jj * w, (jj + 1) * w);
        let tab = mc_tables::table();
        for q in 0..w - 1 {
            let m = l0.yd[a + q] | l1.yd[a + q] | zd[a + q] | zd[b + q];
            let m1 = l0.yd[a + q + 1] | l1.yd[a + q + 1] | zd[a + q + 1] | zd[b + q + 1];
            let mut act = l0.xd[a + q]
                | l0.xd[b + q]
                | l1.xd[a + q]
                | l1.xd[b + q]
                | m
                | (m >> 1)
                | (m1 << 63);
            while act != 0 {
                let p = q * 64 + act.trailing_zeros() as usize;
                act &= act - 1;
                let case = get2(&l0.r[a..b], p)
                    | get2(&l0.r[b..b + w], p) << 2
                    | get2(&l1.r[a..b], p) << 4
                    | get2(&l1.r[b..b + w], p) << 6;
                let am = tab.ambig[case];
                let fm = if am != 0 {
                    let base = (p as isize - 1) + self.nx as isize * (j + self.ny as isize * k);
                    self.decide(base, am)
                } else {
                    0
                };
                f(p, case * 64 + fm);
            }
        }
    }
}

/// Per-row counts: x, y, z edge vertices, centre vertices, triangles.
type RowCount = [u32; 5];

/// The iso-surface `{f = iso}`, closed and 2-manifold for any input.
pub fn marching_cubes<T: Sample>(vol: &Volume<T>, opts: &McOptions) -> Mesh {
    let [nx, ny, nz] = vol.dims();
    if nx == 0 || ny == 0 || nz == 0 {
        return Mesh::default();
    }
    let data = vol.as_fortran_slice();
    let sx = nx as isize;
    let sxy = (nx * ny) as isize;
    let mut cofs = [0isize; 8];
    for (c, o) in cofs.iter_mut().enumerate() {
        *o = (c & 1) as isize + sx * ((c >> 1) & 1) as isize + sxy * ((c >> 2) & 1) as isize;
    }
    let iso = opts.iso;
    let bv = BitVolume::new(data, [nx, ny, nz], |r: &[T], o: &mut [u8]| {
        T::classify(r, iso, o)
    });
    let ctx = Ctx {
        data,
        nx,
        ny,
        nz,
        iso,
        w: bv.w,
        bv,
        cofs,
    };
    let tab = mc_tables::table();
    let rows_per_layer = ny + 1;
    let layers = nz + 1; // cell layers k in -1..nz
    let threads = rayon::current_num_threads().max(1);
    let slab = (layers / (8 * threads)).clamp(2, 16);
    let nslabs = layers.div_ceil(slab);

    // Pass 1: counts per row.
    let mut counts: Vec<RowCount> = vec![[0; 5]; layers * rows_per_layer];
    counts
        .par_chunks_mut(slab * rows_per_layer)
        .enumerate()
        .for_each(|(s, out)| {
            let k0 = (s * slab) as isize - 1;
            let mut l0 = ctx.new_layer();
            let mut l1 = ctx.new_layer();
            let mut zd = vec![0u64; (ny + 2) * ctx.w];
            let mut zp = vec![0u32; (ny + 2) * ctx.w];
            ctx.fill_layer(k0, &mut l0);
            for (kk, out) in out.chunks_mut(rows_per_layer).enumerate() {
                let k = k0 + kk as isize;
                ctx.fill_layer(k + 1, &mut l1);
                ctx.fill_z(&l0, &l1, &mut zd, &mut zp);
                for (jj, c) in out.iter_mut().enumerate() {
                    let j = jj as isize - 1;
                    let rw = jj * ctx.w..(jj + 1) * ctx.w;
                    let pc = |v: &[u64]| v.iter().map(|x| x.count_ones()).sum::<u32>();
                    c[0] = pc(&l0.xd[rw.clone()]);
                    c[1] = pc(&l0.yd[rw.clone()]);
                    c[2] = pc(&zd[rw]);
                    let (mut nc, mut nt) = (0u32, 0u32);
                    ctx.cells(&l0, &l1, &zd, j, k, |_, key| {
                        nt += tab.off[key + 1] - tab.off[key];
                        nc += tab.coff[key + 1] - tab.coff[key];
                    });
                    c[3] = nc;
                    c[4] = nt;
                }
                std::mem::swap(&mut l0, &mut l1);
            }
        });

    // Prefix sums: first vertex and first triangle of each row.
    let (vbase, tbase) = super::row_bases(
        counts
            .iter()
            .map(|c| ((c[0] + c[1] + c[2] + c[3]) as u64, c[4] as u64)),
        "marching cubes",
    );
    let (nv, nt) = (*vbase.last().unwrap() as u64, *tbase.last().unwrap() as u64);
    if nt == 0 {
        return Mesh::default();
    }

    // Pass 2: generate into disjoint slices.
    let mut positions = vec![Vec3::ZERO; nv as usize];
    let mut triangles = vec![[0u32; 3]; nt as usize];
    let mut jobs = Vec::with_capacity(nslabs);
    {
        let (mut prest, mut trest) = (&mut positions[..], &mut triangles[..]);
        for s in 0..nslabs {
            let r0 = s * slab * rows_per_layer;
            let r1 = ((s + 1) * slab).min(layers) * rows_per_layer;
            let (p, pr) = prest.split_at_mut((vbase[r1] - vbase[r0]) as usize);
            let (t, tr) = trest.split_at_mut((tbase[r1] - tbase[r0]) as usize);
            prest = pr;
            trest = tr;
            jobs.push((s, p, t));
        }
    }
    let lin: DMat3 = vol.grid.linear();
    let origin = vol.grid.origin;
    let flip = vol.grid.is_left_handed();
    let grid = vol.grid;
    // Uniform: the affine map inlined; rectilinear k axis: the grid's piecewise map (within
    // a cell it is linear, so an edge vertex is still interpolated between the two true
    // sample positions).
    let world = |p: DVec3| -> Vec3 {
        if grid.is_uniform() {
            (origin + lin * p).as_vec3()
        } else {
            grid.to_world(p).as_vec3()
        }
    };
    jobs.into_par_iter().for_each(|(s, pos, tris)| {
        let k0 = (s * slab) as isize - 1;
        let k1 = (((s + 1) * slab).min(layers)) as isize - 1;
        let r0 = s * slab * rows_per_layer;
        let (v0, t0) = (vbase[r0], tbase[r0]);
        let mut l0 = ctx.new_layer();
        let mut l1 = ctx.new_layer();
        let w = ctx.w;
        let mut zd = vec![0u64; (ny + 2) * w];
        let mut zp = vec![0u32; (ny + 2) * w];
        ctx.fill_layer(k0, &mut l0);
        for k in k0..k1 {
            ctx.fill_layer(k + 1, &mut l1);
            ctx.fill_z(&l0, &l1, &mut zd, &mut zp);
            let lrow = |j: isize, k: isize| ((k + 1) as usize) * rows_per_layer + (j + 1) as usize;
            for j in -1..ny as isize {
                let r = lrow(j, k);
                let c = counts[r];
                let jj = (j + 1) as usize;
                let rw = jj * w..(jj + 1) * w;
                // Edge vertices of the row: x, then y, then z, in increasing i.
                let mut o = (vbase[r] - v0) as usize;
                for (axis, bits) in [
                    (0usize, &l0.xd[rw.clone()]),
                    (1, &l0.yd[rw.clone()]),
                    (2, &zd[rw.clone()]),
                ] {
                    for (q, &word) in bits.iter().enumerate() {
                        let mut m = word;
                        while m != 0 {
                            let p = q * 64 + m.trailing_zeros() as usize;
                            m &= m - 1;
                            pos[o] = world(ctx.edge_pos([p as isize - 1, j, k], axis));
                            o += 1;
                        }
                    }
                }
                let cbase = vbase[r] + c[0] + c[1] + c[2];
                let mut nc = 0u32;
                let mut to = (tbase[r] - t0) as usize;
                let slot_id = |p: usize, e: usize| -> u32 {
                    let (ou, ov) = (e & 1, (e >> 1) & 1);
                    match e / 4 {
                        0 => {
                            let l = if ov == 0 { &l0 } else { &l1 };
                            let rj = jj + ou;
                            vbase[lrow(j + ou as isize, k + ov as isize)]
                                + rank(&l.xd[rj * w..(rj + 1) * w], &l.xp[rj * w..(rj + 1) * w], p)
                        }
                        1 => {
                            let l = if ou == 0 { &l0 } else { &l1 };
                            let rr = lrow(j, k + ou as isize);
                            vbase[rr]
                                + counts[rr][0]
                                + rank(&l.yd[rw.clone()], &l.yp[rw.clone()], p + ov)
                        }
                        _ => {
                            let rj = jj + ov;
                            let rr = lrow(j + ov as isize, k);
                            vbase[rr]
                                + counts[rr][0]
                                + counts[rr][1]
                                + rank(&zd[rj * w..(rj + 1) * w], &zp[rj * w..(rj + 1) * w], p + ou)
                        }
                    }
                };
                ctx.cells(&l0, &l1, &zd, j, k, |p, key| {
                    let cs = tab.coff[key] as usize..tab.coff[key + 1] as usize;
                    let cfirst = nc;
                    for lp in &tab.centres[cs] {
                        let mut m = DVec3::ZERO;
                        for &e in lp {
                            let e = e as usize;
                            let (c0, _) = mc_tables::edge_corners(e);
                            let lo = [
                                p as isize - 1 + (c0 & 1) as isize,
                                j + ((c0 >> 1) & 1) as isize,
                                k + ((c0 >> 2) & 1) as isize,
                            ];
                            m += ctx.edge_pos(lo, e / 4);
                        }
                        pos[(cbase + nc - v0) as usize] = world(m / lp.len() as f64);
                        nc += 1;
                    }
                    for t in &tab.tris[tab.off[key] as usize..tab.off[key + 1] as usize] {
                        let id = |sl: u8| {
                            if sl >= CENTRE_SLOT {
                                cbase + cfirst + (sl - CENTRE_SLOT) as u32
                            } else {
                                slot_id(p, sl as usize)
                            }
                        };
                        let (a, b, cc) = (id(t[0]), id(t[1]), id(t[2]));
                        tris[to] = if flip { [a, cc, b] } else { [a, b, cc] };
                        to += 1;
                    }
                });
                debug_assert_eq!(nc, c[3]);
            }
            std::mem::swap(&mut l0, &mut l1);
        }
    });
    Mesh {
        positions,
        triangles,
        ..Default::default()
    }
}
