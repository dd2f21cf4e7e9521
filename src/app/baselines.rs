//! The non-learned baseline robot policies of the paper's comparison (issue 11).
//!
//! [`DetectionRobot`] is the paper's ORCA baseline: every depth frame goes through the obstacle
//! pipeline ([`crate::nav::obstacles`]: voxel grid, clusters, Kalman tracks), the obstacles in
//! view become ORCA neighbours of the robot agent ([`crate::nav::orca::compute_orca_velocity`]),
//! whose preferred velocity points at the goal, and the holonomic ORCA velocity is turned into a
//! differential-drive command by [`holonomic_to_unicycle`]. Detection is part of `decide`, so
//! the episode runner times it with the decision, as the paper timed its pipeline.
//!
//! Departures from the original `gazebo_orca.py` (ORIGINAL_CODE.md §8): the original quantised
//! ORCA's velocity into four motions (turn, straight, back, stop) with ±0.02 thresholds and a
//! 0.3 s sleep; here the velocity is tracked continuously by a heading controller, and obstacles
//! are tracked clusters with velocities rather than static voxels. Both give the baseline its
//! best chance, as the issue asks.

use serde::{Deserialize, Serialize};

use crate::app::episode::{Controller, RobotState};
use crate::config::{check_count, check_positive, check_range, ConfigError, RobotConfig};
use crate::hw::{DepthFrame, VelocityCommand};
use crate::nav::geom::{wrap_angle, Pose2, Vector2};
use crate::nav::obstacles::{Obstacle, ObstacleParams, ObstaclePipeline};
use crate::nav::orca::{compute_orca_velocity, AgentParams, AgentState, OrcaAgent};
use crate::nav::policy::value::{action_velocity, HumanState, SelfState, ValuePolicy};

/// The ORCA robot's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrcaRobotParams {
    /// Added to the robot's circumscribed radius for the ORCA disc, meters.
    pub safety_margin_m: f64,
    /// Preferred and maximum speed, m/s; 0 means the robot's `max_linear_mps`.
    pub max_speed_mps: f64,
    /// Agent-agent time horizon, seconds (the original: 2).
    pub time_horizon_s: f64,
    /// Neighbour distance, meters (the original: 15).
    pub neighbor_dist_m: f64,
    /// How many neighbours ORCA considers (the original: 10).
    pub max_neighbors: usize,
    /// Heading controller gain: angular rate per radian of heading error, 1/s.
    pub heading_gain_per_s: f64,
    /// ORCA's control period, used when already overlapping an obstacle, seconds.
    pub time_step_s: f64,
}

impl Default for OrcaRobotParams {
    fn default() -> Self {
        Self {
            safety_margin_m: 0.05,
            max_speed_mps: 0.0,
            time_horizon_s: 2.0,
            neighbor_dist_m: 15.0,
            max_neighbors: 10,
            heading_gain_per_s: 2.0,
            time_step_s: 0.1,
        }
    }
}

impl OrcaRobotParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("orca_robot.safety_margin_m", self.safety_margin_m, 0.0, 2.0)?;
        check_range("orca_robot.max_speed_mps", self.max_speed_mps, 0.0, 5.0)?;
        check_positive("orca_robot.time_horizon_s", self.time_horizon_s)?;
        check_positive("orca_robot.neighbor_dist_m", self.neighbor_dist_m)?;
        check_count("orca_robot.max_neighbors", self.max_neighbors, 1, 1000)?;
        check_positive("orca_robot.heading_gain_per_s", self.heading_gain_per_s)?;
        check_positive("orca_robot.time_step_s", self.time_step_s)?;
        Ok(())
    }
}

/// Preferred velocity toward `goal`: full speed, slowing within one second of it (RVO2's
/// examples and CrowdNav's rule with the speed as the unit).
pub fn preferred_velocity(position: Vector2<f64>, goal: Vector2<f64>, speed_mps: f64) -> Vector2<f64> {
    let to_goal = goal - position;
    let d = to_goal.norm();
    if d > speed_mps && d > 1e-12 {
        to_goal * (speed_mps / d)
    } else {
        to_goal
    }
}

/// ORCA's new velocity for a robot disc among obstacles (world frame).
pub fn orca_robot_velocity(
    agent: &AgentParams,
    position: Vector2<f64>,
    velocity: Vector2<f64>,
    pref_velocity: Vector2<f64>,
    obstacles: &[Obstacle],
    time_step_s: f64,
) -> Vector2<f64> {
    let me = OrcaAgent {
        position,
        velocity,
        pref_velocity,
        params: *agent,
    };
    let neighbours: Vec<AgentState> = obstacles
        .iter()
        .map(|o| AgentState {
            position: o.position.coords,
            velocity: o.velocity,
            radius_m: o.radius_m,
        })
        .collect();
    compute_orca_velocity(&me, &neighbours, &[], time_step_s)
}

/// A differential-drive command that tracks a holonomic velocity `v_world`: turn toward its
/// direction at `gain * error` (clamped to the angular limit) and drive at its speed projected
/// on the heading (`|v| cos(error)`, zero beyond 90 degrees: turn in place first), within the
/// linear limit. Never backwards: the camera looks forward only. A (near-)zero velocity stops.
pub fn holonomic_to_unicycle(
    v_world: Vector2<f64>,
    yaw_rad: f64,
    gain_per_s: f64,
    robot: &RobotConfig,
) -> VelocityCommand {
    let speed = v_world.norm();
    if speed < 1e-3 {
        return VelocityCommand::STOP;
    }
    let error = wrap_angle(v_world.y.atan2(v_world.x) - yaw_rad);
    let w = (gain_per_s * error).clamp(-robot.max_angular_radps, robot.max_angular_radps);
    let v = (speed * error.cos()).clamp(0.0, robot.max_linear_mps);
    VelocityCommand::new(v, w)
}

/// How a [`DetectionRobot`] turns obstacles into a velocity.
#[derive(Debug, Clone)]
enum Decider {
    /// ORCA among the obstacles.
    Orca,
    /// A CADRL or SARL value network, the obstacles as its humans; the scratch batch.
    Value(Box<ValuePolicy>, Vec<f32>),
}

/// The baselines on depth frames: obstacle detection, then ORCA or a value network.
pub struct DetectionRobot {
    decider: Decider,
    params: OrcaRobotParams,
    obstacle_params: ObstacleParams,
    robot: RobotConfig,
    agent: AgentParams,
    pipeline: Option<ObstaclePipeline>,
    /// Why the pipeline could not be built for the camera, if it could not (then the robot
    /// stops: no perception, no motion).
    fault: Option<String>,
    last_obstacles: Vec<Obstacle>,
}

impl DetectionRobot {
    /// The ORCA baseline.
    pub fn orca(
        robot: &RobotConfig,
        params: &OrcaRobotParams,
        obstacle_params: &ObstacleParams,
    ) -> Result<Self, ConfigError> {
        params.validate()?;
        obstacle_params.validate()?;
        let speed = if params.max_speed_mps > 0.0 {
            params.max_speed_mps.min(robot.max_linear_mps)
        } else {
            robot.max_linear_mps
        };
        Ok(Self {
            decider: Decider::Orca,
            agent: AgentParams::new(
                params.neighbor_dist_m,
                params.max_neighbors,
                params.time_horizon_s,
                params.time_horizon_s,
                robot.circumscribed_radius_m() + params.safety_margin_m,
                speed,
            ),
            params: params.clone(),
            obstacle_params: obstacle_params.clone(),
            robot: robot.clone(),
            pipeline: None,
            fault: None,
            last_obstacles: Vec::new(),
        })
    }

    /// The CADRL/SARL baseline: `policy` on the detected obstacles, with the ORCA settings'
    /// safety margin on the robot's radius, top speed and heading controller.
    pub fn value(
        robot: &RobotConfig,
        params: &OrcaRobotParams,
        obstacle_params: &ObstacleParams,
        policy: ValuePolicy,
    ) -> Result<Self, ConfigError> {
        let mut r = Self::orca(robot, params, obstacle_params)?;
        r.decider = Decider::Value(Box::new(policy), Vec::new());
        Ok(r)
    }

    /// The ORCA agent the robot is.
    pub fn agent(&self) -> &AgentParams {
        &self.agent
    }

    /// The obstacles of the last decision (world frame).
    pub fn last_obstacles(&self) -> &[Obstacle] {
        &self.last_obstacles
    }

    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    /// The holonomic ORCA velocity for given obstacles (world frame), before the unicycle
    /// conversion; for environments with a holonomic robot or ground-truth perception.
    pub fn holonomic_velocity(
        &self,
        pose: Pose2,
        velocity_world: Vector2<f64>,
        goal: Pose2,
        obstacles: &[Obstacle],
    ) -> Vector2<f64> {
        let p = Vector2::new(pose.x_m, pose.y_m);
        let pref = preferred_velocity(p, Vector2::new(goal.x_m, goal.y_m), self.agent.max_speed_mps);
        orca_robot_velocity(&self.agent, p, velocity_world, pref, obstacles, self.params.time_step_s)
    }

    /// The differential-drive command for given obstacles.
    pub fn command(&mut self, state: &RobotState, obstacles: &[Obstacle]) -> VelocityCommand {
        let Some(goal) = state.goal else {
            return VelocityCommand::STOP;
        };
        let (s, c) = state.pose.yaw_rad.sin_cos();
        let v_world = Vector2::new(c, s) * state.velocity.linear_mps;
        let (radius_m, speed_mps) = (self.agent.radius_m, self.agent.max_speed_mps);
        let v = match &mut self.decider {
            Decider::Orca => Ok(self.holonomic_velocity(state.pose, v_world, goal, obstacles)),
            Decider::Value(policy, scratch) => {
                let me = SelfState {
                    px: state.pose.x_m,
                    py: state.pose.y_m,
                    vx: v_world.x,
                    vy: v_world.y,
                    radius_m,
                    gx: goal.x_m,
                    gy: goal.y_m,
                    v_pref_mps: speed_mps,
                    theta_rad: state.pose.yaw_rad,
                };
                let humans: Vec<HumanState> = obstacles.iter().map(obstacle_as_human).collect();
                let scale = speed_mps / policy.net.meta().v_pref_mps;
                policy
                    .choose_scaled(&me, &humans, scale, scratch)
                    .map(|choice| action_velocity(choice.action, state.pose.yaw_rad))
            }
        };
        let v = match v {
            Ok(v) => v,
            Err(e) => {
                self.fault = Some(format!("value network: {e}"));
                return VelocityCommand::STOP;
            }
        };
        holonomic_to_unicycle(v, state.pose.yaw_rad, self.params.heading_gain_per_s, &self.robot)
    }
}

/// A detected obstacle as the value networks' human state.
pub fn obstacle_as_human(o: &Obstacle) -> HumanState {
    HumanState {
        px: o.position.x,
        py: o.position.y,
        vx: o.velocity.x,
        vy: o.velocity.y,
        radius_m: o.radius_m,
    }
}

impl Controller for DetectionRobot {
    fn decide(&mut self, frame: &DepthFrame, state: &RobotState) -> VelocityCommand {
        if self.pipeline.is_none() && self.fault.is_none() {
            match ObstaclePipeline::new(&frame.intrinsics, &frame.mount, &self.obstacle_params) {
                Ok(p) => self.pipeline = Some(p),
                Err(e) => self.fault = Some(format!("obstacle pipeline: {e}")),
            }
        }
        let Some(pipeline) = self.pipeline.as_mut() else {
            return VelocityCommand::STOP;
        };
        match pipeline.process(&frame.image, frame.stamp_s, state.pose) {
            Ok(obs) => {
                self.last_obstacles.clear();
                self.last_obstacles.extend_from_slice(obs);
            }
            Err(e) => {
                // A frame the pipeline cannot read (size change, bad stamp): stop for it.
                self.fault = Some(format!("obstacle pipeline: {e}"));
                return VelocityCommand::STOP;
            }
        }
        let obstacles = std::mem::take(&mut self.last_obstacles);
        let cmd = self.command(state, &obstacles);
        self.last_obstacles = obstacles;
        cmd
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::geom::Point2;

    fn robot() -> DetectionRobot {
        DetectionRobot::orca(
            &RobotConfig::default(),
            &OrcaRobotParams::default(),
            &ObstacleParams::default(),
        )
        .unwrap()
    }

    fn state(pose: Pose2, goal: Pose2) -> RobotState {
        RobotState {
            stamp_s: 0.0,
            pose,
            velocity: VelocityCommand::STOP,
            goal: Some(goal),
            last_command: VelocityCommand::STOP,
        }
    }

    #[test]
    fn unicycle_conversion_turns_first_and_respects_limits() {
        let r = RobotConfig::default();
        // straight ahead: full (limited) speed, no turn
        let c = holonomic_to_unicycle(Vector2::new(1.0, 0.0), 0.0, 2.0, &r);
        assert_eq!(c, VelocityCommand::new(r.max_linear_mps, 0.0));
        // behind: turn in place at the angular limit
        let c = holonomic_to_unicycle(Vector2::new(-0.2, 0.01), 0.0, 2.0, &r);
        assert_eq!(c.linear_mps, 0.0);
        assert!((c.angular_radps - r.max_angular_radps).abs() < 1e-12);
        // 60 degrees left at 0.2 m/s: half the speed, turning left at gain * error
        let c = holonomic_to_unicycle(Vector2::new(0.1, 0.1 * 3f64.sqrt()), 0.0, 1.0, &r);
        assert!((c.linear_mps - 0.1).abs() < 1e-9);
        assert!((c.angular_radps - std::f64::consts::FRAC_PI_3).abs() < 1e-9);
        assert_eq!(
            holonomic_to_unicycle(Vector2::zeros(), 1.0, 1.0, &r),
            VelocityCommand::STOP
        );
    }

    #[test]
    fn free_way_drives_at_the_goal_and_a_person_ahead_makes_it_swerve_or_slow() {
        let mut r = robot();
        let goal = Pose2::new(5.0, 0.0, 0.0);
        let st = state(Pose2::IDENTITY, goal);
        let free = r.command(&st, &[]);
        assert!((free.linear_mps - 0.26).abs() < 1e-9 && free.angular_radps.abs() < 1e-9);
        // Someone 1 m ahead walking toward the robot.
        let person = Obstacle {
            position: Point2::new(1.0, 0.0),
            velocity: Vector2::new(-0.5, 0.0),
            radius_m: 0.3,
            track_id: Some(1),
        };
        let v = r.holonomic_velocity(st.pose, Vector2::zeros(), goal, &[person]);
        assert!(v.x < 0.26 - 1e-3 || v.y.abs() > 1e-3, "ORCA must give way: {v:?}");
        // Giving way means a larger closest approach over the next two seconds than driving
        // straight at the goal would have.
        let closest = |u: Vector2<f64>| {
            (0..=20)
                .map(|k| {
                    let t = k as f64 * 0.1;
                    (person.position.coords + person.velocity * t - u * t).norm()
                })
                .fold(f64::INFINITY, f64::min)
        };
        assert!(closest(v) > closest(Vector2::new(0.26, 0.0)) + 0.05, "{v:?}");
    }

    proptest::proptest! {
        /// Whatever ORCA asks, the command is within the robot's limits, never backwards, and
        /// turns toward the asked direction.
        #[test]
        fn unicycle_commands_stay_within_limits(vx in -3.0..3.0f64, vy in -3.0..3.0f64, yaw in -4.0..4.0f64) {
            let r = RobotConfig::default();
            let c = holonomic_to_unicycle(Vector2::new(vx, vy), yaw, 2.0, &r);
            proptest::prop_assert!(c.linear_mps >= 0.0 && c.linear_mps <= r.max_linear_mps);
            proptest::prop_assert!(c.angular_radps.abs() <= r.max_angular_radps);
            let error = wrap_angle(vy.atan2(vx) - yaw);
            if vx.hypot(vy) > 1e-3 && error.abs() > 1e-6 {
                proptest::prop_assert!(c.angular_radps * error > 0.0);
            }
        }
    }

    #[test]
    fn without_goal_or_perception_it_stops() {
        let mut r = robot();
        let mut st = state(Pose2::IDENTITY, Pose2::new(5.0, 0.0, 0.0));
        st.goal = None;
        assert_eq!(r.command(&st, &[]), VelocityCommand::STOP);
        // A frame whose image does not match its intrinsics is a fault: stop.
        let cam = crate::config::CameraConfig::default();
        let frame = DepthFrame {
            stamp_s: 0.0,
            image: crate::nav::depth::DepthImage::new_invalid(10, 10),
            intrinsics: cam.intrinsics(),
            mount: cam.mount(),
        };
        st.goal = Some(Pose2::new(5.0, 0.0, 0.0));
        assert_eq!(r.decide(&frame, &st), VelocityCommand::STOP);
        assert!(r.fault().is_some());
    }
}
