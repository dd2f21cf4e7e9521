//! The original MORP-IL network driving in our simulator (`dpoom bench nav --policy il-original`).
//!
//! The imported `history4` network reads the original Gazebo MORP's pixel dead-ends, the
//! world-frame goal offset and the world yaw (see [`crate::nav::policy::il::layout`]). To give it
//! the inputs it was trained on, the simulator's camera is set to the original Gazebo camera
//! ([`gazebo_camera`]: 640x480, 77.3 degree horizontal field of view, 0.126 m high, no pitch, a
//! perfect sensor as Gazebo's openni plugin is) and every frame goes through MORP's
//! compatibility mode ([`crate::nav::morp::compat::gazebo_lanes`]). The world frame must be laid
//! out as in the original experiment (start at y = -8 facing +y, goal at (0, 3)), which the
//! `original` suite is.
//!
//! Departures from the original test script (`bc2cmd.py`), on purpose: it does not drive
//! straight at full speed for its first 15 frames, and commands pass the robot's limits
//! ([`limit_command`]).

use crate::app::episode::{Controller, RobotState};
use crate::config::{CameraConfig, Config, RobotConfig};
use crate::hw::sim::render::DepthNoise;
use crate::hw::{DepthFrame, VelocityCommand};
use crate::nav::morp::compat;
use crate::nav::policy::il::{IlNet, IlRunner, InputLayout};
use crate::nav::policy::limit_command;

/// The original Gazebo depth camera (`gazebo_experiment_setup.json`, `sim_depth_camera`).
pub fn gazebo_camera() -> CameraConfig {
    let hfov_rad: f64 = 1.349721;
    let vfov_rad = 2.0 * ((hfov_rad / 2.0).tan() * 480.0 / 640.0).atan();
    CameraConfig {
        width_px: compat::WIDTH,
        height_px: compat::HEIGHT,
        rate_hz: 20.0,
        hfov_deg: hfov_rad.to_degrees(),
        vfov_deg: vfov_rad.to_degrees(),
        min_range_m: 0.05,
        max_range_m: 12.0,
        mount_height_m: 0.126,
        mount_forward_m: 0.076,
        mount_pitch_down_deg: 0.0,
        ..CameraConfig::default()
    }
}

/// `cfg` with the simulator's camera and depth model set to the original Gazebo camera.
pub fn with_gazebo_camera(cfg: &Config) -> Config {
    let mut cfg = cfg.clone();
    cfg.camera = gazebo_camera();
    cfg.sim.depth_noise = DepthNoise::none(cfg.camera.min_range_m, cfg.camera.max_range_m);
    cfg
}

/// The original network as an episode controller.
pub struct OriginalIl {
    runner: IlRunner,
    robot: RobotConfig,
    /// Frames the compatibility MORP could not process (wrong size), each answered with a stop.
    pub refused_frames: u64,
    /// Stamp of the previous decision: the time since it bounds the acceleration step.
    last_stamp_s: Option<f64>,
}

impl OriginalIl {
    pub fn new(net: IlNet, robot: RobotConfig) -> anyhow::Result<Self> {
        let spec = &net.meta().input;
        if spec.layout != InputLayout::OriginalGazebo || spec.lanes != 7 {
            anyhow::bail!(
                "--policy il-original needs a model with the original-gazebo layout and 7 lanes; this one has \
                 the {} layout and {} lanes (use --policy il for native models)",
                spec.layout.as_str(),
                spec.lanes
            );
        }
        Ok(Self {
            runner: IlRunner::new(net),
            robot,
            refused_frames: 0,
            last_stamp_s: None,
        })
    }
}

impl Controller for OriginalIl {
    fn decide(&mut self, frame: &DepthFrame, state: &RobotState) -> VelocityCommand {
        // The first decision assumes one period of the original 20 Hz camera.
        let dt_s = self.last_stamp_s.map_or(0.05, |t| state.stamp_s - t);
        self.last_stamp_s = Some(state.stamp_s);
        let stop = limit_command(VelocityCommand::STOP, state.last_command, dt_s, &self.robot);
        let Some(goal) = state.goal else {
            return stop;
        };
        let Ok(px) = compat::gazebo_lanes(&frame.image) else {
            self.refused_frames += 1;
            return stop;
        };
        let step = self
            .runner
            .net()
            .meta()
            .input
            .original_step(&px, state.pose, goal.position(), state.last_command);
        match self.runner.step(step) {
            Ok([v, w]) => limit_command(
                VelocityCommand::new(v as f64, w as f64),
                state.last_command,
                dt_s,
                &self.robot,
            ),
            Err(_) => stop,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gazebo_camera_has_the_original_geometry() {
        let c = gazebo_camera();
        assert_eq!((c.width_px, c.height_px), (640, 480));
        assert!((c.hfov_deg - 77.33).abs() < 0.01, "{}", c.hfov_deg);
        // fx = 320 / tan(hfov / 2) = 399.9 px, and square pixels.
        let fx = 320.0 / (c.hfov_deg.to_radians() / 2.0).tan();
        let fy = 240.0 / (c.vfov_deg.to_radians() / 2.0).tan();
        assert!((fx - fy).abs() < 1e-6 && (fx - 399.9).abs() < 0.1, "{fx} {fy}");
        c.validate().unwrap();
    }
}
