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
    // Only spots the robot can drive between: a room whose one doorway carries a sill it cannot
    // climb, or a corner walled off by furniture, would otherwise give a goal the planner
    // rightly reports unreachable. Everything is placed in the connected region holding the
    // most spots.
    let spots = largest_connected(&grid, free_spots(&grid, 0.5), SCENARIO_PASSAGE_CLEARANCE_M);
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

/// Clearance a passage needs for scenario placement to count it as drivable, meters: DPoom's
/// circumscribed radius (0.235 m, the planner's inflation) plus most of a cell of this coarse
/// grid, so a passage counted here is also open on the planner's finer map.
const SCENARIO_PASSAGE_CLEARANCE_M: f64 = 0.3;

/// The `spots` lying in the one region of `grid` (8-connected cells with at least
/// `clearance_m` to anything not free) that holds the most of them; the earliest such region on
/// a tie, so the choice is deterministic.
pub fn largest_connected(grid: &OccupancyGrid, spots: Vec<Point2<f64>>, clearance_m: f64) -> Vec<Point2<f64>> {
    let lim = *grid.limits();
    let (w, h) = (lim.width, lim.height);
    let blocked: Vec<bool> = grid.cells().iter().map(|&c| c != CellState::Free).collect();
    let dist = crate::nav::distance::edt_cells(&blocked, w, h);
    let min_cells = clearance_m / lim.resolution_m;
    // Label the regions by flood fill; label 0 = not passable or not yet visited.
    let mut label = vec![0u32; w * h];
    let mut next = 0u32;
    let mut stack = Vec::new();
    let spot_cells: Vec<Option<usize>> = spots
        .iter()
        .map(|&p| lim.cell_of(p).and_then(|c| lim.index(c)))
        .collect();
    for &start in spot_cells.iter().flatten() {
        if label[start] != 0 || dist[start] < min_cells {
            continue;
        }
        next += 1;
        label[start] = next;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (col, row) = ((i % w) as isize, (i / w) as isize);
            for (dc, dr) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let (c, r) = (col + dc, row + dr);
                if c < 0 || r < 0 || c >= w as isize || r >= h as isize {
                    continue;
                }
                let j = r as usize * w + c as usize;
                if label[j] == 0 && dist[j] >= min_cells {
                    label[j] = next;
                    stack.push(j);
                }
            }
        }
    }
    let mut counts = vec![0usize; next as usize + 1];
    for &i in spot_cells.iter().flatten() {
        counts[label[i] as usize] += 1;
    }
    counts[0] = 0;
    let best = (1..counts.len()).fold(0, |b, l| if counts[l] > counts[b] { l } else { b });
    if best == 0 {
        return Vec::new();
    }
    spots
        .into_iter()
        .zip(spot_cells)
        .filter(|(_, i)| i.is_some_and(|i| label[i] as usize == best))
        .map(|(p, _)| p)
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::grid::{Cell, MapLimits};

    /// Two free rooms, 3 m and 2 m wide, split by a wall with a gap of `gap_cells` (0.1 m each).
    fn two_rooms(gap_cells: usize) -> OccupancyGrid {
        let lim = MapLimits::new(62, 32, 0.1, 0.0, 0.0);
        let mut g = OccupancyGrid::new(lim, CellState::Free);
        for row in 0..32 {
            for col in 0..62 {
                let border = row == 0 || row == 31 || col == 0 || col == 61;
                let wall = col == 36 && !(16 - gap_cells / 2..16 - gap_cells / 2 + gap_cells).contains(&row);
                if border || wall {
                    g.set(Cell::new(col, row), CellState::Occupied);
                }
            }
        }
        g
    }

    #[test]
    fn placement_keeps_to_the_region_a_robot_can_reach() {
        // A 0.4 m gap: too narrow for DPoom's 0.235 m radius, so only the bigger room counts.
        let g = two_rooms(4);
        let spots = free_spots(&g, 0.5);
        assert!(spots.iter().any(|p| p.x > 3.7), "the small room has spots of its own");
        let kept = largest_connected(&g, spots.clone(), SCENARIO_PASSAGE_CLEARANCE_M);
        assert!(!kept.is_empty());
        assert!(kept.iter().all(|p| p.x < 3.6), "a spot beyond the narrow gap was kept");
        assert_eq!(kept.len(), spots.iter().filter(|p| p.x < 3.6).count());
        // A 1.0 m doorway joins the rooms: every spot is kept.
        let g = two_rooms(10);
        let spots = free_spots(&g, 0.5);
        assert_eq!(
            largest_connected(&g, spots.clone(), SCENARIO_PASSAGE_CLEARANCE_M),
            spots
        );
    }

    #[test]
    fn default_building_goal_is_plannable_for_several_seeds() {
        let robot = RobotConfig::default();
        let params = crate::nav::planner::PlannerParams::default();
        for seed in 1..=4 {
            let sc = load_scenario("building", seed).expect("scenario");
            let map = crate::nav::planner::PlanningMap::new(true_map(&sc.world, &robot), &params);
            let goal = sc.goal.expect("goal");
            let mut ws = crate::nav::astar::Workspace::new();
            let path = map.plan(
                Point2::new(sc.start.x_m, sc.start.y_m),
                Point2::new(goal.x_m, goal.y_m),
                &mut ws,
                None,
            );
            assert!(path.is_ok(), "seed {seed}: {:?}", path.err());
        }
    }
}
