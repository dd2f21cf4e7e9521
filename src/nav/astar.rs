//! A* search on an 8-connected grid with per-cell cost factors: the search core of the
//! paper's modified A* (equation 1, f(n) = g(n) + h(n) + d(n)).
//!
//! Entry point: [`search`] over a [`SearchGrid`], reusing a [`Workspace`] between queries (it
//! is sized once per map; nothing is cleared per query, a generation counter marks stale
//! entries). `crate::nav::planner` builds the grid from an occupancy grid and its distance
//! field and is what callers normally use.
//!
//! - Moves: 8-connected; a step between cells `a` and `b` costs `len · (c(a) + c(b)) / 2`, with
//!   `len` 1 or √2 cells and `c ≥ 1` the cell's cost factor. The paper's d(n) lives in
//!   `c`, so it is charged per cell of path length (a discretisation-independent integral)
//!   rather than once per node as in the original, where a diagonal step got the same d as a
//!   straight one.
//! - No corner cutting: a diagonal step needs both orthogonal cells passable.
//! - Heuristic: octile distance (admissible and consistent because every `c ≥ 1`). The
//!   original used the squared Euclidean distance, which overestimates and so is not admissible
//!   (ORIGINAL_CODE.md §5).
//! - Open list: a [`BucketQueue`] (`crate::nav::queue`) with lazy deletion (entries of
//!   expanded cells are dropped unsorted by [`BucketQueue::pop_live`]); ties on f are
//!   broken by smaller h (deeper nodes first), then by smaller cell index, so results are
//!   deterministic. The queue pops exactly the order a binary heap would, with `O(1)` pushes
//!   and pops instead of a chain of unpredictable comparisons (a 4-ary heap before it spent
//!   more than half of a Willow Garage query in its sift-down).
//! - Speed: the [`Workspace`] keeps one 16-byte record per cell holding both the cell's
//!   static data (cost factor, the 8-bit mask of allowed moves: bounds, passability, no
//!   corner cutting) and its search state (g, the move it was reached by, a generation stamp
//!   that says reached/expanded), so looking at a neighbour touches one record and a query
//!   clears nothing. Records are loaded once per grid, keyed by [`GridId`]; the moves can be
//!   precomputed once per map ([`precompute_moves`]) so loading is a copy.
//! - Inflation: a cell whose clearance is below `min_clearance` is passable only when leaving
//!   such a zone: from a cell that is itself below it, to a neighbour with at least the same
//!   clearance. A start pressed against a wall can therefore back out, and a path never enters
//!   the inflated zone from outside.

use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering as AtomicOrdering};

use thiserror::Error;

use super::landmarks::Landmarks;
use super::queue::{self, BucketQueue};

/// A grid prepared for search. All slices are row-major `width x height`.
#[derive(Debug, Clone, Copy)]
pub struct SearchGrid<'a> {
    pub width: usize,
    pub height: usize,
    /// Traversal cost factor per cell, `>= 1`; `f32::INFINITY` marks an impassable cell.
    pub cost: &'a [f32],
    /// Clearance per cell, any unit (the planner uses cells).
    pub clearance: &'a [f32],
    /// Cells with less clearance are only passable when escaping (see the module doc).
    pub min_clearance: f32,
    /// The allowed moves out of each cell, from [`precompute_moves`] on this same grid, or
    /// `None` to work them out when the search loads the grid. Results are identical.
    pub moves: Option<&'a [u8]>,
    /// The identity of this grid's contents, so a [`Workspace`] can keep the grid loaded
    /// between queries; `None` loads it again for every query (fine for small grids).
    pub id: Option<GridId>,
    /// Landmark distances built on this same grid ([`Landmarks::build`]): the heuristic
    /// becomes the larger of the octile distance and their bounds, which follow walls and
    /// corridors. Same results, far fewer expansions on building maps.
    pub landmarks: Option<&'a Landmarks>,
}

/// Names the contents of a [`SearchGrid`]: every grid given the same id must have the same
/// size, costs, clearances, threshold and moves. Take a fresh one per prepared map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridId(NonZeroU64);

impl GridId {
    /// An id no other call returns in this process.
    pub fn fresh() -> Self {
        static NEXT: AtomicU64 = AtomicU64::new(1);
        let v = NEXT.fetch_add(1, AtomicOrdering::Relaxed);
        // 2^64 grids would take centuries to make; 0 only after a wrap.
        Self(NonZeroU64::new(v).unwrap_or(NonZeroU64::MIN))
    }
}

/// A found path.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchResult {
    /// Cell indices from start to goal, both included.
    pub path: Vec<usize>,
    /// The path's cost, in cells (its length when every cost factor is 1).
    pub cost: f64,
    /// Nodes taken off the open list.
    pub expansions: usize,
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SearchError {
    #[error("no path: the goal is not reachable from the start ({expansions} cells explored)")]
    NoPath { expansions: usize },
    #[error("search cancelled after {expansions} expansions")]
    Cancelled { expansions: usize },
    #[error("start or goal index {index} is outside the {width} x {height} grid")]
    OutOfBounds { index: usize, width: usize, height: usize },
    #[error(
        "grid slices have lengths {cost} (cost), {clearance} (clearance), {moves} (moves) and {landmarks} (landmark table), expected {expected}"
    )]
    SizeMismatch {
        cost: usize,
        clearance: usize,
        moves: usize,
        landmarks: usize,
        expected: usize,
    },
}

const SQRT2: f64 = std::f64::consts::SQRT_2;

/// Neighbour offsets: 4 straight, then 4 diagonal. Fixed order for determinism; bit `k` of a
/// move mask stands for `MOVES[k]`.
pub(crate) const MOVES: [(isize, isize, f64); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, SQRT2),
    (-1, 1, SQRT2),
    (1, -1, SQRT2),
    (-1, -1, SQRT2),
];

/// Open-list buckets per cell of f. A step raises f by at most `len · (c(a) + c(b)) / 2 + len`
/// (a few cells for the planner's bounded factors), so the queue's ring of
/// [`queue::RING`] buckets spans 32 cells ahead and nearly every push is an `O(1)` append.
const OPEN_BUCKETS_PER_CELL: f64 = 32.0;

/// The open-list key of a node: smallest f first, then smallest h (deeper nodes), then
/// smallest cell index. f and h are non-negative, so they order like their bits; h is only a
/// tie-break and f32 is enough for it.
#[inline(always)]
fn open_key(f: f64, h: f64, idx: u32) -> u128 {
    queue::key(f, ((h as f32).to_bits() as u64) << 32 | idx as u64)
}

/// Per-cell record: the cell's static data (cost factor, move mask) next to its search state,
/// so looking at a neighbour touches one 16-byte record, a quarter of a cache line.
#[derive(Debug, Clone, Copy)]
struct Rec {
    g: f64,
    cost: f32,
    /// Bits 0-7: the move mask; 8-10: the move that reached the cell (its parent is the
    /// cell one step back); 11-31: the stamp (see [`Workspace`]).
    meta: u32,
}

const MOVE_BITS: u32 = 0xff;
const DIR_SHIFT: u32 = 8;
const STAMP_SHIFT: u32 = 11;
/// Stamps are 21 bits: `2·generation` (reached) and `2·generation + 1` (expanded).
const MAX_GENERATION: u32 = (1 << (32 - STAMP_SHIFT - 1)) - 1;

/// Reusable search memory. It holds the loaded grid's records: a query on the same
/// [`GridId`] clears nothing (a generation stamp says which records belong to the current
/// query; they are reset once every ~10⁶ queries when the stamp would wrap), another grid is
/// loaded in one pass.
#[derive(Debug)]
pub struct Workspace {
    recs: Vec<Rec>,
    loaded: Option<GridId>,
    generation: u32,
    open: BucketQueue,
}

impl Default for Workspace {
    fn default() -> Self {
        Self::new()
    }
}

impl Workspace {
    pub fn new() -> Self {
        Self {
            recs: Vec::new(),
            loaded: None,
            generation: 0,
            open: BucketQueue::new(OPEN_BUCKETS_PER_CELL),
        }
    }

    /// Starts a query on `grid` (whose slice lengths were checked).
    fn begin(&mut self, grid: &SearchGrid) {
        let n = grid.width * grid.height;
        if grid.id.is_none() || self.loaded != grid.id || self.recs.len() != n {
            let computed;
            let moves = match grid.moves {
                Some(m) => m,
                None => {
                    computed = precompute_moves(grid);
                    &computed
                }
            };
            self.recs.clear();
            self.recs.extend(grid.cost.iter().zip(moves).map(|(c, m)| Rec {
                g: f64::INFINITY,
                cost: *c,
                meta: *m as u32,
            }));
            self.loaded = grid.id;
            self.generation = 0;
        } else if self.generation >= MAX_GENERATION {
            for r in &mut self.recs {
                r.meta &= MOVE_BITS;
            }
            self.generation = 0;
        }
        self.generation += 1;
        self.open.clear();
    }
}

#[inline(always)]
fn octile(dx: usize, dy: usize) -> f64 {
    let (lo, hi) = if dx < dy { (dx, dy) } else { (dy, dx) };
    hi as f64 + (SQRT2 - 1.0) * lo as f64
}

/// The move masks of every cell of `grid` (its `moves` field is ignored), for
/// [`SearchGrid::moves`]: compute once per grid, reuse for every query.
///
/// Bit `k` of cell `i` is set when `MOVES[k]` stays in bounds, its target `j` is passable
/// from `i` and, for a diagonal, so are both orthogonal cells (no corner cutting). The
/// inflation rule of the module doc folds into one comparison: `j` is passable from `i` when
/// its cost is finite and `clearance[j] >= min(clearance[i], min_clearance)` (outside the zone
/// the bound is `min_clearance`; inside, "at least the clearance of `i`" already implies
/// leaving-or-level). The rows are swept over a copy of the clearances padded by one cell of
/// NaN, which also marks impassable cells: NaN fails every comparison, so bounds and
/// obstacles need no tests and the loop is branch-free.
///
/// # Panics
/// When `cost` or `clearance` is not `width x height` long (a caller bug; [`search`] checks
/// the lengths of the grids it is given).
pub fn precompute_moves(grid: &SearchGrid) -> Vec<u8> {
    let (w, h) = (grid.width, grid.height);
    let n = w * h;
    assert!(
        grid.cost.len() == n && grid.clearance.len() == n,
        "precompute_moves: cost ({}) and clearance ({}) must have width x height = {n} cells",
        grid.cost.len(),
        grid.clearance.len()
    );
    let stride = w + 2;
    let mut reach = vec![f32::NAN; stride * (h + 2)];
    for (y, (cost, clear)) in grid
        .cost
        .chunks_exact(w.max(1))
        .zip(grid.clearance.chunks_exact(w.max(1)))
        .enumerate()
    {
        let row = &mut reach[(y + 1) * stride + 1..][..w];
        for ((r, c), d) in row.iter_mut().zip(cost).zip(clear) {
            *r = if c.is_finite() { *d } else { f32::NAN };
        }
    }
    let mut out = vec![0u8; n];
    for y in 0..h {
        // Rows y - 1, y, y + 1 of the padded copy, each starting one cell left of x = 0.
        let below = &reach[y * stride..][..stride];
        let here = &reach[(y + 1) * stride..][..stride];
        let above = &reach[(y + 2) * stride..][..stride];
        let clear = &grid.clearance[y * w..][..w];
        let rows = here.windows(3).zip(above.windows(3)).zip(below.windows(3));
        for ((o, c), ((m, a), b)) in out[y * w..][..w].iter_mut().zip(clear).zip(rows) {
            // `if` rather than `f32::min`, so a NaN threshold stays NaN (nothing passable,
            // as in the unfolded rule) and a NaN clearance of `i` falls back to the threshold.
            let t = if *c < grid.min_clearance {
                *c
            } else {
                grid.min_clearance
            };
            let ok = |v: f32| (v >= t) as u8;
            let (r, l, u, d) = (ok(m[2]), ok(m[0]), ok(a[1]), ok(b[1]));
            let (ur, ul) = (ok(a[2]) & r & u, ok(a[0]) & l & u);
            let (dr, dl) = (ok(b[2]) & r & d, ok(b[0]) & l & d);
            *o = r | l << 1 | u << 2 | d << 3 | ur << 4 | ul << 5 | dr << 6 | dl << 7;
        }
    }
    out
}

/// Finds the cheapest path from `start` to `goal` (cell indices). `cancel`, when given, is
/// polled every 1024 expansions.
pub fn search(
    grid: &SearchGrid,
    start: usize,
    goal: usize,
    ws: &mut Workspace,
    cancel: Option<&AtomicBool>,
) -> Result<SearchResult, SearchError> {
    let (w, h) = (grid.width, grid.height);
    let n = w * h;
    let moves_len = grid.moves.map_or(n, <[u8]>::len);
    let landmarks_len = grid.landmarks.map_or(n, Landmarks::cell_count);
    if grid.cost.len() != n || grid.clearance.len() != n || moves_len != n || landmarks_len != n {
        return Err(SearchError::SizeMismatch {
            cost: grid.cost.len(),
            clearance: grid.clearance.len(),
            moves: moves_len,
            landmarks: landmarks_len,
            expected: n,
        });
    }
    for index in [start, goal] {
        if index >= n {
            return Err(SearchError::OutOfBounds {
                index,
                width: w,
                height: h,
            });
        }
    }
    ws.begin(grid);
    let reached = (2 * ws.generation) << STAMP_SHIFT;
    let expanded = reached + (1 << STAMP_SHIFT);
    const STATIC: u32 = (1 << STAMP_SHIFT) - 1;
    let r = &mut ws.recs[start];
    r.g = 0.0;
    r.meta = (r.meta & MOVE_BITS) | reached;
    let (gx, gy) = (goal % w, goal / w);
    let to_goal = grid.landmarks.map(|l| (l, l.of(goal)));
    // The heuristic of cell `i` at (x, y): octile, raised by the landmark bounds if any.
    let heuristic = |i: usize, x: usize, y: usize| {
        let o = octile(x.abs_diff(gx), y.abs_diff(gy));
        match to_goal {
            Some((l, g)) => o.max(l.bound(i, g)),
            None => o,
        }
    };
    let h0 = heuristic(start, start % w, start / w);
    ws.open.push(open_key(h0, h0, start as u32));
    let wi = w as isize;
    let offsets: [isize; 8] = MOVES.map(|(dx, dy, _)| dy * wi + dx);
    let mut expansions = 0usize;

    // Entries of expanded cells are stale; expanded cells stay expanded.
    while let Some(k) = ws
        .open
        .pop_live(|k| ws.recs[queue::tie(k) as u32 as usize].meta & !STATIC != expanded)
    {
        let cur = queue::tie(k) as u32 as usize;
        let rc = ws.recs[cur];
        if rc.meta & !STATIC == expanded {
            continue; // stale duplicate
        }
        ws.recs[cur].meta = (rc.meta & STATIC) | expanded;
        expansions += 1;
        if cur == goal {
            let mut path = vec![goal];
            let mut c = goal;
            while c != start {
                let dir = (ws.recs[c].meta >> DIR_SHIFT) & 7;
                c = c.wrapping_add_signed(-offsets[dir as usize]);
                path.push(c);
            }
            path.reverse();
            return Ok(SearchResult {
                path,
                cost: rc.g,
                expansions,
            });
        }
        if expansions % 1024 == 0 && cancel.is_some_and(|c| c.load(AtomicOrdering::Relaxed)) {
            return Err(SearchError::Cancelled { expansions });
        }
        let mut mask = rc.meta & MOVE_BITS;
        let (x, y) = (cur % w, cur / w);
        let c_cur = rc.cost as f64;
        while mask != 0 {
            let k = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let nb = cur.wrapping_add_signed(offsets[k]);
            let node = ws.recs[nb];
            let stamp = node.meta & !STATIC;
            if stamp == expanded {
                continue;
            }
            let (dx, dy, len) = MOVES[k];
            let g_new = rc.g + len * 0.5 * (c_cur + node.cost as f64);
            if stamp != reached || g_new < node.g {
                ws.recs[nb] = Rec {
                    g: g_new,
                    cost: node.cost,
                    meta: (node.meta & MOVE_BITS) | (k as u32) << DIR_SHIFT | reached,
                };
                let hn = heuristic(nb, x.wrapping_add_signed(dx), y.wrapping_add_signed(dy));
                ws.open.push(open_key(g_new + hn, hn, nb as u32));
            }
        }
    }
    Err(SearchError::NoPath { expansions })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Builds a grid from rows of text, top row first: `#` blocked, `.` free.
    fn parse(rows: &[&str]) -> (usize, usize, Vec<f32>) {
        let h = rows.len();
        let w = rows[0].len();
        let mut cost = vec![1.0f32; w * h];
        for (r, line) in rows.iter().enumerate() {
            for (c, ch) in line.chars().enumerate() {
                if ch == '#' {
                    cost[(h - 1 - r) * w + c] = f32::INFINITY;
                }
            }
        }
        (w, h, cost)
    }

    fn run(
        w: usize,
        h: usize,
        cost: &[f32],
        s: (usize, usize),
        g: (usize, usize),
    ) -> Result<SearchResult, SearchError> {
        let clearance = vec![f32::INFINITY; w * h];
        let grid = SearchGrid {
            width: w,
            height: h,
            cost,
            clearance: &clearance,
            min_clearance: 0.0,
            moves: None,
            id: None,
            landmarks: None,
        };
        search(&grid, s.1 * w + s.0, g.1 * w + g.0, &mut Workspace::new(), None)
    }

    fn length(w: usize, path: &[usize]) -> f64 {
        path.windows(2)
            .map(|p| ((p[0] % w) as f64 - (p[1] % w) as f64).hypot((p[0] / w) as f64 - (p[1] / w) as f64))
            .sum()
    }

    /// Reference: Dijkstra with the same move rules, no heuristic.
    fn dijkstra(w: usize, h: usize, cost: &[f32], s: usize, g: usize) -> Option<f64> {
        let n = w * h;
        let mut dist = vec![f64::INFINITY; n];
        let mut done = vec![false; n];
        dist[s] = 0.0;
        loop {
            let (u, du) = (0..n)
                .filter(|i| !done[*i])
                .map(|i| (i, dist[i]))
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            if !du.is_finite() {
                return None;
            }
            if u == g {
                return Some(du);
            }
            done[u] = true;
            let (x, y) = ((u % w) as isize, (u / w) as isize);
            for (dx, dy, len) in MOVES {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                    continue;
                }
                let v = ny as usize * w + nx as usize;
                let free = |i: usize| cost[i].is_finite();
                if !free(v)
                    || (dx != 0
                        && dy != 0
                        && (!free(y as usize * w + nx as usize) || !free(ny as usize * w + x as usize)))
                {
                    continue;
                }
                let d = du + len * 0.5 * (cost[u] as f64 + cost[v] as f64);
                if d < dist[v] {
                    dist[v] = d;
                }
            }
        }
    }

    #[test]
    fn open_grid_length_is_octile() {
        let (w, h, cost) = parse(&["..........", "..........", "..........", "..........", ".........."]);
        let r = run(w, h, &cost, (0, 0), (9, 4)).unwrap();
        let expect = 5.0 + 4.0 * SQRT2;
        assert!((r.cost - expect).abs() < 1e-12 && (length(w, &r.path) - expect).abs() < 1e-12);
        assert_eq!(r.path.first(), Some(&0));
        assert_eq!(r.path.last(), Some(&(4 * w + 9)));
    }

    #[test]
    fn wall_with_a_gap_known_length() {
        // Start bottom-left (0,0), goal bottom-right (6,0); wall at column 3 except the top row.
        let (w, h, cost) = parse(&[".......", "...#...", "...#...", "...#..."]);
        let r = run(w, h, &cost, (0, 0), (6, 0)).unwrap();
        // The gap (3,3) can only be entered straight (the diagonals from (2,2)/(4,2) would cut
        // the wall's corner): (0,0)→(2,3) octile 2√2+1, (2,3)→(4,3) 2, (4,3)→(6,0) 2√2+1.
        let expect = 4.0 * SQRT2 + 4.0;
        assert!((r.cost - expect).abs() < 1e-12, "{}", r.cost);
        assert!((length(w, &r.path) - expect).abs() < 1e-12);
    }

    #[test]
    fn no_corner_cutting_between_diagonal_blocks() {
        // Two blocks touching at a corner: the diagonal gap between them must not be used.
        let (w, h, cost) = parse(&["#.", ".#"]);
        assert_eq!(
            run(w, h, &cost, (0, 0), (1, 1)),
            Err(SearchError::NoPath { expansions: 1 })
        );
        let (w, h, cost) = parse(&["...", "#..", ".#."]);
        // (0,0) is boxed in by (1,0) and (0,1): no path.
        assert!(matches!(
            run(w, h, &cost, (0, 0), (2, 2)),
            Err(SearchError::NoPath { .. })
        ));
    }

    #[test]
    fn inflated_start_can_escape_but_path_never_enters() {
        // 1-D corridor of clearances; min clearance 2.
        let w = 7;
        let cost = vec![1.0f32; w];
        let clearance = [0.5f32, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0];
        let grid = SearchGrid {
            width: w,
            height: 1,
            cost: &cost,
            clearance: &clearance,
            min_clearance: 2.0,
            moves: None,
            id: None,
            landmarks: None,
        };
        let mut ws = Workspace::new();
        assert_eq!(search(&grid, 0, 3, &mut ws, None).unwrap().path, vec![0, 1, 2, 3]);
        // Crossing cell 4 (clearance 1 < 2) from outside the zone is not allowed.
        assert!(matches!(
            search(&grid, 3, 6, &mut ws, None),
            Err(SearchError::NoPath { .. })
        ));
    }

    #[test]
    fn cancel_and_bad_indices() {
        let w = 100;
        let cost = vec![1.0f32; w * w];
        let clearance = vec![f32::INFINITY; w * w];
        let grid = SearchGrid {
            width: w,
            height: w,
            cost: &cost,
            clearance: &clearance,
            min_clearance: 0.0,
            moves: None,
            id: None,
            landmarks: None,
        };
        let stop = AtomicBool::new(true);
        // A heavy cost everywhere except nothing: make the search wide by pointing at a far goal.
        let r = search(&grid, 0, w * w - 1, &mut Workspace::new(), Some(&stop));
        // A straight diagonal needs only ~100 expansions, so it may finish before the poll.
        assert!(r.is_ok() || matches!(r, Err(SearchError::Cancelled { .. })));
        let blocked: Vec<f32> = (0..w * w)
            .map(|i| if i % w == 50 { f32::INFINITY } else { 1.0 })
            .collect();
        let grid = SearchGrid { cost: &blocked, ..grid };
        assert!(matches!(
            search(&grid, 0, 99, &mut Workspace::new(), Some(&stop)),
            Err(SearchError::Cancelled { expansions: 1024 })
        ));
        assert!(matches!(
            search(&grid, 0, w * w, &mut Workspace::new(), None),
            Err(SearchError::OutOfBounds { .. })
        ));
    }

    #[test]
    fn wrong_moves_length_is_reported() {
        let cost = vec![1.0f32; 6];
        let moves = vec![0u8; 5];
        let grid = SearchGrid {
            width: 3,
            height: 2,
            cost: &cost,
            clearance: &cost,
            min_clearance: 0.0,
            moves: Some(&moves),
            id: None,
            landmarks: None,
        };
        assert_eq!(
            search(&grid, 0, 5, &mut Workspace::new(), None),
            Err(SearchError::SizeMismatch {
                cost: 6,
                clearance: 6,
                moves: 5,
                landmarks: 6,
                expected: 6
            })
        );
        // A landmark table of another grid is refused the same way.
        let free = vec![1.0f32; 4];
        let small = SearchGrid {
            width: 2,
            height: 2,
            cost: &free,
            clearance: &free,
            moves: None,
            ..grid
        };
        let lm = Landmarks::build(&small, &precompute_moves(&small), 2).unwrap();
        let cost = vec![1.0f32; 6];
        let mismatched = SearchGrid {
            cost: &cost,
            clearance: &cost,
            moves: None,
            landmarks: Some(&lm),
            ..grid
        };
        assert!(matches!(
            search(&mismatched, 0, 5, &mut Workspace::new(), None),
            Err(SearchError::SizeMismatch {
                landmarks: 4,
                expected: 6,
                ..
            })
        ));
    }

    #[test]
    fn open_keys_order_like_f_then_h_then_index() {
        let mut rng = 12345u64;
        let mut entries = Vec::new();
        for i in 0..500u32 {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            // Few distinct values, so ties on f and on h are common.
            let f = ((rng >> 40) % 50) as f64 * 0.5;
            let h = ((rng >> 20) % 7) as f64;
            entries.push((f, h, (i * 7919) % 1000));
        }
        let mut by_key = entries.clone();
        by_key.sort_by_key(|(f, h, i)| open_key(*f, *h, *i));
        entries.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
        assert_eq!(by_key, entries);
    }

    /// The move rule spelled out cell by cell, as the module doc states it: the reference for
    /// [`precompute_moves`].
    fn moves_reference(grid: &SearchGrid, i: usize) -> u8 {
        let passable = |from: usize, to: usize| {
            let c = grid.clearance[to];
            grid.cost[to].is_finite()
                && (c >= grid.min_clearance || (grid.clearance[from] < grid.min_clearance && c >= grid.clearance[from]))
        };
        let (w, h) = (grid.width as isize, grid.height as isize);
        let (x, y) = ((i % grid.width) as isize, (i / grid.width) as isize);
        let ok = |dx: isize, dy: isize| {
            let (nx, ny) = (x + dx, y + dy);
            nx >= 0 && ny >= 0 && nx < w && ny < h && passable(i, (ny * w + nx) as usize)
        };
        let mut mask = 0u8;
        for (k, (dx, dy, _)) in MOVES.iter().enumerate() {
            if ok(*dx, *dy) && (*dx == 0 || *dy == 0 || (ok(*dx, 0) && ok(0, *dy))) {
                mask |= 1 << k;
            }
        }
        mask
    }

    #[test]
    fn move_masks_of_a_known_grid() {
        // Row 0 at the bottom: (1,1) is blocked, so from (0,0) only right and up, and the
        // diagonal (0,0)->(1,1) is out; from (2,2) the diagonal down-left is out too.
        let (w, h, cost) = parse(&["...", ".#.", "..."]);
        let clearance = vec![1.0f32; w * h];
        let grid = unclipped(w, h, &cost, &clearance, None);
        let m = precompute_moves(&grid);
        assert_eq!(m[0], 0b0000_0101);
        assert_eq!(m[2 * w + 2], 0b0000_1010);
        // (1,0), bottom middle: left, right only (up is blocked, so no diagonals up).
        assert_eq!(m[1], 0b0000_0011);
    }

    /// A grid with no clearance limit and no precomputed moves.
    pub(crate) fn unclipped<'a>(
        w: usize,
        h: usize,
        cost: &'a [f32],
        clearance: &'a [f32],
        id: Option<GridId>,
    ) -> SearchGrid<'a> {
        SearchGrid {
            width: w,
            height: h,
            cost,
            clearance,
            min_clearance: 0.0,
            moves: None,
            id,
            landmarks: None,
        }
    }

    #[test]
    fn workspace_reuse_gives_identical_results() {
        let (w, h, cost) = parse(&["....#.....", ".##.#.###.", ".#..#...#.", ".#.##..#..", "......#..."]);
        let clearance = vec![f32::INFINITY; w * h];
        let grid = unclipped(w, h, &cost, &clearance, None);
        let mut ws = Workspace::new();
        let a = search(&grid, 0, w * h - 1, &mut ws, None).unwrap();
        let _ = search(&grid, 5, 17, &mut ws, None);
        let b = search(&grid, 0, w * h - 1, &mut ws, None).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn loaded_grids_switch_and_generations_wrap() {
        let (w, h, cost) = parse(&["....#.....", ".##.#.###.", ".#..#...#.", ".#.##..#..", "......#..."]);
        let (_, _, other) = parse(&["..........", "...####...", "...#..#...", "......#...", ".........."]);
        let clearance = vec![f32::INFINITY; w * h];
        let a = unclipped(w, h, &cost, &clearance, Some(GridId::fresh()));
        let b = SearchGrid {
            cost: &other,
            id: Some(GridId::fresh()),
            ..a
        };
        let fresh = |g: &SearchGrid| search(g, 0, w * h - 1, &mut Workspace::new(), None);
        let (want_a, want_b) = (fresh(&a), fresh(&b));
        assert_ne!(want_a, want_b);
        let mut ws = Workspace::new();
        for _ in 0..3 {
            assert_eq!(search(&a, 0, w * h - 1, &mut ws, None), want_a);
            assert_eq!(search(&a, 0, w * h - 1, &mut ws, None), want_a);
            assert_eq!(search(&b, 0, w * h - 1, &mut ws, None), want_b);
        }
        // The stamp is about to wrap: stale stamps are cleared, not mistaken for this query's.
        ws.generation = MAX_GENERATION - 1;
        for _ in 0..4 {
            assert_eq!(search(&b, 0, w * h - 1, &mut ws, None), want_b);
        }
        assert!(ws.generation < 4);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// The row sweep gives the masks of the rule spelled out cell by cell, including
        /// non-finite clearances and thresholds.
        #[test]
        fn move_masks_match_the_reference(
            w in 1usize..12,
            h in 1usize..12,
            seed in proptest::collection::vec(0u8..10, 144),
            clear in proptest::collection::vec(0u8..9, 144),
            min_clearance in prop_oneof![0u8..5, Just(200)],
        ) {
            let n = w * h;
            let cost: Vec<f32> = (0..n).map(|i| if seed[i] == 0 { f32::INFINITY } else { 1.0 + seed[i] as f32 }).collect();
            let special = [f32::NAN, f32::NEG_INFINITY, f32::INFINITY];
            let clearance: Vec<f32> = (0..n).map(|i| special.get(clear[i] as usize).copied().unwrap_or(clear[i] as f32 - 3.0)).collect();
            let min_clearance = if min_clearance == 200 { f32::NAN } else { min_clearance as f32 - 1.0 };
            let grid = SearchGrid { width: w, height: h, cost: &cost, clearance: &clearance, min_clearance, moves: None, id: None, landmarks: None };
            let want: Vec<u8> = (0..n).map(|i| moves_reference(&grid, i)).collect();
            prop_assert_eq!(precompute_moves(&grid), want);
        }

        /// Precomputed move masks are only a speed-up: with random costs, clearances and an
        /// inflation threshold (so starts inside the zone escape), results are identical.
        #[test]
        fn precomputed_moves_change_nothing(
            w in 2usize..12,
            h in 2usize..12,
            seed in proptest::collection::vec(0u8..10, 144),
            clear in proptest::collection::vec(0u8..6, 144),
            min_clearance in 0u8..4,
            s in 0usize..144,
            g in 0usize..144,
        ) {
            let n = w * h;
            let cost: Vec<f32> = (0..n).map(|i| if seed[i] == 0 { f32::INFINITY } else { 1.0 + seed[i] as f32 * 0.3 }).collect();
            let clearance: Vec<f32> = (0..n).map(|i| clear[i] as f32).collect();
            let grid = SearchGrid { width: w, height: h, cost: &cost, clearance: &clearance, min_clearance: min_clearance as f32, moves: None, id: None, landmarks: None };
            let moves = precompute_moves(&grid);
            let fast = SearchGrid { moves: Some(&moves), id: Some(GridId::fresh()), ..grid };
            let (s, g) = (s % n, g % n);
            let mut ws = Workspace::new();
            let a = search(&grid, s, g, &mut ws, None);
            let b = search(&fast, s, g, &mut ws, None);
            prop_assert_eq!(a, b);
        }

        /// Unit costs: the A* path is as long as the 8-connected optimum (Dijkstra reference).
        /// Random costs ≥ 1: the A* cost equals Dijkstra's (admissible heuristic).
        #[test]
        fn matches_dijkstra(w in 2usize..14, h in 2usize..14, seed in proptest::collection::vec(0u8..10, 196), weighted in proptest::bool::ANY) {
            let cost: Vec<f32> = (0..w * h).map(|i| match seed[i] { 0 | 1 => f32::INFINITY, v if weighted => 1.0 + v as f32 * 0.7, _ => 1.0 }).collect();
            let (s, g) = (0, w * h - 1);
            let mut cost = cost;
            cost[s] = 1.0;
            cost[g] = 1.0;
            let clearance = vec![f32::INFINITY; w * h];
            let grid = SearchGrid { width: w, height: h, cost: &cost, clearance: &clearance, min_clearance: 0.0, moves: None, id: None, landmarks: None };
            let r = search(&grid, s, g, &mut Workspace::new(), None);
            match (dijkstra(w, h, &cost, s, g), r) {
                (None, Err(SearchError::NoPath { .. })) => {}
                (Some(d), Ok(r)) => {
                    prop_assert!((r.cost - d).abs() < 1e-9, "A* {} vs Dijkstra {d}", r.cost);
                    if !weighted {
                        prop_assert!((length(w, &r.path) - d).abs() < 1e-9);
                    }
                }
                (d, r) => prop_assert!(false, "Dijkstra {d:?} vs A* {r:?}"),
            }
        }
    }
}
