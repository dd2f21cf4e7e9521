//! Probability grids for mapping and matching.
//!
//! - [`MatchGrid`]: a read-only grid of hit probabilities with nearest-cell and bicubic
//!   (Catmull-Rom) lookups and their gradient. It is what the scan matcher scores against, and
//!   is deliberately independent of how it was built: a submap's log-odds grid gives one, and the
//!   localization issue can build one from a saved map's likelihood field.
//! - [`LogOddsGrid`]: the mapping grid. It grows as scans arrive, ray-casts each scan (free cells
//!   along every beam, an occupied cell at every hit) with clamped log-odds, keeps a
//!   [`MatchGrid`] of the same cells up to date, and thresholds into the shared
//!   [`OccupancyGrid`].
//!
//! The matching view scores only occupancy: free and unknown cells both read
//! `unknown_probability`, so the cost is symmetric about a wall (see `LogOddsGrid::update`).
//!
//! Every cell is updated at most once per scan (hits win over misses), as Cartographer does, so
//! that the many rays crossing the cells next to the sensor do not count many times.

use serde::{Deserialize, Serialize};

use super::scan::Scan;
use crate::config::{check_range, ConfigError};
use crate::nav::geom::{Point2, Pose2};
use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};

/// How scans change cell beliefs and how beliefs become map states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridParams {
    /// Cell edge, meters.
    pub resolution_m: f64,
    /// Probability that a cell holding a beam's end is occupied (one observation), 0.5..1.
    pub hit_probability: f64,
    /// Probability that a cell a beam passed through is occupied (one observation), 0..0.5.
    pub miss_probability: f64,
    /// Lowest and highest probability a cell can reach (clamping keeps the map able to change).
    pub min_probability: f64,
    pub max_probability: f64,
    /// What the matcher reads for a cell never observed (low, so scans are not pulled into
    /// unknown space).
    pub unknown_probability: f64,
    /// At or above this probability a cell is `Occupied` in the exported map (map_server's
    /// `occupied_thresh`).
    pub occupied_threshold: f64,
    /// At or below this probability a cell is `Free` (map_server's `free_thresh`).
    pub free_threshold: f64,
}

impl Default for GridParams {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            hit_probability: 0.62,
            miss_probability: 0.45,
            min_probability: 0.12,
            max_probability: 0.97,
            unknown_probability: 0.1,
            occupied_threshold: 0.65,
            free_threshold: 0.25,
        }
    }
}

impl GridParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("slam.grid.resolution_m", self.resolution_m, 0.005, 1.0)?;
        check_range("slam.grid.hit_probability", self.hit_probability, 0.501, 0.999)?;
        check_range("slam.grid.miss_probability", self.miss_probability, 0.001, 0.499)?;
        check_range("slam.grid.min_probability", self.min_probability, 0.001, 0.499)?;
        check_range("slam.grid.max_probability", self.max_probability, 0.501, 0.999)?;
        check_range("slam.grid.unknown_probability", self.unknown_probability, 0.0, 1.0)?;
        check_range("slam.grid.occupied_threshold", self.occupied_threshold, 0.5, 1.0)?;
        check_range("slam.grid.free_threshold", self.free_threshold, 0.0, 0.5)?;
        Ok(())
    }
}

fn logit(p: f64) -> f32 {
    (p / (1.0 - p)).ln() as f32
}

fn probability_of(log_odds: f32) -> f32 {
    1.0 - 1.0 / (1.0 + log_odds.exp())
}

/// Hit probabilities on a grid, for scoring scans. Cells outside the grid read `unknown`.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchGrid {
    limits: MapLimits,
    prob: Vec<f32>,
    unknown: f32,
}

impl MatchGrid {
    /// A grid with every cell at `unknown`.
    pub fn new(limits: MapLimits, unknown: f32) -> Self {
        Self {
            prob: vec![unknown; limits.len()],
            limits,
            unknown,
        }
    }

    /// From probabilities in storage order (row 0 = lowest y); `None` when the length is wrong.
    pub fn from_probabilities(limits: MapLimits, prob: Vec<f32>, unknown: f32) -> Option<Self> {
        (prob.len() == limits.len()).then_some(Self { limits, prob, unknown })
    }

    pub fn limits(&self) -> &MapLimits {
        &self.limits
    }
    pub fn unknown(&self) -> f32 {
        self.unknown
    }
    pub fn probabilities(&self) -> &[f32] {
        &self.prob
    }

    /// The value of cell (col, row) given as signed indices; `unknown` outside.
    #[inline]
    pub fn at(&self, col: isize, row: isize) -> f32 {
        if col < 0 || row < 0 || col as usize >= self.limits.width || row as usize >= self.limits.height {
            return self.unknown;
        }
        self.prob[row as usize * self.limits.width + col as usize]
    }

    #[inline]
    fn set_index(&mut self, i: usize, p: f32) {
        self.prob[i] = p;
    }

    /// Signed cell coordinates (fractional, cell centres at integers) of a world point.
    #[inline]
    pub fn continuous_cell(&self, p: Point2<f64>) -> (f64, f64) {
        (
            (p.x - self.limits.origin_x_m) / self.limits.resolution_m - 0.5,
            (p.y - self.limits.origin_y_m) / self.limits.resolution_m - 0.5,
        )
    }

    /// The value of the cell containing `p`.
    #[inline]
    pub fn nearest(&self, p: Point2<f64>) -> f32 {
        let fx = (p.x - self.limits.origin_x_m) / self.limits.resolution_m;
        let fy = (p.y - self.limits.origin_y_m) / self.limits.resolution_m;
        self.at(fx.floor() as isize, fy.floor() as isize)
    }

    /// Catmull-Rom bicubic interpolation through the cell centres: the value at `p` and its
    /// gradient in probability per meter. Smooth (C1), so Gauss-Newton can follow it, which is
    /// why Cartographer's Ceres matcher interpolates bicubically rather than bilinearly.
    pub fn bicubic(&self, p: Point2<f64>) -> (f64, f64, f64) {
        let (u, v) = self.continuous_cell(p);
        let (i0, j0) = (u.floor(), v.floor());
        let (tx, ty) = (u - i0, v - j0);
        let (wx, dwx) = catmull_rom_weights(tx);
        let (wy, dwy) = catmull_rom_weights(ty);
        let (i0, j0) = (i0 as isize, j0 as isize);
        let (mut val, mut dx, mut dy) = (0.0, 0.0, 0.0);
        for (b, (wyb, dwyb)) in wy.iter().zip(dwy.iter()).enumerate() {
            let row = j0 - 1 + b as isize;
            let (mut r, mut rd) = (0.0, 0.0);
            for a in 0..4 {
                let s = self.at(i0 - 1 + a as isize, row) as f64;
                r += wx[a] * s;
                rd += dwx[a] * s;
            }
            val += wyb * r;
            dx += wyb * rd;
            dy += dwyb * r;
        }
        let inv_res = 1.0 / self.limits.resolution_m;
        (val, dx * inv_res, dy * inv_res)
    }
}

/// Catmull-Rom weights of the four samples at offsets -1, 0, 1, 2 for parameter `t` in [0, 1),
/// and their derivatives with respect to `t`.
#[inline]
fn catmull_rom_weights(t: f64) -> ([f64; 4], [f64; 4]) {
    let t2 = t * t;
    let t3 = t2 * t;
    (
        [
            0.5 * (-t3 + 2.0 * t2 - t),
            0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
            0.5 * (-3.0 * t3 + 4.0 * t2 + t),
            0.5 * (t3 - t2),
        ],
        [
            0.5 * (-3.0 * t2 + 4.0 * t - 1.0),
            0.5 * (9.0 * t2 - 10.0 * t),
            0.5 * (-9.0 * t2 + 8.0 * t + 1.0),
            0.5 * (3.0 * t2 - 2.0 * t),
        ],
    )
}

/// A growing log-odds occupancy grid with a matching view kept in step.
#[derive(Debug, Clone)]
pub struct LogOddsGrid {
    params: GridParams,
    log_odds: Vec<f32>,
    observed: Vec<bool>,
    /// Scan counter per cell, so each cell changes at most once per scan.
    last_update: Vec<u32>,
    scan_counter: u32,
    matching: MatchGrid,
    l_hit: f32,
    l_miss: f32,
    l_min: f32,
    l_max: f32,
}

/// Cells added on each side when the grid grows, so growth is rare.
const GROW_MARGIN_CELLS: usize = 64;

impl LogOddsGrid {
    /// An empty grid (no cells yet); it grows around the first scan.
    pub fn new(params: &GridParams) -> Self {
        let limits = MapLimits::new(0, 0, params.resolution_m, 0.0, 0.0);
        Self {
            log_odds: Vec::new(),
            observed: Vec::new(),
            last_update: Vec::new(),
            scan_counter: 0,
            matching: MatchGrid::new(limits, params.unknown_probability as f32),
            l_hit: logit(params.hit_probability),
            l_miss: logit(params.miss_probability),
            l_min: logit(params.min_probability),
            l_max: logit(params.max_probability),
            params: params.clone(),
        }
    }

    pub fn limits(&self) -> &MapLimits {
        self.matching.limits()
    }

    /// The matching view: the hit probability of cells believed occupied (p > 0.5), and
    /// `unknown_probability` everywhere else (never observed, or believed free).
    pub fn match_grid(&self) -> &MatchGrid {
        &self.matching
    }

    /// The probability of a cell, `None` when never observed or outside.
    pub fn probability(&self, c: Cell) -> Option<f64> {
        let i = self.limits().index(c)?;
        self.observed[i].then(|| probability_of(self.log_odds[i]) as f64)
    }

    /// Whether every cell within `margin_cells` (a square) of the one holding `p` has been
    /// observed (hit or crossed by a beam). `false` outside the grid.
    pub fn is_observed_around(&self, p: Point2<f64>, margin_cells: usize) -> bool {
        let lim = self.limits();
        let Some(c) = lim.cell_of(p) else {
            return false;
        };
        let m = margin_cells as i64;
        for dr in -m..=m {
            for dc in -m..=m {
                let (col, row) = (c.col as i64 + dc, c.row as i64 + dr);
                if col < 0 || row < 0 || col >= lim.width as i64 || row >= lim.height as i64 {
                    return false;
                }
                if !self.observed[row as usize * lim.width + col as usize] {
                    return false;
                }
            }
        }
        true
    }

    /// Grows the grid (keeping cells aligned to the resolution) so it contains both corners.
    fn ensure_contains(&mut self, min: Point2<f64>, max: Point2<f64>) {
        let lim = *self.limits();
        let res = lim.resolution_m;
        if !(min.x.is_finite() && min.y.is_finite() && max.x.is_finite() && max.y.is_finite()) {
            return;
        }
        let inside = !lim.is_empty()
            && min.x >= lim.origin_x_m
            && min.y >= lim.origin_y_m
            && max.x < lim.origin_x_m + lim.width_m()
            && max.y < lim.origin_y_m + lim.height_m();
        if inside {
            return;
        }
        // New bounds in whole cells on the lattice anchored at world (0, 0).
        let (mut c0, mut r0, mut c1, mut r1) = if lim.is_empty() {
            (i64::MAX, i64::MAX, i64::MIN, i64::MIN)
        } else {
            let oc = (lim.origin_x_m / res).round() as i64;
            let or = (lim.origin_y_m / res).round() as i64;
            (oc, or, oc + lim.width as i64, or + lim.height as i64)
        };
        let m = GROW_MARGIN_CELLS as i64;
        let need_c0 = (min.x / res).floor() as i64;
        let need_r0 = (min.y / res).floor() as i64;
        let need_c1 = (max.x / res).floor() as i64 + 1;
        let need_r1 = (max.y / res).floor() as i64 + 1;
        if need_c0 < c0 {
            c0 = need_c0 - m;
        }
        if need_r0 < r0 {
            r0 = need_r0 - m;
        }
        if need_c1 > c1 {
            c1 = need_c1 + m;
        }
        if need_r1 > r1 {
            r1 = need_r1 + m;
        }
        let new_lim = MapLimits::new(
            (c1 - c0) as usize,
            (r1 - r0) as usize,
            res,
            c0 as f64 * res,
            r0 as f64 * res,
        );
        let mut log_odds = vec![0.0f32; new_lim.len()];
        let mut observed = vec![false; new_lim.len()];
        let mut last_update = vec![0u32; new_lim.len()];
        let mut prob = vec![self.params.unknown_probability as f32; new_lim.len()];
        if !lim.is_empty() {
            let dc = ((lim.origin_x_m - new_lim.origin_x_m) / res).round() as usize;
            let dr = ((lim.origin_y_m - new_lim.origin_y_m) / res).round() as usize;
            for row in 0..lim.height {
                let src = row * lim.width;
                let dst = (row + dr) * new_lim.width + dc;
                log_odds[dst..dst + lim.width].copy_from_slice(&self.log_odds[src..src + lim.width]);
                observed[dst..dst + lim.width].copy_from_slice(&self.observed[src..src + lim.width]);
                last_update[dst..dst + lim.width].copy_from_slice(&self.last_update[src..src + lim.width]);
                prob[dst..dst + lim.width].copy_from_slice(&self.matching.prob[src..src + lim.width]);
            }
        }
        self.log_odds = log_odds;
        self.observed = observed;
        self.last_update = last_update;
        self.matching = MatchGrid {
            limits: new_lim,
            prob,
            unknown: self.params.unknown_probability as f32,
        };
    }

    #[inline]
    fn update(&mut self, i: usize, delta: f32) {
        if self.last_update[i] == self.scan_counter {
            return;
        }
        self.last_update[i] = self.scan_counter;
        let l = if self.observed[i] {
            self.log_odds[i] + delta
        } else {
            delta
        };
        let l = l.clamp(self.l_min, self.l_max);
        self.log_odds[i] = l;
        self.observed[i] = true;
        let p = probability_of(l);
        // Only evidence of occupancy scores: a cell believed free reads like an unknown one.
        // Otherwise a young submap (free cells at 0.45 after one miss, unknown ones at 0.1)
        // rewards points for landing on the sensor's side of a wall, and every scan is pulled
        // toward the camera by up to half a cell: that was the tracking drift (ATE 0.37 m on
        // the synthetic CARMEN room), measured as a 3 cm offset when matching a scan from its
        // true pose against a one-scan map.
        let v = if p > 0.5 { p } else { self.matching.unknown };
        self.matching.set_index(i, v);
    }

    /// Ray-casts a scan taken at `grid_from_base`: every hit cell gets the hit update, every
    /// cell a beam crosses before its end (hit or miss) gets the miss update.
    pub fn insert_scan(&mut self, grid_from_base: &Pose2, scan: &Scan) {
        let origin = grid_from_base.transform_point(scan.origin_m);
        let hits: Vec<Point2<f64>> = scan.hits.iter().map(|p| grid_from_base.transform_point(*p)).collect();
        let misses: Vec<Point2<f64>> = scan.misses.iter().map(|p| grid_from_base.transform_point(*p)).collect();
        let (mut lo, mut hi) = (origin, origin);
        for p in hits.iter().chain(misses.iter()) {
            if p.x.is_finite() && p.y.is_finite() {
                lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
        }
        self.ensure_contains(lo, hi);
        self.scan_counter = self.scan_counter.wrapping_add(1).max(1);
        let lim = *self.limits();
        let Some(start) = lim.cell_of(origin) else {
            return;
        };
        let mut hit_cells = Vec::with_capacity(hits.len());
        for p in &hits {
            if let Some(c) = lim.cell_of(*p) {
                let i = c.row * lim.width + c.col;
                self.update(i, self.l_hit);
                hit_cells.push(c);
            }
        }
        for c in hit_cells {
            self.cast_free(start, c, &lim);
        }
        for p in &misses {
            if let Some(c) = lim.cell_of(*p) {
                self.cast_free(start, c, &lim);
                let i = c.row * lim.width + c.col;
                self.update(i, self.l_miss);
            }
        }
    }

    /// Miss updates on the cells of the segment from `a` up to but not including `b`
    /// (Bresenham; the grid was grown to contain both ends).
    fn cast_free(&mut self, a: Cell, b: Cell, lim: &MapLimits) {
        let (mut x, mut y) = (a.col as i64, a.row as i64);
        let (x1, y1) = (b.col as i64, b.row as i64);
        let dx = (x1 - x).abs();
        let dy = -(y1 - y).abs();
        let sx = if x < x1 { 1 } else { -1 };
        let sy = if y < y1 { 1 } else { -1 };
        let mut err = dx + dy;
        while !(x == x1 && y == y1) {
            let i = y as usize * lim.width + x as usize;
            self.update(i, self.l_miss);
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Thresholds into a trinary grid with the `GridParams` thresholds.
    pub fn to_occupancy(&self) -> OccupancyGrid {
        let lim = *self.limits();
        let cells = self
            .log_odds
            .iter()
            .zip(self.observed.iter())
            .map(|(l, seen)| {
                if !seen {
                    return CellState::Unknown;
                }
                let p = probability_of(*l) as f64;
                if p >= self.params.occupied_threshold {
                    CellState::Occupied
                } else if p <= self.params.free_threshold {
                    CellState::Free
                } else {
                    CellState::Unknown
                }
            })
            .collect();
        OccupancyGrid::from_cells(lim, cells).unwrap_or_else(|| OccupancyGrid::new(lim, CellState::Unknown))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bicubic_reproduces_samples_and_linear_ramps() {
        let lim = MapLimits::new(8, 8, 0.1, 0.0, 0.0);
        // value = col / 10: linear in x, constant in y
        let prob: Vec<f32> = (0..64).map(|i| (i % 8) as f32 / 10.0).collect();
        let g = MatchGrid::from_probabilities(lim, prob, 0.0).unwrap();
        let c = lim.center_of(Cell::new(3, 4));
        let (v, dx, dy) = g.bicubic(c);
        assert!((v - 0.3).abs() < 1e-6, "{v}");
        // between centres of cols 3 and 4, well inside: the ramp is reproduced exactly
        let (v, dx2, _) = g.bicubic(Point2::new(c.x + 0.025, c.y + 0.03));
        assert!((v - 0.325).abs() < 1e-6, "{v}");
        assert!((dx - 1.0).abs() < 1e-6 && (dx2 - 1.0).abs() < 1e-6, "{dx} {dx2}");
        assert!(dy.abs() < 1e-9);
        assert_eq!(g.nearest(Point2::new(-1.0, 0.0)), 0.0);
    }

    #[test]
    fn insert_marks_hit_occupied_and_ray_free() {
        let params = GridParams::default();
        let mut g = LogOddsGrid::new(&params);
        let scan = Scan {
            origin_m: Point2::new(0.0, 0.0),
            hits: vec![Point2::new(1.0, 0.02)],
            misses: vec![],
        };
        for _ in 0..10 {
            g.insert_scan(&Pose2::IDENTITY, &scan);
        }
        let lim = *g.limits();
        let hit = lim.cell_of(Point2::new(1.0, 0.02)).unwrap();
        let mid = lim.cell_of(Point2::new(0.5, 0.01)).unwrap();
        assert!(g.probability(hit).unwrap() > 0.9);
        assert!(g.probability(mid).unwrap() < 0.2);
        // the matching view scores free space like unknown space
        assert_eq!(g.match_grid().nearest(Point2::new(0.5, 0.01)), g.match_grid().unknown());
        let occ = g.to_occupancy();
        assert_eq!(occ.get(hit), Some(CellState::Occupied));
        assert_eq!(occ.get(mid), Some(CellState::Free));
        let behind = lim.cell_of(Point2::new(1.3, 0.02)).unwrap();
        assert_eq!(occ.get(behind), Some(CellState::Unknown));
        // growing keeps what is known where it was
        let far = Scan {
            origin_m: Point2::new(0.0, 0.0),
            hits: vec![Point2::new(-9.0, 7.0)],
            misses: vec![],
        };
        g.insert_scan(&Pose2::IDENTITY, &far);
        let lim2 = *g.limits();
        assert!(lim2.width > lim.width);
        let hit2 = lim2.cell_of(Point2::new(1.0, 0.02)).unwrap();
        assert!(g.probability(hit2).unwrap() > 0.9);
        assert!(g.match_grid().nearest(Point2::new(1.0, 0.02)) > 0.9);
    }

    #[test]
    fn observed_around_is_true_only_where_beams_reached() {
        let mut g = LogOddsGrid::new(&GridParams::default());
        assert!(!g.is_observed_around(Point2::new(0.0, 0.0), 0), "empty grid");
        // a fan of beams along +x hitting a wall at x = 2 m, y in [-0.5, 0.5]
        let hits: Vec<Point2<f64>> = (-50..=50).map(|k| Point2::new(2.0, k as f64 * 0.01)).collect();
        g.insert_scan(
            &Pose2::IDENTITY,
            &Scan {
                origin_m: Point2::new(0.0, 0.0),
                hits,
                misses: vec![],
            },
        );
        assert!(g.is_observed_around(Point2::new(1.0, 0.0), 1), "crossed by beams");
        assert!(g.is_observed_around(Point2::new(2.0, 0.0), 0), "the wall");
        // behind the wall and beside the fan nothing was seen
        assert!(!g.is_observed_around(Point2::new(2.5, 0.0), 0));
        assert!(!g.is_observed_around(Point2::new(1.0, 2.0), 0));
        // the wall cell itself is observed, but not the cell behind it: a margin excludes it
        assert!(!g.is_observed_around(Point2::new(2.0, 0.0), 2));
        assert!(!g.is_observed_around(Point2::new(f64::NAN, 0.0), 0));
    }
}
