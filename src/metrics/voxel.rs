//! Voxel agreement: which voxel centres a closed surface puts inside, compared with the
//! mask it was extracted from.
//!
//! A surface extracted from a binary mask by marching cubes puts every voxel centre on the
//! side the mask says (its vertices lie strictly inside lattice edges, so no triangle
//! passes over a centre). Smoothing may move it across centres: a thin plate eroded by a
//! strong low-pass filter leaves its voxel centres outside. This module measures that,
//! exactly, and is what the voxel-consistency constraint of [`crate::smooth`] repairs
//! against (after R. T. Whitaker, "Reducing aliasing artifacts in iso-surfaces of binary
//! volumes", IEEE Volume Visualization 2000, whose constraint is that the smoothed
//! surface keeps every sample on its side).
//!
//! # Method
//!
//! Inside/outside of a centre is the parity of the surface's crossings along the
//! index-space row through it (the `i` axis at fixed `(j, k)`): every triangle is mapped
//! to index space, projected onto the `(j, k)` plane, and each integer row point it covers
//! gives one crossing at the interpolated `i`. Rows are shifted by a fixed tiny offset
//! (`ROW_SHIFT`, 10⁻⁵ voxel) so that a row does not run through the marching-cubes
//! vertices that sit exactly on it; an edge shared by two triangles is evaluated once, in
//! the order of its vertex ids, so a row point on it is counted for exactly one of them.
//! The result is exact for a closed surface whose triangles keep ≥ 10⁻⁵ voxel from every
//! centre (the constraint keeps a far larger margin).
//!
//! # Contract
//!
//! - `mesh` in world LPS mm, closed (parity is meaningless on an open surface), any
//!   orientation (parity does not use it). `grid` is the lattice of the mask.
//! - Boundary centres: the voxels with a 6-neighbour on the other side of the mask, both
//!   the inside ones and the outside ones; agreement is the share of them the surface
//!   classifies as the mask does. Voxels outside the grid count as outside.

use crate::mesh::Mesh;
use crate::volume::Grid;
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Offset of the classification rows from the lattice rows, voxels (along j and k).
const ROW_SHIFT: [f64; 2] = [1.0e-5, 1.7e-5];

/// World → continuous voxel index of a grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IndexMap {
    inv: DMat3,
    origin: DVec3,
}

impl IndexMap {
    /// The map of `grid`.
    pub fn new(grid: &Grid) -> Self {
        IndexMap {
            inv: grid.linear().inverse(),
            origin: grid.origin,
        }
    }

    /// Continuous index `(i, j, k)` of world point `p`.
    pub fn to_index(&self, p: DVec3) -> DVec3 {
        self.inv * (p - self.origin)
    }
}

/// Crossings of a closed surface with the classification rows, grouped by row.
pub struct RowCrossings {
    dims: [usize; 3],
    /// Row `r = j + ny·k`: `start[r]..start[r + 1]` indexes `at`.
    start: Vec<u32>,
    /// Sorted `i` of the crossings, per row.
    at: Vec<f32>,
}

impl RowCrossings {
    /// The crossings of `mesh` with every row of `grid` (see the module docs).
    pub fn new(mesh: &Mesh, grid: &Grid) -> Self {
        let map = IndexMap::new(grid);
        let u: Vec<DVec3> = mesh
            .positions
            .par_iter()
            .map(|p| map.to_index(p.as_dvec3()))
            .collect();
        Self::from_index_positions(&mesh.triangles, &u, grid.dims)
    }

    /// As [`RowCrossings::new`] with the vertices already in index space.
    pub fn from_index_positions(tris: &[[u32; 3]], u: &[DVec3], dims: [usize; 3]) -> Self {
        let [_, ny, nz] = dims;
        let hits: Vec<(u32, f32)> = tris
            .par_iter()
            .with_min_len(1024)
            .flat_map_iter(|t| triangle_crossings(t, u, ny, nz))
            .collect();
        let rows = ny * nz;
        let mut start = vec![0u32; rows + 1];
        for &(r, _) in &hits {
            start[r as usize + 1] += 1;
        }
        for r in 0..rows {
            start[r + 1] += start[r];
        }
        let mut fill = start.clone();
        let mut at = vec![0f32; hits.len()];
        for &(r, x) in &hits {
            at[fill[r as usize] as usize] = x;
            fill[r as usize] += 1;
        }
        // Sort each row's crossings (rows are short: a handful of crossings each).
        let mut rest: &mut [f32] = &mut at;
        let mut slices = Vec::with_capacity(rows);
        for r in 0..rows {
            let n = (start[r + 1] - start[r]) as usize;
            let (head, tail) = rest.split_at_mut(n);
            if n > 1 {
                slices.push(head);
            }
            rest = tail;
        }
        slices
            .par_iter_mut()
            .for_each(|s| s.sort_unstable_by(f32::total_cmp));
        RowCrossings { dims, start, at }
    }

    /// The voxel centres one of `self` and `other` (crossings of two surfaces on the same
    /// grid) puts inside and the other outside, sorted by `(k, j, i)`. Linear in the
    /// crossings and the differing centres: no voxel scan.
    pub fn differences(&self, other: &RowCrossings) -> Vec<[u32; 3]> {
        assert_eq!(self.dims, other.dims, "crossings of different grids");
        let [nx, ny, nz] = self.dims;
        (0..ny * nz)
            .into_par_iter()
            .with_min_len(256)
            .flat_map_iter(|r| {
                let a = &self.at[self.start[r] as usize..self.start[r + 1] as usize];
                let b = &other.at[other.start[r] as usize..other.start[r + 1] as usize];
                let mut out = Vec::new();
                if a.is_empty() && b.is_empty() {
                    return out.into_iter();
                }
                let (j, k) = ((r % ny) as u32, (r / ny) as u32);
                // Merge the two sorted lists; the parities differ on the intervals where
                // an odd number of the merged crossings lie before i.
                let (mut x, mut y) = (0usize, 0usize);
                let mut odd = false;
                let mut from = f64::NEG_INFINITY;
                while x < a.len() || y < b.len() {
                    let next = if y >= b.len() || (x < a.len() && a[x] <= b[y]) {
                        x += 1;
                        a[x - 1] as f64
                    } else {
                        y += 1;
                        b[y - 1] as f64
                    };
                    if odd {
                        // `inside` counts the crossings strictly before i, so this
                        // parity holds for the centres from < i ≤ next.
                        let lo = (from.floor() + 1.0).max(0.0);
                        let hi = next.floor().min(nx as f64 - 1.0);
                        let mut i = lo;
                        while i <= hi {
                            out.push([i as u32, j, k]);
                            i += 1.0;
                        }
                    }
                    odd = !odd;
                    from = next;
                }
                out.into_iter()
            })
            .collect()
    }

    /// Number of boundary centres of this classification in the index box `region`
    /// (inclusive): centres with a 6-neighbour on the other side (outside the grid counts
    /// as outside).
    pub fn boundary_count(&self, region: ([usize; 3], [usize; 3])) -> usize {
        let [nx, ny, nz] = self.dims;
        let (lo, hi) = region;
        let (i1, j1, k1) = (hi[0].min(nx - 1), hi[1].min(ny - 1), hi[2].min(nz - 1));
        let i0 = lo[0];
        let w = i1 + 1 - i0;
        // Parity of row (j, k) at centres i0−1 ..= i1+1 (false outside the grid).
        let parity = |j: i64, k: i64, out: &mut Vec<bool>| {
            out.clear();
            out.resize(w + 2, false);
            if j < 0 || k < 0 || j >= ny as i64 || k >= nz as i64 {
                return;
            }
            let r = j as usize + ny * k as usize;
            let row = &self.at[self.start[r] as usize..self.start[r + 1] as usize];
            let mut c = 0;
            for (x, slot) in out.iter_mut().enumerate() {
                let i = i0 as i64 - 1 + x as i64;
                if i < 0 || i >= nx as i64 {
                    continue;
                }
                while c < row.len() && (row[c] as f64) < i as f64 {
                    c += 1;
                }
                *slot = c % 2 == 1;
            }
        };
        (lo[2]..=k1)
            .into_par_iter()
            .map(|k| {
                let mut n = 0usize;
                let mut rows: [Vec<bool>; 5] = Default::default();
                for j in lo[1]..=j1 {
                    let (jj, kk) = (j as i64, k as i64);
                    let near = |dj: i64, dk: i64| -> bool {
                        let (a, b) = (jj + dj, kk + dk);
                        a >= 0 && b >= 0 && a < ny as i64 && b < nz as i64 && {
                            let r = a as usize + ny * b as usize;
                            self.start[r + 1] > self.start[r]
                        }
                    };
                    if !(near(0, 0) || near(-1, 0) || near(1, 0) || near(0, -1) || near(0, 1)) {
                        continue;
                    }
                    for (q, (dj, dk)) in [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]
                        .into_iter()
                        .enumerate()
                    {
                        parity(jj + dj, kk + dk, &mut rows[q]);
                    }
                    for x in 1..=w {
                        let me = rows[0][x];
                        if rows[0][x - 1] != me
                            || rows[0][x + 1] != me
                            || rows[1][x] != me
                            || rows[2][x] != me
                            || rows[3][x] != me
                            || rows[4][x] != me
                        {
                            n += 1;
                        }
                    }
                }
                n
            })
            .sum()
    }

    /// True when the surface puts voxel centre `(i, j, k)` inside (odd number of
    /// crossings before it on its row).
    pub fn inside(&self, i: usize, j: usize, k: usize) -> bool {
        let r = j + self.dims[1] * k;
        let row = &self.at[self.start[r] as usize..self.start[r + 1] as usize];
        let before = row.partition_point(|&x| (x as f64) < i as f64);
        before % 2 == 1
    }
}

/// Row crossings of one triangle: `(row, i)` for every shifted integer row point its
/// `(j, k)` projection covers.
fn triangle_crossings(
    t: &[u32; 3],
    u: &[DVec3],
    ny: usize,
    nz: usize,
) -> impl Iterator<Item = (u32, f32)> {
    let mut out: Vec<(u32, f32)> = Vec::new();
    for_each_crossing(t, t.map(|v| u[v as usize]), ny, nz, |j, k, x| {
        out.push(((j + ny * k) as u32, x as f32));
    });
    out.into_iter()
}

/// Calls `f(j, k, i)` for every shifted integer row point `(j, k)` (within `ny × nz`) the
/// `(j, k)` projection of triangle `t` (vertex ids, which decide the ties on shared edges)
/// at index-space positions `p` covers, with the crossing's interpolated `i`.
fn for_each_crossing(
    t: &[u32; 3],
    p: [DVec3; 3],
    ny: usize,
    nz: usize,
    mut f: impl FnMut(usize, usize, f64),
) {
    let lo_j = p.iter().map(|q| q.y).fold(f64::INFINITY, f64::min) - ROW_SHIFT[0];
    let hi_j = p.iter().map(|q| q.y).fold(f64::NEG_INFINITY, f64::max) - ROW_SHIFT[0];
    let lo_k = p.iter().map(|q| q.z).fold(f64::INFINITY, f64::min) - ROW_SHIFT[1];
    let hi_k = p.iter().map(|q| q.z).fold(f64::NEG_INFINITY, f64::max) - ROW_SHIFT[1];
    let j0 = lo_j.ceil().max(0.0);
    let j1 = hi_j.floor().min(ny as f64 - 1.0);
    let k0 = lo_k.ceil().max(0.0);
    let k1 = hi_k.floor().min(nz as f64 - 1.0);
    if !(j0 <= j1 && k0 <= k1 && lo_j.is_finite() && lo_k.is_finite()) {
        return;
    }
    // Edge functions with a canonical vertex order (smaller id first) so that the two
    // triangles sharing an edge compute the same value bit for bit.
    let edge = |a: usize, b: usize, q: (f64, f64)| -> (f64, bool) {
        let (x, y, flip) = if t[a] < t[b] {
            (p[a], p[b], false)
        } else {
            (p[b], p[a], true)
        };
        let o = (y.y - x.y) * (q.1 - x.z) - (y.z - x.z) * (q.0 - x.y);
        if flip {
            (-o, flip)
        } else {
            (o, flip)
        }
    };
    let area = (p[1].y - p[0].y) * (p[2].z - p[0].z) - (p[1].z - p[0].z) * (p[2].y - p[0].y);
    if area == 0.0 {
        return;
    }
    let s = area.signum();
    for k in k0 as usize..=k1 as usize {
        for j in j0 as usize..=j1 as usize {
            let q = (j as f64 + ROW_SHIFT[0], k as f64 + ROW_SHIFT[1]);
            let mut w = [0.0f64; 3];
            let mut inside = true;
            for (e, (a, b)) in [(1usize, 2usize), (2, 0), (0, 1)].into_iter().enumerate() {
                let (o, flip) = edge(a, b, q);
                let so = s * o;
                // On an edge: count the point for the triangle that traverses the edge
                // from its smaller id to its larger one, in the positive sense.
                let ok = so > 0.0 || (so == 0.0 && flip != (s > 0.0));
                if !ok {
                    inside = false;
                    break;
                }
                w[e] = so.abs();
            }
            if !inside {
                continue;
            }
            let sum = w[0] + w[1] + w[2];
            if sum <= 0.0 {
                continue;
            }
            f(j, k, (w[0] * p[0].x + w[1] * p[1].x + w[2] * p[2].x) / sum);
        }
    }
}

/// The lattice of a mask, for checking that an edit of a surface (a decimation's edge
/// collapse, a vertex move) leaves every voxel centre on its side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lattice {
    map: IndexMap,
    dims: [usize; 3],
}

impl Lattice {
    /// The lattice of `grid`.
    pub fn new(grid: &Grid) -> Self {
        Lattice {
            map: IndexMap::new(grid),
            dims: grid.dims,
        }
    }

    /// Continuous index of world point `p`.
    pub fn to_index(&self, p: DVec3) -> DVec3 {
        self.map.to_index(p)
    }

    /// Grid size.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// True when replacing the triangles `old` by `new` (vertex ids and world positions)
    /// puts some voxel centre of the lattice on the other side of the surface, as
    /// [`RowCrossings`] classifies it. `old` and `new` must have the same boundary (the
    /// same edges, by ids and positions: the faces around a collapsed edge before and
    /// after, the fan of a moved vertex): together they are a closed chain, and a centre
    /// changes side exactly when an odd number of the chain's crossings lie before it on
    /// its row. `scratch` is reused between calls.
    pub fn edit_moves_a_centre(
        &self,
        old: &[([u32; 3], [DVec3; 3])],
        new: &[([u32; 3], [DVec3; 3])],
        scratch: &mut Vec<(u32, f32)>,
    ) -> bool {
        let [nx, ny, nz] = self.dims;
        scratch.clear();
        for (t, p) in old.iter().chain(new) {
            let q = p.map(|x| self.map.to_index(x));
            for_each_crossing(t, q, ny, nz, |j, k, x| {
                scratch.push(((j + ny * k) as u32, x as f32));
            });
        }
        scratch.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        for row in scratch.chunk_by(|a, b| a.0 == b.0) {
            if row.len() % 2 == 1 {
                return true; // not a closed chain on this row: refuse, to be safe
            }
            for pair in row.chunks_exact(2) {
                // As `differences`: the centres from < i ≤ next.
                let (from, next) = (pair[0].1 as f64, pair[1].1 as f64);
                let lo = (from.floor() + 1.0).max(0.0);
                let hi = next.floor().min(nx as f64 - 1.0);
                if lo <= hi {
                    return true;
                }
            }
        }
        false
    }
}

/// How a surface classifies the voxel centres of its mask.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct VoxelAgreement {
    /// Boundary voxel centres (a 6-neighbour on the other side of the mask), inside ones
    /// and outside ones.
    pub boundary_centres: usize,
    /// Boundary centres the surface puts on the wrong side.
    pub boundary_wrong: usize,
    /// Share of the boundary centres on the side the mask puts them (1 when none).
    pub share: f64,
    /// Voxels of the mask.
    pub mask_voxels: usize,
    /// Centres inside the mask that the surface leaves outside (all, not only boundary).
    pub inside_lost: usize,
    /// Centres outside the mask that the surface puts inside (all).
    pub outside_gained: usize,
    /// Dice at the voxel centres, `2|M ∩ S| / (|M| + |S|)`.
    pub dice: f64,
    /// Sensitivity `|M ∩ S| / |M|`.
    pub sensitivity: f64,
    /// Precision `|M ∩ S| / |S|`.
    pub precision: f64,
}

impl VoxelAgreement {
    fn finish(mut self) -> Self {
        let b = self.boundary_centres;
        self.share = if b == 0 {
            1.0
        } else {
            1.0 - self.boundary_wrong as f64 / b as f64
        };
        let m = self.mask_voxels as f64;
        let kept = m - self.inside_lost as f64;
        let s = kept + self.outside_gained as f64;
        self.dice = if m + s > 0.0 {
            2.0 * kept / (m + s)
        } else {
            1.0
        };
        self.sensitivity = if m > 0.0 { kept / m } else { 1.0 };
        self.precision = if s > 0.0 { kept / s } else { 1.0 };
        self
    }
}

/// The index box (inclusive, clamped to the grid) holding `mesh` plus `pad` voxels.
pub fn index_bbox(mesh: &Mesh, grid: &Grid, pad: usize) -> Option<([usize; 3], [usize; 3])> {
    let map = IndexMap::new(grid);
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for p in &mesh.positions {
        let u = map.to_index(p.as_dvec3());
        lo = lo.min(u);
        hi = hi.max(u);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return None;
    }
    let d = grid.dims;
    let clamp = |x: f64, a: usize| -> usize { x.max(0.0).min(d[a] as f64 - 1.0) as usize };
    let lo = [0, 1, 2].map(|a| clamp(lo[a].floor() - pad as f64, a));
    let hi = [0, 1, 2].map(|a| clamp(hi[a].ceil() + pad as f64, a));
    Some((lo, hi))
}

/// Union of two inclusive index boxes.
pub fn box_union(
    a: ([usize; 3], [usize; 3]),
    b: ([usize; 3], [usize; 3]),
) -> ([usize; 3], [usize; 3]) {
    (
        [0, 1, 2].map(|x| a.0[x].min(b.0[x])),
        [0, 1, 2].map(|x| a.1[x].max(b.1[x])),
    )
}

/// Classifies every centre of the index box `region` (inclusive) by `rows` and compares
/// with the mask `inside` (flat Fortran index → inside; voxels outside the grid count as
/// outside). Mask voxels outside `region` are not seen: pass a region holding the mask's
/// voxels (or add them to `inside_lost` yourself). Returns the counts and the centres on
/// the wrong side (boundary or not), sorted by flat index.
pub fn classify_region(
    rows: &RowCrossings,
    inside: &(dyn Fn(usize) -> bool + Sync),
    region: ([usize; 3], [usize; 3]),
) -> (VoxelAgreement, Vec<[u32; 3]>) {
    let [nx, ny, nz] = rows.dims;
    let (lo, hi) = region;
    let flat = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    let at = |i: i64, j: i64, k: i64| -> bool {
        if i < 0 || j < 0 || k < 0 || i >= nx as i64 || j >= ny as i64 || k >= nz as i64 {
            false
        } else {
            inside(flat(i as usize, j as usize, k as usize))
        }
    };
    let per_slice: Vec<(VoxelAgreement, Vec<[u32; 3]>)> = (lo[2]..=hi[2].min(nz - 1))
        .into_par_iter()
        .map(|k| {
            let mut a = VoxelAgreement::default();
            let mut wrong = Vec::new();
            for j in lo[1]..=hi[1].min(ny - 1) {
                let r = j + ny * k;
                let row = &rows.at[rows.start[r] as usize..rows.start[r + 1] as usize];
                let mut c = row.partition_point(|&x| (x as f64) < lo[0] as f64);
                for i in lo[0]..=hi[0].min(nx - 1) {
                    while c < row.len() && (row[c] as f64) < i as f64 {
                        c += 1;
                    }
                    let surf = c % 2 == 1;
                    let me = inside(flat(i, j, k));
                    let (x, y, z) = (i as i64, j as i64, k as i64);
                    let boundary = at(x - 1, y, z) != me
                        || at(x + 1, y, z) != me
                        || at(x, y - 1, z) != me
                        || at(x, y + 1, z) != me
                        || at(x, y, z - 1) != me
                        || at(x, y, z + 1) != me;
                    a.mask_voxels += me as usize;
                    a.boundary_centres += boundary as usize;
                    if surf != me {
                        a.boundary_wrong += boundary as usize;
                        if me {
                            a.inside_lost += 1;
                        } else {
                            a.outside_gained += 1;
                        }
                        wrong.push([i as u32, j as u32, k as u32]);
                    }
                }
            }
            (a, wrong)
        })
        .collect();
    let mut total = VoxelAgreement::default();
    let mut wrong = Vec::new();
    for (a, w) in per_slice {
        total.boundary_centres += a.boundary_centres;
        total.boundary_wrong += a.boundary_wrong;
        total.mask_voxels += a.mask_voxels;
        total.inside_lost += a.inside_lost;
        total.outside_gained += a.outside_gained;
        wrong.extend(w);
    }
    (total.finish(), wrong)
}

/// Agreement of the closed surface `mesh` with the mask `inside` on `grid` over the
/// region `mask_box ∪ bbox(mesh)` (`mask_box`: an index box holding every mask voxel).
pub fn voxel_agreement(
    mesh: &Mesh,
    grid: &Grid,
    inside: &(dyn Fn(usize) -> bool + Sync),
    mask_box: ([usize; 3], [usize; 3]),
) -> VoxelAgreement {
    let rows = RowCrossings::new(mesh, grid);
    let region = match index_bbox(mesh, grid, 1) {
        Some(b) => box_union(b, mask_box),
        None => mask_box,
    };
    classify_region(&rows, inside, region).0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::marching_cubes::{marching_cubes, McOptions};
    use crate::volume::Volume;

    fn ball(n: usize, r: f64, spacing: [f64; 3]) -> Volume<u8> {
        let g = Grid::new([n, n, n], spacing, DVec3::ZERO);
        let c = (n as f64 - 1.0) * 0.5;
        let mut v = Volume::<u8>::zeros(g);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let d = DVec3::new(
                        (i as f64 - c) * spacing[0],
                        (j as f64 - c) * spacing[1],
                        (k as f64 - c) * spacing[2],
                    );
                    if d.length() <= r {
                        v.data[[i, j, k]] = 1;
                    }
                }
            }
        }
        v
    }

    fn agreement(mesh: &Mesh, m: &Volume<u8>) -> VoxelAgreement {
        let d = m.as_fortran_slice();
        let n = m.grid.dims;
        voxel_agreement(
            mesh,
            &m.grid,
            &|f| d[f] != 0,
            ([0, 0, 0], [n[0] - 1, n[1] - 1, n[2] - 1]),
        )
    }

    /// Marching cubes of a binary mask classifies every centre as the mask does
    /// (vertices at edge midpoints, rows through them shifted off).
    #[test]
    fn marching_cubes_agrees_everywhere() {
        for spacing in [[1.0, 1.0, 1.0], [0.8, 0.8, 2.5]] {
            let m = ball(28, 9.3, spacing);
            let mesh = marching_cubes(&m, &McOptions::default());
            let a = agreement(&mesh, &m);
            assert!(a.boundary_centres > 500, "{a:?}");
            assert_eq!((a.inside_lost, a.outside_gained), (0, 0), "{a:?}");
            assert_eq!(a.share, 1.0);
            assert_eq!(a.dice, 1.0);
        }
    }

    /// A surface shrunk about the centre by f puts centre x inside exactly when the
    /// unshrunk surface holds its pre-image c + (x − c)/f: the counts on the shrunk mesh
    /// equal those of the unshrunk mesh on the pre-image lattice (other vertices, other
    /// rows).
    #[test]
    fn a_shrunk_surface_loses_the_centres_the_shrink_passes() {
        let n = 30;
        let m = ball(n, 11.0, [1.0, 1.0, 1.0]);
        let mesh = marching_cubes(&m, &McOptions::default());
        let c = glam::Vec3::splat((n as f32 - 1.0) * 0.5);
        let f = 0.8f32;
        let mut shrunk = mesh.clone();
        for p in &mut shrunk.positions {
            *p = c + (*p - c) * f;
        }
        let a = agreement(&shrunk, &m);
        let cc = glam::DVec3::splat((n as f64 - 1.0) * 0.5);
        let s = 1.0 / f as f64;
        let g2 = Grid::new([n, n, n], [s, s, s], cc - cc * s);
        // Centre (i, j, k) of g2 is c + (x − c)/f: the pre-image of the original grid's
        // centre x under the shrink.
        let rows = RowCrossings::new(&mesh, &g2);
        let d = m.as_fortran_slice();
        let mut lost = 0;
        let mut gained = 0;
        for (x, &dx) in d.iter().enumerate().take(n * n * n) {
            let (i, j, k) = (x % n, (x / n) % n, x / (n * n));
            let surf = rows.inside(i, j, k);
            match (dx != 0, surf) {
                (true, false) => lost += 1,
                (false, true) => gained += 1,
                _ => {}
            }
        }
        assert!(lost > 200, "{a:?}");
        assert_eq!((a.inside_lost, a.outside_gained), (lost, gained), "{a:?}");
        assert_eq!(gained, 0);
        assert!(a.share < 0.9 && a.dice < 0.95, "{a:?}");
    }

    /// `Lattice::edit_moves_a_centre` on a vertex move (its fan before and after) says
    /// true exactly when reclassifying the whole mesh finds a centre on the other side:
    /// moves of a marching-cubes ball's vertices by 0.02 to 2 voxels in random
    /// directions, both answers seen many times.
    #[test]
    fn a_fan_edit_moves_a_centre_exactly_when_the_whole_mesh_says_so() {
        let spacing = [0.9, 1.1, 2.0];
        let m = ball(24, 9.0, spacing);
        let mesh = marching_cubes(&m, &McOptions::default());
        let lattice = Lattice::new(&m.grid);
        let before = RowCrossings::new(&mesh, &m.grid);
        let mut fans: Vec<Vec<usize>> = vec![Vec::new(); mesh.positions.len()];
        for (f, t) in mesh.triangles.iter().enumerate() {
            for &v in t {
                fans[v as usize].push(f);
            }
        }
        let tri = |mesh: &Mesh, f: usize| {
            let t = mesh.triangles[f];
            (t, t.map(|v| mesh.positions[v as usize].as_dvec3()))
        };
        let mut scratch = Vec::new();
        let (mut moved, mut kept) = (0, 0);
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut rand = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for n in 0..300 {
            let v = (n * 7919) % mesh.positions.len();
            let dir = DVec3::new(rand() - 0.5, rand() - 0.5, rand() - 0.5).normalize();
            let step = 0.02 + 2.0 * rand();
            let shift = dir * step * DVec3::from_array(spacing);
            let old: Vec<_> = fans[v].iter().map(|&f| tri(&mesh, f)).collect();
            let mut edited = mesh.clone();
            edited.positions[v] = (mesh.positions[v].as_dvec3() + shift).as_vec3();
            let new: Vec<_> = fans[v].iter().map(|&f| tri(&edited, f)).collect();
            let said = lattice.edit_moves_a_centre(&old, &new, &mut scratch);
            let truth = !before
                .differences(&RowCrossings::new(&edited, &m.grid))
                .is_empty();
            assert_eq!(said, truth, "vertex {v}, step {step:.3} voxels");
            if truth {
                moved += 1;
            } else {
                kept += 1;
            }
        }
        assert!(moved > 30 && kept > 30, "{moved} moved, {kept} kept");
    }
}
