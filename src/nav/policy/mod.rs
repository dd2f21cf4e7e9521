//! Local policies: from MORP's lane dead-ends and the goal to a velocity command.
//!
//! [`LocalPolicy`] is the one interface (MORP-RB in [`rb`]; MORP-IL, ORCA and others plug in the
//! same way). A policy gets a [`PolicyInput`] per decision: the lanes of the current frame, the
//! goal or current waypoint in the robot frame, the measured velocity, the last command and the
//! time since it. [`limit_command`] applies the robot's speed and acceleration limits and is
//! shared by all policies.

pub mod il;
pub mod memory;
pub mod rb;
pub mod tensor_file;
pub mod value;

use crate::config::RobotConfig;
use crate::hw::VelocityCommand;
use crate::nav::geom::Point2;
use crate::nav::morp::LaneResult;

/// Everything a local policy sees at one decision.
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    /// MORP lanes of the newest frame, leftmost first.
    pub lanes: &'a [LaneResult],
    /// The goal or current waypoint in `base_link` (x forward, y left), meters.
    pub goal_in_robot: Point2<f64>,
    /// Measured body velocity (odometry).
    pub velocity_now: VelocityCommand,
    /// The command sent at the previous decision.
    pub last_command: VelocityCommand,
    /// Time since the previous decision, seconds (bounds the acceleration step).
    pub dt_s: f64,
}

/// A local obstacle-avoiding policy.
pub trait LocalPolicy {
    /// Short stable name for logs and the console ("morp-rb").
    fn name(&self) -> &'static str;
    /// The velocity command for this decision (already within the robot's limits).
    fn decide(&mut self, input: &PolicyInput) -> VelocityCommand;
    /// Forgets internal state (new goal, or after a stop).
    fn reset(&mut self);
}

/// Clamps `wanted` to the robot's speed limits and to what its accelerations allow within
/// `dt_s` of `last`. A non-finite or negative `dt_s` counts as 0 (no change), and `dt_s` above
/// 0.5 s is capped so a stalled loop cannot jump to full speed.
pub fn limit_command(
    wanted: VelocityCommand,
    last: VelocityCommand,
    dt_s: f64,
    robot: &RobotConfig,
) -> VelocityCommand {
    let dt = if dt_s.is_finite() { dt_s.clamp(0.0, 0.5) } else { 0.0 };
    let finite_or_zero = |v: f64| if v.is_finite() { v } else { 0.0 };
    let v = finite_or_zero(wanted.linear_mps).clamp(-robot.max_linear_mps, robot.max_linear_mps);
    let w = finite_or_zero(wanted.angular_radps).clamp(-robot.max_angular_radps, robot.max_angular_radps);
    let (lv, lw) = (finite_or_zero(last.linear_mps), finite_or_zero(last.angular_radps));
    let dv = robot.max_linear_accel_mps2 * dt;
    let dw = robot.max_angular_accel_radps2 * dt;
    VelocityCommand::new(v.clamp(lv - dv, lv + dv), w.clamp(lw - dw, lw + dw))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limit_command_clamps_speed_and_acceleration() {
        let robot = RobotConfig::default();
        let last = VelocityCommand::new(0.1, 0.0);
        let c = limit_command(VelocityCommand::new(5.0, -9.0), last, 0.05, &robot);
        assert!((c.linear_mps - (0.1 + robot.max_linear_accel_mps2 * 0.05)).abs() < 1e-12);
        assert!((c.angular_radps + robot.max_angular_accel_radps2 * 0.05).abs() < 1e-12);
        let c = limit_command(VelocityCommand::new(5.0, -9.0), last, 10.0, &robot);
        assert_eq!(c, VelocityCommand::new(robot.max_linear_mps, -robot.max_angular_radps));
        let c = limit_command(VelocityCommand::new(f64::NAN, 1.0), last, f64::NAN, &robot);
        assert_eq!(c, last);
    }
}
