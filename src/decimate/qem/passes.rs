//! Pass-structured collapse order for the quadric edge collapse: sorted passes instead
//! of a priority queue, after meshoptimizer's `meshopt_simplify` (A. Kapoulkine,
//! src/simplifier.cpp), with every check of [`super`] kept exact.
//!
//! # Method
//!
//! Each pass:
//!
//! 1. takes every candidate edge with a known cost `Q(x)/W`. The costs of all edges are
//!    computed once, in parallel; after a pass only the edges of the vertices a collapse
//!    kept are recomputed, in parallel.
//! 2. Let `g` be half the faces still to remove (a collapse removes two faces). The pass
//!    keeps the candidates costing at most [`GOAL_FACTOR`] × the `g`-th cheapest cost,
//!    and at most the caller's cap and `max_error_mm²`.
//! 3. It visits them in memory order (edge ids follow the vertex order) and collapses
//!    each one that passes the checks of [`super`] (link condition, flips, folds,
//!    quality, protection, voxel centres), unless one of its ends already took part in
//!    a collapse of this pass.
//!
//! Why the candidates stay exact without a re-ranking inside a pass: an edge's cost
//! depends only on its two ends' quadrics and positions. Only the vertex a collapse
//! keeps changes them, so an edge with neither end in a collapse of the pass still has
//! the cost it was selected by. The checks read the adjacency, which every collapse
//! keeps current, so they see the mesh as it is. meshoptimizer, by contrast, checks
//! flips on the mesh of the pass's start and does not test the link condition.
//!
//! What changes against the heap:
//! - an edge of a vertex that a collapse kept waits for the next pass, even when its
//!   new cost is lower than what the pass still takes;
//! - within a pass, candidates are visited in memory order, not cost order, so of two
//!   candidates sharing a vertex the first in memory wins.
//!
//! The pass bound limits how far the order strays (meshoptimizer's 1.5).
//! meshoptimizer visits a pass in cost order. Memory order was measured faster
//! (blobs-256 in one run on one thread: 1.43–1.61 s against 1.85–1.92 s, two
//! interleaved rounds), and no less accurate: two-sided distance to the input 0.911 mm
//! against 0.951 mm, where the heap's strict order gives 1.199 mm in one run and
//! 1.054 mm with regions (docs/decimate.md "Pass driver").
//!
//! # Contract
//!
//! Same as [`super`]: the same checks, stops and statistics (`passes` counts the cost
//! fills, 1 + rebuilds after the candidates ran out). Deterministic: the costs are
//! computed independently per edge and a pass's visit order is the edge ids', so the
//! output does not depend on the thread count.

use super::{Halt, QemStats, Queue, State, NONE};
use rayon::prelude::*;

/// A pass takes the candidates costing at most this many times the cost of the
/// candidate whose rank is the pass's collapse goal (meshoptimizer's factor).
pub const GOAL_FACTOR: f64 = 1.5;

/// The pass driver's state.
#[derive(Default)]
pub(super) struct Batch {
    /// The pass driver is in use.
    pub(super) on: bool,
    /// Cost of every edge as a candidate; `INFINITY` when it is none (dead, between two
    /// fixed vertices, touching a frozen one, or refused since its ends last changed).
    pub(super) cost: Vec<f64>,
    /// Per vertex, the last pass it took part in a collapse.
    stamp: Vec<u32>,
    /// Passes run.
    pass: u32,
    /// Vertices that survived a collapse since their edges' costs were computed.
    pub(super) dirty: Vec<u32>,
    /// Reused buffer of the pass's candidate keys.
    keys: Vec<u128>,
}

impl Batch {
    pub(super) fn new(on: bool, nv: usize, ne: usize) -> Batch {
        if !on {
            return Batch::default();
        }
        Batch {
            on,
            cost: vec![f64::INFINITY; ne],
            stamp: vec![0; nv],
            pass: 0,
            dirty: Vec::new(),
            keys: Vec::new(),
        }
    }
}

#[inline]
fn cost_of(k: u128) -> f64 {
    f64::from_bits((k >> 64) as u64)
}

impl State<'_> {
    /// The cost of edge `e` as a candidate, `INFINITY` if it is none.
    fn candidate_cost(&self, e: u32) -> f64 {
        let [a, b] = self.edges[e as usize];
        if a == NONE {
            return f64::INFINITY;
        }
        let (va, vb) = (&self.verts[a as usize], &self.verts[b as usize]);
        if (va.fixed && vb.fixed) || va.frozen || vb.frozen {
            return f64::INFINITY;
        }
        self.placement(a, b).1
    }

    /// Every edge's candidate cost, in parallel (refusals forgotten).
    pub(super) fn fill_costs(&mut self) {
        let this = &*self;
        let cost: Vec<f64> = (0..self.edges.len() as u32)
            .into_par_iter()
            .map(|e| this.candidate_cost(e))
            .collect();
        self.batch.cost = cost;
        self.batch.dirty.clear();
    }

    /// Recomputes the costs of the edges of the vertices that survived a collapse, each
    /// edge once (an edge between two such vertices is listed by both).
    fn flush_dirty(&mut self) {
        let mut dirty = std::mem::take(&mut self.batch.dirty);
        if dirty.is_empty() {
            self.batch.dirty = dirty;
            return;
        }
        dirty.sort_unstable();
        dirty.dedup();
        let mut edges: Vec<u32> = dirty
            .iter()
            .flat_map(|&u| {
                self.epool
                    .get(self.verts[u as usize].edges)
                    .iter()
                    .map(|&[_, e]| e)
            })
            .collect();
        edges.par_sort_unstable();
        edges.dedup();
        let this = &*self;
        let costs: Vec<f64> = edges.par_iter().map(|&e| this.candidate_cost(e)).collect();
        for (&e, c) in edges.iter().zip(costs) {
            self.batch.cost[e as usize] = c;
        }
        dirty.clear();
        self.batch.dirty = dirty;
    }

    /// [`State::drive`] in passes (module docs): collapses until the face target, the
    /// error bound, no candidate at most `cap` (resumable), or no candidate at all.
    pub(super) fn drive_passes(&mut self, target: usize, cap: f64, stats: &mut QemStats) -> Halt {
        let max_err2 = self.opts.max_error_mm * self.opts.max_error_mm;
        loop {
            if self.alive <= target {
                return Halt::Target;
            }
            if !self.filled && !self.refill(stats) {
                return Halt::Exhausted;
            }
            let mut keys = std::mem::take(&mut self.batch.keys);
            keys.clear();
            keys.par_extend(
                self.batch
                    .cost
                    .par_iter()
                    .enumerate()
                    .filter(|(_, c)| c.is_finite())
                    .map(|(e, &c)| Queue::key(c, e as u32)),
            );
            let Some(&first) = keys.par_iter().min() else {
                self.batch.keys = keys;
                self.filled = false;
                if !self.progressed {
                    return Halt::Exhausted;
                }
                continue;
            };
            if cost_of(first) > max_err2 {
                self.batch.keys = keys;
                return Halt::MaxError;
            }
            if cost_of(first) > cap {
                self.batch.keys = keys;
                return Halt::Cap;
            }
            let need = self.alive - target;
            let goal = (need / 2).max(1);
            let goal_cost = if goal < keys.len() {
                cost_of(*keys.select_nth_unstable(goal).1)
            } else {
                f64::INFINITY
            };
            let bound = (GOAL_FACTOR * goal_cost).min(cap).min(max_err2);
            keys.retain(|&k| cost_of(k) <= bound);
            // Memory order (edge ids follow the vertex order): see the module docs.
            keys.par_sort_unstable_by_key(|&k| Queue::edge(k));
            self.batch.pass += 1;
            let pass = self.batch.pass;
            for i in 0..keys.len() {
                if self.alive <= target {
                    break;
                }
                if let Some(&n) = keys.get(i + 4) {
                    let [a, b] = self.edges[Queue::edge(n) as usize];
                    if a != NONE {
                        for x in [a as usize, b as usize] {
                            super::prefetch(&self.verts[x]);
                            super::prefetch(&self.quadric[x]);
                        }
                    }
                }
                let k = keys[i];
                let e = Queue::edge(k);
                let [u, v] = self.edges[e as usize];
                if u == NONE
                    || self.batch.stamp[u as usize] == pass
                    || self.batch.stamp[v as usize] == pass
                {
                    continue;
                }
                let (keep, gone, p, cost) = self.collapse_of(u, v);
                if Queue::key(cost, e) != k {
                    // Not expected (only a collapse's kept vertex changes a cost, and
                    // it is stamped); ranked again in the next pass.
                    self.batch.cost[e as usize] = cost;
                    continue;
                }
                match self.check(keep, gone, p) {
                    Ok(()) => {
                        self.alive -= self.collapse(keep, gone, e, p);
                        self.batch.stamp[keep as usize] = pass;
                        self.batch.stamp[gone as usize] = pass;
                        stats.collapses += 1;
                        stats.max_error_mm = stats.max_error_mm.max(cost.sqrt());
                        self.progressed = true;
                    }
                    Err(r) => {
                        self.batch.cost[e as usize] = f64::INFINITY;
                        stats.refused(r);
                    }
                }
            }
            self.flush_dirty();
            self.batch.keys = keys;
        }
    }
}
