//! The privileged expert: a teacher for MORP-IL that sees the simulator's ground truth.
//!
//! It knows the true robot pose, every static obstacle and every person's position and velocity,
//! which the policy it teaches never sees (the policy only gets MORP's dead-ends). It plans a safe
//! motion the way a dynamic-window planner does, on truth:
//! - a cost-to-go field to the goal over the static world (8-connected Dijkstra on a 0.1 m grid,
//!   cells closer than the robot's half-diagonal plus a margin to an obstacle blocked), so it does not
//!   get stuck in the concave traps a straight-line heuristic falls into;
//! - candidate commands `(v, omega)` held for a short horizon, people moved at their true
//!   velocity, scored by the cost-to-go at the end, the clearance along the way (people weigh
//!   more) and a small preference for speed; a candidate that touches anything within the
//!   horizon's first part is refused; if all are, it turns in place towards the clearer side.
//!
//! It labels states for behaviour cloning and DAgger ([`super::dagger`]) and drives the
//! expert demonstrations. It is deterministic: the same truth gives the same label.
//!
//! With [`ExpertView::Observed`] it plans only on what the robot has had in view: static
//! obstacles and people some part of which was inside the camera's horizontal field of view and
//! range at some time in the last `view_memory_s` (what MORP's lanes and obstacle memory could
//! hold; occlusion is ignored), still at their true positions and velocities. Its cost-to-go field
//! is then built over the observed statics only (the paper suites have no map, so the student's
//! goal input is the goal itself, not a planner's waypoint) and rebuilt when that set grows or
//! shrinks. Its labels are then (nearly) a function of what the student could know.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::config::{check_count, check_positive, check_range, ConfigError, RobotConfig};
use crate::hw::sim::collide::{clearance_m, clearance_to_people_m, Footprint};
use crate::hw::sim::simulator::Simulator;
use crate::hw::sim::world::{Cylinder, World};
use crate::hw::{Clock, VelocityCommand};
use crate::nav::geom::{wrap_angle, Point2, Pose2};
use crate::nav::grid::MapLimits;
use crate::nav::obstacles::ViewCone;

/// What the expert plans on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ExpertView {
    /// Every obstacle and person of the simulator.
    #[default]
    Truth,
    /// Only those the robot's camera has had in view recently (see the module docs).
    Observed,
}

/// Tests of a command with an `--expert-view` flag: truth by default, `observed` taken, and
/// a bad name refused by the parser with the known names. `args` are the command's required
/// arguments; `view` reads the flag from the parsed command.
#[cfg(test)]
pub(crate) fn check_the_expert_view_flag<P: clap::Parser>(args: &[&str], view: impl Fn(&P) -> ExpertView) {
    let with = |extra: &[&str]| P::try_parse_from(args.iter().chain(extra));
    assert_eq!(view(&with(&[]).unwrap()), ExpertView::Truth);
    assert_eq!(
        view(&with(&["--expert-view", "observed"]).unwrap()),
        ExpertView::Observed
    );
    let Err(e) = with(&["--expert-view", "seen"]) else {
        panic!("--expert-view seen was accepted")
    };
    let e = e.to_string();
    assert!(
        e.contains("--expert-view") && e.contains("seen") && e.contains("observed"),
        "{e}"
    );
}

/// What the expert runs with: the configuration's tuning, the view and the camera's geometry.
#[derive(Debug, Clone)]
pub struct ExpertParams {
    pub view: ExpertView,
    /// Observed view: what the camera covers, in `base_link` (its mount, field of view and
    /// `view_range_m`).
    pub view_cone: ViewCone,
    pub tuning: ExpertConfig,
}

impl Default for ExpertParams {
    fn default() -> Self {
        ExpertConfig::default().params(ExpertView::Truth, &crate::config::CameraConfig::default())
    }
}

impl ExpertParams {
    /// The configuration's defaults with the given view and camera.
    pub fn with_view(view: ExpertView, camera: &crate::config::CameraConfig) -> Self {
        ExpertConfig::default().params(view, camera)
    }

    /// The cost field blocks cells nearer than the robot's half-diagonal plus this, meters
    /// (the view's inflation).
    pub fn field_inflation_extra_m(&self) -> f64 {
        match self.view {
            ExpertView::Truth => self.tuning.field_inflation_extra_m,
            ExpertView::Observed => self.tuning.observed_field_inflation_extra_m,
        }
    }
}

/// The expert's settings in the configuration (`[expert]`); the view comes from the command
/// line (`--expert-view`) and the field of view and mount from `[camera]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// Observed view: how far the camera counts as seeing, meters (the lanes' clip range).
    pub view_range_m: f64,
    /// Observed view: how long a person out of view is still known, seconds (MORP's memory).
    pub view_memory_s: f64,
    /// Observed view: how long a static obstacle out of view is still known, seconds. 120 s
    /// (a map of everything seen) did no better: 0.70 on paper-static seed 2 in one run
    /// against 0.77-0.87 (timeouts in worlds 1 and 4, people in 5).
    pub static_memory_s: f64,
    /// How long each candidate command is rolled out, seconds.
    pub horizon_s: f64,
    /// The rollout's time step, seconds.
    pub step_s: f64,
    /// A candidate touching anything before this time is refused, seconds.
    pub hard_horizon_s: f64,
    /// Clearance to people below which a penalty grows, meters.
    pub people_margin_m: f64,
    /// Clearance to static obstacles below which a penalty grows, meters. Wide on purpose:
    /// the student imitates with some error and loses sight of a box beside it, so a teacher
    /// that shaves corners teaches it to clip them.
    pub static_margin_m: f64,
    /// The cost-to-go field's cell, meters.
    pub grid_resolution_m: f64,
    /// Truth view: the cost field blocks cells nearer than the robot's half-diagonal plus
    /// this, meters.
    pub field_inflation_extra_m: f64,
    /// Observed view: the same, wider, which keeps the field out of gaps narrower than about
    /// 0.9 m. Its field changes as obstacles come into view and are forgotten, and with the
    /// truth's inflation it led the expert into gaps its clearance margin then made it stop in
    /// front of (paper-static seed 2, worlds 4, 5, 7, 8: timeouts, 0.60 success).
    pub observed_field_inflation_extra_m: f64,
    /// Candidate speeds from 0 to the robot's top speed.
    pub linear_steps: usize,
    /// Candidate turn rates across +-`max_angular_radps`.
    pub angular_steps: usize,
    /// The expert's top turn rate (below the robot's, for smooth labels), rad/s.
    pub max_angular_radps: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            view_range_m: 4.0,
            view_memory_s: 5.0,
            static_memory_s: 5.0,
            horizon_s: 2.4,
            step_s: 0.2,
            hard_horizon_s: 1.6,
            people_margin_m: 0.45,
            static_margin_m: 0.35,
            grid_resolution_m: 0.1,
            field_inflation_extra_m: 0.08,
            observed_field_inflation_extra_m: 0.25,
            linear_steps: 6,
            angular_steps: 15,
            max_angular_radps: 1.2,
        }
    }
}

impl ExpertConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("expert.view_range_m", self.view_range_m)?;
        check_range("expert.view_memory_s", self.view_memory_s, 0.0, 3600.0)?;
        check_range("expert.static_memory_s", self.static_memory_s, 0.0, 3600.0)?;
        check_range("expert.horizon_s", self.horizon_s, 0.05, 30.0)?;
        check_range("expert.step_s", self.step_s, 0.01, self.horizon_s)?;
        check_range("expert.hard_horizon_s", self.hard_horizon_s, 0.0, self.horizon_s)?;
        check_range("expert.people_margin_m", self.people_margin_m, 0.0, 5.0)?;
        check_range("expert.static_margin_m", self.static_margin_m, 0.0, 5.0)?;
        check_range("expert.grid_resolution_m", self.grid_resolution_m, 0.01, 1.0)?;
        check_range("expert.field_inflation_extra_m", self.field_inflation_extra_m, 0.0, 2.0)?;
        check_range(
            "expert.observed_field_inflation_extra_m",
            self.observed_field_inflation_extra_m,
            0.0,
            2.0,
        )?;
        check_count("expert.linear_steps", self.linear_steps, 2, 100)?;
        check_count("expert.angular_steps", self.angular_steps, 3, 200)?;
        check_positive("expert.max_angular_radps", self.max_angular_radps)?;
        Ok(())
    }

    /// The expert's parameters for `view` with `camera`'s field of view and mount.
    pub fn params(&self, view: ExpertView, camera: &crate::config::CameraConfig) -> ExpertParams {
        ExpertParams {
            view,
            view_cone: ViewCone::new(&camera.intrinsics(), &camera.mount(), self.view_range_m),
            tuning: self.clone(),
        }
    }
}

/// Cost-to-go to the goal over the static world, meters of path.
#[derive(Debug, Clone)]
struct CostField {
    limits: MapLimits,
    cost: Vec<f64>,
}

impl CostField {
    fn build(
        world: &World,
        start: Point2<f64>,
        goal: Point2<f64>,
        robot: &RobotConfig,
        res: f64,
        extra_m: f64,
    ) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (
            start.x.min(goal.x),
            start.y.min(goal.y),
            start.x.max(goal.x),
            start.y.max(goal.y),
        );
        if let Some([a, b, c, d]) = world.extent_m() {
            x0 = x0.min(a);
            y0 = y0.min(b);
            x1 = x1.max(c);
            y1 = y1.max(d);
        }
        let margin = 2.0;
        let (x0, y0) = (x0 - margin, y0 - margin);
        let w = (((x1 + margin - x0) / res).ceil() as usize).clamp(1, 2000);
        let h = (((y1 + margin - y0) / res).ceil() as usize).clamp(1, 2000);
        let limits = MapLimits::new(w, h, res, x0, y0);
        let point = Footprint {
            length_m: 0.0,
            width_m: 0.0,
            offset_x_m: 0.0,
        };
        // The half-diagonal (plus `extra_m`): the field only routes through gaps the robot can
        // also turn in.
        let inflate = robot.footprint_width_m.hypot(robot.footprint_length_m) / 2.0 + extra_m;
        let blocked: Vec<bool> = (0..w * h)
            .map(|i| {
                let c = limits.center_of(limits.cell_at_index(i));
                clearance_m(world, &[], Pose2::new(c.x, c.y, 0.0), &point) < inflate
            })
            .collect();
        let mut cost = vec![f64::INFINITY; w * h];
        let mut heap = std::collections::BinaryHeap::new();
        if let Some(gi) = limits.cell_of(goal).and_then(|c| limits.index(c)) {
            cost[gi] = 0.0;
            heap.push(std::cmp::Reverse((Ord64(0.0), gi)));
        }
        let diag = std::f64::consts::SQRT_2 * res;
        while let Some(std::cmp::Reverse((Ord64(d), i))) = heap.pop() {
            if d > cost[i] {
                continue;
            }
            let cell = limits.cell_at_index(i);
            for (dc, dr, step) in [
                (1, 0, res),
                (-1, 0, res),
                (0, 1, res),
                (0, -1, res),
                (1, 1, diag),
                (1, -1, diag),
                (-1, 1, diag),
                (-1, -1, diag),
            ] {
                let Some(n) = limits.offset(cell, dc, dr).and_then(|c| limits.index(c)) else {
                    continue;
                };
                // The goal cell may be near an obstacle; leaving it is always allowed.
                if blocked[n] {
                    continue;
                }
                let nd = d + step;
                if nd < cost[n] {
                    cost[n] = nd;
                    heap.push(std::cmp::Reverse((Ord64(nd), n)));
                }
            }
        }
        Self { limits, cost }
    }

    /// Cost at a point: the cell's value, or (blocked or outside) the straight-line distance plus
    /// a penalty, so it still orders candidates.
    fn at(&self, p: Point2<f64>, goal: Point2<f64>) -> f64 {
        let direct = (p - goal).norm();
        match self.limits.cell_of(p).and_then(|c| self.limits.index(c)) {
            Some(i) if self.cost[i].is_finite() => self.cost[i],
            _ => direct + 3.0,
        }
    }
}

/// A total order on path costs for the heap.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ord64(f64);
impl Eq for Ord64 {}
impl PartialOrd for Ord64 {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Ord64 {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0)
    }
}

/// The expert for one episode (one world and goal).
#[derive(Debug, Clone)]
pub struct PrivilegedExpert {
    params: ExpertParams,
    robot: RobotConfig,
    footprint: Footprint,
    /// The truth.
    full_world: World,
    /// What it plans on: the truth, or (observed view) only the statics seen recently.
    world: World,
    start: Point2<f64>,
    goal: Point2<f64>,
    field: CostField,
    pose: Pose2,
    people: Vec<Cylinder>,
    people_velocity: Vec<Vector2<f64>>,
    /// Observed view: when each box, then each cylinder, of the truth was last in view, seconds.
    static_seen_s: Vec<Option<f64>>,
    /// Observed view: when each person was last in view, seconds.
    people_seen_s: Vec<Option<f64>>,
    /// Observed view: which statics `world` and `field` hold now.
    known_statics: Vec<bool>,
}

impl PrivilegedExpert {
    pub fn new(world: &World, start: Pose2, goal: Point2<f64>, robot: &RobotConfig, params: ExpertParams) -> Self {
        let n_statics = world.boxes.len() + world.cylinders.len();
        let mut e = Self {
            footprint: Footprint::from_config(robot),
            robot: robot.clone(),
            full_world: world.clone(),
            world: world.clone(),
            start: start.position(),
            goal,
            // Replaced below: only static geometry matters to the cost field; people are
            // handled by the rollouts.
            field: CostField {
                limits: MapLimits::new(1, 1, 1.0, 0.0, 0.0),
                cost: vec![0.0],
            },
            pose: start,
            people: Vec::new(),
            people_velocity: Vec::new(),
            static_seen_s: vec![None; n_statics],
            people_seen_s: Vec::new(),
            known_statics: vec![true; n_statics],
            params,
        };
        if e.params.view == ExpertView::Observed {
            // Nothing seen yet; `observe_parts_at` looks from the start pose.
            e.known_statics.fill(false);
            e.world.boxes.clear();
            e.world.cylinders.clear();
        }
        e.field = CostField::build(
            &e.world,
            start.position(),
            goal,
            robot,
            e.params.tuning.grid_resolution_m,
            e.params.field_inflation_extra_m(),
        );
        e
    }

    /// Reads the truth it plans on.
    pub fn observe(&mut self, sim: &Simulator) {
        let people = sim.people().to_vec();
        let velocities = sim.people_velocities();
        self.observe_parts_at(sim.now_s(), sim.true_pose(), &people, &velocities);
    }

    /// Sets the truth directly (tests), at time 0.
    pub fn observe_parts(&mut self, pose: Pose2, people: &[Cylinder], velocities: &[Vector2<f64>]) {
        self.observe_parts_at(0.0, pose, people, velocities);
    }

    /// Sets the truth at time `now_s`; the observed view keeps what has been in view since
    /// `now_s - view_memory_s`.
    pub fn observe_parts_at(&mut self, now_s: f64, pose: Pose2, people: &[Cylinder], velocities: &[Vector2<f64>]) {
        self.pose = pose;
        self.people.clear();
        self.people_velocity.clear();
        if self.params.view == ExpertView::Truth {
            self.people.extend_from_slice(people);
            self.people_velocity.extend_from_slice(velocities);
            return;
        }
        let recent = |seen: Option<f64>, memory_s: f64| seen.is_some_and(|t| now_s - t <= memory_s + 1e-9);
        // Statics.
        let n_boxes = self.full_world.boxes.len();
        for i in 0..self.static_seen_s.len() {
            let visible = if i < n_boxes {
                self.box_in_view(&self.full_world.boxes[i])
            } else {
                self.cylinder_in_view(&self.full_world.cylinders[i - n_boxes])
            };
            if visible {
                self.static_seen_s[i] = Some(now_s);
            }
        }
        let known: Vec<bool> = self
            .static_seen_s
            .iter()
            .map(|&s| recent(s, self.params.tuning.static_memory_s))
            .collect();
        if known != self.known_statics {
            self.world.boxes = (0..n_boxes)
                .filter(|&i| known[i])
                .map(|i| self.full_world.boxes[i])
                .collect();
            self.world.cylinders = (0..self.full_world.cylinders.len())
                .filter(|&i| known[n_boxes + i])
                .map(|i| self.full_world.cylinders[i])
                .collect();
            self.field = CostField::build(
                &self.world,
                self.start,
                self.goal,
                &self.robot,
                self.params.tuning.grid_resolution_m,
                self.params.field_inflation_extra_m(),
            );
            self.known_statics = known;
        }
        // People (the list is the simulator's, in a fixed order).
        self.people_seen_s.resize(people.len(), None);
        for (i, p) in people.iter().enumerate() {
            if self.cylinder_in_view(p) {
                self.people_seen_s[i] = Some(now_s);
            }
            if recent(self.people_seen_s[i], self.params.tuning.view_memory_s) {
                self.people.push(*p);
                self.people_velocity
                    .push(velocities.get(i).copied().unwrap_or_else(Vector2::zeros));
            }
        }
    }

    /// Whether a world disc is at least partly inside the camera's view.
    fn disc_in_view(&self, centre: Point2<f64>, radius_m: f64) -> bool {
        let q = self.pose.inverse().transform_point(centre);
        self.params.view_cone.sees(q, radius_m)
    }

    /// Some of the box's outline (corners, edge midpoints) is in view.
    fn box_in_view(&self, b: &crate::hw::sim::world::BoxObstacle) -> bool {
        let corners = b.rect().corners();
        (0..4).any(|k| {
            let (a, c) = (corners[k], corners[(k + 1) % 4]);
            self.disc_in_view(a, 0.0) || self.disc_in_view(Point2::from((a.coords + c.coords) / 2.0), 0.0)
        })
    }

    fn cylinder_in_view(&self, cy: &Cylinder) -> bool {
        self.disc_in_view(Point2::new(cy.x_m, cy.y_m), cy.radius_m)
    }

    /// How many statics it plans on (diagnostics, tests).
    pub fn known_statics(&self) -> usize {
        self.world.boxes.len() + self.world.cylinders.len()
    }

    /// How many people it plans on (diagnostics, tests).
    pub fn known_people(&self) -> usize {
        self.people.len()
    }

    /// The expert's command for the observed state.
    pub fn label(&self) -> VelocityCommand {
        let p = &self.params.tuning;
        let max_v = self.robot.max_linear_mps;
        let max_w = p.max_angular_radps.min(self.robot.max_angular_radps);
        let steps = (p.horizon_s / p.step_s).round().max(1.0) as usize;
        let mut best: Option<(f64, VelocityCommand)> = None;
        let mut moved: Vec<Cylinder> = self.people.clone();
        for iv in 0..p.linear_steps {
            let v = max_v * iv as f64 / (p.linear_steps - 1).max(1) as f64;
            for iw in 0..p.angular_steps {
                let w = -max_w + 2.0 * max_w * iw as f64 / (p.angular_steps - 1).max(1) as f64;
                let mut pose = self.pose;
                let mut penalty = 0.0;
                let mut refused = false;
                for k in 1..=steps {
                    let t = k as f64 * p.step_s;
                    pose = integrate(pose, v, w, p.step_s);
                    for (m, (orig, vel)) in moved.iter_mut().zip(self.people.iter().zip(&self.people_velocity)) {
                        m.x_m = orig.x_m + vel.x * t;
                        m.y_m = orig.y_m + vel.y * t;
                    }
                    let c_people = clearance_to_people_m(&moved, pose, &self.footprint);
                    let c_static = clearance_m(&self.world, &[], pose, &self.footprint);
                    if (c_people <= 0.02 || c_static <= 0.06) && t <= p.hard_horizon_s + 1e-9 {
                        refused = true;
                        break;
                    }
                    // Near-term clearance matters more than the far end of the horizon.
                    let weight = 1.0 / (1.0 + t);
                    penalty += weight * 4.0 * (p.people_margin_m - c_people).max(0.0);
                    penalty += weight * 2.0 * (p.static_margin_m - c_static).max(0.0);
                }
                if refused {
                    continue;
                }
                let ctg = self.field.at(pose.position(), self.goal);
                // Facing the goal's descent direction at the end breaks ties between arcs.
                let ahead = integrate(pose, 0.2, 0.0, 1.0).position();
                let facing = (self.field.at(ahead, self.goal) - ctg) * 0.5;
                // Standing still costs: without it, a stop can look best in front of an obstacle
                // the field routes around, and the expert would wait there forever.
                let idle = if v == 0.0 { 0.25 } else { 0.0 };
                let score = ctg + facing + penalty - 0.2 * v + idle;
                if best.is_none_or(|(s, _)| score < s) {
                    best = Some((score, VelocityCommand::new(v, w)));
                }
            }
        }
        match best {
            Some((_, cmd)) => cmd,
            None => {
                // Boxed in: turn in place towards the side with more room.
                let side = |w: f64| {
                    let pose = integrate(self.pose, 0.0, w, 0.5);
                    let ahead = integrate(pose, 0.3, 0.0, 1.0);
                    clearance_m(&self.world, &self.people, ahead, &self.footprint)
                };
                let w = if side(max_w) >= side(-max_w) { max_w } else { -max_w };
                VelocityCommand::new(0.0, w * 0.6)
            }
        }
    }

    /// Heading error to the goal (diagnostics).
    pub fn bearing_to_goal_rad(&self) -> f64 {
        let d = self.goal - self.pose.position();
        wrap_angle(d.y.atan2(d.x) - self.pose.yaw_rad)
    }
}

fn integrate(p: Pose2, v: f64, w: f64, dt: f64) -> Pose2 {
    if w.abs() < 1e-9 {
        Pose2::new(
            p.x_m + v * dt * p.yaw_rad.cos(),
            p.y_m + v * dt * p.yaw_rad.sin(),
            p.yaw_rad,
        )
    } else {
        let yaw = p.yaw_rad + w * dt;
        let r = v / w;
        Pose2::new(
            p.x_m + r * (yaw.sin() - p.yaw_rad.sin()),
            p.y_m - r * (yaw.cos() - p.yaw_rad.cos()),
            wrap_angle(yaw),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::sim::world::BoxObstacle;

    fn world_with_box() -> World {
        let mut w = World::empty("t");
        w.boxes.push(BoxObstacle {
            center_x_m: 2.0,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            size_x_m: 0.3,
            size_y_m: 2.0,
            height_m: 0.5,
            base_z_m: 0.0,
        });
        w
    }

    #[test]
    fn drives_at_the_goal_in_the_open_and_around_a_box() {
        let robot = RobotConfig::default();
        let open = PrivilegedExpert::new(
            &World::empty("o"),
            Pose2::IDENTITY,
            Point2::new(5.0, 0.0),
            &robot,
            ExpertParams::default(),
        );
        let c = open.label();
        assert!(c.linear_mps > 0.2 && c.angular_radps.abs() < 0.2, "{c:?}");
        // A wall of a box straight ahead at 1.7 m: it turns to one side and keeps moving.
        drives_past_the_box(ExpertParams::default());
    }

    /// From 0.3 m, facing the box 1.7 m ahead of [`world_with_box`], the expert's labels take
    /// the robot past it (x > 3 m within 20 s) without touching it.
    fn drives_past_the_box(params: ExpertParams) {
        let robot = RobotConfig::default();
        let start = Pose2::new(0.3, 0.0, 0.0);
        let mut e = PrivilegedExpert::new(&world_with_box(), start, Point2::new(5.0, 0.0), &robot, params);
        let mut pose = start;
        for k in 0..200 {
            e.observe_parts_at(k as f64 * 0.1, pose, &[], &[]);
            let c = e.label();
            pose = integrate(pose, c.linear_mps, c.angular_radps, 0.1);
            assert!(
                clearance_m(&world_with_box(), &[], pose, &Footprint::from_config(&robot)) > 0.0,
                "hit the box at {pose:?}"
            );
        }
        assert!(pose.x_m > 3.0, "did not get past the box: {pose:?}");
    }

    #[test]
    fn yields_to_a_person_walking_into_its_path() {
        let robot = RobotConfig::default();
        let mut e = PrivilegedExpert::new(
            &World::empty("o"),
            Pose2::IDENTITY,
            Point2::new(5.0, 0.0),
            &robot,
            ExpertParams::default(),
        );
        let person = Cylinder {
            x_m: 0.9,
            y_m: 0.0,
            radius_m: 0.2,
            height_m: 1.7,
        };
        e.observe_parts(Pose2::IDENTITY, &[person], &[Vector2::new(-0.5, 0.0)]);
        let c = e.label();
        // Straight ahead at full speed would meet the person within a second.
        assert!(!(c.linear_mps > 0.2 && c.angular_radps.abs() < 0.1), "{c:?}");
    }

    fn observed() -> ExpertParams {
        ExpertParams::with_view(ExpertView::Observed, &crate::config::CameraConfig::default())
    }

    #[test]
    fn expert_views_parse_by_name() {
        use clap::ValueEnum;
        assert_eq!(ExpertView::from_str("truth", false).unwrap(), ExpertView::Truth);
        assert_eq!(ExpertView::from_str("observed", false).unwrap(), ExpertView::Observed);
        assert!(ExpertView::from_str("seen", false).is_err());
        assert_eq!(ExpertParams::default().view, ExpertView::Truth);
    }

    #[test]
    fn the_observed_expert_knows_only_what_was_in_view_recently() {
        let robot = RobotConfig::default();
        // The box 2 m ahead (x = 2), the robot facing away from it.
        let mut e = PrivilegedExpert::new(
            &world_with_box(),
            Pose2::new(0.0, 0.0, std::f64::consts::PI),
            Point2::new(-5.0, 0.0),
            &robot,
            observed(),
        );
        e.observe_parts_at(0.0, Pose2::new(0.0, 0.0, std::f64::consts::PI), &[], &[]);
        assert_eq!(e.known_statics(), 0);
        // Facing it: known, and still known 4 s after turning away, forgotten after 6 s.
        e.observe_parts_at(1.0, Pose2::IDENTITY, &[], &[]);
        assert_eq!(e.known_statics(), 1);
        e.observe_parts_at(5.0, Pose2::new(0.0, 0.0, std::f64::consts::PI), &[], &[]);
        assert_eq!(e.known_statics(), 1);
        e.observe_parts_at(7.0, Pose2::new(0.0, 0.0, std::f64::consts::PI), &[], &[]);
        assert_eq!(e.known_statics(), 0);
        // Beyond the range (4 m), or beside the field of view: not seen.
        e.observe_parts_at(8.0, Pose2::new(-2.5, 0.0, 0.0), &[], &[]);
        assert_eq!(e.known_statics(), 0);
        e.observe_parts_at(9.0, Pose2::new(2.0, -2.0, 0.0), &[], &[]);
        assert_eq!(e.known_statics(), 0);
        // The truth view knows it from the start.
        let t = PrivilegedExpert::new(
            &world_with_box(),
            Pose2::IDENTITY,
            Point2::new(5.0, 0.0),
            &robot,
            ExpertParams::default(),
        );
        assert_eq!(t.known_statics(), 1);
    }

    #[test]
    fn the_observed_expert_ignores_a_person_it_never_saw() {
        let robot = RobotConfig::default();
        // A person 0.9 m straight ahead, walking at the robot: seen, it changes the label.
        let ahead = Cylinder {
            x_m: 0.9,
            y_m: 0.0,
            radius_m: 0.2,
            height_m: 1.7,
        };
        let v = [Vector2::new(-0.5, 0.0)];
        let mut e = PrivilegedExpert::new(
            &World::empty("o"),
            Pose2::IDENTITY,
            Point2::new(5.0, 0.0),
            &robot,
            observed(),
        );
        e.observe_parts_at(0.0, Pose2::IDENTITY, &[ahead], &v);
        assert_eq!(e.known_people(), 1);
        let c = e.label();
        assert!(!(c.linear_mps > 0.2 && c.angular_radps.abs() < 0.1), "{c:?}");
        // The same person 1 m behind, never in view: the label is the open-floor one.
        let behind = Cylinder { x_m: -1.0, ..ahead };
        let mut e = PrivilegedExpert::new(
            &World::empty("o"),
            Pose2::IDENTITY,
            Point2::new(5.0, 0.0),
            &robot,
            observed(),
        );
        e.observe_parts_at(0.0, Pose2::IDENTITY, &[behind], &[Vector2::new(0.5, 0.0)]);
        assert_eq!(e.known_people(), 0);
        let c = e.label();
        assert!(c.linear_mps > 0.2 && c.angular_radps.abs() < 0.2, "{c:?}");
    }

    #[test]
    fn the_observed_expert_gets_around_a_box_it_discovers() {
        drives_past_the_box(observed());
    }

    #[test]
    fn integrate_matches_a_circle() {
        let p = integrate(Pose2::IDENTITY, 1.0, 1.0, std::f64::consts::PI);
        assert!((p.x_m).abs() < 1e-9 && (p.y_m - 2.0).abs() < 1e-9);
    }
}
