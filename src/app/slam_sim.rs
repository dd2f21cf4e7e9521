//! `dpoom slam --sim WORLD`: SLAM graded against the simulator's ground truth.
//!
//! Entry point: [`run_slam_sim`]. It drives a seeded route through the world with the real
//! [`Simulator`] (rendered depth, wheel ticks and gyro with the configured noise), feeds every
//! sensor stream to a [`SlamSystem`] and grades the result ([`SimSlamReport`]):
//! - ATE: RMSE of the per-frame positions after the best rigid 2D alignment (Horn/Kabsch) of the
//!   estimate to the truth, with the raw odometry graded the same way for comparison;
//! - RPE per meter: the RMSE of the relative translation error over every pair of frames 1 m of
//!   travel apart (a drift rate, m/m);
//! - map agreement: the rebuilt occupancy grid, moved into the world by the ATE alignment,
//!   against [`World::rasterize`]: which share of mapped occupied cells lie within 0.1 m of a
//!   true obstacle (a doubled wall shows as occupied cells off the walls) and which share of
//!   mapped free cells are truly free;
//! - per-frame time of `push_depth_frame` (the frame loop), and separately of the loop-closure
//!   searches, which the robot runs on its second core.
//!
//! The route: goals are the free spots (0.5 m clearance) of the true map farthest from each
//! other (farthest-point order from the start, seeded tie-breaks), visited in a cycle so the
//! robot comes back through places it mapped before; each leg is planned with the global
//! planner on the true map and followed by the path follower on the true pose (the controller
//! is not what is under test). Deterministic for a seed. People are left out: the grade is
//! about the map of the walls.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::hw::sim::world::World;
use crate::hw::{DepthCamera, DriveBase, Imu, VelocityCommand};
use crate::nav::distance::edt_cells;
use crate::nav::follower::{follow, FollowerInput, FollowerState, FollowerStatus, MorpReport};
use crate::nav::geom::{wrap_angle, Point2, Pose2};
use crate::nav::grid::{CellState, OccupancyGrid};
use crate::nav::planner::PlanningMap;
use crate::nav::slam::{LoopCloser, SlamSystem, WheelGeometry};

/// How a run went. Lengths in meters, times in milliseconds unless named otherwise.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimSlamReport {
    pub world: String,
    pub seed: u64,
    pub duration_s: f64,
    /// Ground-truth path length.
    pub path_length_m: f64,
    pub frames: usize,
    pub keyframes: usize,
    pub submaps: usize,
    pub goals_reached: usize,
    pub closures_accepted: usize,
    pub closures_rejected: usize,
    /// Absolute trajectory error (RMSE after rigid alignment) of SLAM and of raw odometry.
    pub ate_rmse_m: f64,
    pub ate_max_m: f64,
    pub odometry_ate_rmse_m: f64,
    /// Relative translation error per meter travelled (RMSE over 1 m pairs), m/m.
    pub rpe_per_m: f64,
    pub odometry_rpe_per_m: f64,
    /// Largest yaw error after alignment, radians.
    pub max_yaw_error_rad: f64,
    /// The gyro bias the odometry subtracted at the end (its own zero-velocity estimate and
    /// the pose graph's, `slam.bias_from_graph`), rad/s; the simulator's is
    /// `sim.noise.gyro_bias_radps`.
    pub gyro_bias_radps: f64,
    pub map: MapAgreement,
    pub frame_time_ms: TimeStats,
    pub loop_search_time_ms: TimeStats,
    /// Closures labelled against the ground truth.
    pub closure_truth: ClosureTruth,
}

/// Closures offered to the graph, labelled true or false by the ground truth: a closure is
/// false when its measured `anchor_from_node` is off the true one by more than
/// [`FALSE_CLOSURE_M`] or [`FALSE_CLOSURE_RAD`].
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct ClosureTruth {
    /// Active in the final graph.
    pub kept_true: usize,
    pub kept_false: usize,
    /// Added, then switched off by the optimiser's consistency check.
    pub pruned_true: usize,
    pub pruned_false: usize,
    /// Refused before reaching the graph (the drift gate).
    pub gated_true: usize,
    pub gated_false: usize,
    /// RMS translation error of the kept closures' measurements against the truth, meters.
    pub kept_rms_error_m: f64,
}

/// A closure off the truth by more than this is false, meters.
pub const FALSE_CLOSURE_M: f64 = 0.1;
/// A closure off the truth by more than this is false, radians.
pub const FALSE_CLOSURE_RAD: f64 = 0.05;

/// One keyframe of the graph dump: its frame, true, odometry and optimised poses.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DumpNode {
    pub frame: usize,
    pub stamp_s: f64,
    pub truth: [f64; 3],
    pub odom: [f64; 3],
    pub estimate: [f64; 3],
}

/// One edge of the graph dump with its measurement, the true relative pose and the chi² at the
/// final estimate.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DumpEdge {
    pub closure: bool,
    pub from: usize,
    pub to: usize,
    pub active: bool,
    pub chi2: f64,
    pub measured: [f64; 3],
    pub truth: [f64; 3],
    pub odom: [f64; 3],
}

/// A closure offered to [`SlamSystem::accept_closure`] and what became of it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DumpOffer {
    pub node: usize,
    pub anchor: usize,
    pub score: f64,
    pub gated: bool,
    pub error_m: f64,
    pub error_rad: f64,
}

/// Everything needed to tell true closures from false ones after a run (`--dump-graph`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct GraphDump {
    pub nodes: Vec<DumpNode>,
    pub edges: Vec<DumpEdge>,
    pub offers: Vec<DumpOffer>,
}

fn arr(p: &Pose2) -> [f64; 3] {
    [p.x_m, p.y_m, p.yaw_rad]
}

/// (translation, |yaw|) difference of two relative poses.
fn rel_error(measured: &Pose2, truth: &Pose2) -> (f64, f64) {
    let d = truth.between(measured);
    (d.x_m.hypot(d.y_m), d.yaw_rad.abs())
}

fn is_false(err: (f64, f64)) -> bool {
    err.0 > FALSE_CLOSURE_M || err.1 > FALSE_CLOSURE_RAD
}

/// The estimated map against the true one.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct MapAgreement {
    pub occupied_cells: usize,
    /// Share of mapped occupied cells within `tolerance_m` of a true obstacle.
    pub occupied_near_truth: f64,
    pub free_cells: usize,
    /// Share of mapped free cells that are free in the true map.
    pub free_truly_free: f64,
    pub tolerance_m: f64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct TimeStats {
    pub count: usize,
    pub median_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
    pub total_ms: f64,
}

impl TimeStats {
    pub(crate) fn from_seconds(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] * 1e3;
        Self {
            count: v.len(),
            median_ms: at(0.5),
            p95_ms: at(0.95),
            max_ms: at(1.0),
            total_ms: v.iter().sum::<f64>() * 1e3,
        }
    }
}

/// Goals for a cyclic tour: `count` free spots, each the farthest from those already chosen.
fn tour_goals(spots: &[Point2<f64>], start: Point2<f64>, count: usize) -> Vec<Point2<f64>> {
    let mut chosen = vec![start];
    let mut out = Vec::new();
    for _ in 0..count {
        let best = spots
            .iter()
            .map(|s| {
                let d = chosen.iter().map(|c| (s - c).norm()).fold(f64::INFINITY, f64::min);
                (d, *s)
            })
            .max_by(|a, b| a.0.total_cmp(&b.0));
        match best {
            Some((d, s)) if d > 1.0 => {
                chosen.push(s);
                out.push(s);
            }
            _ => break,
        }
    }
    out
}

/// Rigid 2D alignment `truth ≈ T ∘ estimate` of paired positions (Kabsch; no scale).
pub fn align_rigid(est: &[Point2<f64>], truth: &[Point2<f64>]) -> Pose2 {
    let n = est.len().min(truth.len());
    if n == 0 {
        return Pose2::IDENTITY;
    }
    let mean = |p: &[Point2<f64>]| p[..n].iter().fold(nalgebra::Vector2::zeros(), |a, q| a + q.coords) / n as f64;
    let (me, mt) = (mean(est), mean(truth));
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (e, t) in est[..n].iter().zip(&truth[..n]) {
        let (a, b) = (e.coords - me, t.coords - mt);
        sxx += a.x * b.x + a.y * b.y;
        sxy += a.x * b.y - a.y * b.x;
    }
    let yaw = sxy.atan2(sxx);
    let (s, c) = yaw.sin_cos();
    let rot = nalgebra::Vector2::new(c * me.x - s * me.y, s * me.x + c * me.y);
    let t = mt - rot;
    Pose2::new(t.x, t.y, yaw)
}

/// (RMSE, max) of the aligned position error and the largest aligned yaw error.
pub fn ate(est: &[Pose2], truth: &[Pose2]) -> (f64, f64, f64, Pose2) {
    let pe: Vec<Point2<f64>> = est.iter().map(|p| p.position()).collect();
    let pt: Vec<Point2<f64>> = truth.iter().map(|p| p.position()).collect();
    let align = align_rigid(&pe, &pt);
    let (mut s, mut mx, mut my) = (0.0, 0.0f64, 0.0f64);
    for (e, t) in est.iter().zip(truth) {
        let a = align.compose(e);
        let d = a.distance_to(t);
        s += d * d;
        mx = mx.max(d);
        my = my.max(wrap_angle(a.yaw_rad - t.yaw_rad).abs());
    }
    let n = est.len().min(truth.len()).max(1);
    ((s / n as f64).sqrt(), mx, my, align)
}

/// RMSE of the relative translation error over pairs `step_m` of travel apart, per meter.
pub fn rpe_per_m(est: &[Pose2], truth: &[Pose2], step_m: f64) -> f64 {
    let n = est.len().min(truth.len());
    let mut along = vec![0.0; n];
    for k in 1..n {
        along[k] = along[k - 1] + truth[k - 1].distance_to(&truth[k]);
    }
    let (mut s, mut count) = (0.0, 0usize);
    let mut j = 0;
    for i in 0..n {
        while j < n && along[j] - along[i] < step_m {
            j += 1;
        }
        if j >= n {
            break;
        }
        let de = est[i].between(&est[j]);
        let dt = truth[i].between(&truth[j]);
        let e = (de.position() - dt.position()).norm() / (along[j] - along[i]);
        s += e * e;
        count += 1;
    }
    if count == 0 {
        return 0.0;
    }
    (s / count as f64).sqrt()
}

/// Mapped cells against the true map, the estimate's frame moved into the world by `align`.
pub fn map_agreement(map: &OccupancyGrid, truth: &OccupancyGrid, align: &Pose2, tolerance_m: f64) -> MapAgreement {
    let tl = *truth.limits();
    let sources: Vec<bool> = truth.cells().iter().map(|s| *s == CellState::Occupied).collect();
    let dist_cells = edt_cells(&sources, tl.width, tl.height);
    let ml = *map.limits();
    let (mut occ, mut occ_ok, mut free, mut free_ok) = (0usize, 0usize, 0usize, 0usize);
    for (i, s) in map.cells().iter().enumerate() {
        if *s == CellState::Unknown {
            continue;
        }
        let p = align.transform_point(ml.center_of(ml.cell_at_index(i)));
        let truth_cell = tl.cell_of(p);
        match s {
            CellState::Occupied => {
                occ += 1;
                let near = truth_cell
                    .and_then(|c| tl.index(c))
                    .is_some_and(|k| dist_cells[k] * tl.resolution_m <= tolerance_m);
                occ_ok += usize::from(near);
            }
            CellState::Free => {
                free += 1;
                let ok = truth_cell.and_then(|c| truth.get(c)) == Some(CellState::Free);
                free_ok += usize::from(ok);
            }
            CellState::Unknown => {}
        }
    }
    let share = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    MapAgreement {
        occupied_cells: occ,
        occupied_near_truth: share(occ_ok, occ),
        free_cells: free,
        free_truly_free: share(free_ok, free),
        tolerance_m,
    }
}

/// The seeded tour of the module doc as a controller: plans each leg on the true map and
/// follows it on the true pose. Shared by the mapping and localization graders.
pub(crate) struct TourDriver {
    planning: PlanningMap,
    goals: Vec<Point2<f64>>,
    ws: crate::nav::astar::Workspace,
    follower: FollowerState,
    path: Vec<Point2<f64>>,
    goal_index: usize,
    goals_reached: usize,
    failures: usize,
    last_t: f64,
    world_spec: String,
    follower_params: crate::nav::follower::FollowerParams,
}

impl TourDriver {
    pub(crate) fn new(cfg: &Config, scenario: &crate::hw::sim::simulator::Scenario, world_spec: &str) -> Result<Self> {
        let plan_grid = scenario.world.rasterize(0.1, cfg.robot.height_m, cfg.robot.max_step_m);
        let spots = crate::app::worlds::free_spots(&plan_grid, 0.5);
        let planning = PlanningMap::new(plan_grid, &cfg.planner);
        let goals = tour_goals(&spots, scenario.start.position(), 4);
        if goals.is_empty() {
            bail!("world `{world_spec}` has no free spot 1 m from the start to drive to");
        }
        Ok(Self {
            planning,
            goals,
            ws: crate::nav::astar::Workspace::new(),
            follower: FollowerState::new(),
            path: Vec::new(),
            goal_index: 0,
            goals_reached: 0,
            failures: 0,
            last_t: 0.0,
            world_spec: world_spec.to_string(),
            follower_params: cfg.follower.clone(),
        })
    }

    pub(crate) fn goals_reached(&self) -> usize {
        self.goals_reached
    }

    /// Forgets the current leg (after a teleport).
    pub(crate) fn replan(&mut self) {
        self.path.clear();
    }

    /// One control step at `stamp_s` from the true pose `here`: plan a leg when there is none,
    /// follow it, command the simulator.
    pub(crate) fn drive(&mut self, sim: &mut Simulator, here: &Pose2, stamp_s: f64) -> Result<()> {
        if self.path.is_empty() {
            let goal = self.goals[self.goal_index % self.goals.len()];
            match self.planning.plan(here.position(), goal, &mut self.ws, None) {
                Ok(p) => {
                    self.path = p.waypoints;
                    self.follower.reset();
                }
                Err(_) => {
                    self.failures += 1;
                    self.goal_index += 1;
                    if self.failures > 4 * self.goals.len() {
                        bail!("no goal of the tour in `{}` can be planned to", self.world_spec);
                    }
                    sim.command(VelocityCommand::STOP)?;
                    return Ok(());
                }
            }
        }
        let input = FollowerInput {
            dt_s: stamp_s - self.last_t,
            morp: MorpReport::default(),
            map: None,
        };
        self.last_t = stamp_s;
        let out = follow(&mut self.follower, here, &self.path, &input, &self.follower_params);
        match out.status {
            FollowerStatus::Arrived => {
                self.goals_reached += 1;
                self.goal_index += 1;
                self.path.clear();
            }
            FollowerStatus::Strayed { .. } | FollowerStatus::Blocked { .. } | FollowerStatus::NoPath => {
                self.path.clear();
            }
            FollowerStatus::Following | FollowerStatus::LocalPolicy { .. } => {}
        }
        sim.command(out.cmd)?;
        Ok(())
    }
}

/// Drives the seeded tour in `world_spec` for `duration_s` simulated seconds with SLAM running
/// on every frame, and grades it. `cfg.sim.seed` seeds the world, route and noise.
pub fn run_slam_sim(cfg: &Config, world_spec: &str, duration_s: f64) -> Result<SimSlamReport> {
    run_slam_sim_dump(cfg, world_spec, duration_s).map(|(r, _)| r)
}

/// [`run_slam_sim`] and the truth-labelled pose graph.
pub fn run_slam_sim_dump(cfg: &Config, world_spec: &str, duration_s: f64) -> Result<(SimSlamReport, GraphDump)> {
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 24.0 * 3600.0) {
        bail!("--duration-s {duration_s} must be a positive number of seconds (at most a day)");
    }
    let seed = cfg.sim.seed;
    let world: World = crate::app::worlds::load_world(world_spec, seed)?;
    let scenario = crate::app::worlds::scenario_in(world, seed, 0)?;
    let truth_map = crate::app::worlds::true_map(&scenario.world, &cfg.robot);
    let mut tour = TourDriver::new(cfg, &scenario, world_spec)?;
    let mut sim = Simulator::new(cfg, scenario.clone()).context("starting the simulator")?;
    let mut params = cfg.slam.clone();
    params.inline_loop_closure = false;
    let mut slam = SlamSystem::new(params.clone(), WheelGeometry::from_robot(&cfg.robot))?;
    let mut closer = LoopCloser::new(params.loop_closure.clone(), params.matcher.clone());
    let mut imu = Vec::new();
    let (mut frame_s, mut loop_s) = (Vec::new(), Vec::new());
    let (mut truth, mut odom) = (Vec::new(), Vec::new());
    let mut path_length_m = 0.0;
    let mut last_true = sim.true_pose();
    // The frame each keyframe came from, and every closure offered with its truth label.
    let mut kf_frame: Vec<usize> = Vec::new();
    let mut offers: Vec<DumpOffer> = Vec::new();
    let mut stamps = Vec::new();
    while sim.next_frame_time_s() <= duration_s {
        sim.run_until(sim.next_frame_time_s())?;
        let here = sim.true_pose();
        path_length_m += last_true.distance_to(&here);
        last_true = here;
        // Sensors in time order: wheels and gyro up to the frame, then the frame.
        imu.clear();
        sim.poll_imu(&mut imu)?;
        for s in &imu {
            slam.push_imu(s);
        }
        if let Some(w) = sim.poll_wheels()? {
            slam.push_wheels(&w)?;
        }
        let Some(frame) = sim.poll_frame()? else { continue };
        let t0 = Instant::now();
        let out = slam.push_depth_frame(&frame)?;
        frame_s.push(t0.elapsed().as_secs_f64());
        if let Some(k) = out.keyframe {
            debug_assert_eq!(k, kf_frame.len());
            kf_frame.push(truth.len());
        }
        truth.push(here);
        odom.push(slam.odom_pose_at(frame.stamp_s));
        stamps.push(frame.stamp_s);
        let jobs = slam.take_loop_jobs();
        if !jobs.is_empty() {
            let t0 = Instant::now();
            let found: Vec<_> = jobs.iter().filter_map(|j| closer.search(j)).collect();
            loop_s.push(t0.elapsed().as_secs_f64());
            for c in found {
                let verdict = slam.accept_closure(c)?;
                let t = truth[kf_frame[c.anchor_node]].between(&truth[kf_frame[c.node]]);
                let (error_m, error_rad) = rel_error(&c.anchor_from_node, &t);
                offers.push(DumpOffer {
                    node: c.node,
                    anchor: c.anchor_node,
                    score: c.score,
                    gated: matches!(verdict, crate::nav::slam::ClosureVerdict::Implausible { .. }),
                    error_m,
                    error_rad,
                });
            }
        }
        tour.drive(&mut sim, &here, frame.stamp_s)?;
    }
    slam.finish()?;
    let est: Vec<Pose2> = slam.trajectory().into_iter().map(|(_, p)| p).collect();
    if est.len() != truth.len() || est.is_empty() {
        bail!(
            "SLAM logged {} poses for {} frames; nothing to grade",
            est.len(),
            truth.len()
        );
    }
    let (ate_rmse_m, ate_max_m, max_yaw_error_rad, align) = ate(&est, &truth);
    let (odometry_ate_rmse_m, _, _, _) = ate(&odom, &truth);
    let map = map_agreement(slam.occupancy_grid(), &truth_map, &align, 0.1);
    let (closures_accepted, closures_rejected) = slam.closure_counts();
    let dump = graph_dump(&slam, &kf_frame, &truth, &odom, &stamps, offers);
    let closure_truth = grade_closures(&dump);
    let report = SimSlamReport {
        world: world_spec.to_string(),
        seed,
        duration_s,
        path_length_m,
        frames: truth.len(),
        keyframes: slam.keyframe_count(),
        submaps: slam.submap_count(),
        goals_reached: tour.goals_reached(),
        closures_accepted,
        closures_rejected,
        ate_rmse_m,
        ate_max_m,
        odometry_ate_rmse_m,
        rpe_per_m: rpe_per_m(&est, &truth, 1.0),
        odometry_rpe_per_m: rpe_per_m(&odom, &truth, 1.0),
        max_yaw_error_rad,
        gyro_bias_radps: slam.gyro_bias_radps(),
        map,
        frame_time_ms: TimeStats::from_seconds(frame_s),
        loop_search_time_ms: TimeStats::from_seconds(loop_s),
        closure_truth,
    };
    Ok((report, dump))
}

fn graph_dump(
    slam: &SlamSystem,
    kf_frame: &[usize],
    truth: &[Pose2],
    odom: &[Pose2],
    stamps: &[f64],
    offers: Vec<DumpOffer>,
) -> GraphDump {
    let g = slam.graph();
    let nodes = kf_frame
        .iter()
        .zip(&g.poses)
        .map(|(&f, p)| DumpNode {
            frame: f,
            stamp_s: stamps[f],
            truth: arr(&truth[f]),
            odom: arr(&odom[f]),
            estimate: arr(p),
        })
        .collect();
    let edges = g
        .edges
        .iter()
        .map(|e| {
            let (a, b) = (kf_frame[e.from], kf_frame[e.to]);
            DumpEdge {
                closure: e.kind == crate::nav::slam::EdgeKind::LoopClosure,
                from: e.from,
                to: e.to,
                active: e.active,
                chi2: g.edge_chi2(e),
                measured: arr(&e.measurement),
                truth: arr(&truth[a].between(&truth[b])),
                odom: arr(&odom[a].between(&odom[b])),
            }
        })
        .collect();
    GraphDump { nodes, edges, offers }
}

fn grade_closures(d: &GraphDump) -> ClosureTruth {
    let mut t = ClosureTruth::default();
    let pose = |a: &[f64; 3]| Pose2::new(a[0], a[1], a[2]);
    let mut sq = 0.0;
    for e in d.edges.iter().filter(|e| e.closure) {
        let err = rel_error(&pose(&e.measured), &pose(&e.truth));
        let f = is_false(err);
        match (e.active, f) {
            (true, false) => t.kept_true += 1,
            (true, true) => t.kept_false += 1,
            (false, false) => t.pruned_true += 1,
            (false, true) => t.pruned_false += 1,
        }
        if e.active {
            sq += err.0 * err.0;
        }
    }
    for o in d.offers.iter().filter(|o| o.gated) {
        if is_false((o.error_m, o.error_rad)) {
            t.gated_false += 1;
        } else {
            t.gated_true += 1;
        }
    }
    let kept = t.kept_true + t.kept_false;
    if kept > 0 {
        t.kept_rms_error_m = (sq / kept as f64).sqrt();
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closures_are_graded_kept_pruned_or_gated_against_the_truth() {
        let edge = |closure: bool, active: bool, measured: [f64; 3]| DumpEdge {
            closure,
            from: 0,
            to: 1,
            active,
            chi2: 0.0,
            measured,
            truth: [1.0, 0.0, 0.0],
            odom: [1.0, 0.0, 0.0],
        };
        let offer = |gated: bool, error_m: f64, error_rad: f64| DumpOffer {
            node: 1,
            anchor: 0,
            score: 0.5,
            gated,
            error_m,
            error_rad,
        };
        let dump = GraphDump {
            nodes: vec![],
            edges: vec![
                // An odometry edge, however wrong, is not a closure.
                edge(false, true, [3.0, 0.0, 0.0]),
                edge(true, true, [1.03, 0.0, 0.0]),  // kept, true (3 cm off)
                edge(true, true, [1.2, 0.0, 0.0]),   // kept, false (20 cm off)
                edge(true, true, [1.0, 0.0, 0.08]),  // kept, false (0.08 rad off)
                edge(true, false, [1.0, 0.02, 0.0]), // pruned, true
                edge(true, false, [0.5, 0.0, 0.0]),  // pruned, false
            ],
            offers: vec![offer(true, 0.01, 0.01), offer(true, 0.3, 0.0), offer(false, 0.5, 0.5)],
        };
        let t = grade_closures(&dump);
        assert_eq!((t.kept_true, t.kept_false), (1, 2));
        assert_eq!((t.pruned_true, t.pruned_false), (1, 1));
        assert_eq!((t.gated_true, t.gated_false), (1, 1));
        let rms = ((0.03f64.powi(2) + 0.2f64.powi(2) + 0.0) / 3.0).sqrt();
        assert!(
            (t.kept_rms_error_m - rms).abs() < 1e-9,
            "{} vs {rms}",
            t.kept_rms_error_m
        );
    }

    #[test]
    fn rigid_alignment_recovers_a_known_transform() {
        let t = Pose2::new(1.0, -2.0, 0.7);
        let est: Vec<Point2<f64>> = (0..20)
            .map(|k| Point2::new(k as f64 * 0.3, (k as f64 * 0.5).sin()))
            .collect();
        let truth: Vec<Point2<f64>> = est.iter().map(|p| t.transform_point(*p)).collect();
        let a = align_rigid(&est, &truth);
        assert!(
            a.distance_to(&t) < 1e-9 && (a.yaw_rad - t.yaw_rad).abs() < 1e-9,
            "{a:?}"
        );
    }

    #[test]
    fn ate_and_rpe_of_a_uniformly_drifting_track() {
        // truth along x; the estimate stretched by 2 %: RPE is 0.02 m/m everywhere.
        let truth: Vec<Pose2> = (0..200).map(|k| Pose2::new(k as f64 * 0.05, 0.0, 0.0)).collect();
        let est: Vec<Pose2> = truth.iter().map(|p| Pose2::new(p.x_m * 1.02, 0.0, 0.0)).collect();
        let r = rpe_per_m(&est, &truth, 1.0);
        assert!((r - 0.02).abs() < 1e-9, "{r}");
        let (rmse, max, yaw, _) = ate(&truth, &truth);
        assert!(rmse < 1e-12 && max < 1e-12 && yaw < 1e-12);
        let (rmse, _, _, _) = ate(&est, &truth);
        assert!(rmse > 0.01 && rmse < 0.1, "{rmse}");
    }

    #[test]
    fn map_agreement_counts_cells_off_the_walls() {
        use crate::nav::grid::{Cell, MapLimits};
        let lim = MapLimits::new(40, 40, 0.05, 0.0, 0.0);
        let mut truth = OccupancyGrid::new(lim, CellState::Free);
        for r in 0..40 {
            truth.set(Cell::new(10, r), CellState::Occupied);
        }
        let mut map = OccupancyGrid::new(lim, CellState::Unknown);
        for r in 0..40 {
            map.set(Cell::new(10, r), CellState::Occupied); // on the wall
            map.set(Cell::new(30, r), CellState::Occupied); // a doubled wall 1 m off
            map.set(Cell::new(20, r), CellState::Free);
        }
        let a = map_agreement(&map, &truth, &Pose2::IDENTITY, 0.1);
        assert_eq!(a.occupied_cells, 80);
        assert!((a.occupied_near_truth - 0.5).abs() < 1e-12, "{a:?}");
        assert_eq!(a.free_cells, 40);
        assert!((a.free_truly_free - 1.0).abs() < 1e-12);
    }
}
