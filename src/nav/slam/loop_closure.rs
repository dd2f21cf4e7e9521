//! Loop-closure search: a keyframe's scan against an older, finished submap.
//!
//! The system hands out [`LoopJob`]s that own everything the search needs (the scan's points and
//! an `Arc` of the finished submap's grid, which never changes again), so the app can run
//! [`LoopCloser::search`] on another thread and feed results back with
//! `SlamSystem::accept_closure`; the frame loop never waits for it. The offline front doors run
//! it inline.
//!
//! The search is branch-and-bound over a wide window ([`match_branch_and_bound`]) on the
//! submap's max-pyramid, which the closer builds once per submap and caches, then the same
//! least-squares refinement as the frame loop. A closure needs `min_score`, well above what the
//! frame loop accepts, because a wrong closure costs more than a missed one; the pose graph's
//! robust kernel and consistency check stand behind it.

use std::collections::HashMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::matcher::{match_branch_and_bound, refine, score_nearest, MatcherParams, PrecomputedGrids};
use super::prob_grid::MatchGrid;
use crate::config::{check_count, check_range, ConfigError};
use crate::nav::geom::{Point2, Pose2};

/// Loop-closure tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopClosureParams {
    /// Minimum mean hit probability of a closure.
    pub min_score: f64,
    /// Half-width of the search window in x and y around the graph's estimate, meters.
    pub linear_window_m: f64,
    /// Half-width of the search window in yaw, radians.
    pub angular_window_rad: f64,
    /// Submaps whose anchor is farther than this from the keyframe are not searched, meters.
    pub max_anchor_distance_m: f64,
    /// Levels of the max-pyramid (2^(depth-1) cells is the coarsest block).
    pub branch_and_bound_depth: usize,
    /// Search one keyframe in this many.
    pub every_n_keyframes: usize,
    /// Fewer hit points than this and no search is made.
    pub min_points: usize,
    /// Closure standard deviations for the pose graph.
    pub sigma_xy_m: f64,
    pub sigma_yaw_rad: f64,
    /// A closure may move the keyframe away from the graph's estimate by at most
    /// `max_correction_m + max_correction_per_m * (distance travelled since the anchor)`.
    pub max_correction_m: f64,
    pub max_correction_per_m: f64,
}

impl Default for LoopClosureParams {
    fn default() -> Self {
        Self {
            min_score: 0.55,
            linear_window_m: 2.0,
            angular_window_rad: 0.35,
            max_anchor_distance_m: 8.0,
            branch_and_bound_depth: 7,
            every_n_keyframes: 2,
            min_points: 30,
            sigma_xy_m: 0.05,
            sigma_yaw_rad: 0.02,
            max_correction_m: 0.5,
            max_correction_per_m: 0.05,
        }
    }
}

impl LoopClosureParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("slam.loop_closure.min_score", self.min_score, 0.0, 1.0)?;
        check_range("slam.loop_closure.linear_window_m", self.linear_window_m, 0.0, 50.0)?;
        check_range(
            "slam.loop_closure.angular_window_rad",
            self.angular_window_rad,
            0.0,
            std::f64::consts::PI,
        )?;
        check_range(
            "slam.loop_closure.max_anchor_distance_m",
            self.max_anchor_distance_m,
            0.0,
            1000.0,
        )?;
        check_count(
            "slam.loop_closure.branch_and_bound_depth",
            self.branch_and_bound_depth,
            1,
            12,
        )?;
        check_count("slam.loop_closure.every_n_keyframes", self.every_n_keyframes, 1, 10_000)?;
        check_count("slam.loop_closure.min_points", self.min_points, 1, 100_000)?;
        check_range("slam.loop_closure.sigma_xy_m", self.sigma_xy_m, 1e-5, 10.0)?;
        check_range("slam.loop_closure.sigma_yaw_rad", self.sigma_yaw_rad, 1e-6, 3.0)?;
        check_range("slam.loop_closure.max_correction_m", self.max_correction_m, 0.0, 100.0)?;
        check_range(
            "slam.loop_closure.max_correction_per_m",
            self.max_correction_per_m,
            0.0,
            10.0,
        )?;
        Ok(())
    }
}

/// A search to run: match `points` (keyframe `node`'s hits, `base_link`) against submap
/// `submap`, whose grid is in the frame of its anchor node `anchor_node`.
#[derive(Debug, Clone)]
pub struct LoopJob {
    pub node: usize,
    pub submap: usize,
    pub anchor_node: usize,
    pub grid: Arc<MatchGrid>,
    pub points: Arc<Vec<Point2<f64>>>,
    /// The graph's current estimate of `anchor_from_node`, the window's centre.
    pub initial_anchor_from_node: Pose2,
}

/// A found closure: `anchor_from_node` measured by matching.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closure {
    pub node: usize,
    pub submap: usize,
    pub anchor_node: usize,
    pub anchor_from_node: Pose2,
    pub score: f64,
}

/// Runs loop-closure searches and caches each submap's max-pyramid.
#[derive(Debug)]
pub struct LoopCloser {
    params: LoopClosureParams,
    matcher: MatcherParams,
    /// Per submap: the grid the pyramid was built from (a submap re-rendered after a bias
    /// correction comes with a new grid) and the pyramid.
    cache: HashMap<usize, (Arc<MatchGrid>, Arc<PrecomputedGrids>)>,
}

impl LoopCloser {
    pub fn new(params: LoopClosureParams, matcher: MatcherParams) -> Self {
        Self {
            params,
            matcher,
            cache: HashMap::new(),
        }
    }

    /// The closure for `job`, or `None` when nothing scores `min_score`.
    pub fn search(&mut self, job: &LoopJob) -> Option<Closure> {
        if job.points.len() < self.params.min_points {
            return None;
        }
        let depth = self.params.branch_and_bound_depth;
        let pre = match self.cache.get(&job.submap) {
            Some((grid, pre)) if Arc::ptr_eq(grid, &job.grid) => pre.clone(),
            _ => {
                let pre = Arc::new(PrecomputedGrids::new(&job.grid, depth));
                self.cache.insert(job.submap, (job.grid.clone(), pre.clone()));
                pre
            }
        };
        let coarse = match_branch_and_bound(
            &pre,
            &job.points,
            &job.initial_anchor_from_node,
            self.params.linear_window_m,
            self.params.angular_window_rad,
            self.matcher.angular_step_range_m,
            self.params.min_score,
        )?;
        let refined = refine(&job.grid, &job.points, &coarse.pose, &coarse.pose, &self.matcher);
        let score = score_nearest(&job.grid, &job.points, &refined);
        let (pose, score) = if score >= coarse.score {
            (refined, score)
        } else {
            (coarse.pose, coarse.score)
        };
        (score >= self.params.min_score).then_some(Closure {
            node: job.node,
            submap: job.submap,
            anchor_node: job.anchor_node,
            anchor_from_node: pose,
            score,
        })
    }

    /// Forgets cached pyramids (e.g. when submaps are rebuilt on resume).
    pub fn clear_cache(&mut self) {
        self.cache.clear();
    }
}
