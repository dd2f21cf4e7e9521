//! The lockstep runner: the simulator and a controller on one simulated clock.
//!
//! Used by `dpoom run --headless` and `dpoom bench nav`. Each camera frame goes to the
//! controller when it is free; the controller's measured compute time, multiplied by the
//! platform factor, is how long the decision takes in simulated time: its command reaches the
//! wheels that much later, and frames that arrive meanwhile are dropped (the controller is busy).
//! That is how slow perception shows up as late reactions and a low decision rate, the paper's
//! point. With a platform factor of 0 decisions are instantaneous.
//!
//! The platform factor stands for the target computer: the default 4.0 is the ratio measured
//! between a desktop core and a low-end dual-core SBC (LattePanda-class Intel m3-8100y) on
//! single-threaded numeric code (see the README's benchmark section for how it was chosen).

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::hw::sim::collide::Contact;
use crate::hw::sim::simulator::Simulator;
use crate::hw::{Battery, Clock, DepthCamera, DepthFrame, DriveBase, Imu, ImuSample, VelocityCommand, WheelTicks};
use crate::nav::depth::{CameraMount, Intrinsics};
use crate::nav::geom::Pose2;

/// What a controller knows besides the frame.
#[derive(Debug, Clone)]
pub struct RobotState {
    pub stamp_s: f64,
    /// The robot's pose in the frame the goal is given in.
    pub pose: Pose2,
    pub velocity: VelocityCommand,
    pub goal: Option<Pose2>,
    pub last_command: VelocityCommand,
}

/// Everything a controller may receive between frames.
pub struct SensorBatch<'a> {
    pub wheels: Option<WheelTicks>,
    pub imu: &'a [ImuSample],
    pub battery_v: Option<f64>,
}

/// A decision-maker driven frame by frame.
pub trait Controller {
    /// Odometry and other streams, as they arrive (cheap; not timed).
    fn on_sensors(&mut self, _batch: &SensorBatch<'_>, _true_pose: Pose2) {}
    /// Sees the simulator's ground truth just before each decision (untimed). Only privileged
    /// controllers use it: the expert that teaches MORP-IL, and DAgger's labelling.
    fn observe_truth(&mut self, _sim: &Simulator) {}
    /// Decide the next command from a depth frame. Timed.
    fn decide(&mut self, frame: &DepthFrame, state: &RobotState) -> VelocityCommand;
    /// The pose estimate the controller navigates by (default: ground truth, as the paper's
    /// Gazebo experiment used `odometrySource=world`).
    fn pose_estimate(&self, true_pose: Pose2) -> Pose2 {
        true_pose
    }
    /// The depth pixels this controller reads (row-major indices), if it reads a fixed set;
    /// `None` (the default) means it needs whole frames. Asked once, before the first frame.
    fn depth_pixels(&mut self, _intrinsics: &Intrinsics, _mount: &CameraMount) -> Option<Vec<u32>> {
        None
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeParams {
    pub max_time_s: f64,
    pub goal_tolerance_m: f64,
    pub platform_factor: f64,
    /// End the episode at the first contact.
    pub stop_on_collision: bool,
    /// Render whole depth frames even when the controller reads only a fixed pixel set
    /// ([`Controller::depth_pixels`]); slower, and adds the error model's neighbourhood effects.
    pub full_frames: bool,
    /// Every decision takes this long in simulated time, seconds, instead of its measured
    /// compute time times `platform_factor`: a run then repeats exactly, whatever else the
    /// machine is doing (training rollouts), but no longer shows this controller's cost.
    #[serde(default)]
    pub fixed_latency_s: Option<f64>,
}

impl Default for EpisodeParams {
    fn default() -> Self {
        Self {
            max_time_s: 120.0,
            goal_tolerance_m: 0.5,
            platform_factor: 4.0,
            stop_on_collision: true,
            full_frames: false,
            fixed_latency_s: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    Success,
    Collision,
    Timeout,
    /// The run had no goal and ran for its duration.
    Finished,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub v_mps: f64,
    pub w_radps: f64,
    /// Where each person was (world frame), for pictures and failure analysis.
    pub people_xy_m: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub outcome: Outcome,
    pub contact: Option<Contact>,
    pub sim_s: f64,
    pub wall_s: f64,
    pub path_length_m: f64,
    pub min_people_distance_m: f64,
    pub min_clearance_m: f64,
    pub decisions: u64,
    pub frames: u64,
    /// Decisions per simulated second.
    pub decision_hz: f64,
    /// Median compute time of one decision on this machine, seconds.
    pub median_compute_s: f64,
    pub trajectory: Vec<TrajectoryPoint>,
    pub final_pose: Pose2,
    pub battery_v: Option<f64>,
}

/// Runs one episode. `goal` is in the world frame; without one the run lasts `max_time_s`.
pub fn run_episode(
    sim: &mut Simulator,
    controller: &mut dyn Controller,
    goal: Option<Pose2>,
    params: &EpisodeParams,
) -> EpisodeResult {
    let wall_start = Instant::now();
    if !params.full_frames {
        let pixels = controller.depth_pixels(&sim.intrinsics(), &sim.mount());
        sim.set_depth_pixels(pixels);
    }
    let mut imu = Vec::new();
    let mut last_command = VelocityCommand::STOP;
    let mut pending: Option<(f64, VelocityCommand)> = None;
    let mut busy_until_s = 0.0;
    let mut compute_s = Vec::new();
    let mut frames = 0u64;
    let mut trajectory = Vec::new();
    let mut min_people = f64::INFINITY;
    let mut min_clearance = f64::INFINITY;
    let mut battery_v = None;
    let mut next_traj_s = 0.0;
    let outcome = loop {
        // Advance to the next event: the next frame, or a pending command's arrival.
        let next_frame = sim.next_frame_time_s();
        let target = match pending {
            Some((t, _)) if t < next_frame => t,
            _ => next_frame,
        };
        // Always at least one tick: a command due now (zero compute delay) must not stall the
        // loop (`next_frame_time_s` already lies at least half a step ahead).
        let target = target.max(sim.now_s() + 0.5 * sim.time_step_s());
        if sim.run_until(target).is_err() {
            break Outcome::Timeout;
        }
        let now = sim.now_s();
        if let Some((t, cmd)) = pending {
            if now + 1e-9 >= t {
                // The simulator cannot fail a command; a real backend's error ends the run.
                let _ = sim.command(cmd);
                last_command = cmd;
                pending = None;
            }
        }
        imu.clear();
        let _ = sim.poll_imu(&mut imu);
        let wheels = sim.poll_wheels().ok().flatten();
        if let Ok(Some(b)) = sim.poll_battery() {
            battery_v = Some(b.voltage_v);
        }
        let true_pose = sim.true_pose();
        controller.on_sensors(
            &SensorBatch {
                wheels,
                imu: &imu,
                battery_v,
            },
            true_pose,
        );
        if let Ok(Some(frame)) = sim.poll_frame() {
            frames += 1;
            if now + 1e-9 >= busy_until_s && pending.is_none() {
                let state = RobotState {
                    stamp_s: frame.stamp_s,
                    pose: controller.pose_estimate(true_pose),
                    velocity: sim.true_velocity(),
                    goal,
                    last_command,
                };
                controller.observe_truth(sim);
                let t0 = Instant::now();
                let cmd = controller.decide(&frame, &state);
                let dt = t0.elapsed().as_secs_f64();
                compute_s.push(dt);
                let latency = params.fixed_latency_s.unwrap_or(dt * params.platform_factor);
                busy_until_s = now + latency;
                if latency <= 0.0 {
                    let _ = sim.command(cmd);
                    last_command = cmd;
                } else {
                    pending = Some((now + latency, cmd));
                }
            }
            sim.recycle_image(frame.image);
        }
        // Metrics.
        let pose = sim.true_pose();
        for p in sim.people() {
            min_people = min_people.min(((p.x_m - pose.x_m).hypot(p.y_m - pose.y_m) - p.radius_m).max(0.0));
        }
        min_clearance = min_clearance.min(sim.clearance_m());
        if now + 1e-9 >= next_traj_s {
            next_traj_s += 0.1;
            let v = sim.true_velocity();
            trajectory.push(TrajectoryPoint {
                t_s: now,
                x_m: pose.x_m,
                y_m: pose.y_m,
                yaw_rad: pose.yaw_rad,
                v_mps: v.linear_mps,
                w_radps: v.angular_radps,
                people_xy_m: sim.people().iter().map(|p| [p.x_m, p.y_m]).collect(),
            });
        }
        if params.stop_on_collision && sim.first_contact().is_some() {
            break Outcome::Collision;
        }
        if let Some(g) = goal {
            if pose.distance_to(&g) <= params.goal_tolerance_m {
                break if sim.first_contact().is_some() {
                    Outcome::Collision
                } else {
                    Outcome::Success
                };
            }
        }
        if now >= params.max_time_s {
            break if goal.is_some() {
                if sim.first_contact().is_some() {
                    Outcome::Collision
                } else {
                    Outcome::Timeout
                }
            } else {
                Outcome::Finished
            };
        }
    };
    let _ = sim.stop();
    let sim_s = sim.now_s();
    let mut sorted = compute_s.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    EpisodeResult {
        outcome,
        contact: sim.first_contact().map(|(_, c)| c),
        sim_s,
        wall_s: wall_start.elapsed().as_secs_f64(),
        path_length_m: sim.odometer_m(),
        min_people_distance_m: min_people,
        min_clearance_m: min_clearance,
        decisions: compute_s.len() as u64,
        frames,
        decision_hz: if sim_s > 0.0 {
            compute_s.len() as f64 / sim_s
        } else {
            0.0
        },
        median_compute_s: sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        trajectory,
        final_pose: sim.true_pose(),
        battery_v,
    }
}

/// A trajectory as CSV: `t_s,x_m,y_m,yaw_rad,v_mps,w_radps` and each person's position
/// (`person{k}_x_m,person{k}_y_m`), one row per sample (10 Hz).
pub fn trajectory_csv(trajectory: &[TrajectoryPoint], people: usize) -> String {
    use std::fmt::Write as _;
    let mut csv = String::from("t_s,x_m,y_m,yaw_rad,v_mps,w_radps");
    for k in 0..people {
        let _ = write!(csv, ",person{k}_x_m,person{k}_y_m");
    }
    csv.push('\n');
    for p in trajectory {
        let _ = write!(
            csv,
            "{:.3},{:.4},{:.4},{:.4},{:.4},{:.4}",
            p.t_s, p.x_m, p.y_m, p.yaw_rad, p.v_mps, p.w_radps
        );
        for xy in &p.people_xy_m {
            let _ = write!(csv, ",{:.4},{:.4}", xy[0], xy[1]);
        }
        csv.push('\n');
    }
    csv
}
