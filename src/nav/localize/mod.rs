//! Localization against a saved map: Monte Carlo localization on the virtual scan (issue 6).
//!
//! Pure: sensor data in with timestamps, estimates out; no threads, clocks or files here.
//!
//! Entry points:
//! - [`LikelihoodField`] ([`field`]): the map's precomputed sensor model (EDT-based likelihood
//!   field), its free space and the matcher's view of it. Build it once per map.
//! - [`Localizer`] ([`mcl`]): the particle filter. Feed it `push_wheels` / `push_imu` /
//!   `push_depth_frame` (or `push_scan` with your own odometry); read [`Localizer::estimate`]
//!   for the pose, its covariance and the [`LocalizationState`] (`Lost` / `Converging` /
//!   `Tracking`). Start it from an operator's pose and covariance
//!   ([`Localizer::set_pose`]) or globally ([`Localizer::start_global`]).
//! - [`register`]: aligns two maps of the same place made in different frames (the simulator
//!   uses it to grade a localization map of one date in a world built from another).
//! - Switching between mapping and localization lives in [`crate::nav::slam::mode`].
//!
//! [`LocalizeParams`] holds every tunable; it validates like the rest of the config.

pub mod field;
pub mod mcl;
pub mod register;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::{check_count, check_range, ConfigError};
use crate::nav::slam::MatcherParams;

pub use field::{FieldModel, LikelihoodField};
pub use mcl::{LocalizationState, LocalizeOutcome, Localizer, LostCheck, PoseEstimate};

/// Any localization failure.
#[derive(Debug, Error)]
pub enum LocalizeError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("map {origin} has no cells ({width} x {height})")]
    EmptyMap {
        origin: String,
        width: usize,
        height: usize,
    },
    #[error("map {origin} has a non-finite origin ({x_m}, {y_m})")]
    BadOrigin { origin: String, x_m: f64, y_m: f64 },
    #[error("map {origin} has no occupied cell: nothing to localize against")]
    NoObstacles { origin: String },
    #[error("map {origin} has no free cell {clearance_m} m clear of obstacles: nowhere for the robot to be")]
    NoFreeSpace { origin: String, clearance_m: f64 },
    #[error("initial pose {what} = {value} is not usable: {rule}")]
    BadInitialPose { what: String, value: f64, rule: String },
    #[error("odometry: {0}")]
    Odometry(#[from] crate::nav::slam::odometry::OdometryError),
    #[error("mapping: {0}")]
    Slam(#[from] crate::nav::slam::SlamError),
}

/// Localization tunables. Defaults are AMCL's where AMCL has the same knob, changed where the
/// narrow virtual scan of a depth camera (85 deg, 8 m) needs it; each says why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalizeParams {
    /// Fewest particles KLD sampling may keep (AMCL `min_particles` = 100; more here because a
    /// narrow scan leaves more ambiguity along walls).
    pub min_particles: usize,
    /// Most particles, also the number spread by global localization (AMCL 5000).
    pub max_particles: usize,
    /// KLD sampling's bound on the error of the sample-based posterior (AMCL `kld_err` 0.01;
    /// 0.05 keeps the tracking count near `min_particles`).
    pub kld_epsilon: f64,
    /// Upper standard-normal quantile of the KLD bound: 2.33 is the 0.99 quantile. (AMCL's
    /// `kld_z` = 0.99 plugs the probability itself into the formula, a known slip.)
    pub kld_z: f64,
    /// KLD histogram bin size in x and y, meters (AMCL 0.5).
    pub kld_bin_xy_m: f64,
    /// KLD histogram bin size in yaw, radians (AMCL 10 deg).
    pub kld_bin_yaw_rad: f64,
    /// Odometry noise of the diff-drive model (Probabilistic Robotics table 5.6, AMCL
    /// `odom_alpha1..4`): rotation from rotation, rotation from translation, translation from
    /// translation, translation from rotation. Wheels fused with the gyro drift far less than
    /// AMCL's 0.2 defaults assume.
    pub alpha1: f64,
    pub alpha2: f64,
    pub alpha3: f64,
    pub alpha4: f64,
    /// Likelihood-field standard deviation, meters (AMCL `laser_sigma_hit` 0.2; the D435's
    /// virtual scan is better than 10 cm within 4 m).
    pub sigma_hit_m: f64,
    /// Mixture weights of the hit and random parts of the model (AMCL 0.95 / 0.05; more
    /// random mass tolerates a map that has changed).
    pub z_hit: f64,
    pub z_rand: f64,
    /// Distances to obstacles are clamped here, meters (AMCL `laser_likelihood_max_dist` 2).
    pub max_field_distance_m: f64,
    /// Width of the field the scan-matching refinement climbs, meters.
    pub sigma_match_m: f64,
    /// Particles are only spread where the robot's centre fits: this far from walls, meters.
    pub min_clearance_m: f64,
    /// Scan points used per filter update (AMCL `laser_max_beams` 30).
    pub beams_per_update: usize,
    /// The localizer's own virtual-scan range, meters (it replaces `slam.scan.max_range_m`,
    /// 4 m, which the mapping front end keeps): returns beyond it are dropped and a beam with
    /// no obstacle within it is a free-space ray. The camera returns to `camera.max_range_m`
    /// (10 m; its noise model gives 0.22 m per pixel at 8 m, averaged over a beam's pixels by
    /// the scan's surface centroid). In the Fetch office, trials whose first seconds saw no wall within 4 m
    /// (walls 4-10 m away across open floor) never updated the filter: 8 m took 14 of 20
    /// seeded trials converged within 3 s to 19 (6 m: 16; session 9, 6 s runs).
    pub scan_max_range_m: f64,
    /// Free-space evidence, rays per update (0 disables): up to this many beams, the ones that
    /// saw floor and no obstacle first, are traced through the map from each particle, and a
    /// ray that crosses a map obstacle before its end (a miss: the farthest floor seen; a hit:
    /// `free_space_margin_m` short of it) costs the particle as much as a hit point far from
    /// any obstacle. The likelihood field alone scores only end points, so a particle facing a
    /// wall 2 m away while the camera sees floor to 4 m lost nothing (AMCL's beam model has the
    /// same evidence in its max-range and short-return terms).
    pub free_space_rays: usize,
    /// A hit's ray is checked up to this short of the hit, meters (depth noise, the map's
    /// cells and the hit's own obstacle).
    pub free_space_margin_m: f64,
    /// Exponent applied to the product of per-point likelihoods: neighbouring points of one
    /// scan are not independent, and without tempering one update collapses the cloud onto a
    /// wrong mode.
    pub likelihood_exponent: f64,
    /// An update may not leave fewer effective samples than this share of the particles: the
    /// exponent is lowered for that update until it does (see `mcl`).
    pub min_update_ess_fraction: f64,
    /// The filter updates after this much travel, meters (AMCL `update_min_d` 0.2: too few
    /// updates to converge within 3 s at 0.26 m/s).
    pub update_min_distance_m: f64,
    /// ... or this much turning, radians (AMCL `update_min_a` 0.52).
    pub update_min_angle_rad: f64,
    /// Resample when the effective sample size falls below this share of the particles.
    pub resample_ess_fraction: f64,
    /// Averaging rates of the long- and short-term likelihood (AMCL `recovery_alpha_slow` /
    /// `recovery_alpha_fast`, 0.001 / 0.1 as the AMCL docs suggest); random particles are
    /// injected with probability `max(0, 1 - w_fast / w_slow)`.
    pub alpha_slow: f64,
    pub alpha_fast: f64,
    /// Tracking: particle standard deviations below these, meters / radians.
    pub tracking_sigma_xy_m: f64,
    pub tracking_sigma_yaw_rad: f64,
    /// Lost: particle position spread above this, meters.
    pub lost_sigma_xy_m: f64,
    /// A scan point within this of an obstacle (at the estimate) is an inlier, meters.
    pub inlier_distance_m: f64,
    /// Below this inlier share for `lost_after_scans` scans in a row, a tracking robot is
    /// declared lost (kidnapped) and global localization restarts. 30 scans is a second at
    /// 30 Hz: a person walking through the camera's view fills it with points the map does
    /// not have for about that long, and 5 scans (the first choice) restarted global
    /// localization in the console whenever the robot turned to face someone.
    pub lost_inlier_fraction: f64,
    pub lost_after_scans: usize,
    /// ... but only when this scan fits clearly better elsewhere: a branch-and-bound search
    /// within `global_search_window_m` of the estimate (all yaws, refined) finds a pose whose
    /// inlier share is at least `lost_confirm_min_fit` and beats the estimate's mean share over
    /// the poorly fitting scans by `lost_confirm_margin`; or it finds no pose at all while that
    /// mean is below half of `lost_inlier_fraction` (the scan fits nowhere). Otherwise the map
    /// has changed here (furniture moved), not the robot's place, and the pose is kept.
    /// Against the Fetch office's 9_16_15 map in the 4_26_15 world, the shares at the true
    /// pose were 0.35-0.44 here and 0.63-0.97 elsewhere; after a kidnapping, 0.00-0.23 here
    /// and 0.90-1.00 elsewhere (session 10, 10 trials each). Restarting on every poor fit
    /// (the behaviour before) sent the filter from the true pose to look-alikes 10-37 m off
    /// that it then tracked.
    pub lost_confirm_margin: f64,
    pub lost_confirm_min_fit: f64,
    /// While not tracking, every this many seconds a branch-and-bound scan match around the
    /// heaviest cluster proposes a pose, and `global_proposal_share` of the particles are drawn around it
    /// (sensor resetting, Lenser & Veloso 2000). 0 disables.
    pub global_search_interval_s: f64,
    pub global_proposal_share: f64,
    /// Half-width of the proposal search around the heaviest cluster, meters (all yaws).
    pub global_search_window_m: f64,
    /// Minimum mean field value of a global proposal (0..1).
    pub global_search_min_score: f64,
    /// Most distinct hypotheses one proposal keeps: the branch-and-bound answer and the best
    /// particles, each refined by the matcher and weighed by its fit and (after an operator's
    /// pose) the operator's prior. One hypothesis, the branch-and-bound argmax alone, put the
    /// filter on a look-alike wall 2-4 m off whenever the first scan saw only a flat wall.
    pub proposal_hypotheses: usize,
    /// The refinement: correlative search + least squares against the map around the filter's
    /// estimate (`nav::slam::matcher`).
    pub matcher: MatcherParams,
    /// Scan points closer together than this are thinned before refinement, meters.
    pub hit_spacing_m: f64,
    /// A refined pose further than this from the filter's mean is refused, meters / radians.
    pub max_refine_offset_m: f64,
    pub max_refine_offset_rad: f64,
}

impl Default for LocalizeParams {
    fn default() -> Self {
        Self {
            min_particles: 300,
            max_particles: 20_000,
            kld_epsilon: 0.05,
            kld_z: 2.33,
            kld_bin_xy_m: 0.25,
            kld_bin_yaw_rad: 10f64.to_radians(),
            alpha1: 0.1,
            alpha2: 0.05,
            alpha3: 0.1,
            alpha4: 0.05,
            sigma_hit_m: 0.1,
            z_hit: 0.85,
            z_rand: 0.15,
            max_field_distance_m: 1.0,
            sigma_match_m: 0.08,
            min_clearance_m: 0.15,
            beams_per_update: 60,
            scan_max_range_m: 8.0,
            free_space_rays: 20,
            free_space_margin_m: 0.3,
            likelihood_exponent: 0.15,
            min_update_ess_fraction: 0.25,
            update_min_distance_m: 0.05,
            update_min_angle_rad: 0.05,
            resample_ess_fraction: 0.5,
            alpha_slow: 0.001,
            alpha_fast: 0.1,
            tracking_sigma_xy_m: 0.1,
            tracking_sigma_yaw_rad: 0.1,
            lost_sigma_xy_m: 1.5,
            inlier_distance_m: 0.1,
            lost_inlier_fraction: 0.5,
            lost_after_scans: 30,
            lost_confirm_margin: 0.5,
            lost_confirm_min_fit: 0.9,
            global_search_interval_s: 1.0,
            global_proposal_share: 0.1,
            global_search_window_m: 25.0,
            global_search_min_score: 0.5,
            proposal_hypotheses: 8,
            matcher: MatcherParams {
                linear_window_m: 0.1,
                angular_window_rad: 0.08,
                // The map is fixed and trusted: the fit dominates, the filter only breaks ties.
                translation_weight: 2.0,
                search_distance_weight: 20.0,
                min_score: 0.4,
                ..MatcherParams::default()
            },
            hit_spacing_m: 0.04,
            max_refine_offset_m: 0.3,
            max_refine_offset_rad: 0.2,
        }
    }
}

impl LocalizeParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_count("localize.min_particles", self.min_particles, 10, 1_000_000)?;
        check_count("localize.max_particles", self.max_particles, 10, 1_000_000)?;
        if self.max_particles < self.min_particles {
            return Err(ConfigError::Invalid {
                key: "localize.max_particles".into(),
                value: self.max_particles.to_string(),
                rule: format!("must be at least localize.min_particles = {}", self.min_particles),
            });
        }
        check_range("localize.kld_epsilon", self.kld_epsilon, 1e-4, 1.0)?;
        check_range("localize.kld_z", self.kld_z, 0.0, 10.0)?;
        check_range("localize.kld_bin_xy_m", self.kld_bin_xy_m, 0.01, 10.0)?;
        check_range("localize.kld_bin_yaw_rad", self.kld_bin_yaw_rad, 0.001, 3.2)?;
        for (k, v) in [
            ("localize.alpha1", self.alpha1),
            ("localize.alpha2", self.alpha2),
            ("localize.alpha3", self.alpha3),
            ("localize.alpha4", self.alpha4),
        ] {
            check_range(k, v, 0.0, 10.0)?;
        }
        check_range("localize.sigma_hit_m", self.sigma_hit_m, 0.005, 5.0)?;
        check_range("localize.z_hit", self.z_hit, 0.0, 1.0)?;
        check_range("localize.z_rand", self.z_rand, 1e-6, 1.0)?;
        check_range("localize.max_field_distance_m", self.max_field_distance_m, 0.01, 100.0)?;
        check_range("localize.sigma_match_m", self.sigma_match_m, 0.005, 5.0)?;
        check_range("localize.min_clearance_m", self.min_clearance_m, 0.0, 5.0)?;
        check_count("localize.beams_per_update", self.beams_per_update, 4, 10_000)?;
        check_range("localize.scan_max_range_m", self.scan_max_range_m, 0.5, 50.0)?;
        if self.free_space_rays > 10_000 {
            return Err(ConfigError::Invalid {
                key: "localize.free_space_rays".into(),
                value: self.free_space_rays.to_string(),
                rule: "must be at most 10000 (0 disables)".into(),
            });
        }
        check_range("localize.free_space_margin_m", self.free_space_margin_m, 0.0, 5.0)?;
        check_range("localize.likelihood_exponent", self.likelihood_exponent, 1e-4, 1.0)?;
        check_range(
            "localize.min_update_ess_fraction",
            self.min_update_ess_fraction,
            0.0,
            1.0,
        )?;
        check_range("localize.update_min_distance_m", self.update_min_distance_m, 0.0, 10.0)?;
        check_range("localize.update_min_angle_rad", self.update_min_angle_rad, 0.0, 3.2)?;
        check_range("localize.resample_ess_fraction", self.resample_ess_fraction, 0.0, 1.0)?;
        check_range("localize.alpha_slow", self.alpha_slow, 0.0, 1.0)?;
        check_range("localize.alpha_fast", self.alpha_fast, 0.0, 1.0)?;
        if self.alpha_fast > 0.0 && self.alpha_fast <= self.alpha_slow {
            return Err(ConfigError::Invalid {
                key: "localize.alpha_fast".into(),
                value: self.alpha_fast.to_string(),
                rule: format!("must exceed localize.alpha_slow = {} (or be 0)", self.alpha_slow),
            });
        }
        check_range("localize.tracking_sigma_xy_m", self.tracking_sigma_xy_m, 0.001, 10.0)?;
        check_range(
            "localize.tracking_sigma_yaw_rad",
            self.tracking_sigma_yaw_rad,
            0.001,
            3.2,
        )?;
        check_range("localize.lost_sigma_xy_m", self.lost_sigma_xy_m, 0.01, 1000.0)?;
        if self.lost_sigma_xy_m <= self.tracking_sigma_xy_m {
            return Err(ConfigError::Invalid {
                key: "localize.lost_sigma_xy_m".into(),
                value: self.lost_sigma_xy_m.to_string(),
                rule: format!(
                    "must exceed localize.tracking_sigma_xy_m = {}",
                    self.tracking_sigma_xy_m
                ),
            });
        }
        check_range("localize.inlier_distance_m", self.inlier_distance_m, 0.001, 10.0)?;
        check_range("localize.lost_inlier_fraction", self.lost_inlier_fraction, 0.0, 1.0)?;
        check_count("localize.lost_after_scans", self.lost_after_scans, 1, 100_000)?;
        check_range("localize.lost_confirm_margin", self.lost_confirm_margin, 0.0, 1.0)?;
        check_range("localize.lost_confirm_min_fit", self.lost_confirm_min_fit, 0.0, 1.0)?;
        check_range(
            "localize.global_search_interval_s",
            self.global_search_interval_s,
            0.0,
            3600.0,
        )?;
        check_range("localize.global_proposal_share", self.global_proposal_share, 0.0, 1.0)?;
        check_range(
            "localize.global_search_min_score",
            self.global_search_min_score,
            0.0,
            1.0,
        )?;
        check_count("localize.proposal_hypotheses", self.proposal_hypotheses, 1, 1000)?;
        self.matcher.validate()?;
        check_range("localize.hit_spacing_m", self.hit_spacing_m, 0.0, 1.0)?;
        check_range("localize.max_refine_offset_m", self.max_refine_offset_m, 0.0, 10.0)?;
        check_range("localize.max_refine_offset_rad", self.max_refine_offset_rad, 0.0, 3.2)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_their_key() {
        LocalizeParams::default().validate().unwrap();
        let p = LocalizeParams {
            max_particles: 50,
            min_particles: 100,
            ..Default::default()
        };
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("localize.max_particles") && e.contains("50"), "{e}");
        let p = LocalizeParams {
            sigma_hit_m: f64::NAN,
            ..Default::default()
        };
        assert!(p.validate().unwrap_err().to_string().contains("sigma_hit_m"));
        let text = "min_particles = 500\nbogus = 1\n";
        assert!(toml::from_str::<LocalizeParams>(text).is_err());
        let p: LocalizeParams = toml::from_str("min_particles = 500\n").unwrap();
        assert_eq!(p.min_particles, 500);
        assert_eq!(p.max_particles, LocalizeParams::default().max_particles);
    }
}
