//! Issue 4's end-to-end check: in the simulator, the real control stack drives the robot across
//! a mapped world to a goal around corners without touching anything.
//!
//! The world is `tests/fixtures/maps/corners.yaml` (three 2.2 m bays joined by 1.5 m gaps at
//! alternate ends), loaded the way `dpoom run --world <map.yaml>` loads it: walls extruded from
//! the map, and the same map is the robot's planning map. The stack is [`Autonomy`] with that
//! map: it plans with the global planner (equation 1), the path follower drives and MORP-RB
//! takes over near obstacles; the lockstep runner of `dpoom run --headless` runs it against the
//! simulator with instantaneous decisions. The camera runs at a quarter of the D435i's
//! resolution to keep the test fast; MORP works in meters, so it sees the same walls.

use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use dpoom::app::autonomy::Autonomy;
use dpoom::app::episode::{run_episode, EpisodeParams, Outcome};
use dpoom::app::maps::load_map;
use dpoom::app::telemetry::Command;
use dpoom::app::worlds::load_world;
use dpoom::config::Config;
use dpoom::hw::sim::simulator::{Scenario, Simulator};
use dpoom::nav::astar::Workspace;
use dpoom::nav::geom::Pose2;
use dpoom::nav::planner::PlanningMap;

const MAP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/maps/corners.yaml");

/// Segments of a polyline whose heading turns by more than `min_rad` from the previous one.
fn turns(points: &[dpoom::nav::geom::Point2<f64>], min_rad: f64) -> usize {
    let headings: Vec<f64> = points
        .windows(2)
        .map(|w| (w[1].y - w[0].y).atan2(w[1].x - w[0].x))
        .collect();
    headings
        .windows(2)
        .filter(|h| dpoom::nav::geom::wrap_angle(h[1] - h[0]).abs() > min_rad)
        .count()
}

#[test]
fn drives_around_corners_to_the_goal_without_collision() {
    let mut cfg = Config::default();
    cfg.camera.width_px = 212;
    cfg.camera.height_px = 120;
    cfg.validate().unwrap();
    let world = load_world(MAP, 1).unwrap();
    let grid = load_map(Path::new(MAP)).unwrap().grid;
    // Bottom of the left bay facing up; goal at the top of the right bay.
    let start = Pose2::new(1.2, 0.8, FRAC_PI_2);
    let goal = Pose2::new(5.9, 4.2, 0.0);
    let map = PlanningMap::new(grid, &cfg.planner);

    // The route has to turn corners: the straight line crosses walls, the plan turns at least
    // four times and is far longer.
    assert!(!map.segment_is_safe(start.position(), goal.position()));
    let plan = map
        .plan(start.position(), goal.position(), &mut Workspace::new(), None)
        .unwrap();
    let straight_m = start.distance_to(&goal);
    assert!(plan.length_m > 2.0 * straight_m, "plan {} m", plan.length_m);
    assert!(turns(&plan.waypoints, 0.5) >= 4, "{:?}", plan.waypoints);

    let scenario = Scenario {
        world,
        start,
        people: Vec::new(),
        goal: Some(goal),
    };
    let mut sim = Simulator::new(&cfg, scenario).unwrap();
    let mut stack = Autonomy::new(&cfg).unwrap();
    stack.set_planning_map(Some(map));
    assert_eq!(stack.handle(&Command::SetGoal(goal), 0.0), None);
    let params = EpisodeParams {
        max_time_s: 150.0,
        goal_tolerance_m: cfg.autonomy.goal_tolerance_m,
        platform_factor: 0.0,
        stop_on_collision: true,
        full_frames: false,
        fixed_latency_s: None,
    };
    let r = run_episode(&mut sim, &mut stack, Some(goal), &params);
    eprintln!(
        "{:?} after {:.1} s simulated ({:.1} s wall), {:.2} m driven (plan {:.2} m), min clearance {:.3} m",
        r.outcome, r.sim_s, r.wall_s, r.path_length_m, plan.length_m, r.min_clearance_m
    );
    assert_eq!(
        r.outcome,
        Outcome::Success,
        "contact {:?}, final pose {:?}, plan failure {:?}",
        r.contact,
        r.final_pose,
        stack.plan_failure()
    );
    assert!(sim.first_contact().is_none() && r.contact.is_none());
    assert!(r.min_clearance_m > 0.05, "min clearance {} m", r.min_clearance_m);
    // It really went round: through the gap above the first wall, then below the second.
    let crossed = |x0: f64, x1: f64, inside: &dyn Fn(f64) -> bool| {
        r.trajectory.iter().any(|p| p.x_m > x0 && p.x_m < x1 && inside(p.y_m))
    };
    assert!(crossed(2.3, 2.45, &|y| y > 3.4), "never passed the first gap");
    assert!(crossed(4.6, 4.75, &|y| y < 1.6), "never passed the second gap");
    assert!(r.path_length_m > 2.0 * straight_m);
}
