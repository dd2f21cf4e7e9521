//! CrowdNav's test scenarios (Chen et al. 2019, `crowd_sim/envs/crowd_sim.py`), rebuilt so the
//! baselines can be held against CrowdNav's published table: `--suite crowdnav-circle` and
//! `crowdnav-square`.
//!
//! This is CrowdNav's 2-D environment, not the DPoom simulator: a disc robot (radius 0.3 m,
//! preferred speed 1 m/s) starts at (0, -4) facing +y with its goal at (0, 4); five humans
//! (radius 0.3 m, preferred speed 1 m/s) each run their own ORCA (RVO2 parameters 10 m, 10
//! neighbours, horizons 5 s / 5 s, radii + 0.01 m, preferred velocity toward the goal, unit
//! length beyond 1 m) among the other humans; the robot is invisible to them. Steps are 0.25 s.
//! Per step, as CrowdNav's `step`: the robot acts on the current observation, the humans act,
//! collision is the robot's and a human's discs overlapping anywhere along the step's relative
//! motion (the human's current velocity against the robot's new one), success is the robot's
//! new position within its radius of the goal, and the episode times out when the clock reaches
//! `time_limit - 1` = 24 s (CrowdNav's test, checked first).
//!
//! Test case `i` is CrowdNav's test case `i`: humans drawn with numpy's legacy generator seeded
//! `1000 + i` ([`super::mt19937`]), with CrowdNav's rules: circle crossing puts each human on
//! the 4 m circle at a uniform angle plus uniform noise of ±v_pref/2 per axis, goal opposite;
//! square crossing draws start and goal on opposite halves of a 10 m square; a draw closer than
//! the two radii plus the 0.2 m discomfort distance to an earlier agent's start (and, for circle
//! crossing, its goal) is redrawn. `--seed` does not change the cases (only the depth noise).
//!
//! Options: `--holonomic` (CrowdNav's holonomic robot: the action is a velocity, |v| <= 1 m/s;
//! otherwise a unicycle, CrowdNav's `ActionRot` integration with the angular rate limited to
//! π rad/s, i.e. CrowdNav's ±π/4 per step) and `--perception perfect` (the policy gets every
//! human's true position, velocity and radius, 360°, as CrowdNav's `coordinates` sensor;
//! otherwise `depth`: a D435-like frame is rendered from the robot each step, humans as 1.7 m
//! cylinders, and goes through the obstacle pipeline, so the robot sees only its camera's field
//! of view). CrowdNav's published numbers are for holonomic robots with perfect perception.
//!
//! Robot policies here: `orca`, which with perfect perception is CrowdNav's own ORCA robot
//! (radius + 0.01, RVO2 10/10/5/5, one step), with depth perception ORCA on the tracked
//! obstacles, and for the unicycle robot converted by [`holonomic_to_unicycle`].

use std::time::Instant;

use anyhow::{bail, Context};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::app::baselines::{holonomic_to_unicycle, obstacle_as_human, orca_robot_velocity, preferred_velocity};
use crate::app::episode::{EpisodeResult, Outcome, TrajectoryPoint};
use crate::config::{Config, RobotConfig};
use crate::hw::sim::crowd::PersonSpec;
use crate::hw::sim::render::DepthRenderer;
use crate::hw::sim::simulator::Scenario;
use crate::hw::sim::world::{Cylinder, World};
use crate::nav::depth::DepthImage;
use crate::nav::geom::{Point2, Pose2, Vector2};
use crate::nav::obstacles::{Obstacle, ObstaclePipeline};
use crate::nav::orca::{compute_orca_velocity, AgentParams, AgentState, OrcaAgent};
use crate::nav::policy::value::{action_velocity, HumanState, RewardParams, SelfState, ValuePolicy};

use super::mt19937::Mt19937;
use super::suites::Episode;

/// The CrowdNav suites.
pub const CROWDNAV_SUITES: [&str; 2] = ["crowdnav-circle", "crowdnav-square"];

/// CrowdNav's test set size.
pub const CROWDNAV_TEST_CASES: usize = 500;

/// How the scenario's humans are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    Circle,
    Square,
}

impl Layout {
    pub fn from_suite(name: &str) -> Option<Self> {
        match name {
            "crowdnav-circle" => Some(Layout::Circle),
            "crowdnav-square" => Some(Layout::Square),
            _ => None,
        }
    }
}

/// What the robot policy is told about the humans.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Perception {
    /// Rendered depth frames through the obstacle pipeline (field of view only).
    Depth,
    /// Every human's true state, 360 degrees (CrowdNav's `coordinates` sensor).
    Perfect,
}

impl Perception {
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        match s {
            "depth" => Ok(Perception::Depth),
            "perfect" => Ok(Perception::Perfect),
            other => bail!("unknown --perception `{other}` (known: depth, perfect)"),
        }
    }
}

/// CrowdNav's environment constants (its `env.config` and `policy/orca.py`).
#[derive(Debug, Clone, PartialEq)]
pub struct CrowdNavParams {
    pub human_num: usize,
    pub human_radius_m: f64,
    pub human_v_pref_mps: f64,
    pub robot_radius_m: f64,
    pub robot_v_pref_mps: f64,
    pub circle_radius_m: f64,
    pub square_width_m: f64,
    pub discomfort_dist_m: f64,
    pub time_step_s: f64,
    pub time_limit_s: f64,
    /// RVO2 `(neighborDist, maxNeighbors, timeHorizon, timeHorizonObst)`.
    pub orca: (f64, usize, f64, f64),
    /// Added to every radius inside ORCA (CrowdNav's `radius + 0.01 + safety_space`).
    pub orca_radius_pad_m: f64,
    /// The unicycle robot's angular rate limit, rad/s.
    pub unicycle_max_angular_radps: f64,
}

impl Default for CrowdNavParams {
    fn default() -> Self {
        Self {
            human_num: 5,
            human_radius_m: 0.3,
            human_v_pref_mps: 1.0,
            robot_radius_m: 0.3,
            robot_v_pref_mps: 1.0,
            circle_radius_m: 4.0,
            square_width_m: 10.0,
            discomfort_dist_m: 0.2,
            time_step_s: 0.25,
            time_limit_s: 25.0,
            orca: (10.0, 10, 5.0, 5.0),
            orca_radius_pad_m: 0.01,
            unicycle_max_angular_radps: std::f64::consts::PI,
        }
    }
}

impl CrowdNavParams {
    /// An ORCA agent with CrowdNav's RVO2 settings, of radius `radius_m` plus the RVO2 pad.
    pub fn orca_agent(&self, radius_m: f64, v_pref_mps: f64) -> AgentParams {
        let (nd, nn, th, tho) = self.orca;
        AgentParams::new(nd, nn, th, tho, radius_m + self.orca_radius_pad_m, v_pref_mps)
    }

    /// CrowdNav's reward with this environment's discomfort distance.
    pub fn reward(&self) -> RewardParams {
        RewardParams {
            discomfort_dist_m: self.discomfort_dist_m,
            ..RewardParams::default()
        }
    }
}

/// `v` shortened to at most `max_mps` (a holonomic robot's speed limit).
pub fn clamp_speed(v: Vector2<f64>, max_mps: f64) -> Vector2<f64> {
    let s = v.norm();
    if s > max_mps {
        v * (max_mps / s)
    } else {
        v
    }
}

/// One human's start and goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanSpec {
    pub start: Point2<f64>,
    pub goal: Point2<f64>,
}

/// The robot's start and goal in every CrowdNav case.
pub fn robot_start_goal(p: &CrowdNavParams) -> (Pose2, Pose2) {
    let r = p.circle_radius_m;
    let yaw = std::f64::consts::FRAC_PI_2;
    (Pose2::new(0.0, -r, yaw), Pose2::new(0.0, r, yaw))
}

/// An agent placed so far: (start, goal, radius).
type Placed = (Point2<f64>, Point2<f64>, f64);

/// CrowdNav's test case `index` (seeded `1000 + index`).
pub fn generate_case(layout: Layout, index: u64, p: &CrowdNavParams) -> anyhow::Result<Vec<HumanSpec>> {
    let seed = u32::try_from(1000 + index).context("test case index beyond numpy's 32-bit seeds")?;
    let mut rng = Mt19937::new(seed);
    let (rs, rg) = robot_start_goal(p);
    // (start, goal, radius) of every agent placed so far, the robot first.
    let mut agents: Vec<Placed> = vec![(rs.position(), rg.position(), p.robot_radius_m)];
    let mut humans = Vec::with_capacity(p.human_num);
    let far = |q: Point2<f64>, a: Point2<f64>, ar: f64| (q - a).norm() >= p.human_radius_m + ar + p.discomfort_dist_m;
    const MAX_TRIES: usize = 100_000;
    for _ in 0..p.human_num {
        let spec = match layout {
            Layout::Circle => {
                let mut tries = 0;
                loop {
                    tries += 1;
                    if tries > MAX_TRIES {
                        bail!("case {index}: no free circle-crossing start after {MAX_TRIES} draws");
                    }
                    let angle = rng.random_sample() * std::f64::consts::PI * 2.0;
                    let nx = (rng.random_sample() - 0.5) * p.human_v_pref_mps;
                    let ny = (rng.random_sample() - 0.5) * p.human_v_pref_mps;
                    let q = Point2::new(
                        p.circle_radius_m * angle.cos() + nx,
                        p.circle_radius_m * angle.sin() + ny,
                    );
                    if agents.iter().all(|&(s, g, r)| far(q, s, r) && far(q, g, r)) {
                        break HumanSpec {
                            start: q,
                            goal: Point2::new(-q.x, -q.y),
                        };
                    }
                }
            }
            Layout::Square => {
                let sign = if rng.random_sample() > 0.5 { -1.0 } else { 1.0 };
                let w = p.square_width_m;
                let mut draw = |side: f64, pick: &dyn Fn(&Placed) -> Point2<f64>| {
                    for _ in 0..MAX_TRIES {
                        let q = Point2::new(rng.random_sample() * w * 0.5 * side, (rng.random_sample() - 0.5) * w);
                        if agents.iter().all(|a| far(q, pick(a), a.2)) {
                            return Ok(q);
                        }
                    }
                    bail!("case {index}: no free square-crossing point after {MAX_TRIES} draws")
                };
                let start = draw(sign, &|a| a.0)?;
                let goal = draw(-sign, &|a| a.1)?;
                HumanSpec { start, goal }
            }
        };
        agents.push((spec.start, spec.goal, p.human_radius_m));
        humans.push(spec);
    }
    Ok(humans)
}

/// The suite's episodes (for the report and the pictures; the dynamics live in [`run_case`]).
pub fn build_episodes(layout: Layout, count: usize, p: &CrowdNavParams) -> anyhow::Result<Vec<Episode>> {
    let (start, goal) = robot_start_goal(p);
    let tag = match layout {
        Layout::Circle => "circle",
        Layout::Square => "square",
    };
    (0..count as u64)
        .map(|i| {
            let humans = generate_case(layout, i, p)?;
            Ok(Episode {
                name: format!("{tag}-c{i}"),
                scenario: Scenario {
                    world: World::empty(&format!("crowdnav-{tag}")),
                    start,
                    people: humans
                        .iter()
                        .map(|h| PersonSpec {
                            start: h.start,
                            goals: vec![h.goal],
                        })
                        .collect(),
                    goal: Some(goal),
                },
                goal,
                seed: 1000 + i,
            })
        })
        .collect()
}

/// Distance from `c` to the segment `a`-`b` (CrowdNav's `point_to_segment_dist`).
pub fn point_to_segment_dist(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>) -> f64 {
    let ab = b - a;
    let len_sq = ab.norm_squared();
    if len_sq == 0.0 {
        return (c - a).norm();
    }
    let u = ((c - a).dot(&ab) / len_sq).clamp(0.0, 1.0);
    (a + ab * u - c).norm()
}

#[derive(Debug, Clone, Copy)]
struct Human {
    pos: Vector2<f64>,
    vel: Vector2<f64>,
    goal: Vector2<f64>,
}

/// What one [`CrowdEnv::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// CrowdNav's reward: +1 success, -0.25 collision, the discomfort penalty
    /// `(dmin - 0.2) * 0.5 * dt` when closer than 0.2 m, 0 otherwise (and on timeout).
    pub reward: f64,
    /// Set when the episode ended with this step.
    pub outcome: Option<Outcome>,
}

/// CrowdNav's environment as a stepper: the robot acts, then the humans (each its own ORCA
/// among the other humans, blind to the robot); CrowdNav's collision, success and timeout
/// rules. [`run_case`] and `dpoom train-rl` both drive it.
#[derive(Debug, Clone)]
pub struct CrowdEnv<'a> {
    p: &'a CrowdNavParams,
    pose: Pose2,
    robot_vel: Vector2<f64>,
    goal: Pose2,
    people: Vec<Human>,
    step: u64,
    path_m: f64,
    dmin_m: f64,
    trajectory: Vec<TrajectoryPoint>,
    record: bool,
}

impl<'a> CrowdEnv<'a> {
    /// A case from its humans; `record` keeps the trajectory (the benchmark's pictures).
    pub fn new(p: &'a CrowdNavParams, humans: &[HumanSpec], record: bool) -> Self {
        let (start, goal) = robot_start_goal(p);
        Self {
            p,
            pose: start,
            robot_vel: Vector2::zeros(),
            goal,
            people: humans
                .iter()
                .map(|h| Human {
                    pos: h.start.coords,
                    vel: Vector2::zeros(),
                    goal: h.goal.coords,
                })
                .collect(),
            step: 0,
            path_m: 0.0,
            dmin_m: f64::INFINITY,
            trajectory: Vec::new(),
            record,
        }
    }

    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.p.time_step_s
    }

    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    pub fn robot_velocity(&self) -> Vector2<f64> {
        self.robot_vel
    }

    pub fn goal(&self) -> Pose2 {
        self.goal
    }

    /// The robot's full state as CrowdNav's policies see it.
    pub fn self_state(&self) -> SelfState {
        SelfState {
            px: self.pose.x_m,
            py: self.pose.y_m,
            vx: self.robot_vel.x,
            vy: self.robot_vel.y,
            radius_m: self.p.robot_radius_m,
            gx: self.goal.x_m,
            gy: self.goal.y_m,
            v_pref_mps: self.p.robot_v_pref_mps,
            theta_rad: self.pose.yaw_rad,
        }
    }

    /// Every human's true state (CrowdNav's `coordinates` sensor, 360 degrees).
    pub fn human_states(&self) -> Vec<HumanState> {
        self.people
            .iter()
            .map(|h| HumanState {
                px: h.pos.x,
                py: h.pos.y,
                vx: h.vel.x,
                vy: h.vel.y,
                radius_m: self.p.human_radius_m,
            })
            .collect()
    }

    /// Every human's true state as an ORCA neighbour, its radius grown by `pad_m`.
    pub fn human_obstacles(&self, pad_m: f64) -> Vec<Obstacle> {
        self.human_states()
            .iter()
            .map(|h| Obstacle {
                position: Point2::new(h.px, h.py),
                velocity: Vector2::new(h.vx, h.vy),
                radius_m: h.radius_m + pad_m,
                track_id: None,
            })
            .collect()
    }

    /// The ORCA robot `agent`'s new velocity among `neighbours`, preferring the goal.
    pub fn orca_robot_velocity(&self, agent: &AgentParams, neighbours: &[Obstacle]) -> Vector2<f64> {
        let pos = Vector2::new(self.pose.x_m, self.pose.y_m);
        let goal = Vector2::new(self.goal.x_m, self.goal.y_m);
        let pref = preferred_velocity(pos, goal, agent.max_speed_mps);
        orca_robot_velocity(agent, pos, self.robot_vel, pref, neighbours, self.p.time_step_s)
    }

    /// Discs for the depth renderer, humans as 1.7 m cylinders.
    fn cylinders(&self, out: &mut Vec<Cylinder>) {
        out.clear();
        out.extend(self.people.iter().map(|h| Cylinder {
            x_m: h.pos.x,
            y_m: h.pos.y,
            radius_m: self.p.human_radius_m,
            height_m: 1.7,
        }));
    }

    /// The robot takes `new_vel` (world frame) and turns by `rotation_rad`; then the humans act.
    pub fn step(&mut self, new_vel: Vector2<f64>, rotation_rad: f64) -> Step {
        let p = self.p;
        let dt = p.time_step_s;
        let human_agent = p.orca_agent(p.human_radius_m, p.human_v_pref_mps);
        // The humans act: each its own ORCA among the other humans (the robot is invisible).
        let actions: Vec<Vector2<f64>> = self
            .people
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let me = OrcaAgent {
                    position: h.pos,
                    velocity: h.vel,
                    pref_velocity: preferred_velocity(h.pos, h.goal, p.human_v_pref_mps),
                    params: human_agent,
                };
                let others: Vec<AgentState> = self
                    .people
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(_, o)| AgentState {
                        position: o.pos,
                        velocity: o.vel,
                        radius_m: p.human_radius_m + p.orca_radius_pad_m,
                    })
                    .collect();
                compute_orca_velocity(&me, &others, &[], dt)
            })
            .collect();

        // Collision along the step's relative motion, as CrowdNav.
        let p_robot = Vector2::new(self.pose.x_m, self.pose.y_m);
        let mut collision = false;
        let mut dmin = f64::INFINITY;
        for h in &self.people {
            let rel = h.pos - p_robot;
            let end = rel + (h.vel - new_vel) * dt;
            let d = point_to_segment_dist(rel, end, Vector2::zeros()) - p.human_radius_m - p.robot_radius_m;
            if d < 0.0 {
                collision = true;
                break;
            }
            dmin = dmin.min(d);
        }
        self.dmin_m = self.dmin_m.min(dmin);
        let end_pos = p_robot + new_vel * dt;
        let reached = (end_pos - Vector2::new(self.goal.x_m, self.goal.y_m)).norm() < p.robot_radius_m;

        if self.record {
            self.trajectory.push(TrajectoryPoint {
                t_s: self.time_s(),
                x_m: self.pose.x_m,
                y_m: self.pose.y_m,
                yaw_rad: self.pose.yaw_rad,
                v_mps: new_vel.norm(),
                w_radps: rotation_rad / dt,
                people_xy_m: self.people.iter().map(|h| [h.pos.x, h.pos.y]).collect(),
            });
        }

        let rewards = p.reward();
        let (outcome, reward) = if self.time_s() >= p.time_limit_s - 1.0 {
            (Some(Outcome::Timeout), 0.0)
        } else if collision {
            (Some(Outcome::Collision), rewards.collision)
        } else if reached {
            (Some(Outcome::Success), rewards.success)
        } else if dmin < rewards.discomfort_dist_m {
            (
                None,
                (dmin - rewards.discomfort_dist_m) * rewards.discomfort_penalty_factor * dt,
            )
        } else {
            (None, 0.0)
        };

        // Update every agent (CrowdNav updates even on the final step).
        self.path_m += (end_pos - p_robot).norm();
        self.pose = Pose2::new(
            end_pos.x,
            end_pos.y,
            crate::nav::geom::wrap_angle(self.pose.yaw_rad + rotation_rad),
        );
        self.robot_vel = new_vel;
        for (h, a) in self.people.iter_mut().zip(actions) {
            h.pos += a * dt;
            h.vel = a;
        }
        self.step += 1;
        Step { reward, outcome }
    }
}

/// The robot policies the CrowdNav environment runs.
#[derive(Debug, Clone, Copy)]
pub enum CrowdPolicy<'a> {
    /// CrowdNav's ORCA robot (perfect perception) or ORCA on the tracked obstacles (depth).
    Orca,
    /// A CADRL or SARL value network.
    Value(&'a ValuePolicy),
}

/// How one CrowdNav case is run.
#[derive(Debug, Clone)]
pub struct CaseSetup<'a> {
    pub params: &'a CrowdNavParams,
    pub holonomic: bool,
    pub perception: Perception,
    /// The DPoom config: its camera for depth perception and its depth noise.
    pub cfg: &'a Config,
    pub noise_seed: u64,
    pub policy: CrowdPolicy<'a>,
}

/// Runs one CrowdNav case.
pub fn run_case(humans: &[HumanSpec], setup: &CaseSetup<'_>) -> anyhow::Result<EpisodeResult> {
    let p = setup.params;
    let wall = Instant::now();
    let dt = p.time_step_s;
    let robot_agent = p.orca_agent(p.robot_radius_m, p.robot_v_pref_mps);
    let unicycle_limits = RobotConfig {
        max_linear_mps: p.robot_v_pref_mps,
        max_angular_radps: p.unicycle_max_angular_radps,
        ..setup.cfg.robot.clone()
    };
    let mut env = CrowdEnv::new(p, humans, true);

    // Depth perception: the DPoom camera on the CrowdNav robot.
    let mut depth = match setup.perception {
        Perception::Perfect => None,
        Perception::Depth => {
            let cam = &setup.cfg.camera;
            let (intr, mount) = (cam.intrinsics(), cam.mount());
            let mut noise = setup.cfg.sim.depth_noise.clone();
            noise.min_range_m = cam.min_range_m;
            noise.max_range_m = cam.max_range_m;
            Some((
                DepthRenderer::new(intr, mount, noise),
                ObstaclePipeline::new(&intr, &mount, &setup.cfg.obstacles)?,
                DepthImage::new_invalid(intr.width, intr.height),
                ChaCha8Rng::seed_from_u64(setup.noise_seed ^ 0xCA3E),
            ))
        }
    };
    let world = World::empty("crowdnav");
    let mut cylinders: Vec<Cylinder> = Vec::new();
    let mut scratch = Vec::new();
    let mut compute = Vec::new();
    let outcome = loop {
        // The robot acts on the current observation.
        let t0 = Instant::now();
        let pose = env.pose();
        let mut render_s = std::time::Duration::ZERO;
        let obstacles: Vec<Obstacle> = match depth.as_mut() {
            None => env.human_obstacles(0.0),
            Some((renderer, pipeline, image, rng)) => {
                env.cylinders(&mut cylinders);
                // Rendering stands for the camera, not the robot's compute: not timed.
                let tr = Instant::now();
                renderer.render(&world, &cylinders, pose, rng, image);
                render_s = tr.elapsed();
                pipeline.process(image, env.time_s(), pose)?.to_vec()
            }
        };
        let v_holo = match setup.policy {
            CrowdPolicy::Orca => {
                // Perfect perception gives ORCA CrowdNav's padded discs; tracks come padded.
                let neighbours = if depth.is_none() {
                    env.human_obstacles(p.orca_radius_pad_m)
                } else {
                    obstacles
                };
                env.orca_robot_velocity(&robot_agent, &neighbours)
            }
            CrowdPolicy::Value(policy) => {
                let seen: Vec<HumanState> = obstacles.iter().map(obstacle_as_human).collect();
                let choice = policy.choose(&env.self_state(), &seen, &mut scratch)?;
                action_velocity(choice.action, pose.yaw_rad)
            }
        };
        // (new velocity in the world, rotation this step)
        let (new_vel, rotation) = if setup.holonomic {
            (clamp_speed(v_holo, p.robot_v_pref_mps), 0.0)
        } else {
            let cmd = holonomic_to_unicycle(v_holo, pose.yaw_rad, 1.0 / dt, &unicycle_limits);
            let r = cmd.angular_radps * dt;
            let (s, c) = (pose.yaw_rad + r).sin_cos();
            (Vector2::new(c, s) * cmd.linear_mps, r)
        };
        compute.push((t0.elapsed() - render_s).as_secs_f64());
        if let Some(o) = env.step(new_vel, rotation).outcome {
            break o;
        }
    };
    let mut sorted = compute.clone();
    sorted.sort_by(f64::total_cmp);
    let dmin = env.dmin_m.max(0.0);
    Ok(EpisodeResult {
        outcome,
        contact: None,
        sim_s: env.time_s(),
        wall_s: wall.elapsed().as_secs_f64(),
        path_length_m: env.path_m,
        min_people_distance_m: dmin,
        min_clearance_m: dmin,
        decisions: compute.len() as u64,
        frames: if setup.perception == Perception::Depth {
            env.step
        } else {
            0
        },
        decision_hz: 1.0 / dt,
        median_compute_s: sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        final_pose: env.pose(),
        trajectory: std::mem::take(&mut env.trajectory),
        battery_v: None,
    })
}

/// Runs a CrowdNav suite with the named policy.
pub fn run_suite(
    cfg: &Config,
    suite: &str,
    policy: CrowdPolicy<'_>,
    episodes: Option<usize>,
    holonomic: bool,
    perception: Perception,
    seed: u64,
) -> anyhow::Result<Vec<(Episode, EpisodeResult)>> {
    let Some(layout) = Layout::from_suite(suite) else {
        bail!("`{suite}` is not a CrowdNav suite ({})", CROWDNAV_SUITES.join(", "));
    };
    let params = CrowdNavParams::default();
    let eps = build_episodes(layout, episodes.unwrap_or(CROWDNAV_TEST_CASES), &params)?;
    let mut out = Vec::with_capacity(eps.len());
    for ep in eps {
        let humans: Vec<HumanSpec> = ep
            .scenario
            .people
            .iter()
            .map(|s| HumanSpec {
                start: s.start,
                goal: s.goals[0],
            })
            .collect();
        let setup = CaseSetup {
            params: &params,
            holonomic,
            perception,
            cfg,
            noise_seed: seed.wrapping_mul(31).wrapping_add(ep.seed),
            policy,
        };
        let r = run_case(&humans, &setup).with_context(|| format!("case {}", ep.name))?;
        out.push((ep, r));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Point2<f64>, b: (f64, f64)) -> bool {
        (a.x - b.0).abs() < 1e-9 && (a.y - b.1).abs() < 1e-9
    }

    /// Test cases 0 and 7 as numpy draws them under CrowdNav's rules (values from a Python
    /// re-statement of `generate_circle_crossing_human` / `generate_square_crossing_human`
    /// with numpy 2.x; (px, py, gx, gy) per human).
    #[test]
    fn cases_match_numpy_draws() {
        let p = CrowdNavParams::default();
        let circle0 = [
            (-2.662555908466, -2.837985290327),
            (-3.602510721859, 0.15897818499),
            (3.767053271373, 0.745156303018),
            (1.887199241037, -3.111198654676),
            (-3.434022685176, 2.751288189028),
        ];
        let c = generate_case(Layout::Circle, 0, &p).unwrap();
        for (h, w) in c.iter().zip(circle0) {
            assert!(close(h.start, w), "{h:?} vs {w:?}");
            assert!(close(h.goal, (-w.0, -w.1)));
        }
        let circle7_first = (-3.520366552239, -1.688053165437);
        assert!(close(
            generate_case(Layout::Circle, 7, &p).unwrap()[0].start,
            circle7_first
        ));
        let square0 = [
            (-0.575034715622, 4.50282864349, 2.41095700714, 3.72474535182),
            (0.203548123845, -1.028055386543, -1.165660986742, 3.417407242531),
            (3.712347667912, -1.078458721912, -0.911282599762, 2.435394145921),
            (4.426686021904, 4.526443992215, -4.655717173388, -0.845690469551),
            (4.910137422991, -1.603623163647, -3.533435969444, -1.381229323924),
        ];
        let s = generate_case(Layout::Square, 0, &p).unwrap();
        for (h, w) in s.iter().zip(square0) {
            assert!(
                close(h.start, (w.0, w.1)) && close(h.goal, (w.2, w.3)),
                "{h:?} vs {w:?}"
            );
        }
        let square7_last = (-0.41730265947, 4.727926708408, 4.926512329048, 2.169708076593);
        let s7 = generate_case(Layout::Square, 7, &p).unwrap();
        assert!(close(s7[4].start, (square7_last.0, square7_last.1)));
        assert!(close(s7[4].goal, (square7_last.2, square7_last.3)));
    }

    #[test]
    fn every_case_respects_the_rejection_rule() {
        let p = CrowdNavParams::default();
        let min = p.human_radius_m * 2.0 + p.discomfort_dist_m;
        for layout in [Layout::Circle, Layout::Square] {
            for i in 0..50 {
                let c = generate_case(layout, i, &p).unwrap();
                assert_eq!(c.len(), 5);
                for a in 0..5 {
                    for b in 0..a {
                        assert!((c[a].start - c[b].start).norm() >= min - 1e-12);
                        assert!((c[a].goal - c[b].goal).norm() >= min - 1e-12);
                    }
                    if layout == Layout::Circle {
                        let r = (c[a].start.coords).norm();
                        assert!((r - 4.0).abs() <= 0.5f64.hypot(0.5) + 1e-12, "{r}");
                    } else {
                        assert!(c[a].start.x * c[a].goal.x <= 0.0, "opposite halves");
                    }
                }
            }
        }
    }

    #[test]
    fn segment_distance() {
        let d = point_to_segment_dist(Vector2::new(-1.0, 1.0), Vector2::new(1.0, 1.0), Vector2::zeros());
        assert!((d - 1.0).abs() < 1e-12);
        let d = point_to_segment_dist(Vector2::new(2.0, 0.0), Vector2::new(3.0, 0.0), Vector2::zeros());
        assert!((d - 2.0).abs() < 1e-12);
        assert_eq!(
            point_to_segment_dist(Vector2::new(0.0, 3.0), Vector2::new(0.0, 3.0), Vector2::zeros()),
            3.0
        );
    }

    /// Without humans every robot reaches the goal 8 m away at 1 m/s in 8 s and a bit
    /// (holonomic: it slows within 1 m, CrowdNav's preferred-velocity rule).
    #[test]
    fn empty_case_succeeds_in_about_eight_seconds() {
        let cfg = Config::default();
        let p = CrowdNavParams {
            human_num: 0,
            ..CrowdNavParams::default()
        };
        for holonomic in [true, false] {
            let setup = CaseSetup {
                params: &p,
                holonomic,
                perception: Perception::Perfect,
                cfg: &cfg,
                noise_seed: 1,
                policy: CrowdPolicy::Orca,
            };
            let r = run_case(&[], &setup).unwrap();
            assert_eq!(r.outcome, Outcome::Success, "holonomic {holonomic}");
            assert!((7.5..=9.0).contains(&r.sim_s), "{}", r.sim_s);
        }
    }

    /// A human walking head-on at the robot, blind to it: ORCA with perfect perception gives
    /// way and arrives; a robot that ignored people would collide (the collision test works).
    #[test]
    fn head_on_human_is_avoided_with_perfect_perception() {
        let cfg = Config::default();
        let p = CrowdNavParams::default();
        let human = [HumanSpec {
            start: Point2::new(0.0, 3.0),
            goal: Point2::new(0.0, -5.0),
        }];
        let setup = CaseSetup {
            params: &p,
            holonomic: true,
            perception: Perception::Perfect,
            cfg: &cfg,
            noise_seed: 1,
            policy: CrowdPolicy::Orca,
        };
        let r = run_case(&human, &setup).unwrap();
        assert_eq!(r.outcome, Outcome::Success);
        assert!(r.min_people_distance_m >= 0.0);
        // The same human against a robot with zero horizon for people (ORCA ignores them).
        let blind = CrowdNavParams {
            orca: (0.0, 0, 5.0, 5.0),
            ..CrowdNavParams::default()
        };
        let setup = CaseSetup {
            params: &blind,
            ..setup
        };
        let r = run_case(&human, &setup).unwrap();
        assert_eq!(r.outcome, Outcome::Collision);
    }
}
