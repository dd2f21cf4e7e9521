//! The one validated configuration.
//!
//! Typed serde structs, one per module, each `Default` with the real DPoom robot's values and
//! `deny_unknown_fields`. Loading goes file -> [`Config::validate`]; the CLI then overrides single
//! fields and validates again. Messages name the key and the value.

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::nav::depth::{CameraMount, Intrinsics};

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: String, message: String },
    #[error("config key `{key}` = {value}: {rule}")]
    Invalid { key: String, value: String, rule: String },
}

/// Checks that `value` lies in `[lo, hi]` and is finite.
pub fn check_range(key: &str, value: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.to_string(),
            value: value.to_string(),
            rule: format!("must be within [{lo}, {hi}]"),
        })
    }
}

/// Checks that `value > 0` and is finite.
pub fn check_positive(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.to_string(),
            value: value.to_string(),
            rule: "must be a positive number".into(),
        })
    }
}

/// Checks that an integer lies in `[lo, hi]`.
pub fn check_count(key: &str, value: usize, lo: usize, hi: usize) -> Result<(), ConfigError> {
    if value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.to_string(),
            value: value.to_string(),
            rule: format!("must be within [{lo}, {hi}]"),
        })
    }
}

/// The robot body and drive (DPoom: two Dynamixel XM430 wheels, TurtleBot3-class limits).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Footprint length along x, meters.
    pub footprint_length_m: f64,
    /// Footprint width along y, meters.
    pub footprint_width_m: f64,
    /// Offset of the footprint's centre ahead of the wheel axle, meters.
    pub footprint_offset_x_m: f64,
    /// Distance between the wheels' contact points, meters.
    pub wheel_separation_m: f64,
    pub wheel_diameter_m: f64,
    /// Height of the robot's top above the floor, meters (obstacles below it are hit).
    pub height_m: f64,
    /// Highest step a wheel can climb, meters.
    pub max_step_m: f64,
    pub max_linear_mps: f64,
    pub max_angular_radps: f64,
    pub max_linear_accel_mps2: f64,
    pub max_angular_accel_radps2: f64,
    /// Encoder ticks per wheel revolution (XM430: 4096).
    pub ticks_per_rev: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            footprint_length_m: 0.330,
            footprint_width_m: 0.335,
            footprint_offset_x_m: 0.0,
            wheel_separation_m: 0.287,
            wheel_diameter_m: 0.066,
            height_m: 0.40,
            max_step_m: 0.02,
            max_linear_mps: 0.26,
            max_angular_radps: 1.82,
            max_linear_accel_mps2: 1.0,
            max_angular_accel_radps2: 4.0,
            ticks_per_rev: 4096.0,
        }
    }
}

impl RobotConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("robot.footprint_length_m", self.footprint_length_m, 0.05, 3.0)?;
        check_range("robot.footprint_width_m", self.footprint_width_m, 0.05, 3.0)?;
        check_range("robot.footprint_offset_x_m", self.footprint_offset_x_m, -1.0, 1.0)?;
        check_range("robot.wheel_separation_m", self.wheel_separation_m, 0.05, 3.0)?;
        check_range("robot.wheel_diameter_m", self.wheel_diameter_m, 0.01, 1.0)?;
        check_range("robot.height_m", self.height_m, 0.05, 3.0)?;
        check_range("robot.max_step_m", self.max_step_m, 0.0, 0.5)?;
        check_range("robot.max_linear_mps", self.max_linear_mps, 0.01, 5.0)?;
        check_range("robot.max_angular_radps", self.max_angular_radps, 0.01, 20.0)?;
        check_positive("robot.max_linear_accel_mps2", self.max_linear_accel_mps2)?;
        check_positive("robot.max_angular_accel_radps2", self.max_angular_accel_radps2)?;
        check_range("robot.ticks_per_rev", self.ticks_per_rev, 1.0, 1.0e7)?;
        Ok(())
    }

    /// Radius of the circle that contains the footprint, meters.
    pub fn circumscribed_radius_m(&self) -> f64 {
        let hx = self.footprint_length_m / 2.0 + self.footprint_offset_x_m.abs();
        hx.hypot(self.footprint_width_m / 2.0)
    }
}

/// The depth camera (DPoom: RealSense D435i).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub width_px: usize,
    pub height_px: usize,
    pub rate_hz: f64,
    pub hfov_deg: f64,
    pub vfov_deg: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Optical centre above the floor, meters.
    pub mount_height_m: f64,
    /// Optical centre ahead of the base origin, meters.
    pub mount_forward_m: f64,
    /// Downward pitch, degrees (positive looks at the floor).
    pub mount_pitch_down_deg: f64,
    /// Meters per raw depth unit.
    pub depth_scale_m: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width_px: 848,
            height_px: 480,
            rate_hz: 30.0,
            hfov_deg: 85.2,
            vfov_deg: 58.0,
            min_range_m: 0.2,
            max_range_m: 10.0,
            mount_height_m: 0.126,
            mount_forward_m: 0.076,
            mount_pitch_down_deg: 0.0,
            depth_scale_m: 0.001,
        }
    }
}

impl CameraConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_count("camera.width_px", self.width_px, 8, 4096)?;
        check_count("camera.height_px", self.height_px, 8, 4096)?;
        check_range("camera.rate_hz", self.rate_hz, 0.5, 240.0)?;
        check_range("camera.hfov_deg", self.hfov_deg, 10.0, 170.0)?;
        check_range("camera.vfov_deg", self.vfov_deg, 10.0, 170.0)?;
        check_range("camera.min_range_m", self.min_range_m, 0.0, 5.0)?;
        check_range("camera.max_range_m", self.max_range_m, 0.5, 100.0)?;
        if self.max_range_m <= self.min_range_m {
            return Err(ConfigError::Invalid {
                key: "camera.max_range_m".into(),
                value: self.max_range_m.to_string(),
                rule: format!("must exceed camera.min_range_m = {}", self.min_range_m),
            });
        }
        check_range("camera.mount_height_m", self.mount_height_m, 0.01, 3.0)?;
        check_range("camera.mount_forward_m", self.mount_forward_m, -1.0, 1.0)?;
        check_range("camera.mount_pitch_down_deg", self.mount_pitch_down_deg, -45.0, 80.0)?;
        check_range("camera.depth_scale_m", self.depth_scale_m, 1e-6, 1.0)?;
        Ok(())
    }

    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::from_fov(
            self.width_px,
            self.height_px,
            self.hfov_deg.to_radians(),
            self.vfov_deg.to_radians(),
        )
    }

    pub fn mount(&self) -> CameraMount {
        CameraMount {
            height_m: self.mount_height_m,
            forward_m: self.mount_forward_m,
            lateral_m: 0.0,
            pitch_down_rad: self.mount_pitch_down_deg.to_radians(),
        }
    }
}

/// The whole configuration: one section per module.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub robot: RobotConfig,
    pub camera: CameraConfig,
    /// The simulator backend (world, people, noise, battery).
    pub sim: crate::hw::sim::simulator::SimConfig,
    /// MORP ground segmentation.
    pub morp: crate::nav::morp::MorpParams,
    /// The MORP-RB rule-based policy.
    pub rb: crate::nav::policy::rb::RbParams,
    /// The MORP-IL learned policy (which model to load).
    pub il: crate::nav::policy::il::IlParams,
    /// The global planner (modified A* on a distance field).
    pub planner: crate::nav::planner::PlannerParams,
    /// The path follower.
    pub follower: crate::nav::follower::FollowerParams,
    /// Who commands the wheels: teleop timeout, goal tolerance.
    pub autonomy: crate::app::autonomy::AutonomyConfig,
    /// SLAM (virtual scan, odometry, matcher, pose graph).
    pub slam: crate::nav::slam::system::SlamParams,
    /// Localization against a saved map (Monte Carlo localization on the virtual scan).
    pub localize: crate::nav::localize::LocalizeParams,
    /// The field console (teleop speeds and timeout, frame cap, waypoints).
    pub console: crate::app::ui::state::ConsoleConfig,
    /// The Dynamixel wheel motors (hardware backend).
    pub dynamixel: crate::hw::dynamixel::DynamixelConfig,
    /// The RealSense camera (hardware backend, feature `realsense`).
    pub realsense: crate::hw::realsense::RealSenseConfig,
    /// Depth obstacle detection (the point-cloud pipeline of the ORCA baseline).
    pub obstacles: crate::nav::obstacles::ObstacleParams,
    /// The ORCA robot baseline.
    pub orca_robot: crate::app::baselines::OrcaRobotParams,
    /// Session recording to MCAP.
    pub recorder: crate::app::recorder::RecorderParams,
    /// The live Foxglove WebSocket stream (`run --foxglove ADDR`; off unless asked for).
    pub foxglove: crate::app::foxglove_ws::FoxgloveParams,
    /// The privileged expert that teaches MORP-IL in the simulator (`dpoom train`).
    pub expert: crate::app::train::expert::ExpertConfig,
}

impl Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.robot.validate()?;
        self.camera.validate()?;
        self.sim.validate()?;
        self.morp.validate()?;
        self.rb.validate()?;
        self.il.validate()?;
        self.planner.validate()?;
        self.follower.validate()?;
        self.autonomy.validate()?;
        self.slam.validate()?;
        self.localize.validate()?;
        self.console.validate()?;
        self.dynamixel.validate()?;
        self.realsense.validate()?;
        self.obstacles.validate()?;
        self.orca_robot.validate()?;
        self.recorder.validate()?;
        self.foxglove.validate()?;
        self.expert.validate()?;
        Ok(())
    }

    /// Parses and validates TOML text; `origin` names where it came from in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_are_dpoom() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.robot.wheel_separation_m, 0.287);
        assert_eq!(c.camera.width_px, 848);
    }

    #[test]
    fn unknown_key_and_bad_value_are_named() {
        let e = Config::from_toml_str("[robot]\nwheel_sep = 1.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("wheel_sep"), "{e}");
        let e = Config::from_toml_str("[robot]\nmax_linear_mps = -1.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("robot.max_linear_mps") && e.contains("-1"), "{e}");
        let e = Config::from_toml_str("[expert]\nstep_s = 5.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("expert.step_s") && e.contains('5'), "{e}");
    }

    #[test]
    fn the_experts_config_gives_its_defaults_and_the_views_inflation() {
        use crate::app::train::expert::ExpertView;
        // The shipped config file holds the tuning the shipped models were trained with.
        let shipped = Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/dpoom.toml")).unwrap();
        let mut c = Config::default();
        assert_eq!(shipped.expert, c.expert);
        // The view's field of view and mount come from the camera section.
        c.camera.hfov_deg = 70.0;
        let truth = c.expert.params(ExpertView::Truth, &c.camera);
        assert_eq!(truth.field_inflation_extra_m(), c.expert.field_inflation_extra_m);
        assert!((truth.view_cone.half_fov_rad - 35f64.to_radians()).abs() < 1e-9);
        assert_eq!(truth.view_cone.max_range_m, c.expert.view_range_m);
        let observed = c.expert.params(ExpertView::Observed, &c.camera);
        assert_eq!(
            observed.field_inflation_extra_m(),
            c.expert.observed_field_inflation_extra_m
        );
        assert_ne!(observed.field_inflation_extra_m(), truth.field_inflation_extra_m());
        let c = Config::from_toml_str("[expert]\nhorizon_s = 3.0\n", "x.toml").unwrap();
        assert_eq!(c.expert.params(ExpertView::Truth, &c.camera).tuning.horizon_s, 3.0);
    }
}
