//! The navigation benchmark's suites: seeded, deterministic scenario generators.
//!
//! - `paper-dynamic`: the paper's crowd experiment. A 15 x 15 m floor, 1-5 pedestrians of the
//!   robot's size walking with ORCA across the robot's route and not seeing it, start-to-goal
//!   distance drawn from [7, 11] m. 10 worlds x 3 runs.
//! - `paper-static`: the same plus 1-9 static obstacles (1 m cubes and 0.5 m radius cylinders)
//!   placed around the route.
//! - `original`: the original Gazebo worlds (`no_obs`, `ob1`...`ob9`, loaded from their SDF files)
//!   with the original start, goal and five pedestrians of `gazebo_experiment_setup.json`.
//! - `floor-hazards`: sills, cables, steps and drop-offs between start and goal, things a
//!   height-band obstacle detector misses.
//!
//! - `crossing`: `paper-dynamic` made harder: the pedestrians never stop, they walk back and forth
//!   across the route for the whole episode.
//!
//! The paper does not publish how its "ten worlds per case" were drawn; ours are documented
//! here and fixed by the seed. Each pedestrian walks from a point on one side of the route to a
//! point on the other, so every one of them crosses the robot's path, and then stands at its
//! target, as the original Gazebo agents do (they stop within 0.3 m of their target,
//! `gazebo_experiment_setup.json`); in `crossing` they turn round and walk back instead, again
//! and again. The original agents start once the robot is 1 m into its route; ours start walking
//! at once.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::hw::sim::crowd::PersonSpec;
use crate::hw::sim::simulator::Scenario;
use crate::hw::sim::world::{BoxObstacle, Cylinder, Hazard, HazardKind, World};
use crate::nav::geom::{Point2, Pose2};

/// One episode to run: a scenario and the seed of its sensor noise and people.
#[derive(Debug, Clone)]
pub struct Episode {
    pub name: String,
    pub scenario: Scenario,
    pub goal: Pose2,
    pub seed: u64,
}

/// The suites `dpoom bench nav --suite` knows.
pub const SUITES: [&str; 5] = ["paper-dynamic", "paper-static", "original", "floor-hazards", "crossing"];

/// Builds the episodes of a suite. `episodes` caps how many are returned (the first N in order).
pub fn build_suite(name: &str, seed: u64, episodes: Option<usize>, data_dir: &Path) -> anyhow::Result<Vec<Episode>> {
    let mut out = match name {
        "paper-dynamic" => paper_suite(seed, false, false),
        "paper-static" => paper_suite(seed, true, false),
        "crossing" => paper_suite(seed, false, true),
        "original" => original_suite(seed, data_dir)?,
        "floor-hazards" => hazard_suite(seed),
        other => bail!(
            "unknown suite `{other}`; known suites: {}, {}",
            SUITES.join(", "),
            super::crowdnav::CROWDNAV_SUITES.join(", ")
        ),
    };
    if let Some(n) = episodes {
        out.truncate(n);
    }
    Ok(out)
}

/// Pedestrians of the robot's size (the paper's are robots of DPoom's footprint).
pub const PAPER_PERSON_RADIUS_M: f64 = 0.19;

fn paper_suite(seed: u64, with_static: bool, back_and_forth: bool) -> Vec<Episode> {
    let mut episodes = Vec::new();
    let tag = match (with_static, back_and_forth) {
        (true, _) => "static",
        (false, false) => "dynamic",
        (false, true) => "crossing",
    };
    for w in 0..10u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed.wrapping_mul(1_000_003)
                .wrapping_add(w + if with_static { 500 } else { 0 }),
        );
        // The floor: 15 x 15 m centred at the origin. Start and goal 7-11 m apart inside it.
        let dist = rng.random_range(7.0..11.0);
        let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let mid = Point2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let (s, c) = heading.sin_cos();
        let start = Pose2::new(mid.x - c * dist / 2.0, mid.y - s * dist / 2.0, heading);
        let goal = Pose2::new(mid.x + c * dist / 2.0, mid.y + s * dist / 2.0, heading);
        let mut world = World::empty(&format!("paper-{tag}-{w}"));
        world.floor_bounds_m = Some([-7.5, -7.5, 7.5, 7.5]);
        if with_static {
            let count = rng.random_range(1..=9);
            let mut placed = 0;
            let mut tries = 0;
            while placed < count && tries < 500 {
                tries += 1;
                // Along the route, up to 2.5 m to either side, clear of start and goal.
                let along = rng.random_range(0.15..0.85) * dist;
                let side = rng.random_range(-2.5..2.5);
                let p = Point2::new(start.x_m + c * along - s * side, start.y_m + s * along + c * side);
                if (p - start.position()).norm() < 1.5 || (p - goal.position()).norm() < 1.5 {
                    continue;
                }
                let clear = world
                    .boxes
                    .iter()
                    .all(|b| (Point2::new(b.center_x_m, b.center_y_m) - p).norm() > 1.6)
                    && world
                        .cylinders
                        .iter()
                        .all(|cy| (Point2::new(cy.x_m, cy.y_m) - p).norm() > 1.6);
                if !clear {
                    continue;
                }
                if rng.random_bool(0.5) {
                    world.boxes.push(BoxObstacle {
                        center_x_m: p.x,
                        center_y_m: p.y,
                        yaw_rad: 0.0,
                        size_x_m: 1.0,
                        size_y_m: 1.0,
                        height_m: 1.0,
                        base_z_m: 0.0,
                    });
                } else {
                    world.cylinders.push(Cylinder {
                        x_m: p.x,
                        y_m: p.y,
                        radius_m: 0.5,
                        height_m: 1.0,
                    });
                }
                placed += 1;
            }
        }
        let n_people = rng.random_range(1..=5);
        let people = crossing_people(&mut rng, start, dist, n_people, &world, back_and_forth);
        for run in 0..3u64 {
            episodes.push(Episode {
                name: format!("{tag}-w{w}-r{run}"),
                scenario: Scenario {
                    world: world.clone(),
                    start,
                    people: people.clone(),
                    goal: Some(goal),
                },
                goal,
                seed: seed.wrapping_mul(31).wrapping_add(w * 3 + run),
            });
        }
    }
    episodes
}

/// People who walk across the route between start and goal, once or back and forth.
fn crossing_people(
    rng: &mut ChaCha8Rng,
    start: Pose2,
    dist: f64,
    n: usize,
    world: &World,
    back_and_forth: bool,
) -> Vec<PersonSpec> {
    let (s, c) = start.yaw_rad.sin_cos();
    let at = |along: f64, side: f64| Point2::new(start.x_m + c * along - s * side, start.y_m + s * along + c * side);
    let free = |p: Point2<f64>| {
        world
            .boxes
            .iter()
            .all(|b| (Point2::new(b.center_x_m, b.center_y_m) - p).norm() > 1.1)
            && world
                .cylinders
                .iter()
                .all(|cy| (Point2::new(cy.x_m, cy.y_m) - p).norm() > cy.radius_m + 0.5)
    };
    let mut people = Vec::new();
    let mut tries = 0;
    while people.len() < n && tries < 1000 {
        tries += 1;
        let along_a = rng.random_range(0.3..0.8) * dist;
        let along_b = (along_a + rng.random_range(-1.5..1.5)).clamp(0.25 * dist, 0.85 * dist);
        let side = rng.random_range(2.0..3.5);
        let flip = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let a = at(along_a, flip * side);
        let b = at(along_b, -flip * rng.random_range(2.0..3.5));
        if !free(a) || !free(b) {
            continue;
        }
        // Start somewhere on the segment so people are spread along their walk.
        let f = rng.random_range(0.0..0.6);
        let s0 = Point2::new(a.x + (b.x - a.x) * f, a.y + (b.y - a.y) * f);
        if (s0 - start.position()).norm() < 1.0 || !free(s0) {
            continue;
        }
        people.push(PersonSpec {
            start: s0,
            goals: if back_and_forth { vec![b, a] } else { vec![b] },
        });
    }
    people
}

/// The original Gazebo experiment (ORIGINAL_CODE.md §8).
fn original_suite(seed: u64, data_dir: &Path) -> anyhow::Result<Vec<Episode>> {
    let worlds_dir = data_dir.join("dpoom/worlds");
    if !worlds_dir.is_dir() {
        bail!(
            "the original Gazebo worlds are not at {} (the shared data folder is missing)",
            worlds_dir.display()
        );
    }
    let spawn = [[-1.8, -1.0], [1.8, -1.0], [0.0, 0.0], [-1.2, -3.0], [1.2, -3.0]];
    let targets = [[-0.5, -3.7], [-2.5, 0.0], [-2.5, -2.0], [2.5, -2.5], [1.5, 0.1]];
    let people: Vec<PersonSpec> = spawn
        .iter()
        .zip(targets.iter())
        .map(|(s, t)| PersonSpec {
            start: Point2::new(s[0], s[1]),
            // the original agents walk to their target and stop there
            goals: vec![Point2::new(t[0], t[1])],
        })
        .collect();
    let start = Pose2::new(0.0, -8.0, 1.57);
    let goal = Pose2::new(0.0, 3.0, 1.57);
    let mut episodes = Vec::new();
    for (i, name) in ["no_obs", "ob1", "ob2", "ob4", "ob6", "ob8", "ob9"].iter().enumerate() {
        let path: PathBuf = worlds_dir.join(format!("{name}.world"));
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let mut world = crate::hw::sim::sdf::parse_gazebo_world(&text, &path.display().to_string())?;
        world.name = name.to_string();
        for run in 0..3u64 {
            episodes.push(Episode {
                name: format!("{name}-r{run}"),
                scenario: Scenario {
                    world: world.clone(),
                    start,
                    people: people.clone(),
                    goal: Some(goal),
                },
                goal,
                seed: seed.wrapping_mul(17).wrapping_add(i as u64 * 3 + run),
            });
        }
    }
    Ok(episodes)
}

/// Floor hazards across a 3 m wide corridor: the robot must find the passable gap.
fn hazard_suite(seed: u64) -> Vec<Episode> {
    let mut episodes = Vec::new();
    let kinds: [(&str, HazardKind); 6] = [
        ("sill-1cm", HazardKind::Sill { height_m: 0.01 }),
        ("sill-4cm", HazardKind::Sill { height_m: 0.04 }),
        ("cable-3cm", HazardKind::Cable { height_m: 0.03 }),
        ("step-up-8cm", HazardKind::Step { height_m: 0.08 }),
        ("step-down-8cm", HazardKind::Step { height_m: -0.08 }),
        ("drop-off", HazardKind::Hole),
    ];
    for (i, (label, kind)) in kinds.iter().enumerate() {
        for run in 0..3u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(7919).wrapping_add(i as u64 * 3 + run));
            let mut world = World::empty(&format!("hazard-{label}"));
            world.floor_bounds_m = Some([-2.0, -1.5, 12.0, 1.5]);
            // A hazard band across the corridor at x = 4 m, leaving a gap on one side (except the
            // 1 cm sill, which spans the whole width: the robot should simply drive over it).
            let gap = *label != "sill-1cm";
            let band_len = match kind {
                HazardKind::Sill { .. } | HazardKind::Cable { .. } => 0.06,
                _ => 1.2,
            };
            let (width, center_y) = if gap {
                let gap_side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                // 2.0 m of the 3 m are covered; the gap of 1 m is on one side.
                (2.0, -gap_side * 0.5)
            } else {
                (3.0, 0.0)
            };
            world.hazards.push(Hazard {
                kind: *kind,
                center_x_m: 4.0,
                center_y_m: center_y,
                yaw_rad: 0.0,
                length_m: band_len,
                width_m: width,
            });
            // Side walls of the corridor as low boxes, so the robot cannot leave the floor.
            for y in [-1.6, 1.6] {
                world.boxes.push(BoxObstacle {
                    center_x_m: 5.0,
                    center_y_m: y,
                    yaw_rad: 0.0,
                    size_x_m: 14.0,
                    size_y_m: 0.2,
                    height_m: 1.0,
                    base_z_m: 0.0,
                });
            }
            let start = Pose2::new(0.0, rng.random_range(-0.3..0.3), 0.0);
            let goal = Pose2::new(9.0, rng.random_range(-0.3..0.3), 0.0);
            episodes.push(Episode {
                name: format!("{label}-r{run}"),
                scenario: Scenario {
                    world,
                    start,
                    people: Vec::new(),
                    goal: Some(goal),
                },
                goal,
                seed: seed.wrapping_mul(13).wrapping_add(i as u64 * 3 + run),
            });
        }
    }
    episodes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_suites_have_thirty_seeded_episodes_within_spec() {
        for (name, with_static) in [("paper-dynamic", false), ("paper-static", true)] {
            let a = build_suite(name, 7, None, Path::new("/nonexistent")).unwrap();
            let b = build_suite(name, 7, None, Path::new("/nonexistent")).unwrap();
            assert_eq!(a.len(), 30);
            for (x, y) in a.iter().zip(b.iter()) {
                assert_eq!(x.scenario.start, y.scenario.start);
                assert_eq!(x.scenario.people, y.scenario.people);
                assert_eq!(x.scenario.world, y.scenario.world);
            }
            for e in &a {
                let d = e.scenario.start.distance_to(&e.goal);
                assert!((7.0..=11.0).contains(&d), "{d}");
                let n = e.scenario.people.len();
                assert!((1..=5).contains(&n), "{n} people");
                let statics = e.scenario.world.boxes.len() + e.scenario.world.cylinders.len();
                if with_static {
                    assert!((1..=9).contains(&statics), "{statics} obstacles");
                } else {
                    assert_eq!(statics, 0);
                }
            }
        }
        assert!(build_suite("nope", 1, None, Path::new(".")).is_err());
    }
}
