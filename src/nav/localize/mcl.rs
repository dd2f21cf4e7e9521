//! Monte Carlo localization (AMCL-style) on the virtual scan, refined by scan matching.
//!
//! One [`Localizer`] per map. Per scan ([`Localizer::push_scan`]):
//!
//! 1. **Motion**: every particle moves by the odometry increment since the last scan through
//!    the sampled diff-drive odometry model (Probabilistic Robotics table 5.6, AMCL's `diff`
//!    model with `alpha1..4`), including AMCL's fix for driving backwards.
//! 2. **Sensor** (after `update_min_distance_m` of travel or `update_min_angle_rad` of turning,
//!    like AMCL): each particle's log-weight grows by `likelihood_exponent * Σ ln p(z_j | x)`
//!    over up to `beams_per_update` scan points on the [`LikelihoodField`] (the scan reaches
//!    `scan_max_range_m`, 8 m, further than the mapping front end's 4 m), plus, for each of up to `free_space_rays` beams that crosses a map obstacle before its end
//!    when cast from the particle (sphere tracing on the distance field), the cost of one
//!    point far from any obstacle: the likelihood field alone scores end points only, so floor
//!    seen to 4 m said nothing against a particle facing a wall 2 m away. The exponent tempers
//!    the product over correlated neighbouring points, and is lowered further for one update
//!    when the full exponent would leave fewer than `min_update_ess_fraction` effective
//!    samples (adaptive tempering), so a sparse cloud is not collapsed by one scan. The mean per-point likelihood feeds the
//!    short/long-term averages `w_fast` / `w_slow` (Probabilistic Robotics table 8.3).
//! 3. **Resampling** only when the effective sample size `1 / Σ w²` falls below
//!    `resample_ess_fraction * N`: low-variance (systematic) resampling, with the number of
//!    samples chosen by KLD sampling (Fox 2003: enough for the bins the samples occupy), and
//!    each sample replaced by a uniformly random pose with probability
//!    `max(0, 1 - w_fast / w_slow)` (AMCL's recovery) unless the estimate is tracking (a
//!    departure from AMCL: kidnapping while tracking is left to the lost detection, step 6).
//! 4. **Estimate**: the heaviest cluster of particles (the 0.5 m cell with the most weight,
//!    then the particles near it in position and yaw): weighted mean and covariance, and the
//!    state (`Tracking` when the cluster holds most of the weight and is tight, `Lost` when the
//!    cloud is spread like a global one, else `Converging`).
//! 5. **Refinement**: when not lost, the scan is matched against the map with
//!    [`match_scan`] (correlative search + least squares, the mapping system's matcher) around
//!    the last refined pose moved by odometry, or the cluster mean. A match within
//!    `max_refine_offset_*` of the cluster mean is the reported pose; the filter itself is not
//!    moved by it, so it remains an independent check on the refinement.
//! 6. **Lost detection**: a tracking estimate whose scan fits the map poorly (inlier share
//!    below `lost_inlier_fraction` for `lost_after_scans` scans in a row) restarts global
//!    localization when the scan fits clearly better elsewhere (a branch-and-bound search
//!    finds a pose with an inlier share of `lost_confirm_min_fit` and `lost_confirm_margin`
//!    above the estimate's) or nowhere at all: the robot was kidnapped or the estimate is
//!    wrong. A poor fit with no clearly better one elsewhere is a changed map (furniture
//!    moved since it was made) or a look-alike the check cannot tell from the truth: the pose
//!    is kept and reported `Doubtful` until the scan fits again.
//!
//! Global localization ([`Localizer::start_global`]) spreads `max_particles` over the map's
//! free space. Because a narrow depth-camera scan in a large building rarely singles out a pose
//! from a uniform cloud, while not tracking the localizer also runs a branch-and-bound match of
//! the scan within `global_search_window_m` of the heaviest cluster (all yaws; after an
//! operator's [`Localizer::set_pose`], only within three of its standard deviations) every
//! `global_search_interval_s` ([`match_branch_and_bound`])
//! and draws `global_proposal_share` of the particles around its hypotheses (sensor
//! resetting, Lenser & Veloso 2000, with several hypotheses instead of one): the
//! branch-and-bound answer and the cloud's best-fitting particles, each refined by the matcher
//! and weighed by the tempered fit of the scan times, after an operator's pose, the operator's
//! Gaussian prior; only hypotheses the cloud does not already hold are drawn. The filter's
//! later updates keep or discard them. (With the argmax alone, a scan of one flat wall put the
//! filter on an arbitrary place along the wall, 2-4 m from the truth in the Fetch office.)
//!
//! Departures from AMCL: tempered log-likelihood instead of the sum of cubed beam likelihoods,
//! with a free-space term in place of the beam model's;
//! KLD's z is the normal quantile (AMCL passes 0.99); the reported pose is the scan-matched
//! one; the explicit lost trigger and global proposals are additions.

use std::collections::HashMap;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::field::{FieldModel, LikelihoodField};
use super::{LocalizeError, LocalizeParams};
use crate::hw::{DepthFrame, ImuSample, WheelTicks};
use crate::nav::geom::{wrap_angle, Point2, Pose2};
use crate::nav::slam::matcher::{match_branch_and_bound, match_scan, PrecomputedGrids};
use crate::nav::slam::odometry::{OdometryParams, WheelGeometry, WheelOdometry};
use crate::nav::slam::scan::{Scan, VirtualScanParams, VirtualScanner};

/// How sure the localizer is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocalizationState {
    /// No usable hypothesis: global localization is running.
    Lost,
    /// One or a few hypotheses, not yet tight.
    Converging,
    /// Was tracking, but lost detection found the scan fitting the map poorly here and no
    /// clearly better fit elsewhere: a changed map (furniture moved since it was made), or a
    /// look-alike place the check cannot tell from the truth. The pose is kept, and driven on,
    /// until the scan fits again.
    Doubtful,
    /// One tight hypothesis that fits the scan.
    Tracking,
}

impl std::fmt::Display for LocalizationState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Lost => "lost",
            Self::Converging => "converging",
            Self::Doubtful => "doubtful",
            Self::Tracking => "tracking",
        })
    }
}

/// The localizer's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// `map_from_base`: the refined pose when the refinement succeeded, else the cluster mean.
    pub pose: Pose2,
    /// The heaviest particle cluster's weighted mean.
    pub filter_mean: Pose2,
    /// Covariance of that cluster in (x m, y m, yaw rad), row-major.
    pub covariance: [[f64; 3]; 3],
    /// Share of the total weight in the cluster.
    pub cluster_weight: f64,
    /// Position spread of the whole cloud, meters.
    pub spread_m: f64,
    pub state: LocalizationState,
    pub particles: usize,
    /// Share of scan points within `inlier_distance_m` of an obstacle at `pose`.
    pub inlier_fraction: f64,
    /// The pose came from scan matching.
    pub refined: bool,
}

impl PoseEstimate {
    /// Standard deviation of position (root of the trace of the xy block), meters.
    pub fn sigma_xy_m(&self) -> f64 {
        (self.covariance[0][0] + self.covariance[1][1]).max(0.0).sqrt()
    }

    pub fn sigma_yaw_rad(&self) -> f64 {
        self.covariance[2][2].max(0.0).sqrt()
    }
}

/// What one scan did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalizeOutcome {
    pub estimate: PoseEstimate,
    /// The sensor update ran.
    pub updated: bool,
    pub resampled: bool,
    /// A global branch-and-bound proposal was drawn.
    pub global_proposal: bool,
    /// Lost detection restarted global localization on this scan.
    pub relocalization_started: bool,
    /// Lost detection's confirmation ran on this scan (its restart is `relocalization_started`).
    pub lost_check: Option<LostCheck>,
}

/// What lost detection weighed before restarting global localization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LostCheck {
    /// Mean inlier share at the estimate over the poorly fitting scans.
    pub inliers_here: f64,
    /// Inlier share of this scan at the best pose found elsewhere, if any.
    pub inliers_elsewhere: Option<f64>,
}

/// The particle filter. See the module doc.
#[derive(Debug, Clone)]
pub struct Localizer {
    params: LocalizeParams,
    field: Arc<LikelihoodField>,
    pyramid: Option<Arc<PrecomputedGrids>>,
    odometry: WheelOdometry,
    scanner: VirtualScanner,
    poses: Vec<Pose2>,
    /// Normalised weights.
    weights: Vec<f64>,
    rng: ChaCha8Rng,
    last_odom: Option<Pose2>,
    moved_m: f64,
    turned_rad: f64,
    w_slow: f64,
    w_fast: f64,
    estimate: PoseEstimate,
    /// The last refined pose, moved along by odometry since.
    tracked: Option<Pose2>,
    bad_fits: usize,
    /// Sum of the inlier shares of the `bad_fits` scans.
    bad_fit_inliers: f64,
    /// The filter has been tracking since the last (re)start: only then can it be lost.
    has_tracked: bool,
    /// A lost check found the scan fitting poorly here and nothing clearly better elsewhere:
    /// until the scan fits again a tracking estimate is reported as `Doubtful`.
    doubtful: bool,
    last_global_search_s: f64,
    /// Where the proposal search looks, as (half-width m, yaw half-width rad): around an
    /// operator's pose, within its uncertainty; `None` after a global start, the whole
    /// `global_search_window_m` and every yaw.
    proposal_scope: Option<(f64, f64)>,
    /// The operator's guess moved along by odometry since, with its standard deviations
    /// (xy m, yaw rad): the prior that proposals are weighed by. `None` after a global start.
    operator_prior: Option<(Pose2, f64, f64)>,
    /// A stamp has been seen since the last global start (for the proposal timer).
    force_update: bool,
    points: Vec<Point2<f64>>,
    /// Free-space rays of this scan in `base_link`: (start, unit direction, length m).
    rays: Vec<(Point2<f64>, [f64; 2], f64)>,
    log_l: Vec<f64>,
}

/// Below this many scan points nothing is updated or judged.
const MIN_POINTS: usize = 8;

/// A proposal hypothesis with at least this share of the weight within 0.3 m and 0.15 rad is
/// already held by the cloud and is not drawn again.
const HELD_WEIGHT: f64 = 0.01;

impl Localizer {
    /// A localizer on `field`, started lost (global localization) until
    /// [`set_pose`](Self::set_pose) is called. `scan` and `odometry` are the mapping system's
    /// front-end settings (one camera, one set of wheels); `seed` makes runs repeatable.
    pub fn new(
        field: Arc<LikelihoodField>,
        params: LocalizeParams,
        scan: VirtualScanParams,
        odometry: OdometryParams,
        wheels: WheelGeometry,
        seed: u64,
    ) -> Result<Self, LocalizeError> {
        params.validate()?;
        scan.validate()?;
        odometry.validate()?;
        // The localizer's own range (see `LocalizeParams::scan_max_range_m`).
        let scan = VirtualScanParams {
            max_range_m: params.scan_max_range_m,
            ..scan
        };
        scan.validate()?;
        let mut l = Self {
            field,
            pyramid: None,
            odometry: WheelOdometry::new(wheels, odometry),
            scanner: VirtualScanner::new(scan),
            poses: Vec::new(),
            weights: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            last_odom: None,
            moved_m: 0.0,
            turned_rad: 0.0,
            w_slow: 0.0,
            w_fast: 0.0,
            estimate: PoseEstimate {
                pose: Pose2::IDENTITY,
                filter_mean: Pose2::IDENTITY,
                covariance: [[0.0; 3]; 3],
                cluster_weight: 0.0,
                spread_m: f64::INFINITY,
                state: LocalizationState::Lost,
                particles: 0,
                inlier_fraction: 0.0,
                refined: false,
            },
            tracked: None,
            bad_fits: 0,
            bad_fit_inliers: 0.0,
            has_tracked: false,
            doubtful: false,
            proposal_scope: None,
            operator_prior: None,
            last_global_search_s: f64::NEG_INFINITY,
            force_update: true,
            points: Vec::new(),
            rays: Vec::new(),
            log_l: Vec::new(),
            params,
        };
        l.start_global();
        Ok(l)
    }

    /// The field model for a map given these parameters (the range is the localizer's own,
    /// `scan_max_range_m`).
    pub fn field_model(params: &LocalizeParams) -> FieldModel {
        FieldModel::from_params(params, params.scan_max_range_m)
    }

    pub fn params(&self) -> &LocalizeParams {
        &self.params
    }

    pub fn field(&self) -> &Arc<LikelihoodField> {
        &self.field
    }

    pub fn estimate(&self) -> &PoseEstimate {
        &self.estimate
    }

    pub fn pose(&self) -> Pose2 {
        self.estimate.pose
    }

    /// The filter's own state: a doubtful estimate goes on as tracking (hysteresis, no
    /// proposals, no random samples). Run as not tracking, its proposals moved it onto
    /// look-alikes 11-13 m off within a second in the changed Fetch office.
    fn filter_state(&self) -> LocalizationState {
        match self.estimate.state {
            LocalizationState::Doubtful => LocalizationState::Tracking,
            s => s,
        }
    }

    pub fn state(&self) -> LocalizationState {
        self.estimate.state
    }

    /// The particles and their normalised weights.
    pub fn particles(&self) -> (&[Pose2], &[f64]) {
        (&self.poses, &self.weights)
    }

    /// Starts tracking from an operator's guess: `max_particles` drawn from a Gaussian with
    /// standard deviations `sigma_xy_m` (each axis) and `sigma_yaw_rad` around `map_from_base`.
    pub fn set_pose(&mut self, map_from_base: Pose2, sigma_xy_m: f64, sigma_yaw_rad: f64) -> Result<(), LocalizeError> {
        for (what, v) in [
            ("x_m", map_from_base.x_m),
            ("y_m", map_from_base.y_m),
            ("yaw_rad", map_from_base.yaw_rad),
        ] {
            if !v.is_finite() {
                return Err(LocalizeError::BadInitialPose {
                    what: what.into(),
                    value: v,
                    rule: "must be finite".into(),
                });
            }
        }
        for (what, v) in [("sigma_xy_m", sigma_xy_m), ("sigma_yaw_rad", sigma_yaw_rad)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(LocalizeError::BadInitialPose {
                    what: what.into(),
                    value: v,
                    rule: "must be a finite standard deviation >= 0".into(),
                });
            }
        }
        let n = self.params.max_particles;
        self.poses.clear();
        for _ in 0..n {
            let (a, b, c): (f64, f64, f64) = (
                StandardNormal.sample(&mut self.rng),
                StandardNormal.sample(&mut self.rng),
                StandardNormal.sample(&mut self.rng),
            );
            self.poses.push(Pose2::new(
                map_from_base.x_m + sigma_xy_m * a,
                map_from_base.y_m + sigma_xy_m * b,
                wrap_angle(map_from_base.yaw_rad + sigma_yaw_rad * c),
            ));
        }
        self.weights = vec![1.0 / n as f64; n];
        self.reset_filter_state();
        // Proposals stay within three standard deviations of the operator's guess (at least
        // 0.5 m and 0.2 rad): searching 25 m around it and all yaws, as after a kidnapping,
        // found look-alike places in the Fetch office 10 m off that the filter then tracked.
        self.proposal_scope = Some((
            (3.0 * sigma_xy_m).clamp(0.5, self.params.global_search_window_m),
            (3.0 * sigma_yaw_rad).clamp(0.2, std::f64::consts::PI),
        ));
        self.operator_prior = Some((map_from_base, sigma_xy_m.max(0.05), sigma_yaw_rad.max(0.03)));
        self.compute_estimate();
        // Believe the operator until the first update says otherwise.
        self.estimate.pose = map_from_base;
        Ok(())
    }

    /// Forgets the pose: `max_particles` uniformly over the free space, uniform yaw.
    pub fn start_global(&mut self) {
        let n = self.params.max_particles;
        self.poses.clear();
        for _ in 0..n {
            let p = self.random_free_pose();
            self.poses.push(p);
        }
        self.weights = vec![1.0 / n as f64; n];
        self.reset_filter_state();
        self.proposal_scope = None;
        self.operator_prior = None;
        self.compute_estimate();
        self.estimate.state = LocalizationState::Lost;
    }

    fn reset_filter_state(&mut self) {
        self.w_slow = 0.0;
        self.w_fast = 0.0;
        self.tracked = None;
        self.bad_fits = 0;
        self.bad_fit_inliers = 0.0;
        self.has_tracked = false;
        self.doubtful = false;
        self.moved_m = 0.0;
        self.turned_rad = 0.0;
        self.force_update = true;
        self.last_global_search_s = f64::NEG_INFINITY;
    }

    fn random_free_pose(&mut self) -> Pose2 {
        let free = self.field.free_cells();
        let res = self.field.limits().resolution_m;
        let c = free[self.rng.random_range(0..free.len())];
        Pose2::new(
            c.x + res * (self.rng.random::<f64>() - 0.5),
            c.y + res * (self.rng.random::<f64>() - 0.5),
            self.rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        )
    }

    pub fn push_wheels(&mut self, ticks: &WheelTicks) -> Result<Pose2, LocalizeError> {
        Ok(self.odometry.push_wheels(ticks)?)
    }

    pub fn push_imu(&mut self, sample: &ImuSample) {
        self.odometry.push_imu(sample);
    }

    /// `odom_from_base` from the wheels and gyro.
    pub fn odom_pose(&self) -> Pose2 {
        self.odometry.pose()
    }

    /// The gyro bias the odometry subtracts, rad/s.
    pub fn gyro_bias_radps(&self) -> f64 {
        self.odometry.gyro_bias_radps()
    }

    /// Sets the gyro bias the odometry subtracts (mapping's estimate at a switch).
    pub fn set_gyro_bias_radps(&mut self, bias_radps: f64) {
        self.odometry.set_gyro_bias_radps(bias_radps);
    }

    /// One depth frame: virtual scan, then [`push_scan`](Self::push_scan) with the fused
    /// odometry.
    pub fn push_depth_frame(&mut self, frame: &DepthFrame) -> LocalizeOutcome {
        let scan = self.scanner.scan(&frame.image, &frame.intrinsics, &frame.mount);
        // The newest wheel pose, not `pose_at(frame.stamp_s)` as mapping takes: at the stamp,
        // office seed 13 reported tracking while 0.3+ m off for 14 s and kidnap seed 8
        // recovered after 26.8 s instead of 1.1 s (session 9). With the filter's RNG seed
        // offset those two runs go as well with the stamp as without (session 10: one RNG
        // draw, not a stamp bug); the switch waits for a full comparison.
        let odom = self.odometry.pose();
        self.push_scan(frame.stamp_s, odom, &scan)
    }

    /// One scan (in `base_link`) with the odometry pose `odom_from_base` at its time.
    pub fn push_scan(&mut self, stamp_s: f64, odom_from_base: Pose2, scan: &Scan) -> LocalizeOutcome {
        let mut out = LocalizeOutcome {
            estimate: self.estimate,
            updated: false,
            resampled: false,
            global_proposal: false,
            relocalization_started: false,
            lost_check: None,
        };
        // 1. motion
        if let Some(prev) = self.last_odom {
            let delta = prev.between(&odom_from_base);
            self.apply_motion(&delta);
            self.moved_m += delta.position().coords.norm();
            self.turned_rad += delta.yaw_rad.abs();
            self.tracked = self.tracked.map(|t| t.compose(&delta));
            self.operator_prior = self.operator_prior.map(|(g, sxy, syaw)| (g.compose(&delta), sxy, syaw));
        }
        self.last_odom = Some(odom_from_base);
        self.select_points(scan);
        let enough = self.points.len() >= MIN_POINTS;
        // Free space alone (a scan of floor only) still says where the robot is not.
        let enough_to_update = self.points.len() + self.rays.len() >= MIN_POINTS;
        // Global proposal while not tracking.
        if enough
            && self.filter_state() != LocalizationState::Tracking
            && self.params.global_search_interval_s > 0.0
            && self.params.global_proposal_share > 0.0
            && stamp_s - self.last_global_search_s >= self.params.global_search_interval_s
        {
            self.last_global_search_s = stamp_s;
            out.global_proposal = self.global_proposal(scan);
        }
        // 2. sensor update and 3. resampling
        let due = self.force_update
            || self.moved_m >= self.params.update_min_distance_m
            || self.turned_rad >= self.params.update_min_angle_rad;
        if enough_to_update && due {
            self.sensor_update();
            self.moved_m = 0.0;
            self.turned_rad = 0.0;
            self.force_update = false;
            out.updated = true;
            let ess = 1.0 / self.weights.iter().map(|w| w * w).sum::<f64>();
            if ess < self.params.resample_ess_fraction * self.poses.len() as f64 {
                self.resample();
                out.resampled = true;
            }
        }
        // 4. estimate, 5. refinement
        self.compute_estimate();
        self.has_tracked |= self.filter_state() == LocalizationState::Tracking;
        self.refine(scan);
        // 6. lost detection
        if enough {
            let inliers = self.inlier_fraction(&self.estimate.pose);
            self.estimate.inlier_fraction = inliers;
            if self.has_tracked && inliers < self.params.lost_inlier_fraction {
                self.bad_fits += 1;
                self.bad_fit_inliers += inliers;
            } else if inliers >= self.params.lost_inlier_fraction {
                self.bad_fits = 0;
                self.bad_fit_inliers = 0.0;
                self.doubtful = false;
            }
            if self.bad_fits >= self.params.lost_after_scans {
                let mean_here = self.bad_fit_inliers / self.bad_fits as f64;
                self.bad_fits = 0;
                self.bad_fit_inliers = 0.0;
                let found = self.best_fit_elsewhere(scan);
                out.lost_check = Some(LostCheck {
                    inliers_here: mean_here,
                    inliers_elsewhere: found,
                });
                let p = &self.params;
                let restart = match found {
                    Some(f) => f >= p.lost_confirm_min_fit && f >= mean_here + p.lost_confirm_margin,
                    None => mean_here < 0.5 * p.lost_inlier_fraction,
                };
                if restart {
                    self.start_global();
                    out.relocalization_started = true;
                } else {
                    self.doubtful = true;
                }
            }
            if self.doubtful && self.estimate.state == LocalizationState::Tracking {
                self.estimate.state = LocalizationState::Doubtful;
            }
        }
        out.estimate = self.estimate;
        out
    }

    /// Samples the odometry motion model for every particle. `delta` is `odom_prev_from_now`.
    fn apply_motion(&mut self, delta: &Pose2) {
        let trans = delta.x_m.hypot(delta.y_m);
        if trans < 1e-9 && delta.yaw_rad.abs() < 1e-9 {
            return;
        }
        // Below a centimetre the heading of the translation is noise (Probabilistic Robotics;
        // AMCL uses the same cut-off).
        let rot1 = if trans < 0.01 { 0.0 } else { delta.y_m.atan2(delta.x_m) };
        let rot2 = wrap_angle(delta.yaw_rad - rot1);
        // AMCL: driving backwards is a turn of pi, not of rot1; use the smaller for the noise.
        let r1n = rot1.abs().min((std::f64::consts::PI - rot1.abs()).abs());
        let r2n = rot2.abs().min((std::f64::consts::PI - rot2.abs()).abs());
        let p = &self.params;
        let s_rot1 = (p.alpha1 * r1n * r1n + p.alpha2 * trans * trans).sqrt();
        let s_trans = (p.alpha3 * trans * trans + p.alpha4 * (r1n * r1n + r2n * r2n)).sqrt();
        let s_rot2 = (p.alpha1 * r2n * r2n + p.alpha2 * trans * trans).sqrt();
        for pose in &mut self.poses {
            let (a, b, c): (f64, f64, f64) = (
                StandardNormal.sample(&mut self.rng),
                StandardNormal.sample(&mut self.rng),
                StandardNormal.sample(&mut self.rng),
            );
            let r1 = rot1 - s_rot1 * a;
            let t = trans - s_trans * b;
            let r2 = rot2 - s_rot2 * c;
            let h = pose.yaw_rad + r1;
            pose.x_m += t * h.cos();
            pose.y_m += t * h.sin();
            pose.yaw_rad = wrap_angle(pose.yaw_rad + r1 + r2);
        }
    }

    /// Up to `beams_per_update` hits spread evenly over the scan, and up to
    /// `free_space_rays` free-space rays: the misses first (spread evenly), then hits.
    fn select_points(&mut self, scan: &Scan) {
        self.points.clear();
        let n = scan.hits.len();
        let k = self.params.beams_per_update;
        if n <= k {
            self.points.extend_from_slice(&scan.hits);
        } else {
            self.points.extend((0..k).map(|i| scan.hits[i * n / k]));
        }
        self.rays.clear();
        let k = self.params.free_space_rays;
        if k == 0 {
            return;
        }
        let o = scan.origin_m;
        // Rays start past the camera's minimum range: nothing nearer is seen at all.
        let start = self.scanner.params().min_range_m;
        let margin = self.params.free_space_margin_m;
        let push = |rays: &mut Vec<_>, end: &Point2<f64>, short_m: f64| {
            let v = end - o;
            let len = v.norm();
            if len - short_m > start + 0.05 {
                let u = [v.x / len, v.y / len];
                let from = Point2::new(o.x + u[0] * start, o.y + u[1] * start);
                rays.push((from, u, len - short_m - start));
            }
        };
        let pick = |n: usize, k: usize| -> Vec<usize> {
            if n <= k {
                (0..n).collect()
            } else {
                (0..k).map(|i| i * n / k).collect()
            }
        };
        for i in pick(scan.misses.len(), k) {
            push(&mut self.rays, &scan.misses[i], 0.0);
        }
        let left = k.saturating_sub(self.rays.len());
        for i in pick(scan.hits.len(), left) {
            push(&mut self.rays, &scan.hits[i], margin);
        }
    }

    /// How many of this scan's free-space rays, seen from `pose`, cross a map obstacle.
    /// Sphere tracing on the distance field: each step is the distance to the nearest obstacle
    /// (at least one cell), so open space costs a few lookups per ray.
    fn blocked_rays(&self, pose: &Pose2) -> usize {
        let (s, c) = pose.yaw_rad.sin_cos();
        let res = self.field.limits().resolution_m;
        let mut blocked = 0;
        for (from, u, len) in &self.rays {
            let x0 = pose.x_m + c * from.x - s * from.y;
            let y0 = pose.y_m + s * from.x + c * from.y;
            let (dx, dy) = (c * u[0] - s * u[1], s * u[0] + c * u[1]);
            let mut t = 0.0;
            for _ in 0..64 {
                let d = self.field.distance_at(x0 + dx * t, y0 + dy * t);
                if d < 0.5 * res {
                    blocked += 1;
                    break;
                }
                t += d.max(res);
                if t > *len {
                    break;
                }
            }
        }
        blocked
    }

    /// The log-likelihood cost of one blocked ray: a hit point on an obstacle against one as
    /// far from any obstacle as the field goes.
    fn blocked_ray_log_cost(&self) -> f64 {
        let m = self.field.model();
        m.log_likelihood(m.max_distance_m) - m.log_likelihood(0.0)
    }

    fn sensor_update(&mut self) {
        let n = self.poses.len();
        let m = self.points.len() as f64;
        let gamma = self.params.likelihood_exponent;
        let ray_cost = self.blocked_ray_log_cost();
        self.log_l.clear();
        let mut w_avg = 0.0;
        let mut best = f64::NEG_INFINITY;
        for (pose, w) in self.poses.iter().zip(&self.weights) {
            let (s, c) = pose.yaw_rad.sin_cos();
            let mut sum = 0.0f64;
            for p in &self.points {
                let x = pose.x_m + c * p.x - s * p.y;
                let y = pose.y_m + s * p.x + c * p.y;
                sum += self.field.log_likelihood_at(x, y) as f64;
            }
            // Geometric-mean point likelihood for the recovery averages: independent of how
            // many points the scan has (hits only: free space says nothing about a kidnapping
            // that the hits do not).
            if m > 0.0 {
                w_avg += w * (sum / m).exp();
            }
            sum += self.free_space_log_cost(pose, ray_cost);
            best = best.max(sum);
            self.log_l.push(sum);
        }
        let gamma = self.tempering(gamma, best);
        let mut total = 0.0;
        for (w, l) in self.weights.iter_mut().zip(&self.log_l) {
            *w *= (gamma * (l - best)).exp();
            total += *w;
        }
        if total > 0.0 && total.is_finite() {
            self.weights.iter_mut().for_each(|w| *w /= total);
        } else {
            self.weights = vec![1.0 / n as f64; n];
        }
        if m < MIN_POINTS as f64 {
            // Too few hits to judge the fit: the recovery averages are left alone.
        } else if self.w_slow == 0.0 {
            self.w_slow = w_avg;
            self.w_fast = w_avg;
        } else {
            self.w_slow += self.params.alpha_slow * (w_avg - self.w_slow);
            self.w_fast += self.params.alpha_fast * (w_avg - self.w_fast);
        }
    }

    /// The exponent actually applied to this update's log-likelihood sums (`self.log_l`, max
    /// `best`): `gamma_max` unless that would leave an effective sample size below
    /// `min_update_ess_fraction * N`, in which case the largest exponent that keeps it
    /// (bisection; adaptive tempering as in sequential Monte Carlo samplers). Without this a
    /// wide prior sampled by a few thousand particles collapses in one update onto the few
    /// that happen to fit the sharp directions (distance to one wall, yaw), losing the spread
    /// along the directions the scan does not constrain yet, and reports a confident wrong pose.
    fn tempering(&self, gamma_max: f64, best: f64) -> f64 {
        let target = self.params.min_update_ess_fraction * self.weights.len() as f64;
        let ess = |g: f64| {
            let (mut s1, mut s2) = (0.0, 0.0);
            for (w, l) in self.weights.iter().zip(&self.log_l) {
                let v = w * (g * (l - best)).exp();
                s1 += v;
                s2 += v * v;
            }
            if s2 > 0.0 {
                s1 * s1 / s2
            } else {
                0.0
            }
        };
        if ess(gamma_max) >= target {
            return gamma_max;
        }
        let (mut lo, mut hi) = (0.0, gamma_max);
        for _ in 0..12 {
            let mid = 0.5 * (lo + hi);
            if ess(mid) >= target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// KLD bound (Fox 2003, eq. 12): samples needed so that, with probability `1 - δ`, the KL
    /// divergence between the sample-based and the true posterior over `k` bins stays below ε.
    pub fn kld_required(k: usize, epsilon: f64, z: f64) -> f64 {
        if k <= 1 {
            return 0.0;
        }
        let km1 = (k - 1) as f64;
        let a = 2.0 / (9.0 * km1);
        km1 / (2.0 * epsilon) * (1.0 - a + a.sqrt() * z).powi(3)
    }

    fn bin_of(&self, p: &Pose2) -> (i32, i32, i32) {
        (
            (p.x_m / self.params.kld_bin_xy_m).floor() as i32,
            (p.y_m / self.params.kld_bin_xy_m).floor() as i32,
            (p.yaw_rad / self.params.kld_bin_yaw_rad).floor() as i32,
        )
    }

    /// Low-variance resampling with a KLD-sampled count and random injection.
    fn resample(&mut self) {
        let max_n = self.params.max_particles;
        let min_n = self.params.min_particles;
        // Not while tracking: a person filling the view drops the short-term likelihood and
        // AMCL's rule then scatters particles over the map, some of which fit the person-filled
        // scan better than the true pose for a few frames (measured in the console: the reported
        // pose jumped 2.9 m for three frames while turning to face someone). A robot that is
        // really lost fails the fit check below and restarts global localization.
        let p_random = if self.w_slow > 0.0 && self.filter_state() != LocalizationState::Tracking {
            (1.0 - self.w_fast / self.w_slow).max(0.0)
        } else {
            0.0
        };
        // A systematic sample of max_n indices (one comb over the cumulative weights)...
        let step = 1.0 / max_n as f64;
        let mut u = self.rng.random::<f64>() * step;
        let mut comb = Vec::with_capacity(max_n);
        let mut cum = self.weights.first().copied().unwrap_or(1.0);
        let mut i = 0usize;
        for _ in 0..max_n {
            while u > cum && i + 1 < self.weights.len() {
                i += 1;
                cum += self.weights[i];
            }
            comb.push(i);
            u += step;
        }
        // ...taken in a random order until KLD says there are enough: a random subset of a
        // systematic sample is still a fair sample, while taking the comb in order would fill
        // the early bins first and stop KLD before the later modes are seen.
        let mut bins: std::collections::HashSet<(i32, i32, i32)> = std::collections::HashSet::new();
        let mut out = Vec::with_capacity(max_n.min(4 * min_n.max(1)));
        let offset = self.rng.random_range(0..max_n);
        let stride = coprime_stride(max_n, &mut self.rng);
        for j in 0..max_n {
            let idx = comb[(offset + j * stride) % max_n];
            let pose = if p_random > 0.0 && self.rng.random::<f64>() < p_random {
                self.random_free_pose()
            } else {
                self.poses[idx]
            };
            bins.insert(self.bin_of(&pose));
            out.push(pose);
            let needed = Self::kld_required(bins.len(), self.params.kld_epsilon, self.params.kld_z);
            if out.len() >= min_n && out.len() as f64 >= needed {
                break;
            }
        }
        let n = out.len();
        self.poses = out;
        self.weights = vec![1.0 / n as f64; n];
        if p_random > 0.0 {
            // AMCL resets the averages after injecting, so one bad stretch injects once.
            self.w_slow = 0.0;
            self.w_fast = 0.0;
        }
    }

    /// Weighted mean and covariance of the heaviest cluster; state.
    fn compute_estimate(&mut self) {
        let n = self.poses.len();
        if n == 0 {
            return;
        }
        // The whole cloud's spread.
        let (mut mx, mut my) = (0.0, 0.0);
        for (p, w) in self.poses.iter().zip(&self.weights) {
            mx += w * p.x_m;
            my += w * p.y_m;
        }
        let mut var = 0.0;
        for (p, w) in self.poses.iter().zip(&self.weights) {
            var += w * ((p.x_m - mx).powi(2) + (p.y_m - my).powi(2));
        }
        let spread = var.max(0.0).sqrt();
        // The heaviest 0.5 m cell.
        const CELL_M: f64 = 0.5;
        let mut cells: HashMap<(i32, i32), (f64, f64, f64)> = HashMap::new();
        for (p, w) in self.poses.iter().zip(&self.weights) {
            let k = ((p.x_m / CELL_M).floor() as i32, (p.y_m / CELL_M).floor() as i32);
            let e = cells.entry(k).or_insert((0.0, 0.0, 0.0));
            e.0 += w;
            e.1 += w * p.x_m;
            e.2 += w * p.y_m;
        }
        // Ties (common: after resampling every particle weighs the same, so cells tie on
        // counts) go to the lowest cell, not to the hash map's per-instance iteration order,
        // so a seed reproduces a run.
        let heaviest = cells
            .iter()
            .max_by(|a, b| a.1 .0.total_cmp(&b.1 .0).then_with(|| b.0.cmp(a.0)));
        let Some((_, &(cw, cx, cy))) = heaviest else {
            return;
        };
        let (cx, cy) = (cx / cw.max(1e-300), cy / cw.max(1e-300));
        // Its yaw mode: circular mean of the particles near it.
        let near = |p: &Pose2| (p.x_m - cx).hypot(p.y_m - cy) <= 1.5 * CELL_M;
        let (mut ss, mut cc) = (0.0, 0.0);
        for (p, w) in self.poses.iter().zip(&self.weights) {
            if near(p) {
                ss += w * p.yaw_rad.sin();
                cc += w * p.yaw_rad.cos();
            }
        }
        let yaw0 = ss.atan2(cc);
        // The cluster: near in position and within 0.6 rad of the yaw mode.
        let (mut sw, mut sx, mut sy, mut sdy) = (0.0, 0.0, 0.0, 0.0);
        for (p, w) in self.poses.iter().zip(&self.weights) {
            if near(p) && wrap_angle(p.yaw_rad - yaw0).abs() <= 0.6 {
                sw += w;
                sx += w * p.x_m;
                sy += w * p.y_m;
                sdy += w * wrap_angle(p.yaw_rad - yaw0);
            }
        }
        if sw <= 0.0 {
            return;
        }
        let mean = Pose2::new(sx / sw, sy / sw, wrap_angle(yaw0 + sdy / sw));
        let mut cov = [[0.0; 3]; 3];
        for (p, w) in self.poses.iter().zip(&self.weights) {
            if near(p) && wrap_angle(p.yaw_rad - yaw0).abs() <= 0.6 {
                let d = [p.x_m - mean.x_m, p.y_m - mean.y_m, wrap_angle(p.yaw_rad - mean.yaw_rad)];
                for (r, dr) in d.iter().enumerate() {
                    for (c, dc) in d.iter().enumerate() {
                        cov[r][c] += w * dr * dc;
                    }
                }
            }
        }
        for row in &mut cov {
            for v in row.iter_mut() {
                *v /= sw;
            }
        }
        let p = &self.params;
        let sxy = (cov[0][0] + cov[1][1]).max(0.0).sqrt();
        let syaw = cov[2][2].max(0.0).sqrt();
        let was_tracking = self.filter_state() == LocalizationState::Tracking;
        // Hysteresis: once tracking, twice the thresholds and a smaller share keep it.
        let k = if was_tracking { 2.0 } else { 1.0 };
        let share = if was_tracking { 0.6 } else { 0.8 };
        let state = if sw >= share && sxy <= k * p.tracking_sigma_xy_m && syaw <= k * p.tracking_sigma_yaw_rad {
            LocalizationState::Tracking
        } else if spread > p.lost_sigma_xy_m && sw < 0.5 {
            LocalizationState::Lost
        } else {
            LocalizationState::Converging
        };
        self.estimate = PoseEstimate {
            pose: mean,
            filter_mean: mean,
            covariance: cov,
            cluster_weight: sw,
            spread_m: spread,
            state,
            particles: n,
            inlier_fraction: self.estimate.inlier_fraction,
            refined: false,
        };
    }

    /// Scan matching against the map around the best prediction; see the module doc.
    fn refine(&mut self, scan: &Scan) {
        if self.estimate.state == LocalizationState::Lost {
            self.tracked = None;
            return;
        }
        let mean = self.estimate.filter_mean;
        let p = &self.params;
        // A refined pose must agree with the filter within its own uncertainty (3 sigma plus
        // a margin for the field's cell size), capped by max_refine_offset_*: the refinement
        // climbs the nearest fit, which along a wall can be a wrong one, and a refined pose
        // that carried itself forward would never come back to the filter.
        let tol_xy = (3.0 * self.estimate.sigma_xy_m() + 0.05).min(p.max_refine_offset_m);
        let tol_yaw = (3.0 * self.estimate.sigma_yaw_rad() + 0.03).min(p.max_refine_offset_rad);
        let close = |a: &Pose2| a.distance_to(&mean) <= tol_xy && wrap_angle(a.yaw_rad - mean.yaw_rad).abs() <= tol_yaw;
        let prediction = match self.tracked {
            Some(t) if close(&t) => t,
            _ => mean,
        };
        let pts = scan.thinned_hits(p.hit_spacing_m);
        let matched = match_scan(self.field.match_grid(), &pts, &prediction, &p.matcher);
        match matched {
            Some(r) if close(&r.pose) => {
                self.estimate.pose = r.pose;
                self.estimate.refined = true;
                self.tracked = Some(r.pose);
            }
            _ => {
                self.tracked = None;
            }
        }
    }

    /// Share of the selected scan points within `inlier_distance_m` of an obstacle at `pose`.
    fn inlier_fraction(&self, pose: &Pose2) -> f64 {
        if self.points.is_empty() {
            return 0.0;
        }
        let d = self.params.inlier_distance_m;
        let k = self
            .points
            .iter()
            .filter(|p| {
                let q = pose.transform_point(**p);
                self.field.distance_at(q.x, q.y) <= d
            })
            .count();
        k as f64 / self.points.len() as f64
    }

    /// The lost check's confirmation (see `LocalizeParams::lost_confirm_margin`): the inlier
    /// share of the best pose a branch-and-bound search within `global_search_window_m` of the
    /// estimate, all yaws, finds for this scan (refined); `None` when it finds none.
    fn best_fit_elsewhere(&mut self, scan: &Scan) -> Option<f64> {
        let pyramid = self
            .pyramid
            .get_or_insert_with(|| Arc::new(PrecomputedGrids::new(self.field.match_grid(), 7)))
            .clone();
        let pts = scan.thinned_hits(self.params.hit_spacing_m.max(0.1));
        if pts.len() < MIN_POINTS {
            return None;
        }
        let c = self.estimate.pose;
        let found = match_branch_and_bound(
            &pyramid,
            &pts,
            &Pose2::new(c.x_m, c.y_m, 0.0),
            self.params.global_search_window_m,
            std::f64::consts::PI,
            self.params.matcher.angular_step_range_m,
            self.params.global_search_min_score,
        )?;
        let fine = scan.thinned_hits(self.params.hit_spacing_m);
        let pose = match_scan(self.field.match_grid(), &fine, &found.pose, &self.params.matcher)
            .map_or(found.pose, |r| r.pose);
        Some(self.inlier_fraction(&pose))
    }

    /// Branch-and-bound match of the scan within the proposal scope plus the cloud's best
    /// particles, weighed by [`Self::weigh_hypotheses`]; replaces the lightest
    /// `global_proposal_share` of the particles with samples around the hypotheses the cloud
    /// does not hold yet. `false` when there was nothing new to propose.
    fn global_proposal(&mut self, scan: &Scan) -> bool {
        let depth = 7;
        let pyramid = self
            .pyramid
            .get_or_insert_with(|| Arc::new(PrecomputedGrids::new(self.field.match_grid(), depth)))
            .clone();
        // Around the heaviest cluster, not over the whole map: on a building-sized map the
        // saturated field gives the branch-and-bound weak bounds and one search took seconds.
        let c = self.estimate.filter_mean;
        // All yaws after a global start: after a kidnapping the heading is as wrong as the
        // position. Around an operator's pose, its uncertainty.
        let (window, yaw_window) = self
            .proposal_scope
            .unwrap_or((self.params.global_search_window_m, std::f64::consts::PI));
        let center = Pose2::new(
            c.x_m,
            c.y_m,
            if yaw_window < std::f64::consts::PI {
                c.yaw_rad
            } else {
                0.0
            },
        );
        let pts = scan.thinned_hits(self.params.hit_spacing_m.max(0.1));
        if pts.len() < MIN_POINTS {
            return false;
        }
        let found = match_branch_and_bound(
            &pyramid,
            &pts,
            &center,
            window,
            yaw_window,
            self.params.matcher.angular_step_range_m,
            self.params.global_search_min_score,
        );
        let mut seeds: Vec<Pose2> = found.map(|f| f.pose).into_iter().collect();
        seeds.extend(self.best_particles(2 * self.params.proposal_hypotheses));
        let hyps = self.weigh_hypotheses(scan, &seeds);
        if hyps.is_empty() {
            return false;
        }
        let n = self.poses.len();
        let k = ((n as f64 * self.params.global_proposal_share).round() as usize).clamp(1, n);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|a, b| self.weights[*a].total_cmp(&self.weights[*b]));
        let w = 1.0 / n as f64;
        // The lightest k particles are redrawn around the hypotheses, each getting a share of
        // them in proportion to its posterior weight (largest remainder, so the shares add up).
        let mut counts: Vec<usize> = hyps.iter().map(|(_, p)| (p * k as f64).floor() as usize).collect();
        let mut left = k - counts.iter().sum::<usize>();
        for c in counts.iter_mut() {
            if left == 0 {
                break;
            }
            *c += 1;
            left -= 1;
        }
        // Only hypotheses the cloud does not hold yet are drawn: where the filter already has
        // weight, its weight (the prior it started from times every scan since) says more than
        // one scan's fit does, and re-injecting there every second kept look-alikes alive.
        let held: Vec<bool> = hyps
            .iter()
            .map(|(h, _)| {
                let near: f64 = self
                    .poses
                    .iter()
                    .zip(&self.weights)
                    .filter(|(p, _)| p.distance_to(h) <= 0.3 && wrap_angle(p.yaw_rad - h.yaw_rad).abs() <= 0.15)
                    .map(|(_, w)| w)
                    .sum();
                near >= HELD_WEIGHT
            })
            .collect();
        if held.iter().all(|h| *h) {
            return false;
        }
        let mut slots = order.into_iter();
        for (((h, _), c), held) in hyps.iter().zip(counts).zip(held) {
            if held {
                continue;
            }
            for i in slots.by_ref().take(c) {
                let (a, b, d): (f64, f64, f64) = (
                    StandardNormal.sample(&mut self.rng),
                    StandardNormal.sample(&mut self.rng),
                    StandardNormal.sample(&mut self.rng),
                );
                self.poses[i] = Pose2::new(h.x_m + 0.1 * a, h.y_m + 0.1 * b, wrap_angle(h.yaw_rad + 0.05 * d));
                self.weights[i] = w;
            }
        }
        let total: f64 = self.weights.iter().sum();
        self.weights.iter_mut().for_each(|x| *x /= total);
        self.force_update = true;
        true
    }

    /// The free-space rays' share of `pose`'s log-likelihood: `ray_cost` (from
    /// [`Self::blocked_ray_log_cost`]) per ray the map blocks; 0 without rays.
    fn free_space_log_cost(&self, pose: &Pose2, ray_cost: f64) -> f64 {
        if self.rays.is_empty() {
            return 0.0;
        }
        ray_cost * self.blocked_rays(pose) as f64
    }

    /// The summed likelihood-field log-likelihood of `pts` (base frame) seen from `pose`.
    fn scan_log_likelihood(&self, pts: &[Point2<f64>], pose: &Pose2) -> f64 {
        let (s, c) = pose.yaw_rad.sin_cos();
        pts.iter()
            .map(|p| {
                self.field
                    .log_likelihood_at(pose.x_m + c * p.x - s * p.y, pose.y_m + s * p.x + c * p.y)
                    as f64
            })
            .sum()
    }

    /// Up to `m` particles that fit the selected scan points best, at least 0.5 m or 0.3 rad
    /// apart: the modes the cloud itself has found, as seeds for [`Self::weigh_hypotheses`].
    fn best_particles(&self, m: usize) -> Vec<Pose2> {
        if m == 0 || self.poses.is_empty() || self.points.len() < MIN_POINTS {
            return Vec::new();
        }
        // A third of the points is enough to rank the cloud; all of them are used to weigh.
        let stride = (self.points.len() / MIN_POINTS).clamp(1, 3);
        let pts: Vec<Point2<f64>> = self.points.iter().step_by(stride).copied().collect();
        let mut scored: Vec<(f64, usize)> = self
            .poses
            .iter()
            .enumerate()
            .map(|(i, pose)| (self.scan_log_likelihood(&pts, pose), i))
            .collect();
        let top = (20 * m).min(scored.len());
        if top < scored.len() {
            scored.select_nth_unstable_by(top, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            scored.truncate(top);
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut out: Vec<Pose2> = Vec::with_capacity(m);
        for (_, i) in scored {
            let p = self.poses[i];
            if out
                .iter()
                .all(|q| q.distance_to(&p) > 0.5 || wrap_angle(q.yaw_rad - p.yaw_rad).abs() > 0.3)
            {
                out.push(p);
                if out.len() == m {
                    break;
                }
            }
        }
        out
    }

    /// Refines each seed pose by scan matching and weighs the distinct results by the
    /// tempered likelihood of the selected scan points (the filter's own sensor model) times
    /// the operator's prior when there is one: `(pose, share)` with shares summing to 1, at
    /// most `proposal_hypotheses` of them, best first, none below 1% of the total.
    ///
    /// This is sensor resetting with several hypotheses instead of one: where the scan sees a
    /// flat wall, many poses fit it equally and the branch-and-bound argmax is an arbitrary one
    /// of them; the prior then says which are plausible, and the filter's later updates, as the
    /// robot moves, tell the survivors apart.
    fn weigh_hypotheses(&self, scan: &Scan, seeds: &[Pose2]) -> Vec<(Pose2, f64)> {
        let pts = scan.thinned_hits(self.params.hit_spacing_m);
        let gamma = self.params.likelihood_exponent;
        let mut scored: Vec<(Pose2, f64)> = Vec::with_capacity(seeds.len());
        for seed in seeds {
            let Some(r) = match_scan(self.field.match_grid(), &pts, seed, &self.params.matcher) else {
                continue;
            };
            let pose = r.pose;
            if !self.field.is_free(pose.x_m, pose.y_m) {
                continue;
            }
            if scored
                .iter()
                .any(|(q, _)| q.distance_to(&pose) < 0.2 && wrap_angle(q.yaw_rad - pose.yaw_rad).abs() < 0.1)
            {
                continue;
            }
            let log_l = self.scan_log_likelihood(&self.points, &pose)
                + self.free_space_log_cost(&pose, self.blocked_ray_log_cost());
            let log_prior = match self.operator_prior {
                Some((g, sxy, syaw)) => {
                    let d2 = (pose.x_m - g.x_m).powi(2) + (pose.y_m - g.y_m).powi(2);
                    let dy = wrap_angle(pose.yaw_rad - g.yaw_rad);
                    -0.5 * d2 / (sxy * sxy) - 0.5 * dy * dy / (syaw * syaw)
                }
                None => 0.0,
            };
            scored.push((pose, gamma * log_l + log_prior));
        }
        scored.sort_by(|a, b| b.1.total_cmp(&a.1));
        scored.truncate(self.params.proposal_hypotheses);
        let Some(best) = scored.first().map(|h| h.1) else {
            return Vec::new();
        };
        let mut out: Vec<(Pose2, f64)> = scored.into_iter().map(|(p, s)| (p, (s - best).exp())).collect();
        let total: f64 = out.iter().map(|h| h.1).sum();
        out.retain(|h| h.1 / total >= 0.01);
        let total: f64 = out.iter().map(|h| h.1).sum();
        out.iter_mut().for_each(|h| h.1 /= total);
        out
    }
}

/// A stride coprime with `n` (so `offset + j * stride mod n` visits every index once).
fn coprime_stride(n: usize, rng: &mut ChaCha8Rng) -> usize {
    if n <= 2 {
        return 1;
    }
    loop {
        let s = rng.random_range(1..n);
        if gcd(s, n) == 1 {
            return s;
        }
    }
}

fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        let t = a % b;
        a = b;
        b = t;
    }
    a
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};
    use crate::nav::localize::register::tests::room;

    /// The test room (8 x 7 m L-shape with a pillar and a wall stub) in its own frame.
    pub(crate) fn room_map() -> OccupancyGrid {
        room(&Pose2::new(0.5, 0.5, 0.0), MapLimits::new(180, 160, 0.05, 0.0, 0.0))
    }

    /// Casts `n` beams over `fov_rad` on the grid (occupied cells stop a beam), as the depth
    /// front end's virtual scan would see them: hits only, in base_link.
    pub(crate) fn cast(grid: &OccupancyGrid, pose: &Pose2, n: usize, fov_rad: f64, max_range_m: f64) -> Scan {
        let mut hits = Vec::new();
        for i in 0..n {
            let a = -fov_rad / 2.0 + fov_rad * i as f64 / (n - 1) as f64;
            let (s, c) = (pose.yaw_rad + a).sin_cos();
            let mut r = 0.02;
            while r < max_range_m {
                let p = Point2::new(pose.x_m + c * r, pose.y_m + s * r);
                if grid.state_at(p) == Some(CellState::Occupied) {
                    hits.push(Point2::new(r * a.cos(), r * a.sin()));
                    break;
                }
                r += 0.01;
            }
        }
        Scan {
            origin_m: Point2::origin(),
            hits,
            misses: Vec::new(),
        }
    }

    pub(crate) fn params() -> LocalizeParams {
        LocalizeParams {
            max_particles: 5000,
            ..LocalizeParams::default()
        }
    }

    pub(crate) fn localizer(grid: &OccupancyGrid, p: LocalizeParams, seed: u64) -> Localizer {
        let scan = VirtualScanParams::default();
        let field = LikelihoodField::new(grid, Localizer::field_model(&p), "room").unwrap();
        Localizer::new(
            Arc::new(field),
            p,
            scan,
            OdometryParams::default(),
            WheelGeometry::from_robot(&crate::config::RobotConfig::default()),
            seed,
        )
        .unwrap()
    }

    /// A loop through the room: 0.026 m per 0.1 s step (0.26 m/s), turning at the corners.
    pub(crate) fn route() -> Vec<Pose2> {
        let wp: [(f64, f64); 7] = [
            (1.5, 1.2),
            (7.5, 1.0),
            (7.6, 3.6),
            (3.6, 3.8),
            (3.2, 6.5),
            (1.3, 6.6),
            (1.2, 2.8),
        ];
        let mut out = Vec::new();
        for w in wp.windows(2) {
            let (a, b) = (w[0], w[1]);
            let yaw = (b.1 - a.1).atan2(b.0 - a.0);
            if let Some(last) = out.last().copied() {
                // turn in place at 0.5 rad/s
                let last: Pose2 = last;
                let d = wrap_angle(yaw - last.yaw_rad);
                let k = (d.abs() / 0.05).ceil() as usize;
                for j in 1..=k {
                    out.push(Pose2::new(
                        last.x_m,
                        last.y_m,
                        wrap_angle(last.yaw_rad + d * j as f64 / k as f64),
                    ));
                }
            }
            let len = (b.0 - a.0).hypot(b.1 - a.1);
            let n = (len / 0.026).ceil() as usize;
            for k in 0..n {
                let t = k as f64 / n as f64;
                out.push(Pose2::new(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), yaw));
            }
        }
        out
    }

    /// Drives `truth` with a biased, noisy odometry; returns per-step (estimate, truth).
    pub(crate) fn drive(
        l: &mut Localizer,
        grid: &OccupancyGrid,
        truth: &[Pose2],
        seed: u64,
    ) -> Vec<(PoseEstimate, Pose2)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut odom = Pose2::IDENTITY;
        let mut out = Vec::new();
        for (k, t) in truth.iter().enumerate() {
            if k > 0 {
                let z = truth[k - 1].between(t);
                let n: [f64; 2] = [StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng)];
                odom = odom.compose(&Pose2::new(
                    z.x_m * 1.02 + 0.001 * n[0],
                    z.y_m,
                    z.yaw_rad * 1.01 + 0.002 * n[1],
                ));
            }
            let scan = cast(grid, t, 90, 85f64.to_radians(), 4.0);
            let o = l.push_scan(k as f64 * 0.1, odom, &scan);
            out.push((o.estimate, *t));
        }
        out
    }

    fn err(e: &PoseEstimate, t: &Pose2) -> (f64, f64) {
        (e.pose.distance_to(t), wrap_angle(e.pose.yaw_rad - t.yaw_rad).abs())
    }

    #[test]
    fn converges_from_one_meter_and_thirty_degrees_and_shrinks_the_particle_set() {
        let grid = room_map();
        let truth = route();
        let mut converged = 0;
        for seed in 0..3u64 {
            let mut l = localizer(&grid, params(), seed);
            // From the first corner on, facing up the right-hand wall toward the inner corner:
            // along the first leg only one wall is in view and the pose along it is honestly
            // unknown for the first 4 m.
            let truth = &truth[265..];
            let t0 = truth[0];
            let bearing = seed as f64 * 2.1;
            let guess = Pose2::new(
                t0.x_m + bearing.cos(),
                t0.y_m + bearing.sin(),
                t0.yaw_rad + if seed % 2 == 0 { 0.52 } else { -0.52 },
            );
            l.set_pose(guess, 1.0, 0.52).unwrap();
            assert_eq!(l.particles().0.len(), 5000);
            let run = drive(&mut l, &grid, &truth[..60], seed);
            // within 3 s (30 scans at 10 Hz): tracking, and right
            let ok = run[..30].iter().position(|(e, t)| {
                let (d, a) = err(e, t);
                e.state == LocalizationState::Tracking && d < 0.1 && a < 0.1
            });
            if ok.is_some() {
                converged += 1;
            }
            let (last, t) = run.last().unwrap();
            let (d, a) = err(last, t);
            assert!(d < 0.05 && a < 0.03, "seed {seed}: off by {d} m {a} rad: {last:?}");
            assert_eq!(last.state, LocalizationState::Tracking);
            // KLD: a tight cloud needs far fewer samples than the initial spread
            assert!(last.particles < 1500, "seed {seed}: {} particles", last.particles);
            assert!(last.sigma_xy_m() < 0.15);
        }
        assert_eq!(converged, 3, "converged within 3 s in {converged} of 3 runs");
    }

    #[test]
    fn proposals_stay_within_the_operators_uncertainty() {
        // Two copies of the room 10 m apart; the map's copy A, where the robot is, has a box
        // the scan does not see (furniture moved since mapping), so copy B fits the scan
        // better than the right place does.
        let lim = MapLimits::new(380, 160, 0.05, 0.0, 0.0);
        let mut seen = room(&Pose2::new(0.5, 0.5, 0.0), lim);
        let b = room(&Pose2::new(10.5, 0.5, 0.0), lim);
        for (i, s) in b.cells().iter().enumerate() {
            if *s == CellState::Occupied {
                seen.set(lim.cell_at_index(i), CellState::Occupied);
            }
        }
        let mut map = seen.clone();
        for cx in 60..70 {
            for cy in 20..30 {
                map.set(Cell::new(cx, cy), CellState::Occupied);
            }
        }
        let truth = Pose2::new(1.5, 1.2, 0.0);
        let scan = cast(&seen, &truth, 90, 85f64.to_radians(), 4.0);
        let near = |l: &Localizer, at: &Pose2| l.particles().0.iter().filter(|p| p.distance_to(at) < 0.5).count();
        let copy_b = Pose2::new(11.5, 1.2, 0.0);
        // From an operator's guess 0.3 m off with 0.3 m / 0.2 rad: the proposal is near A.
        let mut l = localizer(&map, params(), 3);
        l.set_pose(Pose2::new(1.8, 1.2, 0.1), 0.3, 0.2).unwrap();
        assert_eq!(near(&l, &copy_b), 0);
        // The cloud may already hold the hypotheses near the guess (then nothing is drawn).
        l.global_proposal(&scan);
        assert_eq!(near(&l, &copy_b), 0, "proposed the look-alike 10 m away");
        // After a global start (kidnapped, or no pose known) the whole window is searched, and
        // the better fit wins.
        let mut l = localizer(&map, params(), 3);
        l.start_global();
        let before = near(&l, &copy_b);
        assert!(l.global_proposal(&scan));
        assert!(near(&l, &copy_b) > before + 100, "{} -> {}", before, near(&l, &copy_b));
    }

    /// Regression (Fetch office seeds 8 and 9, session 8: tracked 2-4 m off for 35-43 s).
    /// Facing one flat wall, the poses along it fit the scan about equally, and the proposal's
    /// branch-and-bound argmax, seeded with a dense cluster, decided where the filter went
    /// whatever the operator's prior said. Here the robot faces a corridor wall with a post in
    /// front of it that the map lacks (put in since mapping); 2.6 m along, where the map does
    /// have a post, the scan fits best. The prior (guess 0.7 m off, 1 m sigma) puts the robot
    /// here, and the fit gained there is not worth 2.6 sigma: the filter may keep both
    /// hypotheses (the heaviest 0.5 m cell can be the tight look-alike while the mass near the
    /// guess is spread along the wall), but it must not report tracking there.
    #[test]
    fn a_better_fit_far_along_a_wall_does_not_outweigh_the_operators_prior() {
        let lim = MapLimits::new(440, 100, 0.05, -1.0, -1.0);
        let mut seen = OccupancyGrid::new(lim, CellState::Free);
        let mark = |g: &mut OccupancyGrid, x0: f64, y0: f64, x1: f64, y1: f64| {
            let n = ((x1 - x0).hypot(y1 - y0) / 0.01).ceil() as usize;
            for k in 0..=n {
                let t = k as f64 / n.max(1) as f64;
                if let Some(c) = lim.cell_of(Point2::new(x0 + t * (x1 - x0), y0 + t * (y1 - y0))) {
                    g.set(c, CellState::Occupied);
                }
            }
        };
        // A 20 x 3 m corridor.
        mark(&mut seen, 0.0, 0.0, 20.0, 0.0);
        mark(&mut seen, 0.0, 3.0, 20.0, 3.0);
        mark(&mut seen, 0.0, 0.0, 0.0, 3.0);
        mark(&mut seen, 20.0, 0.0, 20.0, 3.0);
        let mut map = seen.clone();
        // The post the camera sees at x = 10.3 is in the map only at x = 12.9.
        mark(&mut seen, 10.25, 0.6, 10.35, 0.6);
        mark(&mut map, 12.85, 0.6, 12.95, 0.6);
        let truth = Pose2::new(10.0, 1.5, -std::f64::consts::FRAC_PI_2);
        let scan = cast(&seen, &truth, 90, 85f64.to_radians(), 4.0);
        for seed in 0..4u64 {
            let mut l = localizer(&map, params(), seed);
            let guess = Pose2::new(10.7, 1.3, truth.yaw_rad + 0.3);
            l.set_pose(guess, 1.0, 0.52).unwrap();
            for k in 0..30 {
                let e = l.push_scan(k as f64 * 0.1, Pose2::IDENTITY, &scan).estimate;
                assert!(
                    !(e.state == LocalizationState::Tracking && e.pose.distance_to(&truth) > 0.3),
                    "seed {seed} scan {k}: tracking {:?}, {:.2} m from the truth",
                    e.pose,
                    e.pose.distance_to(&truth)
                );
            }
        }
    }

    /// A depth frame of a flat wall `wall_m` ahead of the camera (fronto-parallel, so its
    /// z-depth is constant) above the floor: a D435 facing a wall across an open hall.
    fn wall_frame(stamp_s: f64, wall_m: f64) -> DepthFrame {
        let (w, h) = (212usize, 120usize);
        let cam = crate::config::CameraConfig {
            width_px: w,
            height_px: h,
            ..Default::default()
        };
        let (intr, mount) = (cam.intrinsics(), cam.mount());
        assert_eq!(mount.pitch_down_rad, 0.0);
        let mut data = vec![wall_m as f32; w * h];
        for v in 0..h {
            let down = (v as f64 - intr.cy) / intr.fy;
            // a row below the horizon meets the floor at z = height / down
            if down > 0.0 && mount.height_m / down < wall_m {
                data[v * w..(v + 1) * w].fill((mount.height_m / down) as f32);
            }
        }
        DepthFrame {
            stamp_s,
            image: crate::nav::depth::DepthImage::from_vec(w, h, data).unwrap(),
            intrinsics: intr,
            mount,
        }
    }

    /// Regression (Fetch office seeds 13 and 15, session 9): for their first seconds every
    /// wall in view stood 4-10 m away, and the localizer, which used the mapping front end's
    /// 4 m scan, had no hit at all and never updated (seed 13 converged after 32 s). Its own
    /// `scan_max_range_m` (8 m) sees them. The robot faces a wall 6 m ahead from a guess
    /// 0.5 m closer and 0.15 rad off: one frame must pull the cloud toward the truth (by a
    /// half in x for seeds 0-2 as measured; the 4 m scan does not move it at all).
    #[test]
    fn a_wall_six_meters_ahead_moves_the_filter() {
        let lim = MapLimits::new(300, 300, 0.05, -2.0, -7.5);
        let mut grid = OccupancyGrid::new(lim, CellState::Free);
        let mount = crate::config::CameraConfig::default().mount();
        let wall_x = mount.forward_m + 6.0;
        for k in 0..300 {
            let c = lim
                .cell_of(Point2::new(wall_x, -7.5 + 0.05 * (k as f64 + 0.5)))
                .unwrap();
            grid.set(c, CellState::Occupied);
        }
        let cloud_error = |l: &Localizer| {
            let (poses, w) = l.particles();
            let x: f64 = poses.iter().zip(w).map(|(p, w)| w * p.x_m).sum();
            let yaw: f64 = poses.iter().zip(w).map(|(p, w)| w * p.yaw_rad).sum();
            (x.abs(), yaw.abs())
        };
        let guess = Pose2::new(0.5, 0.3, 0.15);
        // The old behaviour, a 4 m scan and no free-space rays: nothing in range, nothing learnt.
        let mut l = localizer(
            &grid,
            LocalizeParams {
                scan_max_range_m: 4.0,
                free_space_rays: 0,
                ..params()
            },
            5,
        );
        l.set_pose(guess, 0.5, 0.3).unwrap();
        assert!(!l.push_depth_frame(&wall_frame(0.0, 6.0)).updated);
        for seed in 0..3u64 {
            let mut l = localizer(&grid, params(), seed);
            l.set_pose(guess, 0.5, 0.3).unwrap();
            let (x0, yaw0) = cloud_error(&l);
            assert!(x0 > 0.45 && yaw0 > 0.13, "{x0} {yaw0}");
            let o = l.push_depth_frame(&wall_frame(0.0, 6.0));
            assert!(o.updated, "seed {seed}: no update from a wall 6 m ahead");
            let (x1, yaw1) = cloud_error(&l);
            assert!(
                x1 < 0.7 * x0 && yaw1 < yaw0,
                "seed {seed}: x {x0} -> {x1}, yaw {yaw0} -> {yaw1}"
            );
        }
    }

    /// Free space is evidence: a scan that saw floor and no obstacle along every beam (here
    /// built from the room's true free space, hits left out) must take the weight off the
    /// particles that would have seen a wall first. A likelihood field scores only end points,
    /// so before the free-space rays such a scan did not update the filter at all.
    #[test]
    fn rays_through_free_space_rule_out_poses_facing_a_wall() {
        let grid = room_map();
        let truth = route()[0];
        let hits = cast(&grid, &truth, 90, 85f64.to_radians(), 4.0);
        let floor = Scan {
            origin_m: Point2::origin(),
            hits: Vec::new(),
            misses: (0..90)
                .map(|i| {
                    let a = -0.5 * 85f64.to_radians() + 85f64.to_radians() * i as f64 / 89.0;
                    // floor seen to 0.2 m short of whatever the beam meets, at most 4 m
                    let r = hits
                        .hits
                        .iter()
                        .find(|p| (p.y.atan2(p.x) - a).abs() < 1e-6)
                        .map_or(4.0, |p| p.coords.norm() - 0.2);
                    Point2::new(r * a.cos(), r * a.sin())
                })
                .collect(),
        };
        let mut l = localizer(&grid, params(), 9);
        l.set_pose(truth, 0.5, 0.5).unwrap();
        l.select_points(&floor);
        assert!(l.points.is_empty() && !l.rays.is_empty());
        let blocked_share = |l: &Localizer| -> f64 {
            let (poses, w) = l.particles();
            poses
                .iter()
                .zip(w)
                .filter(|(p, _)| l.blocked_rays(p) > 0)
                .map(|(_, w)| w)
                .sum()
        };
        let mean_blocked = |l: &Localizer| -> f64 {
            let (poses, w) = l.particles();
            poses.iter().zip(w).map(|(p, w)| w * l.blocked_rays(p) as f64).sum()
        };
        let before = blocked_share(&l);
        let rays_before = mean_blocked(&l);
        assert!(before > 0.3, "{before}");
        let o = l.push_scan(0.0, Pose2::IDENTITY, &floor);
        assert!(o.updated);
        let after = blocked_share(&l);
        let rays_after = mean_blocked(&l);
        assert!(
            after < 0.8 * before && rays_after < 0.7 * rays_before,
            "weight on poses seeing a wall: {before} -> {after}; blocked rays per particle {rays_before} -> {rays_after}"
        );
        // the truth itself sees no wall along these rays
        assert_eq!(l.blocked_rays(&truth), 0);
    }

    #[test]
    fn recovers_from_a_kidnapping_through_global_localization() {
        let grid = room_map();
        let truth = route();
        let mut l = localizer(&grid, params(), 7);
        l.set_pose(truth[0], 0.05, 0.03).unwrap();
        let run = drive(&mut l, &grid, &truth[..40], 7);
        assert_eq!(run.last().unwrap().0.state, LocalizationState::Tracking);
        // kidnap: the robot continues from far along the route, the odometry does not know
        let after: Vec<Pose2> = truth[250..].to_vec();
        assert!(after[0].distance_to(&truth[39]) > 2.0);
        let mut rng_odom = l.odom_pose();
        let mut saw_lost = false;
        let mut recovered = None;
        for (k, t) in after.iter().enumerate().take(150) {
            if k > 0 {
                rng_odom = rng_odom.compose(&after[k - 1].between(t));
            }
            let scan = cast(&grid, t, 90, 85f64.to_radians(), 4.0);
            let o = l.push_scan(4.0 + k as f64 * 0.1, rng_odom, &scan);
            saw_lost |= o.estimate.state == LocalizationState::Lost;
            let (d, a) = err(&o.estimate, t);
            if k > 0 && o.estimate.state == LocalizationState::Tracking && d < 0.1 && a < 0.1 {
                recovered = Some(k);
                break;
            }
        }
        // Noticed (the fit at the old pose collapses, random particles and global proposals
        // come in) and recovered within 10 s, passing or not through `Lost`: AMCL-style
        // recovery can win before the explicit trigger fires.
        let k = recovered.expect("not recovered within 15 s");
        assert!(k <= 100, "recovered after {k} scans (lost seen: {saw_lost})");
    }

    #[test]
    fn the_same_seed_gives_the_same_estimates_from_global_localization() {
        let grid = room_map();
        let truth = route();
        let run = || {
            let mut l = localizer(&grid, params(), 11);
            l.start_global();
            drive(&mut l, &grid, &truth[..60], 5)
                .into_iter()
                .map(|(e, _)| (e.pose.x_m.to_bits(), e.pose.y_m.to_bits(), e.state))
                .collect::<Vec<_>>()
        };
        // Each localizer has its own hash maps (their iteration orders differ).
        assert_eq!(run(), run());
    }

    #[test]
    fn a_scan_that_fits_nowhere_triggers_global_localization() {
        let grid = room_map();
        let truth = route();
        // Only the explicit trigger: no random injection, no global proposals (which find a
        // corner that the arc below happens to fit).
        let p = LocalizeParams {
            alpha_slow: 0.0,
            alpha_fast: 0.0,
            global_search_interval_s: 0.0,
            ..params()
        };
        let mut l = localizer(&grid, p, 3);
        l.set_pose(truth[0], 0.05, 0.03).unwrap();
        drive(&mut l, &grid, &truth[..20], 3);
        assert_eq!(l.state(), LocalizationState::Tracking);
        // points on a 0.6 m circle around the robot: no wall is near any of them
        let ring = Scan {
            origin_m: Point2::origin(),
            hits: (0..40)
                .map(|i| {
                    let a = -0.7 + 1.4 * i as f64 / 39.0;
                    Point2::new(0.6 * a.cos(), 0.6 * a.sin())
                })
                .collect(),
            misses: Vec::new(),
        };
        let odom = l.odom_pose();
        let mut started = None;
        for k in 0..params().lost_after_scans + 5 {
            let o = l.push_scan(10.0 + 0.1 * k as f64, odom, &ring);
            if o.relocalization_started {
                started = Some(k);
                assert_eq!(o.estimate.state, LocalizationState::Lost);
                assert_eq!(o.estimate.particles, params().max_particles);
                break;
            }
        }
        let k = started.expect("never declared lost");
        assert_eq!(k + 1, params().lost_after_scans, "declared lost after {} scans", k + 1);
    }

    /// `grid` with a cabinet slanted 1-1.7 m in front of `t`, filling most of its view.
    fn with_cabinet(grid: &OccupancyGrid, t: &Pose2) -> OccupancyGrid {
        let mut world = grid.clone();
        for k in 0..=100 {
            let f = k as f64 / 100.0;
            let p = Point2::new(t.x_m + 0.98 + 0.7 * f, t.y_m - 0.28 + 0.9 * f);
            if let Some(c) = world.limits().cell_of(p) {
                world.set(c, CellState::Occupied);
            }
        }
        world
    }

    /// The room map, the route's pose 20, the world with the cabinet in front of it, and a
    /// localizer that tracked the route up to that pose on the map (the cabinet not yet seen).
    fn tracking_before_a_cabinet() -> (OccupancyGrid, Pose2, OccupancyGrid, Localizer) {
        let grid = room_map();
        let truth = route();
        let t = truth[20];
        let world = with_cabinet(&grid, &t);
        let mut l = localizer(&grid, params(), 4);
        l.set_pose(truth[0], 0.05, 0.03).unwrap();
        drive(&mut l, &grid, &truth[..21], 4);
        (grid, t, world, l)
    }

    #[test]
    fn a_declined_lost_check_reports_doubtful_until_the_scan_fits_again() {
        // Tracking, standing still; the cabinet appears (moved in front of the robot). The
        // robot does not move, so the filter's cloud stays tight, but the scan fits the map
        // poorly and no other pose clearly better: the pose is kept, and reported `Doubtful`,
        // not `Tracking`, until the scan fits the map again.
        let (grid, t, world, mut l) = tracking_before_a_cabinet();
        let odom = l.odom_pose();
        let clean = cast(&grid, &t, 90, 85f64.to_radians(), 4.0);
        let mut stamp_s = 3.0;
        let mut push = |l: &mut Localizer, scan: &Scan| {
            stamp_s += 0.1;
            l.push_scan(stamp_s, odom, scan)
        };
        assert_eq!(push(&mut l, &clean).estimate.state, LocalizationState::Tracking);
        let cabinet = cast(&world, &t, 90, 85f64.to_radians(), 4.0);
        let mut checked = false;
        for k in 0..2 * params().lost_after_scans {
            let o = push(&mut l, &cabinet);
            assert!(!o.relocalization_started, "scan {k}: {o:?}");
            let checked_before = checked;
            checked |= o.lost_check.is_some();
            let want = if checked {
                LocalizationState::Doubtful
            } else {
                LocalizationState::Tracking
            };
            assert_eq!(o.estimate.state, want, "scan {k}, checked before: {checked_before}");
        }
        assert!(checked);
        assert_eq!(l.state(), LocalizationState::Doubtful);
        // The cabinet goes: the scan fits again and the doubt with it.
        assert_eq!(push(&mut l, &clean).estimate.state, LocalizationState::Tracking);
    }

    #[test]
    fn furniture_the_map_lacks_does_not_restart_global_localization() {
        // The world has changed since the map was made: a cabinet now stands slanted 1-1.7 m
        // in front of the robot and fills most of its view, so the scan fits the map poorly at
        // the true pose (43% of its hits are on the map's walls). Lost detection used to restart global localization after `lost_after_scans`
        // such scans (and in the Fetch office the restarted filter then tracked a look-alike
        // 10-37 m off); no other pose fits the scan clearly better, so the pose is kept.
        let (_, t, world, mut l) = tracking_before_a_cabinet();
        assert_eq!(l.state(), LocalizationState::Tracking);
        let scan = cast(&world, &t, 90, 85f64.to_radians(), 4.0);
        let odom = l.odom_pose();
        let mut checks = Vec::new();
        for k in 0..3 * params().lost_after_scans {
            let o = l.push_scan(3.0 + 0.1 * k as f64, odom, &scan);
            assert!(o.estimate.inlier_fraction < params().lost_inlier_fraction, "{o:?}");
            checks.extend(o.lost_check);
            assert!(!o.relocalization_started, "restarted after {} scans: {checks:?}", k + 1);
        }
        // The check did run, and the estimate stayed near the truth: the scan pins only the
        // distance to the one wall it sees, so the pose may slide along that wall (0.54 m at
        // this seed), but it does not jump.
        assert_eq!(checks.len(), 3, "{checks:?}");
        assert_ne!(l.state(), LocalizationState::Lost);
        let (d, a) = err(l.estimate(), &t);
        assert!(d < 1.0 && a < 0.1, "off by {d} m {a} rad");
    }

    #[test]
    fn motion_model_without_noise_moves_every_particle_by_the_odometry() {
        let grid = room_map();
        let p = LocalizeParams {
            alpha1: 0.0,
            alpha2: 0.0,
            alpha3: 0.0,
            alpha4: 0.0,
            ..params()
        };
        let mut l = localizer(&grid, p, 1);
        let before = l.particles().0.to_vec();
        for delta in [
            Pose2::new(0.3, 0.1, 0.4),
            Pose2::new(-0.2, 0.0, 0.0),
            Pose2::new(0.0, 0.0, -1.0),
        ] {
            let start = l.particles().0.to_vec();
            l.apply_motion(&delta);
            for (a, b) in start.iter().zip(l.particles().0) {
                let want = a.compose(&delta);
                assert!(want.distance_to(b) < 1e-9 && wrap_angle(want.yaw_rad - b.yaw_rad).abs() < 1e-9);
            }
        }
        assert_ne!(before, l.particles().0.to_vec());
        // with noise, the cloud's mean displacement is still the odometry's
        let mut l = localizer(&grid, params(), 2);
        let start = l.particles().0.to_vec();
        l.apply_motion(&Pose2::new(0.5, 0.0, 0.2));
        let (mut fwd, mut turn) = (0.0, 0.0);
        for (a, b) in start.iter().zip(l.particles().0) {
            let d = a.between(b);
            fwd += d.x_m;
            turn += d.yaw_rad;
        }
        let n = start.len() as f64;
        assert!(
            (fwd / n - 0.5).abs() < 0.01 && (turn / n - 0.2).abs() < 0.01,
            "{} {}",
            fwd / n,
            turn / n
        );
    }

    #[test]
    fn kld_bound_matches_fox_by_hand() {
        assert_eq!(Localizer::kld_required(1, 0.05, 2.33), 0.0);
        // k = 2: (1 / 0.1) * (1 - 2/9 + sqrt(2/9) * 2.33)^3
        let a: f64 = 2.0 / 9.0;
        let want = 10.0 * (1.0 - a + a.sqrt() * 2.33).powi(3);
        assert!((Localizer::kld_required(2, 0.05, 2.33) - want).abs() < 1e-9);
        // more occupied bins need more samples, approaching (k - 1) / (2 ε) from above
        let n: Vec<f64> = [2, 10, 100, 1000]
            .iter()
            .map(|k| Localizer::kld_required(*k, 0.05, 2.33))
            .collect();
        assert!(n.windows(2).all(|w| w[1] > w[0]), "{n:?}");
        assert!(n[3] > 9990.0 && n[3] < 1.15 * 9990.0, "{n:?}");
    }

    #[test]
    fn bad_initial_pose_is_a_typed_error() {
        let mut l = localizer(&room_map(), params(), 1);
        let e = l.set_pose(Pose2::new(f64::NAN, 0.0, 0.0), 1.0, 0.1).unwrap_err();
        assert!(
            matches!(e, LocalizeError::BadInitialPose { .. }) && e.to_string().contains("x_m"),
            "{e}"
        );
        let e = l.set_pose(Pose2::new(1.0, 1.0, 0.0), -1.0, 0.1).unwrap_err();
        assert!(
            e.to_string().contains("sigma_xy_m") && e.to_string().contains("-1"),
            "{e}"
        );
        // a global start is lost and spread over the free space only
        l.start_global();
        assert_eq!(l.state(), LocalizationState::Lost);
        let f = l.field().clone();
        assert!(l
            .particles()
            .0
            .iter()
            .all(|p| f.grid().state_at(p.position()) == Some(CellState::Free)));
    }
}
