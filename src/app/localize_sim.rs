//! `dpoom slam --sim WORLD --localize MAP`: localization graded against the simulator's truth.
//!
//! Entry point: [`run_localize_sim`]. Each trial drives the seeded tour of
//! [`crate::app::slam_sim`] (trial `i` uses seed `sim.seed + i`, so its start pose differs)
//! through WORLD with the real [`Simulator`], feeds wheels, gyro and depth frames to a
//! [`Localizer`] on MAP started from a guess `--initial-error` off the true pose (random
//! bearing, random sign of the yaw error), and grades it:
//!
//! - a frame is *correct* when the estimate is within 0.1 m and 0.1 rad of the truth;
//! - `converged_s`: the first frame that is tracking and correct;
//! - `tracking_rmse_m`: RMSE of the position error over the frames after convergence,
//!   leaving out the stretch between a kidnapping and its recovery;
//! - `lost_fraction`: share of frames reported `Lost`; `false_tracking_fraction`: share of
//!   `Tracking` frames more than 0.3 m off (a confident wrong answer);
//! - `--kidnap-at S`: the robot is teleported to a free spot at least 3 m away at S seconds;
//!   `recovered_s` is the time from then to the first tracking, correct frame.
//!
//! WORLD and MAP may be different maps of one place in different frames (the Fetch office on
//! two dates): `map_from_world` is then found by [`register_grids`] before the trials and the
//! truth is moved into the map's frame with it. The registration's fit is reported; its own
//! error (a few centimetres on the office) is inside every error figure.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::app::slam_sim::{TimeStats, TourDriver};
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::hw::sim::world::World;
use crate::hw::{DepthCamera, DriveBase, Imu};
use crate::nav::geom::{wrap_angle, Pose2};
use crate::nav::localize::register::register_grids;
use crate::nav::localize::{LikelihoodField, LocalizationState, LocalizeParams, Localizer};
use crate::nav::slam::WheelGeometry;

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalizeSimOptions {
    pub world: String,
    pub map: String,
    pub duration_s: f64,
    /// Distance of the initial guess from the truth, meters.
    pub initial_error_m: f64,
    /// Yaw error of the initial guess, degrees.
    pub initial_error_deg: f64,
    pub trials: usize,
    pub kidnap_at_s: Option<f64>,
    pub params: LocalizeParams,
}

/// One trial.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LocalizeRun {
    pub seed: u64,
    pub frames: usize,
    pub converged_s: Option<f64>,
    pub tracking_rmse_m: Option<f64>,
    pub tracking_max_m: Option<f64>,
    pub tracking_frames: usize,
    pub lost_fraction: f64,
    pub false_tracking_fraction: f64,
    pub kidnapped_at_s: Option<f64>,
    pub recovered_s: Option<f64>,
    pub final_state: LocalizationState,
    pub final_error_m: f64,
    pub mean_particles: f64,
    pub frame_time_ms: TimeStats,
    /// Every change of the reported state, lost check and global restart, in order: what a
    /// trial that ends on a wrong place did to get there.
    pub events: Vec<LocalizeEvent>,
    #[serde(skip)]
    sq_errors: Vec<f64>,
}

/// One entry of [`LocalizeRun::events`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LocalizeEvent {
    pub t_s: f64,
    /// The state reported from this frame on; `lost_check here H elsewhere E` when lost
    /// detection weighed a restart (inlier shares, see `LocalizeParams::lost_confirm_margin`);
    /// `restart` when it restarted global localization; `tracking_far` when a stretch of
    /// `Tracking` more than 0.3 m off begins.
    pub what: String,
    /// Distance of the reported pose from the truth, meters (for `lost_check`, the previous
    /// frame's: the pose that was checked).
    pub error_m: f64,
}

/// The whole run: the aggregate figures the issue asks for, then every trial.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LocalizeSimReport {
    pub world: String,
    pub map: String,
    /// `map_from_world` used to grade (identity when WORLD and MAP are the same file).
    pub map_from_world: Pose2,
    /// Share of the world's walls within 0.1 m of the map's after registration.
    pub registration_inlier_fraction: f64,
    pub duration_s: f64,
    pub initial_error_m: f64,
    pub initial_error_deg: f64,
    pub trials: usize,
    /// Median over the trials that converged.
    pub converged_s: Option<f64>,
    /// Share of trials converged within 3 s.
    pub converged_within_3s: f64,
    /// RMSE over every tracked frame of every trial.
    pub tracking_rmse_m: Option<f64>,
    /// Mean over trials.
    pub lost_fraction: f64,
    pub false_tracking_fraction: f64,
    /// Median over trials that recovered; `recovered_trials` of `trials` did.
    pub recovered_s: Option<f64>,
    pub recovered_trials: usize,
    /// Over every frame of every trial.
    pub frame_time_ms: TimeStats,
    pub runs: Vec<LocalizeRun>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

fn is_correct(est: &Pose2, truth: &Pose2) -> bool {
    est.distance_to(truth) <= 0.1 && wrap_angle(est.yaw_rad - truth.yaw_rad).abs() <= 0.1
}

/// Runs the trials. `cfg.sim.seed` seeds the first.
pub fn run_localize_sim(cfg: &Config, opts: &LocalizeSimOptions) -> Result<LocalizeSimReport> {
    if !(opts.duration_s.is_finite() && opts.duration_s > 0.0 && opts.duration_s <= 24.0 * 3600.0) {
        bail!(
            "--duration-s {} must be a positive number of seconds (at most a day)",
            opts.duration_s
        );
    }
    if !(opts.initial_error_m.is_finite() && opts.initial_error_m >= 0.0 && opts.initial_error_m <= 100.0) {
        bail!(
            "--initial-error distance {} m must be within 0..100",
            opts.initial_error_m
        );
    }
    if !(opts.initial_error_deg.is_finite() && opts.initial_error_deg.abs() <= 180.0) {
        bail!(
            "--initial-error angle {} deg must be within -180..180",
            opts.initial_error_deg
        );
    }
    if opts.trials == 0 || opts.trials > 10_000 {
        bail!("--trials {} must be 1..10000", opts.trials);
    }
    if let Some(k) = opts.kidnap_at_s {
        if !(k.is_finite() && k > 0.0 && k < opts.duration_s) {
            bail!("--kidnap-at {k} must lie inside the run (0..{} s)", opts.duration_s);
        }
    }
    opts.params.validate().context("localization parameters")?;
    let world: World = crate::app::worlds::load_world(&opts.world, cfg.sim.seed)?;
    let map = crate::app::maps::load_map(Path::new(&opts.map))
        .with_context(|| format!("loading localization map {}", opts.map))?
        .grid;
    let model = Localizer::field_model(&opts.params);
    let field = Arc::new(LikelihoodField::new(&map, model, &opts.map)?);
    let same = Path::new(&opts.world).canonicalize().ok() == Path::new(&opts.map).canonicalize().ok();
    let world_grid = crate::app::worlds::true_map(&world, &cfg.robot);
    let (map_from_world, inliers) = if same {
        (Pose2::IDENTITY, 1.0)
    } else {
        let reg = register_grids(&map, &world_grid, 0.3)?
            .with_context(|| format!("cannot align world `{}` with map `{}`", opts.world, opts.map))?;
        (reg.reference_from_moving, reg.inlier_fraction)
    };
    let mut runs = Vec::with_capacity(opts.trials);
    for i in 0..opts.trials {
        let seed = cfg.sim.seed.wrapping_add(i as u64);
        runs.push(run_trial(cfg, opts, &world, &field, &map_from_world, seed)?);
    }
    let n = runs.len() as f64;
    let all_sq: Vec<f64> = runs.iter().flat_map(|r| r.sq_errors.iter().copied()).collect();
    Ok(LocalizeSimReport {
        world: opts.world.clone(),
        map: opts.map.clone(),
        map_from_world,
        registration_inlier_fraction: inliers,
        duration_s: opts.duration_s,
        initial_error_m: opts.initial_error_m,
        initial_error_deg: opts.initial_error_deg,
        trials: runs.len(),
        converged_s: median(runs.iter().filter_map(|r| r.converged_s).collect()),
        converged_within_3s: runs.iter().filter(|r| r.converged_s.is_some_and(|t| t <= 3.0)).count() as f64 / n,
        tracking_rmse_m: (!all_sq.is_empty()).then(|| (all_sq.iter().sum::<f64>() / all_sq.len() as f64).sqrt()),
        lost_fraction: runs.iter().map(|r| r.lost_fraction).sum::<f64>() / n,
        false_tracking_fraction: runs.iter().map(|r| r.false_tracking_fraction).sum::<f64>() / n,
        recovered_s: median(runs.iter().filter_map(|r| r.recovered_s).collect()),
        recovered_trials: runs.iter().filter(|r| r.recovered_s.is_some()).count(),
        frame_time_ms: merge_times(&runs),
        runs,
    })
}

/// Pooled frame-time figures: medians and p95 as the worst trial's, totals summed.
fn merge_times(runs: &[LocalizeRun]) -> TimeStats {
    let mut t = TimeStats::default();
    for r in runs {
        let f = r.frame_time_ms;
        t.count += f.count;
        t.total_ms += f.total_ms;
        t.median_ms = t.median_ms.max(f.median_ms);
        t.p95_ms = t.p95_ms.max(f.p95_ms);
        t.max_ms = t.max_ms.max(f.max_ms);
    }
    t
}

fn run_trial(
    cfg: &Config,
    opts: &LocalizeSimOptions,
    world: &World,
    field: &Arc<LikelihoodField>,
    map_from_world: &Pose2,
    seed: u64,
) -> Result<LocalizeRun> {
    let mut cfg = cfg.clone();
    cfg.sim.seed = seed;
    let scenario = crate::app::worlds::scenario_in(world.clone(), seed, 0)?;
    let spots = crate::app::worlds::free_spots(&world.rasterize(0.1, cfg.robot.height_m, cfg.robot.max_step_m), 0.5);
    let mut tour = TourDriver::new(&cfg, &scenario, &opts.world)?;
    let mut sim = Simulator::new(&cfg, scenario.clone()).context("starting the simulator")?;
    let mut loc = Localizer::new(
        field.clone(),
        opts.params.clone(),
        cfg.slam.scan.clone(),
        cfg.slam.odometry.clone(),
        WheelGeometry::from_robot(&cfg.robot),
        seed,
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x10CA1);
    let start = map_from_world.compose(&scenario.start);
    let bearing = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let yaw_err = opts.initial_error_deg.to_radians();
    let guess = Pose2::new(
        start.x_m + opts.initial_error_m * bearing.cos(),
        start.y_m + opts.initial_error_m * bearing.sin(),
        wrap_angle(start.yaw_rad + sign * yaw_err),
    );
    // The operator's covariance: the error is about one standard deviation.
    loc.set_pose(guess, opts.initial_error_m.max(0.05), yaw_err.abs().max(0.03))?;
    let mut imu = Vec::new();
    let mut frame_s = Vec::new();
    let (mut frames, mut lost, mut tracking, mut false_tracking) = (0usize, 0usize, 0usize, 0usize);
    let mut particles_sum = 0.0;
    let mut converged_s = None;
    let mut kidnapped_at_s = None;
    let mut recovered_s = None;
    let mut sq_errors = Vec::new();
    let mut max_err: f64 = 0.0;
    let mut last = (LocalizationState::Lost, f64::INFINITY);
    let mut events = Vec::new();
    let mut last_state = None;
    let mut was_far = false;
    while sim.next_frame_time_s() <= opts.duration_s {
        sim.run_until(sim.next_frame_time_s())?;
        if let (Some(k), None) = (opts.kidnap_at_s, kidnapped_at_s) {
            if sim.next_frame_time_s() >= k {
                let here = sim.true_pose().position();
                let far: Vec<_> = spots.iter().filter(|s| (*s - here).norm() >= 3.0).collect();
                if far.is_empty() {
                    bail!(
                        "world `{}` has no free spot 3 m from the robot to kidnap it to",
                        opts.world
                    );
                }
                let to = *far[rng.random_range(0..far.len())];
                let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
                sim.teleport(Pose2::new(to.x, to.y, yaw));
                tour.replan();
                kidnapped_at_s = Some(sim.next_frame_time_s());
            }
        }
        let here = sim.true_pose();
        imu.clear();
        sim.poll_imu(&mut imu)?;
        for s in &imu {
            loc.push_imu(s);
        }
        if let Some(w) = sim.poll_wheels()? {
            loc.push_wheels(&w)?;
        }
        let Some(frame) = sim.poll_frame()? else { continue };
        let t0 = Instant::now();
        let out = loc.push_depth_frame(&frame);
        frame_s.push(t0.elapsed().as_secs_f64());
        let est = out.estimate;
        let truth = map_from_world.compose(&here);
        let err = est.pose.distance_to(&truth);
        let t = frame.stamp_s;
        frames += 1;
        particles_sum += est.particles as f64;
        lost += usize::from(est.state == LocalizationState::Lost);
        let good = est.state == LocalizationState::Tracking && is_correct(&est.pose, &truth);
        if est.state == LocalizationState::Tracking {
            tracking += 1;
            false_tracking += usize::from(err > 0.3);
        }
        if converged_s.is_none() && kidnapped_at_s.is_none() && good {
            converged_s = Some(t);
        }
        if let Some(k) = kidnapped_at_s {
            if recovered_s.is_none() && t > k && good {
                recovered_s = Some(t - k);
            }
        }
        let in_kidnap_window = kidnapped_at_s.is_some() && recovered_s.is_none();
        if converged_s.is_some() && !in_kidnap_window {
            sq_errors.push(err * err);
            max_err = max_err.max(err);
        }
        if let Some(c) = out.lost_check {
            events.push(LocalizeEvent {
                t_s: t,
                what: format!(
                    "lost_check here {:.2} elsewhere {}",
                    c.inliers_here,
                    c.inliers_elsewhere.map_or("none".to_string(), |f| format!("{f:.2}"))
                ),
                error_m: last.1,
            });
        }
        if out.relocalization_started {
            events.push(LocalizeEvent {
                t_s: t,
                what: "restart".into(),
                error_m: err,
            });
        }
        if last_state != Some(est.state) {
            events.push(LocalizeEvent {
                t_s: t,
                what: est.state.to_string(),
                error_m: err,
            });
            last_state = Some(est.state);
        }
        let far = est.state == LocalizationState::Tracking && err > 0.3;
        if far && !was_far {
            events.push(LocalizeEvent {
                t_s: t,
                what: "tracking_far".into(),
                error_m: err,
            });
        }
        was_far = far;
        last = (est.state, err);
        tour.drive(&mut sim, &here, t)?;
    }
    if frames == 0 {
        bail!("the simulator gave no depth frame in {} s", opts.duration_s);
    }
    let f = frames as f64;
    Ok(LocalizeRun {
        seed,
        frames,
        converged_s,
        tracking_rmse_m: (!sq_errors.is_empty())
            .then(|| (sq_errors.iter().sum::<f64>() / sq_errors.len() as f64).sqrt()),
        tracking_max_m: (!sq_errors.is_empty()).then_some(max_err),
        tracking_frames: sq_errors.len(),
        lost_fraction: lost as f64 / f,
        false_tracking_fraction: if tracking == 0 {
            0.0
        } else {
            false_tracking as f64 / tracking as f64
        },
        kidnapped_at_s,
        recovered_s,
        final_state: last.0,
        final_error_m: last.1,
        mean_particles: particles_sum / f,
        frame_time_ms: TimeStats::from_seconds(frame_s),
        events,
        sq_errors,
    })
}
