//! Marching-cubes case tables, generated at first use by loop chaining (no hand-written
//! table). See the module docs of [`crate::extract::marching_cubes`] for the conventions.
//!
//! Conventions (all in the unit cell, index space):
//! - corner `c` in `0..8` sits at `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`;
//! - edge `e = 4 a + ou + 2 ov` runs along axis `a` at offsets `ou` along `u = (a + 1) % 3`
//!   and `ov` along `v = (a + 2) % 3`;
//! - face `f = 2 a + s` is the face normal to axis `a` at coordinate `s`.
//!
//! An entry is keyed by `case * 64 + fmask`: `case` has bit `c` set when corner `c` is
//! inside, `fmask` has bit `f` set when the (ambiguous) face `f` is *joined* (its two inside
//! corners connected across the face). Bits of non-ambiguous faces are ignored.

use std::sync::OnceLock;

/// First triangle slot id used for a loop's centre vertex (slots `0..12` are edges).
pub(crate) const CENTRE_SLOT: u8 = 12;

/// The generated table.
pub(crate) struct McTable {
    /// `off[key]..off[key + 1]` indexes `tris`.
    pub off: Vec<u32>,
    /// Triangles as slot ids, counter-clockwise seen from outside (low values).
    pub tris: Vec<[u8; 3]>,
    /// Per case: bit `f` set when face `f` is ambiguous.
    pub ambig: [u8; 256],
    /// `coff[key]..coff[key + 1]` indexes `centres` (loops that needed a centre vertex).
    pub coff: Vec<u32>,
    /// Edge lists of loops triangulated around a centre vertex (slot `CENTRE_SLOT + n`).
    pub centres: Vec<Vec<u8>>,
    /// Number of (case, face-decision) entries that needed at least one centre vertex.
    pub entries_with_centre: usize,
    /// Largest triangle count of an entry.
    pub max_tris: usize,
}

/// Axis offsets `(u, v)` of the face/edge frame of axis `a` (right-handed with `a`).
pub(crate) fn uv(a: usize) -> (usize, usize) {
    ((a + 1) % 3, (a + 2) % 3)
}

/// The two corners of edge `e` (low, high along its axis).
pub(crate) fn edge_corners(e: usize) -> (usize, usize) {
    let a = e / 4;
    let (u, v) = uv(a);
    let c0 = ((e & 1) << u) | (((e >> 1) & 1) << v);
    (c0, c0 | (1 << a))
}

fn edge_of(c0: usize, c1: usize) -> usize {
    let d = c0 ^ c1;
    debug_assert!(d.count_ones() == 1);
    let a = d.trailing_zeros() as usize;
    let (u, v) = uv(a);
    4 * a + ((c0 >> u) & 1) + 2 * ((c0 >> v) & 1)
}

/// Corners of face `f` in counter-clockwise order seen from outside the cube.
pub(crate) fn face_corners_ccw(f: usize) -> [usize; 4] {
    let (a, s) = (f / 2, f & 1);
    let (u, v) = uv(a);
    let c = |ou: usize, ov: usize| (s << a) | (ou << u) | (ov << v);
    if s == 1 {
        [c(0, 0), c(1, 0), c(1, 1), c(0, 1)]
    } else {
        [c(0, 0), c(0, 1), c(1, 1), c(1, 0)]
    }
}

/// Corners of face `f` in the canonical (global) order `(0,0), (1,0), (1,1), (0,1)` in
/// `(u, v)`: the same lattice points in the same order for both cells sharing the face.
pub(crate) fn face_corners_canonical(f: usize) -> [usize; 4] {
    let (a, s) = (f / 2, f & 1);
    let (u, v) = uv(a);
    let c = |ou: usize, ov: usize| (s << a) | (ou << u) | (ov << v);
    [c(0, 0), c(1, 0), c(1, 1), c(0, 1)]
}

/// Bitmask of the two faces containing edge `e`.
fn faces_of_edge(e: usize) -> u8 {
    let (c0, _) = edge_corners(e);
    let a = e / 4;
    let mut m = 0u8;
    for b in 0..3 {
        if b != a {
            m |= 1 << (2 * b + ((c0 >> b) & 1));
        }
    }
    m
}

fn midpoint(e: usize) -> [f64; 3] {
    let (c0, c1) = edge_corners(e);
    let mut p = [0.0; 3];
    for (ax, q) in p.iter_mut().enumerate() {
        *q = 0.5 * (((c0 >> ax) & 1) + ((c1 >> ax) & 1)) as f64;
    }
    p
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The closed loops (edge ids, oriented so the surface is CCW seen from outside) of one
/// (case, face-decision) configuration.
pub(crate) fn loops(case: usize, fmask: usize) -> Vec<Vec<usize>> {
    let inside = |c: usize| (case >> c) & 1 == 1;
    let mut next = [usize::MAX; 12];
    for f in 0..6 {
        let cc = face_corners_ccw(f);
        let ins: Vec<bool> = cc.iter().map(|&c| inside(c)).collect();
        let edges: Vec<usize> = (0..4).map(|k| edge_of(cc[k], cc[(k + 1) % 4])).collect();
        let entries: Vec<usize> = (0..4).filter(|&k| !ins[k] && ins[(k + 1) % 4]).collect();
        let exits: Vec<usize> = (0..4).filter(|&k| ins[k] && !ins[(k + 1) % 4]).collect();
        match entries.len() {
            0 => {}
            1 => next[edges[entries[0]]] = edges[exits[0]],
            _ => {
                let joined = (fmask >> f) & 1 == 1;
                for &k in &entries {
                    let x = if joined { (k + 3) % 4 } else { (k + 1) % 4 };
                    next[edges[k]] = edges[x];
                }
            }
        }
    }
    let mut seen = [false; 12];
    let mut out = Vec::new();
    for e0 in 0..12 {
        if next[e0] == usize::MAX || seen[e0] {
            continue;
        }
        let mut lp = Vec::new();
        let mut e = e0;
        while !seen[e] {
            seen[e] = true;
            lp.push(e);
            e = next[e];
        }
        debug_assert_eq!(e, e0, "segments must chain into closed loops");
        out.push(lp);
    }
    out
}

/// Minimum-weight triangulation of a loop whose diagonals may not join two edges on a
/// common cube face. Returns triangles as loop positions, or `None` when no such
/// triangulation exists.
#[allow(clippy::needless_range_loop)] // the O(n³) DP reads clearer with indices
pub(crate) fn triangulate(lp: &[usize]) -> Option<Vec<[usize; 3]>> {
    let n = lp.len();
    if n == 3 {
        return Some(vec![[0, 1, 2]]);
    }
    let pos: Vec<[f64; 3]> = lp.iter().map(|&e| midpoint(e)).collect();
    let fe: Vec<u8> = lp.iter().map(|&e| faces_of_edge(e)).collect();
    // Weight of using (i, j) as a side of a triangle: 0 for a loop side, the length for an
    // allowed diagonal, infinity for a forbidden one.
    let w = |i: usize, j: usize| -> f64 {
        let (i, j) = (i.min(j), i.max(j));
        if j == i + 1 || (i == 0 && j == n - 1) {
            0.0
        } else if fe[i] & fe[j] != 0 {
            f64::INFINITY
        } else {
            dist(pos[i], pos[j])
        }
    };
    let mut cost = vec![vec![0.0f64; n]; n];
    let mut arg = vec![vec![usize::MAX; n]; n];
    for len in 2..n {
        for i in 0..n - len {
            let j = i + len;
            let mut best = f64::INFINITY;
            let mut bk = usize::MAX;
            if w(i, j).is_finite() {
                for k in i + 1..j {
                    let c = cost[i][k] + cost[k][j] + w(i, k) + w(k, j);
                    if c < best - 1e-12 {
                        best = c;
                        bk = k;
                    }
                }
            }
            cost[i][j] = best;
            arg[i][j] = bk;
        }
    }
    if !cost[0][n - 1].is_finite() {
        return None;
    }
    let mut tris = Vec::new();
    let mut stack = vec![(0usize, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j < i + 2 {
            continue;
        }
        let k = arg[i][j];
        tris.push([i, k, j]);
        stack.push((i, k));
        stack.push((k, j));
    }
    tris.sort_unstable();
    Some(tris)
}

fn build() -> McTable {
    let mut off = Vec::with_capacity(256 * 64 + 1);
    let mut coff = Vec::with_capacity(256 * 64 + 1);
    let mut tris = Vec::new();
    let mut centres = Vec::new();
    let mut ambig = [0u8; 256];
    let mut entries_with_centre = 0;
    let mut max_tris = 0;
    for (case, am) in ambig.iter_mut().enumerate() {
        for f in 0..6 {
            let ins: Vec<bool> = face_corners_ccw(f)
                .iter()
                .map(|&c| (case >> c) & 1 == 1)
                .collect();
            if ins[0] == ins[2] && ins[1] == ins[3] && ins[0] != ins[1] {
                *am |= 1 << f;
            }
        }
        for fmask in 0..64usize {
            off.push(tris.len() as u32);
            coff.push(centres.len() as u32);
            let start = tris.len();
            let mut used_centre = false;
            for lp in loops(case, fmask & *am as usize) {
                match triangulate(&lp) {
                    Some(ts) => {
                        for t in ts {
                            tris.push([lp[t[0]] as u8, lp[t[1]] as u8, lp[t[2]] as u8]);
                        }
                    }
                    None => {
                        used_centre = true;
                        let slot =
                            CENTRE_SLOT + (centres.len() as u32 - coff.last().unwrap()) as u8;
                        for m in 0..lp.len() {
                            tris.push([slot, lp[m] as u8, lp[(m + 1) % lp.len()] as u8]);
                        }
                        centres.push(lp.iter().map(|&e| e as u8).collect());
                    }
                }
            }
            entries_with_centre += used_centre as usize;
            max_tris = max_tris.max(tris.len() - start);
        }
    }
    off.push(tris.len() as u32);
    coff.push(centres.len() as u32);
    McTable {
        off,
        tris,
        ambig,
        coff,
        centres,
        entries_with_centre,
        max_tris,
    }
}

/// The table, built once.
pub(crate) fn table() -> &'static McTable {
    static T: OnceLock<McTable> = OnceLock::new();
    T.get_or_init(build)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_vertices_only_with_joined_faces() {
        let t = table();
        let mut by_joined = [0usize; 7];
        let mut canonical = 0;
        for case in 0..256 {
            for fmask in 0..64usize {
                let key = case * 64 + fmask;
                if fmask & !(t.ambig[case] as usize) != 0 {
                    continue; // duplicate of a canonical entry
                }
                canonical += 1;
                if t.coff[key + 1] > t.coff[key] {
                    by_joined[fmask.count_ones() as usize] += 1;
                }
            }
        }
        // All faces separated (e.g. every 0/1 mask at iso 0.5): never a centre vertex.
        assert_eq!(
            by_joined[0], 0,
            "{canonical} canonical entries; with a centre vertex, by joined faces: {by_joined:?}"
        );
    }

    #[test]
    fn every_entry_is_a_set_of_disks() {
        // Each loop side appears once, each diagonal twice, within an entry.
        let t = table();
        for key in 0..256 * 64 {
            let tris = &t.tris[t.off[key] as usize..t.off[key + 1] as usize];
            let mut e = std::collections::HashMap::new();
            for tr in tris {
                for m in 0..3 {
                    *e.entry((tr[m], tr[(m + 1) % 3])).or_insert(0) += 1;
                }
            }
            for (&(a, b), &n) in &e {
                assert_eq!(n, 1, "directed edge repeated in entry {key}");
                if a < CENTRE_SLOT && b < CENTRE_SLOT {
                    let shared = faces_of_edge(a as usize) & faces_of_edge(b as usize) != 0;
                    // A mesh edge joining two edges of a common face is a loop side: used
                    // once here and once by the neighbour cell (no reverse here).
                    assert_eq!(shared, !e.contains_key(&(b, a)), "entry {key} edge {a}-{b}");
                }
            }
        }
    }
}
