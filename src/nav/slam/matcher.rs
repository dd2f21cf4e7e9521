//! Scan-to-grid matching: correlative search, then least-squares refinement.
//!
//! Entry points:
//! - [`match_scan`]: the frame loop's matcher. An exhaustive correlative search (Olson 2009) over
//!   a small window around a prediction, scored on the nearest cell, then [`refine`].
//! - [`refine`]: Gauss-Newton/Levenberg-Marquardt on the bicubically interpolated probability
//!   grid with a pull toward a prior pose (Cartographer's Ceres scan matcher: residuals
//!   `1 - P(T p)` per point plus weighted translation and rotation offsets from the prior).
//! - [`PrecomputedGrids`] + [`match_branch_and_bound`]: the multi-resolution correlative search
//!   for large windows (loop closure and, later, global localization). Level `h` holds, per
//!   cell, the maximum over the `2^h x 2^h` cells ahead of it, an upper bound of the score of a
//!   whole block of translations, so branch-and-bound (Olson 2009 section IV; Hess et al. 2016)
//!   finds the same best pose as the exhaustive search at a fraction of the cost.
//!
//! Everything works on a [`MatchGrid`] and points in the scan's own frame, so the same code
//! matches against a submap while mapping or a saved map while localizing.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::prob_grid::MatchGrid;
use crate::config::{check_count, check_range, ConfigError};
use crate::nav::geom::{wrap_angle, Point2, Pose2};
use crate::nav::grid::MapLimits;

/// Tunables of the frame-loop matcher.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatcherParams {
    /// Half-width of the correlative search window in x and y, meters.
    pub linear_window_m: f64,
    /// Half-width of the correlative search window in yaw, radians.
    pub angular_window_rad: f64,
    /// Range used to pick the angular step (the step moves a point at this range by one cell),
    /// meters; longer ranges are capped to it so long-range lasers do not explode the search.
    pub angular_step_range_m: f64,
    /// Refinement iterations (Levenberg-Marquardt).
    pub refine_iterations: usize,
    /// Weight of the occupied-space residuals (scaled by 1/sqrt(points), as Cartographer).
    pub occupied_weight: f64,
    /// Weight pulling the refined translation to the prediction (odometry), per meter. Keeps
    /// the estimate on the odometry where the scene constrains nothing (a corridor along its
    /// axis), as Cartographer's translation delta cost does.
    pub translation_weight: f64,
    /// Weight pulling the refined yaw to the correlative result, per radian.
    pub rotation_weight: f64,
    /// Correlative candidates are scored `score * exp(-w * (d_xy² + d_yaw²))` with `d` the
    /// offset from the prediction (m, rad), so ties and near-ties go to the prediction.
    pub search_distance_weight: f64,
    /// Below this mean hit probability a match is refused (the prediction is kept).
    pub min_score: f64,
    /// Fewer hit points than this and no matching is attempted.
    pub min_points: usize,
}

impl Default for MatcherParams {
    fn default() -> Self {
        Self {
            linear_window_m: 0.1,
            angular_window_rad: 0.12,
            angular_step_range_m: 4.0,
            refine_iterations: 12,
            occupied_weight: 1.0,
            // Cartographer's 2D default. 3 let the refinement wander 2-4 cm per scan along a
            // single wall in view (a flat direction of the cost) on the synthetic loop.
            translation_weight: 10.0,
            rotation_weight: 1.0,
            // exp(-100 d²): a candidate 5 cm or 0.05 rad from the prediction needs a 28 %
            // better fit. Wheels + gyro at 30 Hz are off by millimetres per frame; 5 (the old
            // value, 1 % at 5 cm) let cell-quantisation noise of the nearest-cell score pick
            // arbitrary cells along a wall. Larger offsets are the branch-and-bound's job.
            search_distance_weight: 100.0,
            min_score: 0.3,
            min_points: 10,
        }
    }
}

impl MatcherParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("slam.matcher.linear_window_m", self.linear_window_m, 0.0, 10.0)?;
        check_range(
            "slam.matcher.angular_window_rad",
            self.angular_window_rad,
            0.0,
            std::f64::consts::PI,
        )?;
        check_range(
            "slam.matcher.angular_step_range_m",
            self.angular_step_range_m,
            0.1,
            100.0,
        )?;
        check_count("slam.matcher.refine_iterations", self.refine_iterations, 0, 200)?;
        check_range("slam.matcher.occupied_weight", self.occupied_weight, 1e-6, 1e6)?;
        check_range("slam.matcher.translation_weight", self.translation_weight, 0.0, 1e6)?;
        check_range("slam.matcher.rotation_weight", self.rotation_weight, 0.0, 1e6)?;
        check_range(
            "slam.matcher.search_distance_weight",
            self.search_distance_weight,
            0.0,
            1e6,
        )?;
        check_range("slam.matcher.min_score", self.min_score, 0.0, 1.0)?;
        check_count("slam.matcher.min_points", self.min_points, 1, 100_000)?;
        Ok(())
    }
}

/// A matched pose (`grid_from_scan`) and its score, the mean hit probability of the points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchResult {
    pub pose: Pose2,
    pub score: f64,
}

/// The angular step that moves a point at `range_m` by one `resolution_m` cell (Olson 2009;
/// the law of cosines of Cartographer's real-time matcher).
pub fn angular_step_rad(resolution_m: f64, range_m: f64) -> f64 {
    let r = range_m.max(resolution_m * 2.0);
    let c = 1.0 - resolution_m * resolution_m / (2.0 * r * r);
    c.clamp(-1.0, 1.0).acos().max(1e-4)
}

/// Mean nearest-cell probability of `points` seen from `pose`.
pub fn score_nearest(grid: &MatchGrid, points: &[Point2<f64>], pose: &Pose2) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let s: f64 = points
        .iter()
        .map(|p| grid.nearest(pose.transform_point(*p)) as f64)
        .sum();
    s / points.len() as f64
}

/// The frame-loop matcher: correlative search around `prediction` then refinement. `None` when
/// there are too few points or the best score is below `min_score`.
pub fn match_scan(
    grid: &MatchGrid,
    points: &[Point2<f64>],
    prediction: &Pose2,
    params: &MatcherParams,
) -> Option<MatchResult> {
    if points.len() < params.min_points || grid.limits().is_empty() {
        return None;
    }
    let res = grid.limits().resolution_m;
    let max_range = points
        .iter()
        .map(|p| p.coords.norm())
        .fold(0.0, f64::max)
        .min(params.angular_step_range_m);
    let dtheta = angular_step_rad(res, max_range);
    let n_theta = (params.angular_window_rad / dtheta).ceil() as i64;
    let n_lin = (params.linear_window_m / res).ceil() as i64;
    let mut best = MatchResult {
        pose: *prediction,
        score: f64::NEG_INFINITY,
    };
    let lim = *grid.limits();
    let mut rotated = Vec::with_capacity(points.len());
    for k in -n_theta..=n_theta {
        let yaw = prediction.yaw_rad + k as f64 * dtheta;
        let (s, c) = yaw.sin_cos();
        rotated.clear();
        // Points rotated and placed at the prediction, in fractional cells.
        rotated.extend(points.iter().map(|p| {
            (
                (prediction.x_m + c * p.x - s * p.y - lim.origin_x_m) / res,
                (prediction.y_m + s * p.x + c * p.y - lim.origin_y_m) / res,
            )
        }));
        for dy in -n_lin..=n_lin {
            for dx in -n_lin..=n_lin {
                let mut sum = 0.0f64;
                for &(fx, fy) in &rotated {
                    sum += grid.at((fx.floor() as i64 + dx) as isize, (fy.floor() as i64 + dy) as isize) as f64;
                }
                // Olson's motion prior: candidates far from the prediction need a better fit.
                let dist2 = (dx * dx + dy * dy) as f64 * res * res + (k as f64 * dtheta).powi(2);
                let score = sum / rotated.len() as f64 * (-params.search_distance_weight * dist2).exp();
                if score > best.score {
                    best = MatchResult {
                        pose: Pose2::new(
                            prediction.x_m + dx as f64 * res,
                            prediction.y_m + dy as f64 * res,
                            wrap_angle(yaw),
                        ),
                        score,
                    };
                }
            }
        }
    }
    // Translation pulled to the prediction, rotation to the correlative yaw (Cartographer).
    // Refined from the correlative optimum and from the prediction, keeping the lower cost:
    // where the scene leaves a direction unconstrained (one wall in view) the lattice optimum
    // is an arbitrary cell along it, and the bicubic cost has ripples that can hold the
    // refinement there instead of letting the prior bring it back.
    let prior = Pose2::new(prediction.x_m, prediction.y_m, best.pose.yaw_rad);
    let (from_best, cost_best) = refine_with_cost(grid, points, &best.pose, &prior, params);
    let (from_pred, cost_pred) = refine_with_cost(grid, points, prediction, &prior, params);
    let refined = if cost_pred <= cost_best { from_pred } else { from_best };
    let score = score_nearest(grid, points, &refined).max(score_nearest(grid, points, &best.pose));
    (score >= params.min_score).then_some(MatchResult { pose: refined, score })
}

/// Least-squares refinement of `initial` on the bicubic grid, pulled toward `prior`.
/// Levenberg-Marquardt on 3 parameters; a step is kept only if the cost falls.
pub fn refine(
    grid: &MatchGrid,
    points: &[Point2<f64>],
    initial: &Pose2,
    prior: &Pose2,
    params: &MatcherParams,
) -> Pose2 {
    refine_with_cost(grid, points, initial, prior, params).0
}

/// [`refine`] and the final cost.
fn refine_with_cost(
    grid: &MatchGrid,
    points: &[Point2<f64>],
    initial: &Pose2,
    prior: &Pose2,
    params: &MatcherParams,
) -> (Pose2, f64) {
    if points.is_empty() {
        return (*initial, 0.0);
    }
    let w_occ = params.occupied_weight / (points.len() as f64).sqrt();
    let (wt, wr) = (params.translation_weight, params.rotation_weight);
    let cost = |pose: &Pose2| -> f64 {
        let mut c = 0.0;
        for p in points {
            let (v, _, _) = grid.bicubic(pose.transform_point(*p));
            c += (w_occ * (1.0 - v)).powi(2);
        }
        c + (wt * (pose.x_m - prior.x_m)).powi(2)
            + (wt * (pose.y_m - prior.y_m)).powi(2)
            + (wr * wrap_angle(pose.yaw_rad - prior.yaw_rad)).powi(2)
    };
    let mut pose = *initial;
    let mut current = cost(&pose);
    let mut lambda = 1e-3;
    for _ in 0..params.refine_iterations {
        let (s, c) = pose.yaw_rad.sin_cos();
        let mut h = Matrix3::<f64>::zeros();
        let mut g = Vector3::<f64>::zeros();
        for p in points {
            let q = pose.transform_point(*p);
            let (v, gx, gy) = grid.bicubic(q);
            let r = w_occ * (1.0 - v);
            // d r / d (x, y, yaw)
            let j = Vector3::new(
                -w_occ * gx,
                -w_occ * gy,
                -w_occ * (gx * (-s * p.x - c * p.y) + gy * (c * p.x - s * p.y)),
            );
            h += j * j.transpose();
            g += j * r;
        }
        let rp = Vector3::new(
            wt * (pose.x_m - prior.x_m),
            wt * (pose.y_m - prior.y_m),
            wr * wrap_angle(pose.yaw_rad - prior.yaw_rad),
        );
        h += Matrix3::from_diagonal(&Vector3::new(wt * wt, wt * wt, wr * wr));
        g += Vector3::new(wt * rp.x, wt * rp.y, wr * rp.z);
        let mut improved = false;
        for _ in 0..6 {
            let mut damped = h;
            for i in 0..3 {
                damped[(i, i)] += lambda * h[(i, i)].max(1e-9);
            }
            let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-g))) else {
                lambda *= 10.0;
                continue;
            };
            let cand = Pose2::new(pose.x_m + step.x, pose.y_m + step.y, wrap_angle(pose.yaw_rad + step.z));
            let cc = cost(&cand);
            if cc < current {
                let small = step.x.abs() < 1e-5 && step.y.abs() < 1e-5 && step.z.abs() < 1e-6;
                pose = cand;
                current = cc;
                lambda = (lambda * 0.3).max(1e-7);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (pose, current)
}

/// One level of the max-pyramid: `value(c, r) = max` of the base grid over
/// `[c, c + 2^h) x [r, r + 2^h)`, stored with `2^h - 1` extra cells before column and row 0.
#[derive(Debug, Clone)]
struct MaxLevel {
    width: usize,
    height: usize,
    pad: usize,
    values: Vec<f32>,
    unknown: f32,
}

impl MaxLevel {
    #[inline]
    fn at(&self, col: i64, row: i64) -> f32 {
        let (c, r) = (col + self.pad as i64, row + self.pad as i64);
        if c < 0 || r < 0 || c as usize >= self.width || r as usize >= self.height {
            return self.unknown;
        }
        self.values[r as usize * self.width + c as usize]
    }
}

/// The max-pyramid of a grid for branch-and-bound matching. Built once per (finished) grid.
#[derive(Debug, Clone)]
pub struct PrecomputedGrids {
    limits: MapLimits,
    levels: Vec<MaxLevel>,
}

impl PrecomputedGrids {
    /// Levels 0..depth (level 0 is the grid itself). Each level comes from the one below by
    /// taking the max of two shifted copies per axis, so the cost is linear per level.
    pub fn new(grid: &MatchGrid, depth: usize) -> Self {
        let lim = *grid.limits();
        let depth = depth.max(1);
        let mut levels = Vec::with_capacity(depth);
        let unknown = grid.unknown();
        let base = MaxLevel {
            width: lim.width,
            height: lim.height,
            pad: 0,
            values: grid.probabilities().to_vec(),
            unknown,
        };
        levels.push(base);
        for h in 1..depth {
            let prev = &levels[h - 1];
            let half = 1i64 << (h - 1);
            let pad = (1usize << h) - 1;
            let (w, hh) = (lim.width + pad, lim.height + pad);
            // first along x, then along y
            let mut tmp = vec![unknown; w * hh];
            for r in 0..hh {
                let row = r as i64 - pad as i64;
                for c in 0..w {
                    let col = c as i64 - pad as i64;
                    tmp[r * w + c] = prev.at(col, row).max(prev.at(col + half, row));
                }
            }
            let tmp_level = MaxLevel {
                width: w,
                height: hh,
                pad,
                values: tmp,
                unknown,
            };
            let mut values = vec![unknown; w * hh];
            for r in 0..hh {
                let row = r as i64 - pad as i64;
                for c in 0..w {
                    let col = c as i64 - pad as i64;
                    values[r * w + c] = tmp_level.at(col, row).max(tmp_level.at(col, row + half));
                }
            }
            levels.push(MaxLevel {
                width: w,
                height: hh,
                pad,
                values,
                unknown,
            });
        }
        Self { limits: lim, levels }
    }

    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    pub fn limits(&self) -> &MapLimits {
        &self.limits
    }
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    rotation: usize,
    dx: i64,
    dy: i64,
    score: f64,
}

/// Branch-and-bound correlative search over `±linear_window_m`, `±angular_window_rad` around
/// `center` (`grid_from_scan`). Returns the best pose on the search lattice (not refined) with
/// its exact nearest-cell score, if any reaches `min_score`.
pub fn match_branch_and_bound(
    pre: &PrecomputedGrids,
    points: &[Point2<f64>],
    center: &Pose2,
    linear_window_m: f64,
    angular_window_rad: f64,
    angular_step_range_m: f64,
    min_score: f64,
) -> Option<MatchResult> {
    if points.is_empty() || pre.limits.is_empty() {
        return None;
    }
    let lim = pre.limits;
    let res = lim.resolution_m;
    let max_range = points
        .iter()
        .map(|p| p.coords.norm())
        .fold(0.0, f64::max)
        .min(angular_step_range_m);
    let dtheta = angular_step_rad(res, max_range);
    let n_theta = (angular_window_rad / dtheta).ceil() as i64;
    let n_lin = (linear_window_m / res).ceil() as i64;
    // Discretised points per rotation, as integer cells relative to the window's low corner.
    let mut rotations: Vec<(f64, Vec<(i64, i64)>)> = Vec::with_capacity((2 * n_theta + 1) as usize);
    for k in -n_theta..=n_theta {
        let yaw = center.yaw_rad + k as f64 * dtheta;
        let (s, c) = yaw.sin_cos();
        let cells = points
            .iter()
            .map(|p| {
                let x = center.x_m + c * p.x - s * p.y;
                let y = center.y_m + s * p.x + c * p.y;
                (
                    ((x - lim.origin_x_m) / res).floor() as i64 - n_lin,
                    ((y - lim.origin_y_m) / res).floor() as i64 - n_lin,
                )
            })
            .collect();
        rotations.push((yaw, cells));
    }
    let span = 2 * n_lin + 1;
    let score_at = |level: usize, cand: &Candidate| -> f64 {
        let lv = &pre.levels[level];
        let cells = &rotations[cand.rotation].1;
        let s: f64 = cells.iter().map(|&(c, r)| lv.at(c + cand.dx, r + cand.dy) as f64).sum();
        s / cells.len() as f64
    };
    let top = pre.depth() - 1;
    let step = 1i64 << top;
    let mut initial = Vec::new();
    for rot in 0..rotations.len() {
        let mut dy = 0;
        while dy < span {
            let mut dx = 0;
            while dx < span {
                let mut c = Candidate {
                    rotation: rot,
                    dx,
                    dy,
                    score: 0.0,
                };
                c.score = score_at(top, &c);
                initial.push(c);
                dx += step;
            }
            dy += step;
        }
    }
    initial.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut best: Option<Candidate> = None;
    let mut best_score = min_score;
    // Depth-first, best child first, pruning on the bound.
    let mut stack: Vec<(usize, Candidate)> = initial.into_iter().rev().map(|c| (top, c)).collect();
    while let Some((level, cand)) = stack.pop() {
        if cand.score < best_score {
            continue;
        }
        if level == 0 {
            best_score = cand.score;
            best = Some(cand);
            continue;
        }
        let half = 1i64 << (level - 1);
        let mut children = Vec::with_capacity(4);
        for (ox, oy) in [(0, 0), (half, 0), (0, half), (half, half)] {
            let (dx, dy) = (cand.dx + ox, cand.dy + oy);
            if dx >= span || dy >= span {
                continue;
            }
            let mut ch = Candidate {
                rotation: cand.rotation,
                dx,
                dy,
                score: 0.0,
            };
            ch.score = score_at(level - 1, &ch);
            if ch.score >= best_score {
                children.push(ch);
            }
        }
        children.sort_by(|a, b| a.score.total_cmp(&b.score));
        stack.extend(children.into_iter().map(|c| (level - 1, c)));
    }
    best.map(|b| {
        let yaw = rotations[b.rotation].0;
        MatchResult {
            pose: Pose2::new(
                center.x_m + (b.dx - n_lin) as f64 * res,
                center.y_m + (b.dy - n_lin) as f64 * res,
                wrap_angle(yaw),
            ),
            score: b.score,
        }
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::prob_grid::{GridParams, LogOddsGrid};
    use super::super::scan::Scan;
    use super::*;

    /// A closed room with an inner pillar and an L-shaped wall, as segments (meters).
    pub(crate) fn test_world() -> Vec<(Point2<f64>, Point2<f64>)> {
        let p = Point2::new;
        vec![
            (p(-4.0, -3.0), p(6.0, -3.0)),
            (p(6.0, -3.0), p(6.0, 4.0)),
            (p(6.0, 4.0), p(-4.0, 4.0)),
            (p(-4.0, 4.0), p(-4.0, -3.0)),
            (p(1.0, 1.0), p(1.6, 1.0)),
            (p(1.6, 1.0), p(1.6, 1.5)),
            (p(1.6, 1.5), p(1.0, 1.5)),
            (p(1.0, 1.5), p(1.0, 1.0)),
            (p(3.0, -1.5), p(3.0, 0.5)),
            (p(3.0, -1.5), p(4.5, -1.5)),
            (p(-2.5, 2.0), p(-1.0, 2.0)),
        ]
    }

    /// Casts `n` beams over `fov_rad` from `world_from_base` against segments; returns the scan
    /// in base_link.
    pub(crate) fn ray_cast(
        world: &[(Point2<f64>, Point2<f64>)],
        world_from_base: &Pose2,
        n: usize,
        fov_rad: f64,
        max_range_m: f64,
    ) -> Scan {
        let step = fov_rad / (n - 1) as f64;
        let mut ranges = Vec::with_capacity(n);
        for i in 0..n {
            let a = world_from_base.yaw_rad - fov_rad / 2.0 + i as f64 * step;
            let (o, d) = (world_from_base.position(), nalgebra::Vector2::new(a.cos(), a.sin()));
            let mut best = f64::INFINITY;
            for (a0, a1) in world {
                let e = a1 - a0;
                let den = d.x * e.y - d.y * e.x;
                if den.abs() < 1e-12 {
                    continue;
                }
                let w = a0 - o;
                let t = (w.x * e.y - w.y * e.x) / den;
                let u = (w.x * d.y - w.y * d.x) / den;
                if t > 0.0 && (0.0..=1.0).contains(&u) {
                    best = best.min(t);
                }
            }
            ranges.push(best);
        }
        let ranges: Vec<f64> = ranges
            .into_iter()
            .map(|r| if r.is_finite() { r } else { max_range_m * 2.0 })
            .collect();
        Scan::from_ranges(&Pose2::IDENTITY, -fov_rad / 2.0, step, &ranges, 0.05, max_range_m)
    }

    fn build_map(poses: &[Pose2]) -> LogOddsGrid {
        let world = test_world();
        let mut g = LogOddsGrid::new(&GridParams::default());
        for p in poses {
            let s = ray_cast(&world, p, 360, std::f64::consts::TAU - 0.01, 8.0);
            g.insert_scan(p, &s);
        }
        g
    }

    #[test]
    fn local_match_recovers_offset_pose() {
        let g = build_map(&[
            Pose2::new(0.0, 0.0, 0.0),
            Pose2::new(0.5, 0.2, 1.0),
            Pose2::new(-1.0, -1.0, 2.0),
        ]);
        let truth = Pose2::new(0.3, -0.2, 0.4);
        let scan = ray_cast(&test_world(), &truth, 171, 1.5, 4.0);
        let pred = Pose2::new(0.36, -0.26, 0.46);
        // Weak priors, as for a poor odometry: the frame-loop defaults trust wheels + gyro and
        // keep a prediction this far off (8.5 cm, 0.06 rad) closer to itself.
        let params = MatcherParams {
            translation_weight: 3.0,
            search_distance_weight: 5.0,
            ..MatcherParams::default()
        };
        let r = match_scan(g.match_grid(), &scan.hits, &pred, &params).unwrap();
        assert!(r.pose.distance_to(&truth) < 0.03, "{:?}", r.pose);
        assert!(wrap_angle(r.pose.yaw_rad - truth.yaw_rad).abs() < 0.01, "{:?}", r.pose);
        assert!(r.score > 0.6, "{}", r.score);
    }

    #[test]
    fn branch_and_bound_equals_exhaustive_search_and_finds_far_pose() {
        let g = build_map(&[Pose2::new(0.0, 0.0, 0.0), Pose2::new(2.0, 2.5, 1.0)]);
        let truth = Pose2::new(0.8, 0.6, -0.3);
        let scan = ray_cast(&test_world(), &truth, 180, 3.0, 6.0);
        let pre = PrecomputedGrids::new(g.match_grid(), 6);
        let center = Pose2::new(0.2, 1.2, -0.1);
        let r = match_branch_and_bound(&pre, &scan.hits, &center, 1.0, 0.3, 6.0, 0.3).unwrap();
        assert!(r.pose.distance_to(&truth) < 0.08, "{:?}", r.pose);
        assert!(wrap_angle(r.pose.yaw_rad - truth.yaw_rad).abs() < 0.03);
        // exhaustive search on the same lattice gives the same best score
        let lim = *g.limits();
        let res = lim.resolution_m;
        let dtheta = angular_step_rad(
            res,
            6.0f64.min(scan.hits.iter().map(|p| p.coords.norm()).fold(0.0, f64::max)),
        );
        let n_theta = (0.3 / dtheta).ceil() as i64;
        let n_lin = (1.0 / res).ceil() as i64;
        let mut best = 0.0f64;
        for k in -n_theta..=n_theta {
            let yaw = center.yaw_rad + k as f64 * dtheta;
            let (s, c) = yaw.sin_cos();
            let cells: Vec<(i64, i64)> = scan
                .hits
                .iter()
                .map(|p| {
                    let x = center.x_m + c * p.x - s * p.y;
                    let y = center.y_m + s * p.x + c * p.y;
                    (
                        ((x - lim.origin_x_m) / res).floor() as i64,
                        ((y - lim.origin_y_m) / res).floor() as i64,
                    )
                })
                .collect();
            for dy in -n_lin..=n_lin {
                for dx in -n_lin..=n_lin {
                    let sc: f64 = cells
                        .iter()
                        .map(|&(cc, rr)| g.match_grid().at((cc + dx) as isize, (rr + dy) as isize) as f64)
                        .sum::<f64>()
                        / cells.len() as f64;
                    best = best.max(sc);
                }
            }
        }
        assert!((best - r.score).abs() < 1e-9, "exhaustive {best} vs bnb {}", r.score);
    }
}
