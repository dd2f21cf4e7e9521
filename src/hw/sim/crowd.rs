//! Simulated pedestrians: cylinders walking between goals with ORCA among themselves.
//!
//! Each person is an agent of one [`OrcaSimulator`] (the RVO2 port in `nav::orca`) together with
//! the world's static obstacles as polygons. By default people do not perceive the robot (as in
//! the paper's experiment); with `see_robot` the robot is an extra agent whose position and
//! velocity are forced from the true robot state every step, so people avoid it but it is never
//! moved by ORCA.

use serde::{Deserialize, Serialize};

use crate::config::{check_positive, check_range, ConfigError};
use crate::nav::geom::{Point2, Pose2, Vector2};
use crate::nav::orca::{AgentId, AgentParams, OrcaError, OrcaSimulator};

use super::world::{Cylinder, World};

/// How people look and walk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PeopleConfig {
    /// Body radius, meters (the paper's pedestrians are robots of DPoom's size).
    pub radius_m: f64,
    pub height_m: f64,
    /// Preferred walking speed, m/s.
    pub pref_speed_mps: f64,
    /// Whether people see (and avoid) the robot. The paper's pedestrians do not.
    pub see_robot: bool,
    /// A person picks its next goal within this distance of the current one, meters.
    pub goal_tolerance_m: f64,
    /// ORCA time horizon for other agents, seconds.
    pub time_horizon_s: f64,
    /// ORCA time horizon for obstacles, seconds.
    pub time_horizon_obst_s: f64,
    /// ORCA neighbour distance, meters.
    pub neighbor_dist_m: f64,
}

impl Default for PeopleConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.2,
            height_m: 1.7,
            pref_speed_mps: 0.35,
            see_robot: false,
            goal_tolerance_m: 0.3,
            time_horizon_s: 5.0,
            time_horizon_obst_s: 2.0,
            neighbor_dist_m: 15.0,
        }
    }
}

impl PeopleConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("sim.people.radius_m", self.radius_m, 0.05, 2.0)?;
        check_range("sim.people.height_m", self.height_m, 0.05, 3.0)?;
        check_range("sim.people.pref_speed_mps", self.pref_speed_mps, 0.0, 3.0)?;
        check_range("sim.people.goal_tolerance_m", self.goal_tolerance_m, 0.01, 5.0)?;
        check_positive("sim.people.time_horizon_s", self.time_horizon_s)?;
        check_positive("sim.people.time_horizon_obst_s", self.time_horizon_obst_s)?;
        check_positive("sim.people.neighbor_dist_m", self.neighbor_dist_m)?;
        Ok(())
    }
}

/// One person: where it starts and the goals it walks to in turn (cycling).
#[derive(Debug, Clone, PartialEq)]
pub struct PersonSpec {
    pub start: Point2<f64>,
    pub goals: Vec<Point2<f64>>,
}

#[derive(Debug, Clone)]
struct Person {
    id: AgentId,
    goals: Vec<Point2<f64>>,
    next_goal: usize,
}

/// The crowd and its ORCA simulation.
#[derive(Debug, Clone)]
pub struct Crowd {
    orca: OrcaSimulator,
    people: Vec<Person>,
    robot_agent: Option<AgentId>,
    cfg: PeopleConfig,
}

impl Crowd {
    /// A crowd stepping with `time_step_s` among the static obstacles of `world`.
    pub fn new(
        world: &World,
        specs: &[PersonSpec],
        cfg: &PeopleConfig,
        robot_radius_m: f64,
        time_step_s: f64,
    ) -> Result<Self, OrcaError> {
        let params = AgentParams::new(
            cfg.neighbor_dist_m,
            10,
            cfg.time_horizon_s,
            cfg.time_horizon_obst_s,
            cfg.radius_m,
            cfg.pref_speed_mps * 1.2,
        );
        let mut orca = OrcaSimulator::new(time_step_s, params)?;
        // Obstacles only matter to people. Without any, skip RVO2's obstacle tree: its build is
        // quadratic in the edge count and took 10 s on a real office map.
        if !specs.is_empty() {
            for poly in world_obstacle_polygons(world) {
                orca.add_obstacle(&poly)?;
            }
        }
        orca.process_obstacles();
        let mut people = Vec::with_capacity(specs.len());
        for s in specs {
            let id = orca.add_agent(Vector2::new(s.start.x, s.start.y), params)?;
            people.push(Person {
                id,
                goals: s.goals.clone(),
                next_goal: 0,
            });
        }
        let robot_agent = if cfg.see_robot {
            let robot_params = AgentParams {
                radius_m: robot_radius_m,
                ..params
            };
            Some(orca.add_agent(Vector2::new(1.0e6, 1.0e6), robot_params)?)
        } else {
            None
        };
        Ok(Self {
            orca,
            people,
            robot_agent,
            cfg: cfg.clone(),
        })
    }

    /// Advances one ORCA step. `robot` is the true robot pose and velocity in the world frame.
    pub fn step(&mut self, robot_pose: Pose2, robot_velocity_world: Vector2<f64>) -> Result<(), OrcaError> {
        if let Some(id) = self.robot_agent {
            self.orca
                .set_agent_position(id, Vector2::new(robot_pose.x_m, robot_pose.y_m))?;
            self.orca.set_agent_velocity(id, robot_velocity_world)?;
            self.orca.set_agent_pref_velocity(id, robot_velocity_world)?;
        }
        for p in &mut self.people {
            let pos = self.orca.agent_position(p.id)?;
            let pref = match p.goals.get(p.next_goal) {
                Some(goal) => {
                    let mut to_goal = Vector2::new(goal.x, goal.y) - pos;
                    if to_goal.norm() < self.cfg.goal_tolerance_m && !p.goals.is_empty() {
                        p.next_goal = (p.next_goal + 1) % p.goals.len();
                        let g = p.goals[p.next_goal];
                        to_goal = Vector2::new(g.x, g.y) - pos;
                    }
                    let d = to_goal.norm();
                    if d > 1e-9 {
                        to_goal * (self.cfg.pref_speed_mps.min(d / self.orca.time_step_s()) / d)
                    } else {
                        Vector2::zeros()
                    }
                }
                None => Vector2::zeros(),
            };
            self.orca.set_agent_pref_velocity(p.id, pref)?;
        }
        let robot_state = self
            .robot_agent
            .map(|id| (id, Vector2::new(robot_pose.x_m, robot_pose.y_m), robot_velocity_world));
        self.orca.step();
        // ORCA moved the robot agent too: put it back where the real robot is.
        if let Some((id, pos, vel)) = robot_state {
            self.orca.set_agent_position(id, pos + vel * self.orca.time_step_s())?;
            self.orca.set_agent_velocity(id, vel)?;
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.people.len()
    }

    pub fn is_empty(&self) -> bool {
        self.people.is_empty()
    }

    /// The people as cylinders for rendering and collision.
    pub fn cylinders(&self, out: &mut Vec<Cylinder>) {
        out.clear();
        for p in &self.people {
            if let Ok(pos) = self.orca.agent_position(p.id) {
                out.push(Cylinder {
                    x_m: pos.x,
                    y_m: pos.y,
                    radius_m: self.cfg.radius_m,
                    height_m: self.cfg.height_m,
                });
            }
        }
    }

    /// Each person's velocity in the world frame.
    pub fn velocities(&self) -> Vec<Vector2<f64>> {
        self.people
            .iter()
            .filter_map(|p| self.orca.agent_velocity(p.id).ok())
            .collect()
    }
}

/// The world's static obstacles as counter-clockwise polygons for ORCA: boxes as rectangles,
/// cylinders as octagons circumscribing them, wall-grid rectangles.
pub fn world_obstacle_polygons(world: &World) -> Vec<Vec<Vector2<f64>>> {
    let mut polys = Vec::new();
    for b in &world.boxes {
        let (s, c) = b.yaw_rad.sin_cos();
        let (hx, hy) = (b.size_x_m / 2.0, b.size_y_m / 2.0);
        let corner = |lx: f64, ly: f64| Vector2::new(b.center_x_m + c * lx - s * ly, b.center_y_m + s * lx + c * ly);
        polys.push(vec![corner(-hx, -hy), corner(hx, -hy), corner(hx, hy), corner(-hx, hy)]);
    }
    for cyl in &world.cylinders {
        let r = cyl.radius_m / (std::f64::consts::PI / 8.0).cos();
        polys.push(
            (0..8)
                .map(|k| {
                    let a = (k as f64 + 0.5) * std::f64::consts::TAU / 8.0;
                    Vector2::new(cyl.x_m + r * a.cos(), cyl.y_m + r * a.sin())
                })
                .collect(),
        );
    }
    for w in world.wall_rects() {
        polys.push(vec![
            Vector2::new(w.x_min_m, w.y_min_m),
            Vector2::new(w.x_max_m, w.y_min_m),
            Vector2::new(w.x_max_m, w.y_max_m),
            Vector2::new(w.x_min_m, w.y_max_m),
        ]);
    }
    polys
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn people_reach_their_goals_and_cycle() {
        let world = World::empty("open");
        let specs = vec![PersonSpec {
            start: Point2::new(0.0, 0.0),
            goals: vec![Point2::new(3.0, 0.0), Point2::new(0.0, 0.0)],
        }];
        let cfg = PeopleConfig::default();
        let mut crowd = Crowd::new(&world, &specs, &cfg, 0.2, 0.05).unwrap();
        let mut cyl = Vec::new();
        let mut max_x: f64 = 0.0;
        let mut min_x_after: f64 = f64::INFINITY;
        for _ in 0..800 {
            crowd.step(Pose2::new(100.0, 100.0, 0.0), Vector2::zeros()).unwrap();
            crowd.cylinders(&mut cyl);
            max_x = max_x.max(cyl[0].x_m);
            if max_x > 2.6 {
                min_x_after = min_x_after.min(cyl[0].x_m);
            }
        }
        assert!(max_x > 2.6, "reached {max_x}");
        assert!(min_x_after < 0.4, "came back to {min_x_after}");
    }

    #[test]
    fn people_that_see_the_robot_keep_away_from_it() {
        let world = World::empty("open");
        let specs = vec![PersonSpec {
            start: Point2::new(-3.0, 0.0),
            goals: vec![Point2::new(3.0, 0.0)],
        }];
        let min_gap = |see: bool| {
            let cfg = PeopleConfig {
                see_robot: see,
                ..PeopleConfig::default()
            };
            let mut crowd = Crowd::new(&world, &specs, &cfg, 0.25, 0.05).unwrap();
            let mut cyl = Vec::new();
            let mut gap = f64::INFINITY;
            for _ in 0..600 {
                crowd.step(Pose2::new(0.0, 0.0, 0.0), Vector2::zeros()).unwrap();
                crowd.cylinders(&mut cyl);
                gap = gap.min(cyl[0].x_m.hypot(cyl[0].y_m));
            }
            gap
        };
        assert!(min_gap(false) < 0.1, "blind people walk through the robot's place");
        assert!(min_gap(true) > 0.4, "seeing people go around");
    }

    #[test]
    fn obstacles_are_loaded_only_for_people_to_avoid() {
        let mut world = World::empty("box");
        world.boxes.push(crate::hw::sim::world::BoxObstacle {
            center_x_m: 2.0,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            size_x_m: 1.0,
            size_y_m: 1.0,
            height_m: 1.0,
            base_z_m: 0.0,
        });
        let cfg = PeopleConfig::default();
        let empty = Crowd::new(&world, &[], &cfg, 0.2, 0.05).unwrap();
        assert_eq!(empty.orca.num_obstacle_vertices(), 0);
        let one = [PersonSpec {
            start: Point2::new(0.0, 0.0),
            goals: vec![Point2::new(4.0, 0.0)],
        }];
        let crowd = Crowd::new(&world, &one, &cfg, 0.2, 0.05).unwrap();
        assert!(crowd.orca.num_obstacle_vertices() >= 4);
    }
}
