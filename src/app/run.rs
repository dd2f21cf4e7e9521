//! `dpoom run`: the console on the chosen backend, or a headless run that prints a summary.
//!
//! Headless runs use the lockstep runner ([`crate::app::episode`]): simulated time as fast as the
//! machine allows, deterministic for a seed. The console runs the same stack in real time.

use std::collections::BTreeMap;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::app::autonomy::Autonomy;
use crate::app::episode::{run_episode, EpisodeParams, Outcome};
use crate::app::worlds::load_scenario_with_people;
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::nav::geom::Pose2;
use crate::nav::planner::PlanningMap;

#[derive(Debug, Clone, Args, Default)]
pub struct RunArgs {
    /// Run without a terminal and print a summary.
    #[arg(long)]
    pub headless: bool,
    /// How long a headless run lasts, simulated seconds (it ends early at the goal).
    #[arg(long, value_name = "N", default_value_t = 60.0)]
    pub duration_s: f64,
    /// Goal in the world frame, meters: `X,Y`.
    #[arg(long, value_name = "X,Y", value_parser = parse_xy)]
    pub goal: Option<(f64, f64)>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Headless: render whole depth frames although MORP reads only its lane samples (slower;
    /// adds the stereo shadow and edge dropout of the noise model).
    #[arg(long)]
    pub full_frames: bool,
    /// Headless: write the robot's (and people's) trajectory as CSV to this file.
    #[arg(long, value_name = "FILE")]
    pub trajectory: Option<std::path::PathBuf>,
    /// Simulated world (overrides `sim.world`): building, room, empty, a map .yaml or a .world file.
    #[arg(long, value_name = "WORLD")]
    pub world: Option<String>,
    /// Seed of the simulation (overrides `sim.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Backend: `sim` (default) or `robot` (needs the hardware features).
    #[arg(long, default_value = "sim")]
    pub backend: String,
    /// Colours in the console (NO_COLOR is honoured in `auto`).
    #[arg(long, value_enum, default_value_t = crate::app::ui::theme::ColorChoice::Auto)]
    pub color: crate::app::ui::theme::ColorChoice,
}

/// Parses `X,Y` in meters.
pub fn parse_xy(s: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(format!("`{s}` is not X,Y"));
    }
    let x: f64 = parts[0]
        .parse()
        .map_err(|_| format!("`{}` in `{s}` is not a number", parts[0]))?;
    let y: f64 = parts[1]
        .parse()
        .map_err(|_| format!("`{}` in `{s}` is not a number", parts[1]))?;
    if !(x.is_finite() && y.is_finite()) {
        return Err(format!("`{s}` is not a finite position"));
    }
    Ok((x, y))
}

#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub backend: String,
    pub world: String,
    pub seed: u64,
    pub sim_s: f64,
    pub wall_s: f64,
    pub realtime_factor: f64,
    pub distance_m: f64,
    pub goal: Option<[f64; 2]>,
    pub goal_reached: bool,
    pub outcome: Outcome,
    pub collision: Option<String>,
    /// Why the global planner found no path to the goal, if it did not (the local policy then
    /// drives straight at the goal).
    pub plan_error: Option<String>,
    pub final_pose: Pose2,
    pub battery_v: Option<f64>,
    pub frames: u64,
    pub decisions: u64,
    pub rates_hz: BTreeMap<String, f64>,
}

pub fn run(args: &RunArgs, mut cfg: Config) -> anyhow::Result<()> {
    if let Some(w) = &args.world {
        cfg.sim.world = w.clone();
    }
    if let Some(s) = args.seed {
        cfg.sim.seed = s;
    }
    cfg.validate()?;
    if args.backend != "sim" {
        anyhow::bail!("backend `{}` is not available in this build (known: sim)", args.backend);
    }
    if !args.headless {
        return crate::app::console::run_console_on_sim(args, cfg);
    }
    if !(args.duration_s.is_finite() && args.duration_s > 0.0) {
        anyhow::bail!("--duration-s {} must be a positive number of seconds", args.duration_s);
    }
    let scenario = load_scenario_with_people(&cfg.sim.world, cfg.sim.seed, cfg.sim.people_count)
        .with_context(|| format!("loading world `{}`", cfg.sim.world))?;
    let goal = args.goal.map(|(x, y)| Pose2::new(x, y, 0.0)).or(scenario.goal);
    // The world's true map stands for a saved map until localization runs in the loop (the
    // console does the same).
    let map = crate::app::worlds::true_map(&scenario.world, &cfg.robot);
    let mut sim = Simulator::new(&cfg, scenario).context("building the simulator")?;
    let mut controller = Autonomy::new(&cfg).context("building the control stack")?;
    controller.set_planning_map(Some(PlanningMap::new(map, &cfg.planner)));
    let params = EpisodeParams {
        max_time_s: args.duration_s,
        platform_factor: 0.0,
        stop_on_collision: false,
        full_frames: args.full_frames,
        ..EpisodeParams::default()
    };
    let people = sim.people().len();
    let result = run_episode(&mut sim, &mut controller, goal, &params);
    if let Some(path) = &args.trajectory {
        std::fs::write(path, crate::app::episode::trajectory_csv(&result.trajectory, people))
            .with_context(|| format!("writing the trajectory to {}", path.display()))?;
    }
    let mut rates = BTreeMap::new();
    if result.sim_s > 0.0 {
        rates.insert("camera".to_string(), result.frames as f64 / result.sim_s);
        rates.insert("morp".to_string(), result.decisions as f64 / result.sim_s);
        rates.insert("policy".to_string(), result.decisions as f64 / result.sim_s);
        rates.insert("physics".to_string(), sim.stats().steps as f64 / result.sim_s);
    }
    let summary = RunSummary {
        backend: args.backend.clone(),
        world: cfg.sim.world.clone(),
        seed: cfg.sim.seed,
        sim_s: result.sim_s,
        wall_s: result.wall_s,
        realtime_factor: if result.wall_s > 0.0 {
            result.sim_s / result.wall_s
        } else {
            0.0
        },
        distance_m: result.path_length_m,
        goal: goal.map(|g| [g.x_m, g.y_m]),
        goal_reached: result.outcome == Outcome::Success,
        outcome: result.outcome,
        collision: sim.first_contact().map(|(t, c)| format!("{c:?} at {t:.2} s")),
        plan_error: controller.plan_failure().map(|e| e.to_string()),
        final_pose: result.final_pose,
        battery_v: result.battery_v,
        frames: result.frames,
        decisions: result.decisions,
        rates_hz: rates,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "world {} seed {}: {:.1} s simulated in {:.2} s ({:.0}x real time)",
            summary.world, summary.seed, summary.sim_s, summary.wall_s, summary.realtime_factor
        );
        println!(
            "distance {:.2} m, outcome {:?}, goal reached: {}",
            summary.distance_m, summary.outcome, summary.goal_reached
        );
        if let Some(c) = &summary.collision {
            println!("collision: {c}");
        }
        for (k, v) in &summary.rates_hz {
            println!("  {k:<8} {v:7.1} Hz");
        }
    }
    Ok(())
}
