//! The paper's global planner: A* whose cost adds a clearance term from a distance field,
//! f(n) = g(n) + h(n) + d(n) (equation 1), with robot-radius inflation, an unknown-cell policy
//! and optional clearance-preserving smoothing.
//!
//! Entry points: build a [`PlanningMap`] once per map (it computes the distance field with the
//! configured [`DistanceMethod`] and the per-cell cost factors), then call
//! [`PlanningMap::plan`] (world meters) or [`PlanningMap::plan_cells`] for each query with a
//! reused [`Workspace`]. Tunables are in [`PlannerParams`].
//!
//! # The distance term d(n)
//! The original code adds `250·(max D − D(n))` per node (ORIGINAL_CODE.md §5), with D in
//! cells of 20 cm. That term is unbounded in scale: it depends on the map's largest open space
//! (`max D`) and its cell size, so the same weight behaves differently on every map, and it
//! charges every cell that is not at the single most open spot, so paths bend towards big rooms
//! and the search degenerates towards Dijkstra. Here the term is a per-meter cost factor
//!
//! `c(n) = 1 + w · φ(x)`, `x = max(0, D(n) − r)`, with [`DistanceShape`] φ (default quadratic):
//! `φ(x) = max(0, 1 − x/s)²`,
//!
//! with `r` the inflation radius and `s` the decay distance in meters. A step costs its length
//! times the mean factor of its two cells (see `crate::nav::astar`). So: d(n) is in meters,
//! independent of map size and resolution; it is bounded (`c ≤ 1 + w`), which keeps the octile
//! heuristic informative; it is zero beyond `s` of clearance, so in open space paths are simply
//! shortest; and the quadratic is flat at `s` and steepest against the walls. With `w = 0` the
//! planner is a plain shortest-path A*.
//!
//! # Search effort
//! The octile heuristic counts every cell at factor 1, so wherever the path runs within
//! `r + s` of a wall it underestimates and A* explores more than a plain shortest-path search.
//! Bounding `c` keeps that in check: on the Willow Garage map (1165 x 945 cells of 5 cm,
//! 325 676 safe cells), the corner-to-corner query expands 227 510 cells with the default
//! weight 3 against 149 705 with weight 0: 1.5x, where an unbounded term would approach the
//! Dijkstra flood of every reachable cell. (Measured with `dpoom bench planning plan`.)
//! The octile distance still ignores walls; with `PlannerParams::landmarks` (default 4) a
//! map keeps landmark lower bounds (`crate::nav::landmarks`) that follow them: the same query
//! then expands 65 612 cells, with the same cost.
//!
//! # Clearance and inflation
//! The distance field is measured between cell centres; a cell's clearance is taken as
//! `D − resolution/2` (to the edge of the nearest obstacle cell). Cells with clearance below
//! `r` are the inflated zone: the start may lie there (the search may back out of it), the goal
//! may not.
//!
//! # Smoothing
//! Greedy string pulling on the grid path: from each anchor, the path jumps to the farthest
//! later path cell whose straight segment (every cell it touches) is passable, outside the
//! inflated zone, and keeps at least the smallest clearance of the path section it replaces.
//! The result is never longer and its clearance is never lower than the grid path's.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::astar::{precompute_moves, search, GridId, SearchError, SearchGrid, Workspace};
use super::distance::{DistanceField, DistanceMethod};
use super::geom::Point2;
use super::grid::{Cell, CellState, OccupancyGrid};
use super::landmarks::{Landmarks, MAX_LANDMARKS};
use crate::config::{check_range, ConfigError};

/// What the planner does with unknown cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum UnknownPolicy {
    /// Unknown is an obstacle (also for the distance field). Safe default for laser maps whose
    /// outside is unknown.
    #[default]
    Blocked,
    /// Unknown is free space.
    Free,
    /// Unknown is passable at `unknown_cost_factor` times the cost, and not an obstacle in the
    /// distance field (for exploring partially built maps).
    Penalized,
}

/// The shape φ of the clearance cost (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DistanceShape {
    /// `max(0, 1 − x/s)`
    Linear,
    /// `max(0, 1 − x/s)²`
    #[default]
    Quadratic,
    /// `exp(−x/s)`, ROS costmap-like; never exactly zero.
    Exponential,
}

impl DistanceShape {
    /// φ(x) for `x` meters beyond the inflation radius and decay distance `s` meters.
    pub fn eval(self, x_m: f64, s_m: f64) -> f64 {
        let x = x_m.max(0.0);
        match self {
            DistanceShape::Linear => (1.0 - x / s_m).max(0.0),
            DistanceShape::Quadratic => (1.0 - x / s_m).max(0.0).powi(2),
            DistanceShape::Exponential => (-x / s_m).exp(),
        }
    }
}

/// Global-planner tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerParams {
    /// Weight `w` of the clearance cost (dimensionless; 0 = plain shortest path).
    pub distance_weight: f64,
    pub distance_shape: DistanceShape,
    /// Decay distance `s` of the clearance cost, meters beyond the inflation radius.
    pub distance_decay_m: f64,
    /// Robot radius `r` for inflation, meters (DPoom's circumscribed radius, 0.235 m).
    pub inflation_radius_m: f64,
    pub unknown_policy: UnknownPolicy,
    /// Cost multiplier of unknown cells under [`UnknownPolicy::Penalized`].
    pub unknown_cost_factor: f64,
    /// Shorten the grid path by clearance-preserving string pulling.
    pub smooth: bool,
    pub distance_method: DistanceMethod,
    /// Landmarks for the search's heuristic (`crate::nav::landmarks`), built once per planning
    /// map; 0 for plain octile A*. Same paths and costs; on a building map a fraction of the
    /// expansions, for `count + 1` floods of the map when it is prepared.
    pub landmarks: usize,
}

impl Default for PlannerParams {
    fn default() -> Self {
        Self {
            distance_weight: 3.0,
            distance_shape: DistanceShape::Quadratic,
            distance_decay_m: 0.8,
            inflation_radius_m: 0.235,
            unknown_policy: UnknownPolicy::Blocked,
            unknown_cost_factor: 3.0,
            smooth: true,
            distance_method: DistanceMethod::Edt,
            landmarks: 4,
        }
    }
}

impl PlannerParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("planner.distance_weight", self.distance_weight, 0.0, 1000.0)?;
        check_range("planner.distance_decay_m", self.distance_decay_m, 0.01, 50.0)?;
        check_range("planner.inflation_radius_m", self.inflation_radius_m, 0.0, 5.0)?;
        check_range("planner.unknown_cost_factor", self.unknown_cost_factor, 1.0, 1000.0)?;
        check_range("planner.landmarks", self.landmarks as f64, 0.0, MAX_LANDMARKS as f64)?;
        Ok(())
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlanError {
    #[error("start ({x_m:.3}, {y_m:.3}) m is outside the map")]
    StartOutside { x_m: f64, y_m: f64 },
    #[error("goal ({x_m:.3}, {y_m:.3}) m is outside the map")]
    GoalOutside { x_m: f64, y_m: f64 },
    #[error("start cell ({col}, {row}) is not passable ({state:?})")]
    StartOccupied { col: usize, row: usize, state: CellState },
    #[error("goal cell ({col}, {row}) is not passable ({state:?})")]
    GoalOccupied { col: usize, row: usize, state: CellState },
    #[error(
        "goal cell ({col}, {row}) has {clearance_m:.3} m clearance, less than the {radius_m:.3} m inflation radius"
    )]
    GoalTooClose {
        col: usize,
        row: usize,
        clearance_m: f64,
        radius_m: f64,
    },
    #[error("no path from start to goal ({expansions} cells explored)")]
    NoPath { expansions: usize },
    #[error("planning cancelled after {expansions} expansions")]
    Cancelled { expansions: usize },
}

/// A planned path.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The grid path, start to goal.
    pub cells: Vec<Cell>,
    /// The path to follow (after smoothing, if on), world meters, start to goal cell centres.
    pub waypoints: Vec<Point2<f64>>,
    /// Length of `waypoints`, meters.
    pub length_m: f64,
    /// Length of `cells`, in cells.
    pub grid_length_cells: f64,
    /// A* cost of the grid path, meters (equals its length when the weight is 0).
    pub cost_m: f64,
    pub expansions: usize,
    /// Smallest clearance along `waypoints` (every cell they touch), meters.
    pub min_clearance_m: f64,
}

/// A map prepared for planning: the grid, its distance field and the per-cell costs.
#[derive(Debug, Clone)]
pub struct PlanningMap {
    grid: OccupancyGrid,
    field: DistanceField,
    params: PlannerParams,
    cost: Vec<f32>,
    /// `D − resolution/2`, in cells.
    clearance_cells: Vec<f32>,
    /// The search's move masks (`crate::nav::astar::precompute_moves`), once per map.
    moves: Vec<u8>,
    /// Lets a reused workspace keep this map loaded (clones share it: same contents).
    grid_id: GridId,
    /// The heuristic's landmark table (`params.landmarks` of them; shared by clones).
    landmarks: Option<Arc<Landmarks>>,
}

fn obstacle_rule(policy: UnknownPolicy) -> impl Fn(CellState) -> bool {
    move |s| s == CellState::Occupied || (s == CellState::Unknown && policy == UnknownPolicy::Blocked)
}

impl PlanningMap {
    /// Computes the distance field with `params.distance_method` and the costs.
    pub fn new(grid: OccupancyGrid, params: &PlannerParams) -> Self {
        let field = DistanceField::from_grid(&grid, params.distance_method, obstacle_rule(params.unknown_policy));
        Self::with_field(grid, field, params)
    }

    /// Uses a distance field computed elsewhere (it must belong to `grid` and follow the same
    /// unknown-cell policy).
    pub fn with_field(grid: OccupancyGrid, field: DistanceField, params: &PlannerParams) -> Self {
        assert_eq!(field.limits(), grid.limits(), "distance field must match the grid");
        let res = grid.resolution_m();
        let is_obstacle = obstacle_rule(params.unknown_policy);
        let (cost, clearance_cells): (Vec<f32>, Vec<f32>) = grid
            .cells()
            .iter()
            .zip(field.values_m())
            .map(|(s, d)| {
                let clearance_m = d - 0.5 * res;
                if is_obstacle(*s) {
                    return (f32::INFINITY, clearance_m.max(0.0) as f32 / res as f32);
                }
                let phi = params
                    .distance_shape
                    .eval(clearance_m - params.inflation_radius_m, params.distance_decay_m);
                let mut c = 1.0 + params.distance_weight * phi;
                if *s == CellState::Unknown && params.unknown_policy == UnknownPolicy::Penalized {
                    c *= params.unknown_cost_factor;
                }
                (c as f32, (clearance_m / res) as f32)
            })
            .unzip();
        let lim = grid.limits();
        let sg = SearchGrid {
            width: lim.width,
            height: lim.height,
            cost: &cost,
            clearance: &clearance_cells,
            min_clearance: (params.inflation_radius_m / lim.resolution_m) as f32,
            moves: None,
            id: None,
            landmarks: None,
        };
        let moves = precompute_moves(&sg);
        let landmarks = Landmarks::build(&sg, &moves, params.landmarks).map(Arc::new);
        Self {
            grid,
            field,
            params: params.clone(),
            cost,
            clearance_cells,
            moves,
            grid_id: GridId::fresh(),
            landmarks,
        }
    }

    /// The same map with other parameters; the distance field is reused when the method and
    /// the unknown policy's notion of obstacle are unchanged.
    pub fn reweighted(&self, params: &PlannerParams) -> Self {
        let same_obstacles =
            (self.params.unknown_policy == UnknownPolicy::Blocked) == (params.unknown_policy == UnknownPolicy::Blocked);
        if same_obstacles && self.params.distance_method == params.distance_method {
            Self::with_field(self.grid.clone(), self.field.clone(), params)
        } else {
            Self::new(self.grid.clone(), params)
        }
    }

    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }
    pub fn field(&self) -> &DistanceField {
        &self.field
    }
    pub fn params(&self) -> &PlannerParams {
        &self.params
    }
    /// The heuristic's landmark table, when `params.landmarks > 0` and the map has free cells.
    pub fn landmarks(&self) -> Option<&Landmarks> {
        self.landmarks.as_deref()
    }

    /// Clearance of a cell in meters (distance to the nearest obstacle cell's edge).
    pub fn clearance_m(&self, c: Cell) -> Option<f64> {
        self.grid
            .limits()
            .index(c)
            .map(|i| self.clearance_cells[i] as f64 * self.grid.resolution_m())
    }

    fn min_clearance_cells(&self) -> f32 {
        (self.params.inflation_radius_m / self.grid.resolution_m()) as f32
    }

    /// Whether a cell can be driven through: not an obstacle and outside the inflated zone.
    pub fn is_safe(&self, c: Cell) -> bool {
        self.grid
            .limits()
            .index(c)
            .is_some_and(|i| self.cost[i].is_finite() && self.clearance_cells[i] >= self.min_clearance_cells())
    }

    /// Plans between two world points (meters).
    pub fn plan(
        &self,
        start: Point2<f64>,
        goal: Point2<f64>,
        ws: &mut Workspace,
        cancel: Option<&AtomicBool>,
    ) -> Result<Plan, PlanError> {
        let lim = self.grid.limits();
        let s = lim.cell_of(start).ok_or(PlanError::StartOutside {
            x_m: start.x,
            y_m: start.y,
        })?;
        let g = lim.cell_of(goal).ok_or(PlanError::GoalOutside {
            x_m: goal.x,
            y_m: goal.y,
        })?;
        self.plan_cells(s, g, ws, cancel)
    }

    /// Plans between two cells.
    pub fn plan_cells(
        &self,
        start: Cell,
        goal: Cell,
        ws: &mut Workspace,
        cancel: Option<&AtomicBool>,
    ) -> Result<Plan, PlanError> {
        let lim = *self.grid.limits();
        let si = lim.index(start).ok_or_else(|| {
            let p = cell_corner(&lim, start);
            PlanError::StartOutside { x_m: p.x, y_m: p.y }
        })?;
        let gi = lim.index(goal).ok_or_else(|| {
            let p = cell_corner(&lim, goal);
            PlanError::GoalOutside { x_m: p.x, y_m: p.y }
        })?;
        if !self.cost[si].is_finite() {
            return Err(PlanError::StartOccupied {
                col: start.col,
                row: start.row,
                state: self.grid.cells()[si],
            });
        }
        if !self.cost[gi].is_finite() {
            return Err(PlanError::GoalOccupied {
                col: goal.col,
                row: goal.row,
                state: self.grid.cells()[gi],
            });
        }
        let minc = self.min_clearance_cells();
        if self.clearance_cells[gi] < minc {
            return Err(PlanError::GoalTooClose {
                col: goal.col,
                row: goal.row,
                clearance_m: self.clearance_cells[gi] as f64 * lim.resolution_m,
                radius_m: self.params.inflation_radius_m,
            });
        }
        let sg = SearchGrid {
            width: lim.width,
            height: lim.height,
            cost: &self.cost,
            clearance: &self.clearance_cells,
            min_clearance: minc,
            moves: Some(&self.moves),
            id: Some(self.grid_id),
            landmarks: self.landmarks.as_deref(),
        };
        let found = search(&sg, si, gi, ws, cancel).map_err(|e| match e {
            SearchError::NoPath { expansions } => PlanError::NoPath { expansions },
            SearchError::Cancelled { expansions } => PlanError::Cancelled { expansions },
            // Indices and sizes were checked above; report as no path rather than panic.
            SearchError::OutOfBounds { .. } | SearchError::SizeMismatch { .. } => PlanError::NoPath { expansions: 0 },
        })?;
        let cells: Vec<Cell> = found.path.iter().map(|i| lim.cell_at_index(*i)).collect();
        let grid_length_cells = polyline_len(cells.iter().map(|c| Point2::new(c.col as f64, c.row as f64)));
        let kept = if self.params.smooth {
            self.smooth(&cells)
        } else {
            cells.clone()
        };
        let waypoints: Vec<Point2<f64>> = kept.iter().map(|c| lim.center_of(*c)).collect();
        let min_clearance_m = kept
            .windows(2)
            .flat_map(|p| segment_cells(p[0], p[1]))
            .chain(kept.first().copied())
            .filter_map(|c| self.clearance_m(c))
            .fold(f64::INFINITY, f64::min);
        Ok(Plan {
            length_m: polyline_len(waypoints.iter().copied()),
            waypoints,
            cells,
            grid_length_cells,
            cost_m: found.cost * lim.resolution_m,
            expansions: found.expansions,
            min_clearance_m,
        })
    }

    /// Greedy clearance-preserving string pulling (see the module doc). Keeps both ends.
    pub fn smooth(&self, cells: &[Cell]) -> Vec<Cell> {
        if cells.len() <= 2 {
            return cells.to_vec();
        }
        let lim = self.grid.limits();
        let clear = |c: Cell| lim.index(c).map_or(f32::NEG_INFINITY, |i| self.clearance_cells[i]);
        let mut out = vec![cells[0]];
        let mut anchor = 0;
        while anchor + 1 < cells.len() {
            let mut best = anchor + 1;
            let mut section_min = clear(cells[anchor]).min(clear(cells[best]));
            for j in anchor + 2..cells.len() {
                section_min = section_min.min(clear(cells[j]));
                // Every touched cell keeps the section's smallest clearance. Path cells are
                // outside the inflated zone except where the start escapes from it, so this
                // also keeps the segment out of that zone wherever the path was.
                let ok = segment_cells(cells[anchor], cells[j]).all(|c| {
                    lim.index(c)
                        .is_some_and(|i| self.cost[i].is_finite() && self.clearance_cells[i] >= section_min)
                });
                if ok {
                    best = j;
                } else {
                    break;
                }
            }
            out.push(cells[best]);
            anchor = best;
        }
        out
    }

    /// Whether the straight segment between two world points touches only safe cells (for
    /// the follower's "path blocked" check).
    pub fn segment_is_safe(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        let lim = self.grid.limits();
        match (lim.cell_of(a), lim.cell_of(b)) {
            (Some(ca), Some(cb)) => segment_cells(ca, cb).all(|c| self.is_safe(c)),
            _ => false,
        }
    }
}

fn cell_corner(lim: &super::grid::MapLimits, c: Cell) -> Point2<f64> {
    Point2::new(
        lim.origin_x_m + c.col as f64 * lim.resolution_m,
        lim.origin_y_m + c.row as f64 * lim.resolution_m,
    )
}

fn polyline_len(points: impl Iterator<Item = Point2<f64>>) -> f64 {
    let mut last: Option<Point2<f64>> = None;
    let mut len = 0.0;
    for p in points {
        if let Some(l) = last {
            len += (p - l).norm();
        }
        last = Some(p);
    }
    len
}

/// Every cell touched by the segment between two cell centres (a supercover: where the
/// segment passes exactly through a cell corner, both side cells are included).
pub fn segment_cells(a: Cell, b: Cell) -> impl Iterator<Item = Cell> {
    let (x0, y0, x1, y1) = (a.col as i64, a.row as i64, b.col as i64, b.row as i64);
    let (dx, dy) = ((x1 - x0).abs(), (y1 - y0).abs());
    let (sx, sy) = ((x1 - x0).signum(), (y1 - y0).signum());
    let mut out = Vec::with_capacity((dx + dy + 1) as usize);
    let (mut x, mut y) = (x0, y0);
    out.push(a);
    // Walk with integer error terms: compare crossings of vertical vs horizontal cell edges.
    let (mut ix, mut iy) = (0i64, 0i64);
    while ix < dx || iy < dy {
        // Crossing "times" (scaled): next vertical edge at (2ix+1)/(2dx), horizontal (2iy+1)/(2dy).
        let lhs = (2 * ix + 1) * dy;
        let rhs = (2 * iy + 1) * dx;
        if lhs == rhs {
            // Through a corner: include both side cells, then the diagonal.
            out.push(Cell::new((x + sx) as usize, y as usize));
            out.push(Cell::new(x as usize, (y + sy) as usize));
            x += sx;
            y += sy;
            ix += 1;
            iy += 1;
        } else if lhs < rhs {
            x += sx;
            ix += 1;
        } else {
            y += sy;
            iy += 1;
        }
        out.push(Cell::new(x as usize, y as usize));
    }
    out.into_iter()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::grid::MapLimits;

    /// Text rows, top first: `#` occupied, `?` unknown, `.` free. 0.1 m cells at origin 0.
    fn grid(rows: &[&str]) -> OccupancyGrid {
        let (h, w) = (rows.len(), rows[0].len());
        let mut g = OccupancyGrid::new(MapLimits::new(w, h, 0.1, 0.0, 0.0), CellState::Free);
        for (r, line) in rows.iter().enumerate() {
            for (c, ch) in line.chars().enumerate() {
                let s = match ch {
                    '#' => CellState::Occupied,
                    '?' => CellState::Unknown,
                    _ => CellState::Free,
                };
                g.set(Cell::new(c, h - 1 - r), s);
            }
        }
        g
    }

    fn plain() -> PlannerParams {
        PlannerParams {
            distance_weight: 0.0,
            inflation_radius_m: 0.0,
            smooth: false,
            ..PlannerParams::default()
        }
    }

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        PlannerParams::default().validate().unwrap();
        let e = PlannerParams {
            distance_weight: -1.0,
            ..Default::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("planner.distance_weight") && e.contains("-1"), "{e}");
    }

    #[test]
    fn segment_cells_supercover() {
        let v: Vec<Cell> = segment_cells(Cell::new(0, 0), Cell::new(2, 2)).collect();
        assert_eq!(
            v,
            vec![
                Cell::new(0, 0),
                Cell::new(1, 0),
                Cell::new(0, 1),
                Cell::new(1, 1),
                Cell::new(2, 1),
                Cell::new(1, 2),
                Cell::new(2, 2)
            ]
        );
        let v: Vec<Cell> = segment_cells(Cell::new(3, 1), Cell::new(0, 1)).collect();
        assert_eq!(
            v,
            vec![Cell::new(3, 1), Cell::new(2, 1), Cell::new(1, 1), Cell::new(0, 1)]
        );
        let v: Vec<Cell> = segment_cells(Cell::new(0, 0), Cell::new(1, 3)).collect();
        // Passes exactly through the corner (1, 2) of four cells: both side cells are touched.
        assert_eq!(
            v,
            vec![
                Cell::new(0, 0),
                Cell::new(0, 1),
                Cell::new(1, 1),
                Cell::new(0, 2),
                Cell::new(1, 2),
                Cell::new(1, 3)
            ]
        );
    }

    #[test]
    fn plain_astar_length_is_the_8_connected_optimum() {
        // A U-shaped wall; the optimum around it is computed by hand below.
        let g = grid(&[
            "..........",
            "..######..",
            ".......#..",
            ".......#..",
            "..######..",
            "..........",
        ]);
        let map = PlanningMap::new(g, &plain());
        // From (4,2) inside the U to (4,5) above it (grid rows from the bottom).
        let p = map
            .plan_cells(Cell::new(4, 2), Cell::new(4, 5), &mut Workspace::new(), None)
            .unwrap();
        // The U opens to the left. Optimal: (4,2)→(2,2) 2, (2,2)→(1,3) √2, then (1,3)→(1,5)
        // must be two straight steps (the diagonal to (2,5) would cut the wall corner at
        // (2,4)), then (1,5)→(4,5) 3: total 7 + √2 cells.
        let expect = 7.0 + std::f64::consts::SQRT_2;
        assert!((p.grid_length_cells - expect).abs() < 1e-9, "{}", p.grid_length_cells);
        assert!((p.length_m - expect * 0.1).abs() < 1e-9);
        assert!((p.cost_m - expect * 0.1).abs() < 1e-9);
    }

    #[test]
    fn errors_are_typed() {
        let g = grid(&["....", ".#..", "....", "...?"]);
        let map = PlanningMap::new(g, &plain());
        let mut ws = Workspace::new();
        assert!(matches!(
            map.plan(Point2::new(-1.0, 0.0), Point2::new(0.05, 0.05), &mut ws, None),
            Err(PlanError::StartOutside { .. })
        ));
        assert!(matches!(
            map.plan(Point2::new(0.05, 0.05), Point2::new(0.05, 9.0), &mut ws, None),
            Err(PlanError::GoalOutside { .. })
        ));
        assert!(matches!(
            map.plan_cells(Cell::new(1, 2), Cell::new(0, 0), &mut ws, None),
            Err(PlanError::StartOccupied { col: 1, row: 2, .. })
        ));
        assert!(matches!(
            map.plan_cells(Cell::new(0, 0), Cell::new(3, 0), &mut ws, None),
            Err(PlanError::GoalOccupied {
                state: CellState::Unknown,
                ..
            })
        ));
        let walled = PlanningMap::new(grid(&["..#..", "..#..", "..#.."]), &plain());
        assert!(matches!(
            walled.plan_cells(Cell::new(0, 0), Cell::new(4, 0), &mut ws, None),
            Err(PlanError::NoPath { .. })
        ));
        let inflated = PlanningMap::new(
            grid(&["......", "......", "#.....", "......"]),
            &PlannerParams {
                inflation_radius_m: 0.2,
                ..plain()
            },
        );
        assert!(matches!(
            inflated.plan_cells(Cell::new(5, 0), Cell::new(1, 1), &mut ws, None),
            Err(PlanError::GoalTooClose { .. })
        ));
        // The start may be inside the inflated zone.
        assert!(inflated
            .plan_cells(Cell::new(1, 1), Cell::new(5, 3), &mut ws, None)
            .is_ok());
    }

    #[test]
    fn unknown_policies() {
        let rows = ["..?..", "..?..", "..?.."];
        let mut ws = Workspace::new();
        let blocked = PlanningMap::new(grid(&rows), &plain());
        assert!(matches!(
            blocked.plan_cells(Cell::new(0, 0), Cell::new(4, 0), &mut ws, None),
            Err(PlanError::NoPath { .. })
        ));
        let free = PlanningMap::new(
            grid(&rows),
            &PlannerParams {
                unknown_policy: UnknownPolicy::Free,
                ..plain()
            },
        );
        let p = free
            .plan_cells(Cell::new(0, 0), Cell::new(4, 0), &mut ws, None)
            .unwrap();
        assert!((p.cost_m - 0.4).abs() < 1e-9);
        let pen = PlanningMap::new(
            grid(&rows),
            &PlannerParams {
                unknown_policy: UnknownPolicy::Penalized,
                unknown_cost_factor: 3.0,
                ..plain()
            },
        );
        let p = pen.plan_cells(Cell::new(0, 0), Cell::new(4, 0), &mut ws, None).unwrap();
        // Two half-steps into and out of the unknown cell cost 3x: 0.1·(1+3)/2·2 + 0.2.
        assert!((p.cost_m - 0.6).abs() < 1e-6, "{}", p.cost_m);
    }

    #[test]
    fn distance_weight_keeps_the_path_away_from_walls() {
        // A 9-cell-wide corridor with the start and goal next to the bottom wall.
        let mut rows = vec!["##############################"];
        rows.extend(std::iter::repeat_n("..............................", 9));
        rows.push("##############################");
        let g = grid(&rows);
        let base = PlannerParams {
            inflation_radius_m: 0.0,
            smooth: false,
            ..PlannerParams::default()
        };
        let mut ws = Workspace::new();
        let (s, e) = (Cell::new(0, 2), Cell::new(29, 2));
        let plain_map = PlanningMap::new(
            g.clone(),
            &PlannerParams {
                distance_weight: 0.0,
                ..base.clone()
            },
        );
        let p0 = plain_map.plan_cells(s, e, &mut ws, None).unwrap();
        let modified = PlanningMap::new(
            g,
            &PlannerParams {
                distance_weight: 10.0,
                ..base
            },
        );
        let p1 = modified.plan_cells(s, e, &mut ws, None).unwrap();
        let mean_row = |p: &Plan| p.cells.iter().map(|c| c.row as f64).sum::<f64>() / p.cells.len() as f64;
        assert!(
            mean_row(&p1) > mean_row(&p0) + 1.0,
            "{} vs {}",
            mean_row(&p1),
            mean_row(&p0)
        );
        let best = |m: &PlanningMap, p: &Plan| p.cells.iter().filter_map(|c| m.clearance_m(*c)).fold(0.0, f64::max);
        assert!(best(&modified, &p1) > best(&plain_map, &p0) + 0.1);
        assert!(p1.length_m >= p0.length_m);
    }

    #[test]
    fn smoothing_shortens_without_losing_clearance() {
        let g = grid(&[
            "....................",
            "....................",
            "......#######.......",
            "......#######.......",
            "....................",
            "....................",
        ]);
        let params = PlannerParams {
            distance_weight: 2.0,
            inflation_radius_m: 0.1,
            smooth: false,
            ..PlannerParams::default()
        };
        let map = PlanningMap::new(g, &params);
        let mut ws = Workspace::new();
        let raw = map
            .plan_cells(Cell::new(0, 2), Cell::new(19, 3), &mut ws, None)
            .unwrap();
        let smooth = map
            .reweighted(&PlannerParams { smooth: true, ..params })
            .plan_cells(Cell::new(0, 2), Cell::new(19, 3), &mut ws, None)
            .unwrap();
        assert!(smooth.waypoints.len() < raw.waypoints.len());
        assert!(smooth.length_m <= raw.length_m + 1e-12);
        assert!(
            smooth.min_clearance_m >= raw.min_clearance_m - 1e-9,
            "{} < {}",
            smooth.min_clearance_m,
            raw.min_clearance_m
        );
        assert_eq!(smooth.waypoints.first(), raw.waypoints.first());
        assert_eq!(smooth.waypoints.last(), raw.waypoints.last());
        for w in smooth.waypoints.windows(2) {
            assert!(map.segment_is_safe(w[0], w[1]));
        }
    }

    #[test]
    fn distance_methods_give_the_same_plain_length() {
        let g = grid(&[
            "..........",
            "..######..",
            ".......#..",
            ".......#..",
            "..######..",
            "..........",
        ]);
        let mut ws = Workspace::new();
        let lens: Vec<f64> = [DistanceMethod::Edt, DistanceMethod::Fmm1, DistanceMethod::Fmm2]
            .into_iter()
            .map(|m| {
                PlanningMap::new(
                    g.clone(),
                    &PlannerParams {
                        distance_method: m,
                        ..plain()
                    },
                )
                .plan_cells(Cell::new(4, 2), Cell::new(4, 5), &mut ws, None)
                .unwrap()
                .grid_length_cells
            })
            .collect();
        assert!(lens.iter().all(|l| (l - lens[0]).abs() < 1e-12));
    }
}
