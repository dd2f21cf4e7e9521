//! Landmark lower bounds for A* (ALT: A*, Landmarks, Triangle inequality; Goldberg & Harrelson
//! 2005): a per-map table that makes the planner's heuristic see walls.
//!
//! Entry points: [`Landmarks::build`] once per prepared map (from its costs and move masks),
//! then [`crate::nav::astar::SearchGrid::landmarks`] for every query on that map.
//!
//! Why: the octile heuristic knows nothing of walls, so on a building map a corner-to-corner
//! query explores most of the free space before the goal (on Willow Garage 227 510 of the
//! 325 676 safe cells). For a landmark `L` with cost-to-`L` distances `δ`, the triangle
//! inequality gives `cost(n, goal) ≥ |δ(n) − δ(goal)|`, which does follow corridors. The search
//! takes the largest such bound over the landmarks and the octile distance.
//!
//! Why it stays exact (admissible and consistent, so A* still returns the optimum and never
//! reopens a cell):
//! - The distances are shortest paths over the search's own moves made symmetric (a move
//!   allowed in either direction counts both ways, since the inflation rule allows some moves
//!   one way only), with the search's step costs. Every step A* can take is an edge of that
//!   graph, so `|δ(n) − δ(m)| ≤ cost(n, m)` for each step.
//! - They are kept in f64, like the search's own costs. An `f32` table would take half the
//!   memory but its rounding needs a safety margin taken off every step, and that margin
//!   makes f creep up along every optimal path: the search then expands every cell of every
//!   tied optimal path, breadth first, instead of following one (on a comb of 3-cell corridors
//!   it saved 13 % of the expansions instead of most of them). With exact values f stays flat
//!   along optimal paths and the tie-break on h goes deep.
//! - A cell that cannot reach a landmark stores infinity, and that landmark gives no bound.
//!
//! Landmarks are chosen by farthest-point selection, which puts them at the map's extremities
//! where they bound best for long queries: the first is the cell farthest from the most open
//! cell, each next one the cell farthest from all chosen so far.
//!
//! Cost: one Dijkstra per landmark plus one (`count + 1` floods of the reachable cells) and
//! `8 · count` bytes per cell. Build it for maps that are queried more than once (a saved map,
//! localization); a map rebuilt every second while mapping is not worth it.

use super::astar::{SearchGrid, MOVES};
use super::queue::{self, BucketQueue};

/// The most landmarks a table may hold (config limit; more rarely helps on indoor maps).
pub const MAX_LANDMARKS: usize = 16;

/// The move opposite to each of [`MOVES`].
const OPPOSITE: [usize; 8] = [1, 0, 3, 2, 7, 6, 5, 4];

/// Distances from each cell to a few landmark cells (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Landmarks {
    count: usize,
    /// Cell-major: `dist[i * count + l]`, cells (cost units), infinity when unreachable.
    dist: Vec<f64>,
    /// The landmark cells, in the order chosen.
    cells: Vec<usize>,
}

impl Landmarks {
    /// Chooses `count` landmarks (at most [`MAX_LANDMARKS`]) on `grid` with the move masks
    /// `moves` (from [`crate::nav::astar::precompute_moves`] on this grid) and measures every
    /// cell's distance to them. `None` when `count` is 0 or no cell is passable.
    ///
    /// # Panics
    /// When the slices are not `width x height` long (a caller bug).
    pub fn build(grid: &SearchGrid, moves: &[u8], count: usize) -> Option<Self> {
        let n = grid.width * grid.height;
        assert!(
            grid.cost.len() == n && moves.len() == n,
            "Landmarks::build: cost ({}) and moves ({}) must have width x height = {n} cells",
            grid.cost.len(),
            moves.len()
        );
        let count = count.min(MAX_LANDMARKS);
        if count == 0 {
            return None;
        }
        let sym = symmetric_moves(grid.width, moves);
        let passable = |i: usize| grid.cost[i].is_finite() && sym[i] != 0;
        // The most open passable cell seeds the selection.
        let seed = (0..n)
            .filter(|i| passable(*i))
            .max_by(|a, b| grid.clearance[*a].total_cmp(&grid.clearance[*b]).then(b.cmp(a)))?;
        let mut flood = Flood::new(n);
        let from_seed = flood.run(grid, &sym, seed);
        // Farthest-point selection: each landmark is the reachable cell farthest from the seed
        // (the first) or from every landmark so far; stop early once every reachable cell is
        // a landmark (tiny maps).
        let mut cells = Vec::with_capacity(count);
        let mut columns: Vec<Vec<f64>> = Vec::with_capacity(count);
        let mut nearest = vec![f64::INFINITY; n];
        let mut next = farthest(&from_seed).map(|(i, _)| i);
        while let Some(l) = next.filter(|_| cells.len() < count) {
            let d = flood.run(grid, &sym, l);
            for (m, v) in nearest.iter_mut().zip(&d) {
                *m = m.min(*v);
            }
            cells.push(l);
            columns.push(d);
            // A chosen landmark has `nearest` 0, so it is never chosen again.
            next = farthest(&nearest).map(|(i, _)| i).filter(|i| nearest[*i] > 0.0);
        }
        let count = cells.len();
        let mut dist = vec![f64::INFINITY; n * count];
        for (l, col) in columns.iter().enumerate() {
            for (i, d) in col.iter().enumerate() {
                dist[i * count + l] = *d;
            }
        }
        Some(Self { count, dist, cells })
    }

    /// Landmarks in the table.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The landmark cells, in the order chosen.
    pub fn cells(&self) -> &[usize] {
        &self.cells
    }

    /// Number of cells the table covers.
    pub fn cell_count(&self) -> usize {
        self.dist.len() / self.count.max(1)
    }

    /// Cell `i`'s distances to the landmarks.
    #[inline(always)]
    pub fn of(&self, i: usize) -> &[f64] {
        &self.dist[i * self.count..][..self.count]
    }

    /// The largest landmark lower bound on the cost between cell `i` and a cell whose
    /// distances are `goal` ([`Self::of`]); 0 when no landmark reaches both.
    #[inline(always)]
    pub fn bound(&self, i: usize, goal: &[f64]) -> f64 {
        let mut best = 0.0f64;
        for (a, b) in self.of(i).iter().zip(goal) {
            // Both finite: an unreachable landmark bounds nothing (inf - inf is NaN, and NaN
            // loses every max).
            let d = (*a - *b).abs();
            if d.is_finite() {
                best = best.max(d);
            }
        }
        best
    }
}

/// The moves allowed in either direction: bit `k` of cell `i` is set when `MOVES[k]` is
/// allowed from `i`, or its opposite is allowed from the target back to `i`.
fn symmetric_moves(width: usize, moves: &[u8]) -> Vec<u8> {
    let mut sym = moves.to_vec();
    let wi = width as isize;
    for (i, m) in moves.iter().enumerate() {
        let mut mask = *m;
        while mask != 0 {
            let k = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let (dx, dy, _) = MOVES[k];
            // In bounds: the mask only holds in-bounds moves.
            let j = i.wrapping_add_signed(dy * wi + dx);
            sym[j] |= 1 << OPPOSITE[k];
        }
    }
    sym
}

/// The index and value of the largest finite entry of `d` (smallest index on ties).
fn farthest(d: &[f64]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (i, v) in d.iter().enumerate() {
        if v.is_finite() && best.is_none_or(|(_, b)| *v > b) {
            best = Some((i, *v));
        }
    }
    best
}

/// Dijkstra over the symmetric moves, reusing its queue between floods.
struct Flood {
    done: Vec<bool>,
    open: BucketQueue,
}

impl Flood {
    fn new(n: usize) -> Self {
        Self {
            done: vec![false; n],
            open: BucketQueue::new(32.0),
        }
    }

    /// Distances from `source`, with the search's step costs.
    fn run(&mut self, grid: &SearchGrid, sym: &[u8], source: usize) -> Vec<f64> {
        let n = sym.len();
        let wi = grid.width as isize;
        let mut dist = vec![f64::INFINITY; n];
        self.done.fill(false);
        self.open.clear();
        dist[source] = 0.0;
        self.open.push(queue::key(0.0, source as u64));
        while let Some(k) = self.open.pop_live(|k| !self.done[queue::tie(k) as usize]) {
            let u = queue::tie(k) as usize;
            if self.done[u] {
                continue;
            }
            self.done[u] = true;
            let du = dist[u];
            let cu = grid.cost[u] as f64;
            let mut mask = sym[u];
            while mask != 0 {
                let m = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let (dx, dy, len) = MOVES[m];
                let v = u.wrapping_add_signed(dy * wi + dx);
                if self.done[v] {
                    continue;
                }
                let d = du + len * 0.5 * (cu + grid.cost[v] as f64);
                if d < dist[v] {
                    dist[v] = d;
                    self.open.push(queue::key(d, v as u64));
                }
            }
        }
        dist
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::astar::{precompute_moves, search, SearchError, Workspace};
    use proptest::prelude::*;

    fn grid<'a>(w: usize, h: usize, cost: &'a [f32], clearance: &'a [f32]) -> SearchGrid<'a> {
        crate::nav::astar::tests::unclipped(w, h, cost, clearance, None)
    }

    /// A comb: vertical walls from alternate sides, so the octile heuristic is badly wrong.
    fn comb(w: usize, h: usize) -> Vec<f32> {
        let mut cost = vec![1.0f32; w * h];
        for x in (3..w - 1).step_by(4) {
            let gap_low = (x / 4) % 2 == 0;
            for y in 0..h {
                let gap = if gap_low { y < 2 } else { y >= h - 2 };
                if !gap {
                    cost[y * w + x] = f32::INFINITY;
                }
            }
        }
        cost
    }

    #[test]
    fn a_comb_is_searched_in_a_fraction_of_the_expansions_with_the_same_cost() {
        let (w, h) = (41, 30);
        let cost = comb(w, h);
        let clearance = vec![f32::INFINITY; w * h];
        let plain = grid(w, h, &cost, &clearance);
        let moves = precompute_moves(&plain);
        let lm = Landmarks::build(&plain, &moves, 4).unwrap();
        assert_eq!(lm.count(), 4);
        assert_eq!(lm.cell_count(), w * h);
        // Landmarks are distinct passable cells, the first at an extremity of the comb.
        let mut cells = lm.cells().to_vec();
        cells.dedup();
        assert_eq!(cells.len(), 4);
        assert!(cells.iter().all(|c| cost[*c].is_finite()));
        let guided = SearchGrid {
            landmarks: Some(&lm),
            ..plain
        };
        let (s, g) = (0, w * h - 1);
        let a = search(&plain, s, g, &mut Workspace::new(), None).unwrap();
        let b = search(&guided, s, g, &mut Workspace::new(), None).unwrap();
        assert!((a.cost - b.cost).abs() < 1e-9, "{} vs {}", a.cost, b.cost);
        // Every 3-cell corridor holds many tied optimal paths, which both searches partly
        // expand (530 against 902 when written); ignoring the landmarks would expand as many.
        assert!(
            b.expansions * 4 < a.expansions * 3,
            "landmarks should cut the expansions: {} vs {}",
            b.expansions,
            a.expansions
        );
    }

    #[test]
    fn stored_bounds_never_exceed_a_step_cost() {
        // Weighted cells, so step costs differ; every allowed step must keep |δ(n) − δ(m)|
        // within its cost, for every landmark (consistency).
        let (w, h) = (23, 17);
        let mut cost = comb(w, h);
        for (i, c) in cost.iter_mut().enumerate() {
            if c.is_finite() {
                *c = 1.0 + ((i * 7919) % 13) as f32 * 0.37;
            }
        }
        let clearance = vec![f32::INFINITY; w * h];
        let g = grid(w, h, &cost, &clearance);
        let moves = precompute_moves(&g);
        let lm = Landmarks::build(&g, &moves, 3).unwrap();
        for (i, m) in moves.iter().enumerate() {
            for (k, (dx, dy, len)) in MOVES.iter().enumerate() {
                if m & (1 << k) == 0 {
                    continue;
                }
                let j = i.wrapping_add_signed(dy * w as isize + dx);
                let step = len * 0.5 * (cost[i] as f64 + cost[j] as f64);
                let b = lm.bound(i, lm.of(j));
                assert!(b <= step * (1.0 + 1e-12), "cells {i} -> {j}: bound {b} > step {step}");
            }
        }
    }

    #[test]
    fn no_landmarks_without_count_or_free_cells() {
        let cost = vec![f32::INFINITY; 9];
        let clearance = vec![0.0f32; 9];
        let g = grid(3, 3, &cost, &clearance);
        let moves = precompute_moves(&g);
        assert!(Landmarks::build(&g, &moves, 4).is_none());
        let free = vec![1.0f32; 9];
        let g = grid(3, 3, &free, &clearance);
        let moves = precompute_moves(&g);
        assert!(Landmarks::build(&g, &moves, 0).is_none());
        // More landmarks than a tiny map has distinct extremities: fewer are kept.
        let lm = Landmarks::build(&g, &moves, MAX_LANDMARKS + 5).unwrap();
        assert!(lm.count() >= 2 && lm.count() <= 9, "{}", lm.count());
    }

    #[test]
    fn separate_rooms_bound_nothing_and_report_no_path() {
        // Two rooms split by a wall: the landmarks of one room leave the other at infinity,
        // and a query across still ends in NoPath rather than an infinite key.
        let (w, h) = (9, 5);
        let mut cost = vec![1.0f32; w * h];
        for y in 0..h {
            cost[y * w + 4] = f32::INFINITY;
        }
        let clearance = vec![f32::INFINITY; w * h];
        let g = grid(w, h, &cost, &clearance);
        let moves = precompute_moves(&g);
        let lm = Landmarks::build(&g, &moves, 2).unwrap();
        let guided = SearchGrid {
            landmarks: Some(&lm),
            ..g
        };
        assert!(matches!(
            search(&guided, 0, w * h - 1, &mut Workspace::new(), None),
            Err(SearchError::NoPath { .. })
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// With landmarks the search returns the same optimal cost as without, on random
        /// weighted grids with an inflated zone (one-way moves), from random starts and goals.
        #[test]
        fn same_cost_as_octile_alone(
            w in 3usize..16, h in 3usize..16,
            seed in proptest::collection::vec(0u8..12, 256),
            count in 1usize..6, s in 0usize..256, g in 0usize..256,
        ) {
            let n = w * h;
            let (s, g) = (s % n, g % n);
            let mut cost: Vec<f32> = (0..n).map(|i| match seed[i] { 0 | 1 => f32::INFINITY, v => 1.0 + v as f32 * 0.45 }).collect();
            cost[s] = 1.0;
            cost[g] = 1.0;
            let clearance: Vec<f32> = (0..n).map(|i| (seed[(i * 31) % 256] % 4) as f32).collect();
            let base = SearchGrid { min_clearance: 1.5, ..grid(w, h, &cost, &clearance) };
            let moves = precompute_moves(&base);
            let plain = search(&base, s, g, &mut Workspace::new(), None);
            if let Some(lm) = Landmarks::build(&base, &moves, count) {
                let guided = search(&SearchGrid { landmarks: Some(&lm), ..base }, s, g, &mut Workspace::new(), None);
                match (plain, guided) {
                    (Ok(a), Ok(b)) => {
                        prop_assert!((a.cost - b.cost).abs() < 1e-9, "octile {} vs landmarks {}", a.cost, b.cost);
                    }
                    (Err(SearchError::NoPath { .. }), Err(SearchError::NoPath { .. })) => {}
                    (a, b) => prop_assert!(false, "octile {a:?} vs landmarks {b:?}"),
                }
            }
        }
    }
}
