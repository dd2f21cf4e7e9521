//! Turning a `sim.world` name into a scenario: a world, a start pose and people.

use std::path::Path;

use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::RobotConfig;
use crate::hw::sim::crowd::PersonSpec;
use crate::hw::sim::simulator::Scenario;
use crate::hw::sim::world::World;
use crate::nav::geom::{Point2, Pose2};
use crate::nav::grid::{CellState, OccupancyGrid};

/// How many people walk in generated scenarios unless the config says otherwise.
pub const DEFAULT_PEOPLE: usize = 3;

/// Loads or generates the world `spec` (see [`crate::hw::sim::simulator::SimConfig::world`]).
pub fn load_scenario(spec: &str, seed: u64) -> anyhow::Result<Scenario> {
    load_scenario_with_people(spec, seed, DEFAULT_PEOPLE)
}

pub fn load_scenario_with_people(spec: &str, seed: u64, people: usize) -> anyhow::Result<Scenario> {
    let world = load_world(spec, seed)?;
    scenario_in(world, seed, people)
}

/// Loads or generates a world.
pub fn load_world(spec: &str, seed: u64) -> anyhow::Result<World> {
    let lower = spec.to_ascii_lowercase();
    let world = match lower.as_str() {
        "building" => {
            crate::hw::sim::procgen::generate_building(seed, &crate::hw::sim::procgen::BuildingParams::default())
        }
        "room" => crate::hw::sim::procgen::furnished_room(seed),
        "empty" => {
            let mut w = World::empty("empty");
            w.floor_bounds_m = Some([-10.0, -10.0, 10.0, 10.0]);
            w
        }
        _ if lower.ends_with(".yaml") || lower.ends_with(".yml") => {
            let grid = crate::app::maps::load_map(Path::new(spec))
                .with_context(|| format!("loading map {spec}"))?
                .grid;
            let mut w = World::with_walls(grid, 2.0);
            w.name = spec.to_string();
            w
        }
        _ if lower.ends_with(".world") || lower.ends_with(".sdf") => {
            let text = std::fs::read_to_string(spec).with_context(|| format!("reading {spec}"))?;
            crate::hw::sim::sdf::parse_gazebo_world(&text, spec)?
        }
        _ => bail!("unknown world `{spec}`: use building, room, empty, a map_server .yaml or a Gazebo .world file"),
    };
    Ok(world)
}

/// Resolution of [`true_map`], meters.
pub const TRUE_MAP_RESOLUTION_M: f64 = 0.05;

/// What this robot would hit in `world` (walls, furniture, hazards above its step limit), as a
/// grid: the map the console shows and the planner plans on until SLAM and localization provide
/// one.
pub fn true_map(world: &World, robot: &RobotConfig) -> OccupancyGrid {
    world.rasterize(TRUE_MAP_RESOLUTION_M, robot.height_m, robot.max_step_m)
}

/// Places the robot and `people` walkers at free spots of `world`, seeded.
pub fn scenario_in(world: World, seed: u64, people: usize) -> anyhow::Result<Scenario> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5CE7);
    let grid = world.rasterize(0.1, 0.4, 0.02);
    let spots = free_spots(&grid, 0.5);
    if spots.is_empty() {
        bail!(
            "world `{}` has no free floor with 0.5 m clearance to start in",
            world.name
        );
    }
    let pick = |rng: &mut ChaCha8Rng| spots[rng.random_range(0..spots.len())];
    let start_p = pick(&mut rng);
    let start = Pose2::new(
        start_p.x,
        start_p.y,
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    );
    let mut specs = Vec::new();
    for _ in 0..people {
        let mut s = pick(&mut rng);
        for _ in 0..20 {
            if (s - start_p).norm() > 2.0 {
                break;
            }
            s = pick(&mut rng);
        }
        let goals = (0..4).map(|_| pick(&mut rng)).collect();
        specs.push(PersonSpec { start: s, goals });
    }
    // A goal far from the start, for demos.
    let mut goal_p = pick(&mut rng);
    for _ in 0..50 {
        let g = pick(&mut rng);
        if (g - start_p).norm() > (goal_p - start_p).norm() {
            goal_p = g;
        }
    }
    Ok(Scenario {
        world,
        start,
        people: specs,
        goal: Some(Pose2::new(goal_p.x, goal_p.y, 0.0)),
    })
}

/// Centres of free cells whose whole neighbourhood of `clearance_m` is free.
pub fn free_spots(grid: &OccupancyGrid, clearance_m: f64) -> Vec<Point2<f64>> {
    let lim = *grid.limits();
    let r = (clearance_m / lim.resolution_m).ceil() as isize;
    let mut out = Vec::new();
    // Every other cell is plenty of candidates and halves the work on big maps.
    for row in (0..lim.height).step_by(2) {
        for col in (0..lim.width).step_by(2) {
            let c = crate::nav::grid::Cell::new(col, row);
            let ok = (-r..=r).all(|dr| {
                (-r..=r).all(|dc| {
                    lim.offset(c, dc, dr)
                        .is_some_and(|n| grid.get(n) == Some(CellState::Free))
                })
            });
            if ok {
                out.push(lim.center_of(c));
            }
        }
    }
    out
}
