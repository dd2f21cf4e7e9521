//! Compares `dpoom::nav::orca` with the RVO2 C++ library (through PyPI's `pyrvo` 0.4.3).
//!
//! `scripts/orca_reference.py` ran the "crossing" scenario (8 agents swapping across a circle
//! past a square, an L-shaped polygon and a wall segment; 200 steps) in RVO2 and wrote
//! `tests/fixtures/orca/crossing.csv` (state, preferred velocity, neighbour lists, ORCA line count
//! per agent and step) and `crossing_scenario.json` (the scenario). The tests here run the same
//! scenario with the Rust port:
//! - one step at a time from RVO2's recorded state, which isolates the per-step algorithm from
//!   the float-vs-f64 drift that a free run accumulates;
//! - free running, the way a user would run it;
//! - against a live pyrvo run when `python3 -c "import pyrvo"` works (skipped otherwise).

use std::path::{Path, PathBuf};
use std::process::Command;

use dpoom::nav::geom::Vector2;
use dpoom::nav::orca::{AgentId, AgentParams, OrcaSimulator};
use serde::Deserialize;

/// Largest allowed difference from RVO2 in one step from the same state: positions in m,
/// velocities in m/s. RVO2 works in float (relative precision ~6e-8, on values of a few m).
const STEP_TOL_POSITION_M: f64 = 1e-5;
const STEP_TOL_VELOCITY_MPS: f64 = 1e-4;
/// Largest allowed position difference along the free run, m: tight over the first
/// [`RUN_EARLY_STEPS`] steps, looser over the whole run, where the crowd pressing against the
/// obstacles amplifies float-vs-f64 rounding (the one-step test shows the steps themselves agree).
const RUN_TOL_EARLY_POSITION_M: f64 = 1e-4;
const RUN_EARLY_STEPS: usize = 120;
const RUN_TOL_POSITION_M: f64 = 2e-3;

#[derive(Debug, Deserialize)]
struct Scenario {
    time_step_s: f64,
    steps: usize,
    agent: AgentParams,
    obstacles: Vec<Vec<(f64, f64)>>,
    starts: Vec<(f64, f64)>,
    goals: Vec<(f64, f64)>,
    num_obstacle_vertices_after_processing: usize,
}

#[derive(Debug, Clone)]
struct Row {
    position: Vector2<f64>,
    velocity: Vector2<f64>,
    pref_velocity: Vector2<f64>,
    agent_neighbors: Vec<usize>,
    obstacle_neighbors: Vec<usize>,
    num_orca_lines: Option<usize>,
}

/// The reference as `rows[step][agent]`.
struct Reference {
    scenario: Scenario,
    rows: Vec<Vec<Row>>,
}

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/orca")
}

fn parse_ids(field: &str) -> Vec<usize> {
    if field.is_empty() {
        return Vec::new();
    }
    field.split(';').map(|s| s.parse().expect("neighbour id")).collect()
}

fn load_reference(dir: &Path) -> Reference {
    let scenario_text = std::fs::read_to_string(dir.join("crossing_scenario.json")).expect("scenario json");
    let scenario: Scenario = serde_json::from_str(&scenario_text).expect("scenario parses");
    let csv = std::fs::read_to_string(dir.join("crossing.csv")).expect("crossing csv");
    let num_agents = scenario.starts.len();
    let mut rows: Vec<Vec<Row>> = Vec::new();
    for line in csv.lines().filter(|l| !l.starts_with('#') && !l.starts_with("step")) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 11, "csv row `{line}`");
        let num = |i: usize| -> f64 { f[i].parse().expect("number") };
        let (step, agent): (usize, usize) = (f[0].parse().expect("step"), f[1].parse().expect("agent"));
        if agent == 0 {
            rows.push(Vec::with_capacity(num_agents));
        }
        assert_eq!((rows.len() - 1, rows[step].len()), (step, agent), "rows in order");
        rows[step].push(Row {
            position: Vector2::new(num(2), num(3)),
            velocity: Vector2::new(num(4), num(5)),
            pref_velocity: Vector2::new(num(6), num(7)),
            agent_neighbors: parse_ids(f[8]),
            obstacle_neighbors: parse_ids(f[9]),
            num_orca_lines: if f[10].is_empty() {
                None
            } else {
                Some(f[10].parse().expect("line count"))
            },
        });
    }
    assert_eq!(rows.len(), scenario.steps + 1);
    assert!(rows.iter().all(|r| r.len() == num_agents));
    Reference { scenario, rows }
}

fn build_simulator(s: &Scenario) -> OrcaSimulator {
    let mut sim = OrcaSimulator::new(s.time_step_s, s.agent).expect("valid scenario");
    for &(x, y) in &s.starts {
        sim.add_agent_with_defaults(Vector2::new(x, y)).expect("agent");
    }
    for polygon in &s.obstacles {
        let vertices: Vec<Vector2<f64>> = polygon.iter().map(|&(x, y)| Vector2::new(x, y)).collect();
        sim.add_obstacle(&vertices).expect("obstacle");
    }
    sim.process_obstacles();
    sim
}

/// The preferred-velocity rule of the script: towards the goal at max speed, slowing inside the
/// last metre.
fn pref_velocity(position: Vector2<f64>, goal: Vector2<f64>, max_speed_mps: f64) -> Vector2<f64> {
    let to_goal = goal - position;
    if to_goal.norm_squared() > 1.0 {
        to_goal.normalize() * max_speed_mps
    } else {
        to_goal
    }
}

#[derive(Debug, Default)]
struct Deviation {
    max_position_m: f64,
    max_velocity_mps: f64,
    worst_step: usize,
    /// Neighbour lists in a different order than RVO2's, but only among entries whose distances
    /// tie to float precision (f32 and f64 break such ties differently).
    neighbor_order_ties: usize,
    /// Neighbour lists that differ otherwise.
    neighbor_mismatches: usize,
    line_count_mismatches: usize,
}

/// Relative tolerance under which two squared distances count as tied: float's precision
/// (~6e-8), widened for the 9-digit rounding of the recorded positions.
const TIE_TOL: f64 = 1e-5;

/// True when `ours` and `theirs` hold the same ids and both are sorted by `dist_sq` up to
/// [`TIE_TOL`], i.e. they differ at most in the order of tied entries.
fn same_up_to_ties(ours: &[usize], theirs: &[usize], dist_sq: impl Fn(usize) -> f64) -> bool {
    let mut a = ours.to_vec();
    let mut b = theirs.to_vec();
    a.sort_unstable();
    b.sort_unstable();
    let sorted = |ids: &[usize]| {
        ids.windows(2)
            .all(|w| dist_sq(w[0]) <= dist_sq(w[1]) * (1.0 + TIE_TOL) + 1e-12)
    };
    a == b && sorted(ours) && sorted(theirs)
}

fn dist_sq_point_segment(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>) -> f64 {
    let r = ((c - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
    (c - (a + r * (b - a))).norm_squared()
}

/// Restores RVO2's recorded state before every step, steps once and compares with the next
/// recorded state, neighbour lists and line counts.
fn one_step_deviation(reference: &Reference) -> Deviation {
    let s = &reference.scenario;
    let mut sim = build_simulator(s);
    assert_eq!(
        sim.num_obstacle_vertices(),
        s.num_obstacle_vertices_after_processing,
        "same edge splits as RVO2"
    );
    let mut dev = Deviation::default();
    for step in 0..s.steps {
        for (i, row) in reference.rows[step].iter().enumerate() {
            let id = AgentId(i);
            sim.set_agent_position(id, row.position).expect("position");
            sim.set_agent_velocity(id, row.velocity).expect("velocity");
            sim.set_agent_pref_velocity(id, row.pref_velocity).expect("pref");
        }
        sim.step();
        for (i, (row, next)) in reference.rows[step].iter().zip(&reference.rows[step + 1]).enumerate() {
            let id = AgentId(i);
            let dp = (sim.agent_position(id).expect("agent") - next.position).norm();
            let dv = (sim.agent_velocity(id).expect("agent") - next.velocity).norm();
            if dp > dev.max_position_m {
                dev.worst_step = step;
            }
            dev.max_position_m = dev.max_position_m.max(dp);
            dev.max_velocity_mps = dev.max_velocity_mps.max(dv);
            let agents: Vec<usize> = sim
                .agent_agent_neighbors(id)
                .expect("agent")
                .iter()
                .map(|a| a.0)
                .collect();
            let obstacles = sim.agent_obstacle_neighbors(id).expect("agent");
            if agents != row.agent_neighbors || obstacles != row.obstacle_neighbors.as_slice() {
                dev.neighbor_order_ties += 1;
                let agent_dist = |j: usize| (reference.rows[step][j].position - row.position).norm_squared();
                let edge_dist = |v: usize| {
                    let a = sim.obstacle_vertex(v).expect("vertex");
                    let next = sim.next_obstacle_vertex(v).expect("next");
                    let b = sim.obstacle_vertex(next).expect("vertex");
                    dist_sq_point_segment(a, b, row.position)
                };
                if !same_up_to_ties(&agents, &row.agent_neighbors, agent_dist)
                    || !same_up_to_ties(obstacles, &row.obstacle_neighbors, edge_dist)
                {
                    eprintln!(
                        "step {step} agent {i}: neighbours {agents:?} {obstacles:?}, RVO2 {:?} {:?}",
                        row.agent_neighbors, row.obstacle_neighbors
                    );
                    dev.neighbor_mismatches += 1;
                }
            }
            if Some(sim.agent_orca_lines(id).expect("agent").len()) != row.num_orca_lines {
                dev.line_count_mismatches += 1;
            }
        }
    }
    dev
}

/// Runs the scenario freely (preferred velocities from the Rust positions) and compares every
/// step with the recording.
fn free_run_deviation(reference: &Reference) -> (Vec<f64>, f64) {
    let s = &reference.scenario;
    let mut sim = build_simulator(s);
    let goals: Vec<Vector2<f64>> = s.goals.iter().map(|&(x, y)| Vector2::new(x, y)).collect();
    let mut per_step_max_m = Vec::with_capacity(s.steps + 1);
    let mut max_velocity_mps: f64 = 0.0;
    for step in 0..=s.steps {
        let mut worst: f64 = 0.0;
        for (i, row) in reference.rows[step].iter().enumerate() {
            let id = AgentId(i);
            worst = worst.max((sim.agent_position(id).expect("agent") - row.position).norm());
            max_velocity_mps = max_velocity_mps.max((sim.agent_velocity(id).expect("agent") - row.velocity).norm());
            let p = sim.agent_position(id).expect("agent");
            sim.set_agent_pref_velocity(id, pref_velocity(p, goals[i], s.agent.max_speed_mps))
                .expect("pref");
        }
        per_step_max_m.push(worst);
        if step < s.steps {
            sim.step();
        }
    }
    (per_step_max_m, max_velocity_mps)
}

fn check_one_step(reference: &Reference, origin: &str) {
    let dev = one_step_deviation(reference);
    eprintln!("{origin}: one-step deviation from RVO2: {dev:?}");
    assert!(
        dev.max_position_m <= STEP_TOL_POSITION_M && dev.max_velocity_mps <= STEP_TOL_VELOCITY_MPS,
        "{origin}: one step from RVO2's state deviates by {:.3e} m / {:.3e} m/s (step {})",
        dev.max_position_m,
        dev.max_velocity_mps,
        dev.worst_step
    );
    assert_eq!(
        dev.neighbor_mismatches, 0,
        "{origin}: neighbour lists differ from RVO2's"
    );
    assert_eq!(
        dev.line_count_mismatches, 0,
        "{origin}: ORCA line counts differ from RVO2's"
    );
}

fn check_free_run(reference: &Reference, origin: &str) {
    let (per_step, max_velocity_mps) = free_run_deviation(reference);
    let (worst_step, worst) = per_step
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0), |acc, (k, d)| if d > acc.1 { (k, d) } else { acc });
    let curve: Vec<String> = per_step.iter().step_by(10).map(|d| format!("{d:.1e}")).collect();
    eprintln!("{origin}: free-run deviation every 10 steps: {}", curve.join(" "));
    eprintln!(
        "{origin}: free run vs RVO2: max position deviation {worst:.3e} m at step {worst_step}, \
         max velocity deviation {max_velocity_mps:.3e} m/s"
    );
    let early = per_step[..=RUN_EARLY_STEPS].iter().copied().fold(0.0, f64::max);
    assert!(
        early <= RUN_TOL_EARLY_POSITION_M,
        "{origin}: free run deviates by {early:.3e} m within the first {RUN_EARLY_STEPS} steps"
    );
    assert!(
        worst <= RUN_TOL_POSITION_M,
        "{origin}: free run deviates by {worst:.3e} m at step {worst_step}"
    );
}

#[test]
fn one_step_from_recorded_state_matches_rvo2() {
    check_one_step(&load_reference(&fixture_dir()), "fixture");
}

#[test]
fn free_run_matches_rvo2() {
    check_free_run(&load_reference(&fixture_dir()), "fixture");
}

#[test]
fn the_fixture_is_a_real_crossing() {
    // Guards the fixture itself: agents moved, met each other and the obstacles.
    let reference = load_reference(&fixture_dir());
    let first = &reference.rows[0];
    let last = reference.rows.last().expect("rows");
    let moved = first
        .iter()
        .zip(last)
        .filter(|(a, b)| (a.position - b.position).norm() > 2.0)
        .count();
    assert!(moved >= first.len() / 2, "only {moved} agents moved more than 2 m");
    let rows = reference.rows.iter().flatten();
    assert!(rows.clone().any(|r| !r.agent_neighbors.is_empty()));
    assert!(rows.clone().any(|r| !r.obstacle_neighbors.is_empty()));
}

#[test]
fn live_pyrvo_agrees() {
    let probe = Command::new("python3").args(["-c", "import pyrvo"]).output();
    match probe {
        Ok(out) if out.status.success() => {}
        Ok(out) => {
            eprintln!(
                "skipping: `python3 -c \"import pyrvo\"` failed ({}); pip install pyrvo==0.4.3",
                String::from_utf8_lossy(&out.stderr).trim()
            );
            return;
        }
        Err(e) => {
            eprintln!("skipping: cannot run python3: {e}");
            return;
        }
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/orca_reference.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg("--out-dir")
        .arg(dir.path())
        .output()
        .expect("run script");
    assert!(
        out.status.success(),
        "reference script failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let live = load_reference(dir.path());
    check_one_step(&live, "live pyrvo");
    check_free_run(&live, "live pyrvo");
}
