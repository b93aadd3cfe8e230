//! Topology-preserving 3D thinning of a binary mask to a curve skeleton, and spur
//! pruning by length relative to the local radius.
//!
//! Method: T.-C. Lee, R. L. Kashyap and C.-N. Chu, "Building Skeleton Models via 3-D
//! Medial Surface/Axis Thinning Algorithms", CVGIP: Graphical Models and Image
//! Processing 56(6), pp. 462–478, 1994 (the curve-skeleton variant, as used by
//! scikit-image's `skeletonize` in 3D and ITK's binary thinning).
//!
//! Each iteration runs six directional sub-iterations (−i, +i, −j, +j, −k, +k). In a
//! sub-iteration the candidates are the object voxels whose face neighbour in that
//! direction is background, that are not curve end points (exactly one object voxel
//! among the 26 neighbours) and that are *simple*: deleting them keeps (a) the Euler
//! characteristic of the object (26-connected object, 6-connected background), tested
//! locally by summing the change over the eight 2×2×2 octants of the neighbourhood, and
//! (b) the object voxels of the 3×3×3 neighbourhood one 26-connected set. The candidates
//! are then deleted one by one, each re-tested against the current state, so parallel
//! deletions cannot break topology. Thinning stops when a full iteration deletes nothing.
//!
//! The octant table is derived here, not copied: the Euler characteristic of the closed
//! voxel cube complex is a sum over lattice vertices of a local value of the eight voxels
//! around the vertex (each cell counted with weight 1/(number of its vertices)); see
//! [`octant_euler8`].
//!
//! Contract:
//! - Input: `Volume<u8>`, non-zero = object; voxels outside the grid count as
//!   background. Output: same grid, values 0/1, a subset of the input.
//! - Topology preserved: the number of 26-connected object components, of 6-connected
//!   background cavities and of tunnels (from the Euler characteristic) are unchanged.
//! - Thinning is topological, in index space; spacing matters only where lengths are
//!   measured (pruning, in mm).
//! - Deterministic (single-threaded, fixed scan order).

use crate::volume::Volume;
use std::sync::OnceLock;

/// Options of [`prune_spurs`].
#[derive(Debug, Clone, PartialEq)]
pub struct PruneOptions {
    /// A terminal branch (end point to junction) is removed when its length in mm is
    /// below `length_factor` × the distance-transform radius at its junction voxel.
    pub length_factor: f64,
    /// Maximum pruning rounds (each round may expose new spurs).
    pub max_rounds: usize,
}

impl Default for PruneOptions {
    fn default() -> Self {
        PruneOptions {
            length_factor: 1.5,
            max_rounds: 8,
        }
    }
}

/// What [`prune_spurs`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PruneStats {
    /// Terminal branches removed.
    pub spurs_removed: usize,
    /// Skeleton voxels removed.
    pub voxels_removed: usize,
}

/// Index of an offset `(dx, dy, dz) ∈ {−1, 0, 1}³` in a 27-neighbourhood (centre = 13).
#[inline]
pub const fn nb(dx: i32, dy: i32, dz: i32) -> usize {
    ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1)) as usize
}

/// Eight times the local Euler characteristic at a lattice vertex whose eight incident
/// voxels are the bits of `config` (bit `a + 2b + 4c` = the voxel on side (a, b, c)):
/// `8·[vertex] − 4·#edges + 2·#faces − #cubes`, counting each cell incident to the vertex
/// when at least one voxel containing it is set. Summed over all lattice vertices this is
/// 8 × the Euler characteristic of the union of closed voxel cubes (26-connected object).
pub fn octant_euler8(config: u8) -> i32 {
    if config == 0 {
        return 0;
    }
    let set = |a: usize, b: usize, c: usize| config & (1 << (a + 2 * b + 4 * c)) != 0;
    let mut edges = 0;
    let mut faces = 0;
    // Edge along axis x on side a: shared by the four voxels with that a.
    for s in 0..2 {
        let mut ex = false;
        let mut ey = false;
        let mut ez = false;
        for u in 0..2 {
            for w in 0..2 {
                ex |= set(s, u, w);
                ey |= set(u, s, w);
                ez |= set(u, w, s);
            }
        }
        edges += ex as i32 + ey as i32 + ez as i32;
    }
    // Face in the plane normal to x at quadrant (b, c): shared by the two voxels (0|1, b, c).
    for u in 0..2 {
        for w in 0..2 {
            faces += (set(0, u, w) || set(1, u, w)) as i32;
            faces += (set(u, 0, w) || set(u, 1, w)) as i32;
            faces += (set(u, w, 0) || set(u, w, 1)) as i32;
        }
    }
    8 - 4 * edges + 2 * faces - config.count_ones() as i32
}

/// Change of 8·χ in an octant when its centre voxel (bit 0) is deleted, for the 128
/// configurations of the other seven voxels (index = config >> 1).
fn euler_delta_table() -> &'static [i32; 128] {
    static T: OnceLock<[i32; 128]> = OnceLock::new();
    T.get_or_init(|| {
        let mut t = [0; 128];
        for (rest, v) in t.iter_mut().enumerate() {
            let with = ((rest as u8) << 1) | 1;
            *v = octant_euler8(with) - octant_euler8(with & !1);
        }
        t
    })
}

/// For each of the 26 neighbour slots, the neighbour slots 26-adjacent to it.
fn adjacency26() -> &'static Vec<Vec<usize>> {
    static A: OnceLock<Vec<Vec<usize>>> = OnceLock::new();
    A.get_or_init(|| {
        let off = |n: usize| (n as i32 % 3 - 1, (n as i32 / 3) % 3 - 1, n as i32 / 9 - 1);
        (0..27)
            .map(|a| {
                if a == 13 {
                    return Vec::new();
                }
                let (ax, ay, az) = off(a);
                (0..27)
                    .filter(|&b| {
                        let (bx, by, bz) = off(b);
                        b != 13
                            && b != a
                            && (ax - bx).abs() <= 1
                            && (ay - by).abs() <= 1
                            && (az - bz).abs() <= 1
                    })
                    .collect()
            })
            .collect()
    })
}

/// Deleting the centre of the 3×3×3 neighbourhood `n` (bit per slot, centre set) keeps
/// the Euler characteristic.
fn euler_invariant(n: u32) -> bool {
    let t = euler_delta_table();
    let mut sum = 0;
    for sz in [-1, 1] {
        for sy in [-1, 1] {
            for sx in [-1, 1] {
                let mut rest = 0usize;
                for bit in 1..8i32 {
                    let (a, b, c) = (bit & 1, (bit >> 1) & 1, bit >> 2);
                    let slot = nb(a * sx, b * sy, c * sz);
                    if n & (1 << slot) != 0 {
                        rest |= 1 << (bit - 1);
                    }
                }
                sum += t[rest];
            }
        }
    }
    sum == 0
}

/// The object voxels among the 26 neighbours form exactly one 26-connected set.
fn one_object_component(n: u32) -> bool {
    let others = n & !(1 << 13);
    if others == 0 {
        return false;
    }
    let adj = adjacency26();
    let start = others.trailing_zeros() as usize;
    let mut seen = 1u32 << start;
    let mut stack = [0usize; 27];
    let mut top = 1;
    stack[0] = start;
    while top > 0 {
        top -= 1;
        let s = stack[top];
        for &t in &adj[s] {
            let b = 1u32 << t;
            if others & b != 0 && seen & b == 0 {
                seen |= b;
                stack[top] = t;
                top += 1;
            }
        }
    }
    seen == others
}

/// `true` when deleting the centre of neighbourhood `n` preserves topology (Lee et al.).
pub fn is_simple(n: u32) -> bool {
    euler_invariant(n) && one_object_component(n)
}

/// A padded 0/1 copy of a mask (one background voxel on every side) with strides.
pub(crate) struct Padded {
    pub(crate) v: Vec<u8>,
    pub(crate) dims: [usize; 3],
    pub(crate) sy: usize,
    pub(crate) sz: usize,
    pub(crate) offsets: [isize; 27],
}

impl Padded {
    pub(crate) fn new(mask: &Volume<u8>) -> Self {
        let [nx, ny, nz] = mask.dims();
        let (px, py, pz) = (nx + 2, ny + 2, nz + 2);
        let mut v = vec![0u8; px * py * pz];
        let m = mask.as_fortran_slice();
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    v[(i + 1) + px * ((j + 1) + py * (k + 1))] =
                        (m[i + nx * (j + ny * k)] != 0) as u8;
                }
            }
        }
        let (sy, sz) = (px, px * py);
        let mut offsets = [0isize; 27];
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    offsets[nb(dx, dy, dz)] =
                        dx as isize + dy as isize * sy as isize + dz as isize * sz as isize;
                }
            }
        }
        Padded {
            v,
            dims: [nx, ny, nz],
            sy,
            sz,
            offsets,
        }
    }

    /// Neighbourhood bits of padded index `p` (an interior voxel).
    #[inline]
    pub(crate) fn hood(&self, p: usize) -> u32 {
        let mut n = 0u32;
        for (s, &o) in self.offsets.iter().enumerate() {
            if self.v[(p as isize + o) as usize] != 0 {
                n |= 1 << s;
            }
        }
        n
    }

    /// Padded index of grid voxel (i, j, k).
    #[inline]
    pub(crate) fn at(&self, i: usize, j: usize, k: usize) -> usize {
        (i + 1) + self.sy * (j + 1) + self.sz * (k + 1)
    }

    /// Interior padded indices in Fortran order of the grid.
    pub(crate) fn interior(&self) -> impl Iterator<Item = usize> + '_ {
        let [nx, ny, nz] = self.dims;
        (0..nz).flat_map(move |k| (0..ny).flat_map(move |j| (0..nx).map(move |i| self.at(i, j, k))))
    }

    pub(crate) fn to_volume(&self, like: &Volume<u8>) -> Volume<u8> {
        let vals = self.interior().map(|p| self.v[p]).collect();
        Volume::from_fortran_vec(like.grid, vals)
    }
}

/// Number of object voxels among the 26 neighbours in `n`.
#[inline]
fn neighbours(n: u32) -> u32 {
    (n & !(1 << 13)).count_ones()
}

/// Thins a binary mask to a curve skeleton (Lee et al. 1994); see the module docs.
pub fn skeletonize(mask: &Volume<u8>) -> Volume<u8> {
    let mut p = Padded::new(mask);
    let faces = [
        nb(-1, 0, 0),
        nb(1, 0, 0),
        nb(0, -1, 0),
        nb(0, 1, 0),
        nb(0, 0, -1),
        nb(0, 0, 1),
    ];
    let mut live: Vec<usize> = p.interior().filter(|&q| p.v[q] != 0).collect();
    let mut candidates = Vec::new();
    loop {
        let mut removed = 0usize;
        for &face in &faces {
            candidates.clear();
            let off = p.offsets[face];
            for &q in &live {
                if p.v[q] == 0 || p.v[(q as isize + off) as usize] != 0 {
                    continue;
                }
                let n = p.hood(q);
                if neighbours(n) == 1 {
                    continue; // curve end point
                }
                if is_simple(n) {
                    candidates.push(q);
                }
            }
            for &q in &candidates {
                p.v[q] = 0;
                if !is_simple(p.hood(q) | (1 << 13)) {
                    p.v[q] = 1;
                } else {
                    removed += 1;
                }
            }
        }
        live.retain(|&q| p.v[q] != 0);
        if removed == 0 {
            break;
        }
    }
    p.to_volume(mask)
}

/// Number of skeleton neighbours (26-connectivity) of every voxel, 0 where not skeleton.
pub fn degrees(skel: &Volume<u8>) -> Volume<u8> {
    let p = Padded::new(skel);
    let vals = p
        .interior()
        .map(|q| {
            if p.v[q] == 0 {
                0
            } else {
                neighbours(p.hood(q)) as u8
            }
        })
        .collect();
    Volume::from_fortran_vec(skel.grid, vals)
}

/// Removes terminal branches (end point → first voxel of degree ≥ 3) shorter than
/// `opts.length_factor` × `radius` at that junction voxel. `radius` is a distance field
/// in mm on the skeleton's grid (e.g. [`super::distance_transform::distance_to_background`]
/// of the mask). Lengths are polyline lengths through voxel centres in mm. Isolated
/// curves (end point to end point) are never removed. Returns what was removed.
pub fn prune_spurs(skel: &mut Volume<u8>, radius: &Volume<f64>, opts: &PruneOptions) -> PruneStats {
    assert_eq!(
        skel.dims(),
        radius.dims(),
        "radius grid must match the skeleton"
    );
    let mut p = Padded::new(skel);
    let [nx, ny, _] = p.dims;
    let sp = skel.grid.spacing;
    let step_len: Vec<f64> = (0..27)
        .map(|s| {
            let (dx, dy, dz) = (s % 3 - 1, (s / 3) % 3 - 1, s / 9 - 1);
            ((dx as f64 * sp[0]).powi(2)
                + (dy as f64 * sp[1]).powi(2)
                + (dz as f64 * sp[2]).powi(2))
            .sqrt()
        })
        .collect();
    let rad = radius.as_fortran_slice();
    let (psy, psz) = (p.sy, p.sz);
    let unpad = |q: usize| {
        let (k, r) = (q / psz - 1, q % psz);
        let (j, i) = (r / psy - 1, r % psy - 1);
        i + nx * (j + ny * k)
    };
    let mut stats = PruneStats::default();
    for _ in 0..opts.max_rounds {
        let ends: Vec<usize> = p
            .interior()
            .filter(|&q| p.v[q] != 0 && neighbours(p.hood(q)) == 1)
            .collect();
        let mut cut: Vec<Vec<usize>> = Vec::new();
        for &e in &ends {
            // Walk along voxels of degree ≤ 2 until a voxel of degree ≥ 3.
            let mut path: Vec<usize> = Vec::new();
            let mut cur = e;
            let mut len = 0.0;
            let junction = loop {
                let n = p.hood(cur);
                let deg = neighbours(n);
                if cur != e && deg >= 3 {
                    break Some(cur);
                }
                if cur != e && deg == 1 {
                    break None; // another end point: an isolated curve
                }
                path.push(cur);
                let recent = |q: usize| path.iter().rev().take(4).any(|&r| r == q);
                let next: Vec<(usize, usize)> = (0..27)
                    .filter(|&s| s != 13 && n & (1 << s) != 0)
                    .map(|s| ((cur as isize + p.offsets[s]) as usize, s))
                    .filter(|&(q, _)| !recent(q))
                    .collect();
                let Some(&(q, s)) = next
                    .iter()
                    .find(|&&(q, _)| neighbours(p.hood(q)) >= 3)
                    .or(next.first())
                else {
                    break None;
                };
                len += step_len[s];
                cur = q;
                if path.len() > p.v.len() {
                    break None;
                }
            };
            if let Some(j) = junction {
                if len < opts.length_factor * rad[unpad(j)] {
                    cut.push(path);
                }
            }
        }
        if cut.is_empty() {
            break;
        }
        for path in &cut {
            stats.spurs_removed += 1;
            for &q in path {
                p.v[q] = 0;
            }
        }
        // A spur's root voxel is often a diagonal bump beside the curve (it counted as a
        // junction voxel): thinning the pruned curve again removes such simple voxels.
        p = Padded::new(&skeletonize(&p.to_volume(skel)));
    }
    let after = p.to_volume(skel);
    let count = |v: &Volume<u8>| v.as_fortran_slice().iter().filter(|&&x| x != 0).count();
    stats.voxels_removed = count(skel) - count(&after);
    *skel = after;
    stats
}

/// Topological numbers of a binary mask: 26-connected object components, cavities
/// (bounded 6-connected background components) and tunnels (genus sum), from the
/// Euler characteristic χ = components − tunnels + cavities of the closed voxel cubes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topology3 {
    /// 26-connected object components.
    pub components: usize,
    /// Background components not connected to the outside (6-connectivity).
    pub cavities: usize,
    /// Tunnels (first Betti number).
    pub tunnels: i64,
    /// Euler characteristic.
    pub euler: i64,
}

/// Euler characteristic of the object (closed voxel cubes, 26-connectivity).
pub fn euler_characteristic(mask: &Volume<u8>) -> i64 {
    let p = Padded::new(mask);
    let [nx, ny, nz] = p.dims;
    let mut sum8: i64 = 0;
    // Lattice vertices between padded voxels (x, x+1): x from 0..=nx.
    for z in 0..=nz {
        for y in 0..=ny {
            for x in 0..=nx {
                let base = x + p.sy * y + p.sz * z;
                let mut c = 0u8;
                for bit in 0..8 {
                    let q = base + (bit & 1) + p.sy * ((bit >> 1) & 1) + p.sz * (bit >> 2);
                    if p.v[q] != 0 {
                        c |= 1 << bit;
                    }
                }
                sum8 += octant_euler8(c) as i64;
            }
        }
    }
    debug_assert_eq!(sum8 % 8, 0);
    sum8 / 8
}

/// Components, cavities and tunnels of a mask; see [`Topology3`].
pub fn topology(mask: &Volume<u8>) -> Topology3 {
    let p = Padded::new(mask);
    let count = |object: bool, conn26: bool| -> usize {
        let mut seen = vec![false; p.v.len()];
        let slots: Vec<usize> = if conn26 {
            (0..27).filter(|&s| s != 13).collect()
        } else {
            vec![
                nb(-1, 0, 0),
                nb(1, 0, 0),
                nb(0, -1, 0),
                nb(0, 1, 0),
                nb(0, 0, -1),
                nb(0, 0, 1),
            ]
        };
        let [px, py, pz] = [p.dims[0] + 2, p.dims[1] + 2, p.dims[2] + 2];
        let inside = |q: usize| {
            let (z, r) = (q / p.sz, q % p.sz);
            let (y, x) = (r / p.sy, r % p.sy);
            x < px && y < py && z < pz
        };
        let mut n = 0;
        let mut stack = Vec::new();
        for s0 in 0..p.v.len() {
            if seen[s0] || (p.v[s0] != 0) != object {
                continue;
            }
            n += 1;
            seen[s0] = true;
            stack.push(s0);
            while let Some(q) = stack.pop() {
                let (z, r) = (q / p.sz, q % p.sz);
                let (y, x) = (r / p.sy, r % p.sy);
                for &s in &slots {
                    let (dx, dy, dz) = (s as i64 % 3 - 1, (s as i64 / 3) % 3 - 1, s as i64 / 9 - 1);
                    let (a, b, c) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                    if a < 0 || b < 0 || c < 0 || a >= px as i64 || b >= py as i64 || c >= pz as i64
                    {
                        continue;
                    }
                    let t = (a as usize) + p.sy * (b as usize) + p.sz * (c as usize);
                    debug_assert!(inside(t));
                    if !seen[t] && (p.v[t] != 0) == object {
                        seen[t] = true;
                        stack.push(t);
                    }
                }
            }
        }
        n
    };
    let components = count(true, true);
    // The padding makes the outside one background component.
    let cavities = count(false, false).saturating_sub(1);
    let euler = euler_characteristic(mask);
    Topology3 {
        components,
        cavities,
        tunnels: components as i64 + cavities as i64 - euler,
        euler,
    }
}
