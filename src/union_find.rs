//! Union-find (disjoint sets): the crate's one implementation, used wherever elements
//! are grouped by an equivalence built pair by pair — voxel runs into components
//! (`components`), corners into vertex fans (`metrics::topology`, QEM's setup), faces
//! into mesh components ([`crate::mesh::Mesh::face_components`]), corner and lattice
//! groups of a cell (cuberille's table, precise marching cubes' tunnels), hull faces
//! into polygons (the remesher).
//!
//! Method: a parent array with path halving in [`UnionFindSlice::find`] (every node on
//! the path is pointed at its grandparent; Tarjan & van Leeuwen, "Worst-case analysis of
//! set union algorithms", J. ACM 31(2), 1984). Two ways to join, because callers rely on
//! which root survives:
//! - [`UnionFindSlice::union`]: the root of `b`'s set becomes the root of both;
//! - [`UnionFindSlice::union_min`]: the smaller root survives, so every root is the
//!   smallest element of its set and every parent is smaller than its child — the
//!   invariant two-pass labelling resolves in one in-order sweep (Wu, Otoo & Suzuki
//!   2009).
//!
//! Neither links by rank: the callers' sets are small or their order is what the output
//! is defined by. Elements are `u32` (meshes index vertices with `u32`).

/// Disjoint sets over the ids `base .. base + parent.len()`, in a borrowed parent array
/// (`parent[i]` is the parent of id `base + i`; a root is its own parent). Borrowed so a
/// parallel algorithm can give each thread its own slice of one array, as component
/// labelling does per z-slab.
#[derive(Debug)]
pub struct UnionFindSlice<'a> {
    parent: &'a mut [u32],
    base: u32,
}

impl<'a> UnionFindSlice<'a> {
    /// The sets stored in `parent` for the ids from `base` on (each entry must be an id
    /// of the slice: `base ≤ parent[i] < base + len`).
    pub fn new(parent: &'a mut [u32], base: u32) -> Self {
        UnionFindSlice { parent, base }
    }

    /// The root of `x`'s set (halving the path on the way).
    #[inline]
    pub fn find(&mut self, mut x: u32) -> u32 {
        let b = self.base;
        loop {
            let p = self.parent[(x - b) as usize];
            if p == x {
                return x;
            }
            let g = self.parent[(p - b) as usize];
            self.parent[(x - b) as usize] = g;
            x = g;
        }
    }

    /// Joins the sets of `a` and `b`; the root of `b`'s set stays the root. True when
    /// they were apart.
    #[inline]
    pub fn union(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        self.parent[(ra - self.base) as usize] = rb;
        true
    }

    /// Joins the sets of `a` and `b`; the smaller of the two roots stays the root. True
    /// when they were apart.
    #[inline]
    pub fn union_min(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        let (lo, hi) = (ra.min(rb), ra.max(rb));
        self.parent[(hi - self.base) as usize] = lo;
        true
    }
}

/// Disjoint sets over `0..n`, owning its parent array; see [`UnionFindSlice`] for the
/// operations.
#[derive(Debug, Clone, Default)]
pub struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    /// `n` singletons. Panics when `n` exceeds the `u32` ids.
    pub fn new(n: usize) -> Self {
        let mut u = UnionFind::default();
        u.reset(n);
        u
    }

    /// Back to `n` singletons, keeping the allocation (for a loop over many small sets).
    pub fn reset(&mut self, n: usize) {
        assert!(
            n <= u32::MAX as usize,
            "union-find of {n} elements exceeds u32 ids"
        );
        self.parent.clear();
        self.parent.extend(0..n as u32);
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.parent.len()
    }

    /// True when there is no element.
    pub fn is_empty(&self) -> bool {
        self.parent.is_empty()
    }

    fn slice(&mut self) -> UnionFindSlice<'_> {
        UnionFindSlice::new(&mut self.parent, 0)
    }

    /// The root of `x`'s set.
    #[inline]
    pub fn find(&mut self, x: usize) -> usize {
        self.slice().find(x as u32) as usize
    }

    /// Joins the sets of `a` and `b`; the root of `b`'s set stays the root. True when
    /// they were apart.
    #[inline]
    pub fn union(&mut self, a: usize, b: usize) -> bool {
        self.slice().union(a as u32, b as u32)
    }

    /// Joins the sets of `a` and `b`; the smaller root stays the root. True when they
    /// were apart.
    #[inline]
    pub fn union_min(&mut self, a: usize, b: usize) -> bool {
        self.slice().union_min(a as u32, b as u32)
    }

    /// Number of sets.
    pub fn sets(&self) -> usize {
        self.parent
            .iter()
            .enumerate()
            .filter(|&(i, &p)| p as usize == i)
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The partition matches a brute-force closure of the unions, both joins keep their
    /// root rule, and a slice with a base works on its own ids.
    #[test]
    fn partition_and_root_rules() {
        let pairs = [(0usize, 5usize), (7, 2), (5, 9), (3, 3), (8, 2), (1, 0)];
        let mut u = UnionFind::new(10);
        let mut m = UnionFind::new(10);
        for &(a, b) in &pairs {
            let (ra, rb) = (u.find(a), u.find(b));
            let apart = u.union(a, b);
            assert_eq!(apart, ra != rb);
            if apart {
                assert_eq!(u.find(a), rb, "union keeps b's root");
            }
            let (ma, mb) = (m.find(a), m.find(b));
            m.union_min(a, b);
            assert_eq!(m.find(a), ma.min(mb), "union_min keeps the smaller root");
        }
        // Brute force: label propagation to a fixed point.
        let mut lab: Vec<usize> = (0..10).collect();
        loop {
            let mut changed = false;
            for &(a, b) in &pairs {
                let l = lab[a].min(lab[b]);
                for x in [a, b] {
                    if lab[x] != l {
                        lab[x] = l;
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
        for i in 0..10 {
            for j in 0..10 {
                let same = lab[i] == lab[j];
                assert_eq!(u.find(i) == u.find(j), same, "{i} {j}");
                assert_eq!(m.find(i) == m.find(j), same, "{i} {j}");
            }
            // union_min: every root is its set's minimum.
            assert_eq!(m.find(i), lab[i]);
        }
        assert_eq!(u.sets(), 5);
        assert_eq!(m.sets(), 5);

        let mut parent: Vec<u32> = (100..104).collect();
        let mut s = UnionFindSlice::new(&mut parent, 100);
        assert!(s.union_min(103, 101));
        assert!(!s.union_min(101, 103));
        assert_eq!(s.find(103), 101);
        assert_eq!(parent, vec![100, 101, 102, 101]);
    }
}
