//! `dpoom slam`: the offline front doors of the SLAM back end.
//!
//! - `--carmen LOG [--out POSES] [--map STEM]`: maps a CARMEN laser log with the same scan
//!   matcher and pose graph as the robot, writes one `timestamp x y theta` line per FLASER scan
//!   to POSES (default `STEM.poses`) and the final map beside STEM: `STEM.yaml` + `STEM.pgm`
//!   (map_server), `STEM.ply` (cloud, empty for a 2D laser), `STEM.graph.json` (resumable).
//! - `--g2o FILE [--out FILE]`: optimises a 2D g2o pose graph, prints the initial and final
//!   objective (chi²) and writes the optimised graph to `--out` when given.
//! - `--sim WORLD --duration-s N [--json] [--sim-resolution WxH]`: drives a seeded tour in the
//!   simulator with SLAM on and reports ATE, RPE, map agreement and frame time
//!   ([`crate::app::slam_sim`]).
//! - `--sim WORLD --localize MAP [--initial-error M,DEG] [--trials N] [--kidnap-at S]`: drives
//!   the same tour but localizes in MAP (a map_server YAML, possibly of another date than
//!   WORLD) from a guess M meters and DEG degrees off, and reports convergence time, tracking
//!   RMSE, lost share and kidnap recovery ([`crate::app::localize_sim`]).
//!
//! File reading and writing live here; everything else is `nav::slam`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::app::localize_sim::{run_localize_sim, LocalizeSimOptions};
use crate::app::maps::{save_map_server, ImageFormat};
use crate::app::slam_sim::run_slam_sim_dump;
use crate::config::Config;
use crate::nav::slam::carmen::{laser_params, map_carmen_log, parse_carmen, LaserSetup};
use crate::nav::slam::export::{encode_ply, encode_trajectory};
use crate::nav::slam::g2o::{parse_g2o, write_g2o};
use crate::nav::slam::pose_graph::{OptimizerParams, RobustKernel};
use crate::nav::slam::{SlamParams, WheelGeometry};

#[derive(Debug, Clone, clap::Args)]
pub struct SlamArgs {
    /// A CARMEN log (FLASER + ODOM lines) to map.
    #[arg(long, value_name = "LOG", conflicts_with_all = ["g2o", "sim"])]
    pub carmen: Option<PathBuf>,
    /// A 2D g2o pose graph (VERTEX_SE2, EDGE_SE2) to optimise.
    #[arg(long, value_name = "FILE", conflicts_with = "sim")]
    pub g2o: Option<PathBuf>,
    /// Drive a seeded tour through a simulated world (`building`, `room`, a map .yaml or a
    /// Gazebo .world) with SLAM on, and grade it against ground truth. The seed is `sim.seed`.
    #[arg(long, value_name = "WORLD")]
    pub sim: Option<String>,
    /// Simulated seconds to drive (`--sim`).
    #[arg(long, default_value_t = 120.0)]
    pub duration_s: f64,
    /// Print the `--sim` report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Camera resolution for `--sim` as WIDTHxHEIGHT (default: the configured camera's).
    #[arg(long, value_name = "WxH")]
    pub sim_resolution: Option<String>,
    /// Localize in this map (map_server .yaml) instead of mapping (`--sim`).
    #[arg(long, value_name = "MAP", requires = "sim")]
    pub localize: Option<PathBuf>,
    /// Initial guess error for `--localize` as METERS,DEGREES (random bearing and yaw sign).
    #[arg(long, value_name = "M,DEG", default_value = "1,30")]
    pub initial_error: String,
    /// Seeded trials for `--localize` (seeds sim.seed, sim.seed + 1, ...).
    #[arg(long, default_value_t = 1)]
    pub trials: usize,
    /// Teleport the simulated robot at this time, seconds (`--localize`).
    #[arg(long, value_name = "S")]
    pub kidnap_at: Option<f64>,
    /// Write the `--sim` pose graph with ground truth (nodes, edges, offered closures) as JSON.
    #[arg(long, value_name = "FILE", requires = "sim")]
    pub dump_graph: Option<PathBuf>,
    /// Output: the per-scan trajectory (CARMEN) or the optimised graph (g2o).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Map output path without extension (CARMEN); default `maps/<log name>`.
    #[arg(long, value_name = "STEM")]
    pub map: Option<PathBuf>,
    /// Laser ranges at or beyond this are free-space misses (CARMEN), meters.
    #[arg(long, default_value_t = 20.0)]
    pub max_range_m: f64,
    /// Pass non-consecutive g2o edges through the Cauchy kernel (default: plain least squares,
    /// comparable with g2o's chi²).
    #[arg(long)]
    pub robust: bool,
    /// Levenberg-Marquardt iteration limit (g2o).
    #[arg(long, default_value_t = 100)]
    pub iterations: usize,
}

/// Runs the subcommand.
pub fn run(args: &SlamArgs, cfg: &Config) -> Result<()> {
    match (&args.carmen, &args.g2o, &args.sim) {
        (Some(log), None, None) => run_carmen(args, log, cfg),
        (None, Some(graph), None) => run_g2o(args, graph),
        (None, None, Some(world)) => match &args.localize {
            Some(map) => run_localize(args, world, map, cfg),
            None => run_sim(args, world, cfg),
        },
        _ => bail!("dpoom slam needs exactly one of --carmen LOG, --g2o FILE or --sim WORLD"),
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn with_suffix(stem: &Path, suffix: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

fn run_carmen(args: &SlamArgs, log_path: &Path, cfg: &Config) -> Result<()> {
    if !(args.max_range_m.is_finite() && args.max_range_m > 0.1) {
        bail!("--max-range-m {} must be a range above 0.1 m", args.max_range_m);
    }
    let text = std::fs::read_to_string(log_path).with_context(|| format!("reading {}", log_path.display()))?;
    let log = parse_carmen(&text).with_context(|| format!("CARMEN log {}", log_path.display()))?;
    if log.scans.is_empty() {
        bail!("CARMEN log {} has no FLASER lines", log_path.display());
    }
    let laser = LaserSetup {
        max_range_m: args.max_range_m,
        ..LaserSetup::default()
    };
    let params = laser_params(&SlamParams::default(), &laser);
    let mut sys = map_carmen_log(&log, params, &laser, WheelGeometry::from_robot(&cfg.robot))
        .with_context(|| format!("mapping {}", log_path.display()))?;
    let stem = match &args.map {
        Some(m) => m.clone(),
        None => {
            let name = log_path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "carmen".into());
            PathBuf::from("maps").join(name)
        }
    };
    let poses_path = args.out.clone().unwrap_or_else(|| with_suffix(&stem, ".poses"));
    let trajectory = sys.trajectory();
    write(&poses_path, encode_trajectory(&trajectory).as_bytes())?;
    let grid = sys.occupancy_grid().clone();
    let yaml_path = with_suffix(&stem, ".yaml");
    if let Some(dir) = yaml_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    save_map_server(&grid, &yaml_path, ImageFormat::Pgm)?;
    write(
        &with_suffix(&stem, ".ply"),
        encode_ply(&sys.voxel_map().centroids()).as_bytes(),
    )?;
    write(
        &with_suffix(&stem, ".graph.json"),
        sys.save_session().to_json().as_bytes(),
    )?;
    let (accepted, rejected) = sys.closure_counts();
    println!(
        "scans {} keyframes {} submaps {} closures accepted {accepted} rejected {rejected}",
        trajectory.len(),
        sys.keyframe_count(),
        sys.submap_count()
    );
    if let Some(r) = sys.last_optimize_report() {
        println!(
            "last optimisation: chi2 {:.6} -> {:.6} in {} iterations",
            r.initial_chi2, r.final_chi2, r.iterations
        );
    }
    println!(
        "poses {}  map {}.{{yaml,pgm,ply,graph.json}}",
        poses_path.display(),
        stem.display()
    );
    Ok(())
}

/// Parses `A<sep>B` for the flag `flag`, naming the part (`names`) that is not a `T`.
fn parse_pair<T: std::str::FromStr>(
    text: &str,
    flag: &str,
    seps: &[char],
    form: &str,
    names: [&str; 2],
    kind: &str,
) -> Result<(T, T)> {
    let (a, b) = text
        .split_once(seps)
        .with_context(|| format!("{flag} `{text}` is not {form}"))?;
    let parse = |part: &str, name: &str| -> Result<T> {
        part.trim()
            .parse()
            .map_err(|_| anyhow::anyhow!("{flag} {name} `{part}` is not {kind}"))
    };
    Ok((parse(a, names[0])?, parse(b, names[1])?))
}

/// Parses `WIDTHxHEIGHT`.
fn parse_resolution(text: &str) -> Result<(usize, usize)> {
    parse_pair(
        text,
        "--sim-resolution",
        &['x', 'X'],
        "WIDTHxHEIGHT",
        ["width", "height"],
        "a count",
    )
}

/// The configuration with `--sim-resolution` applied to the camera.
fn sim_config(args: &SlamArgs, cfg: &Config) -> Result<Config> {
    let mut cfg = cfg.clone();
    if let Some(r) = &args.sim_resolution {
        let (w, h) = parse_resolution(r)?;
        cfg.camera.width_px = w;
        cfg.camera.height_px = h;
        cfg.camera.validate().context("--sim-resolution")?;
    }
    Ok(cfg)
}

fn run_sim(args: &SlamArgs, world: &str, cfg: &Config) -> Result<()> {
    let cfg = sim_config(args, cfg)?;
    let (report, dump) = run_slam_sim_dump(&cfg, world, args.duration_s)?;
    if let Some(path) = &args.dump_graph {
        std::fs::write(path, serde_json::to_string(&dump)?)
            .with_context(|| format!("writing the graph dump {}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{}: {:.0} s, {:.1} m driven, {} frames, {} keyframes, {} submaps, {} goals reached",
        report.world,
        report.duration_s,
        report.path_length_m,
        report.frames,
        report.keyframes,
        report.submaps,
        report.goals_reached
    );
    println!(
        "ATE RMSE {:.3} m (max {:.3} m, odometry {:.3} m)  RPE {:.4} m/m (odometry {:.4})  max yaw error {:.4} rad",
        report.ate_rmse_m,
        report.ate_max_m,
        report.odometry_ate_rmse_m,
        report.rpe_per_m,
        report.odometry_rpe_per_m,
        report.max_yaw_error_rad
    );
    println!(
        "closures accepted {} rejected {}  map: {:.1} % of {} occupied cells within {} m of a wall, {:.1} % of {} free cells truly free",
        report.closures_accepted,
        report.closures_rejected,
        100.0 * report.map.occupied_near_truth,
        report.map.occupied_cells,
        report.map.tolerance_m,
        100.0 * report.map.free_truly_free,
        report.map.free_cells
    );
    println!(
        "frame loop median {:.2} ms (p95 {:.2}, max {:.2}); loop-closure searches median {:.2} ms, total {:.0} ms",
        report.frame_time_ms.median_ms,
        report.frame_time_ms.p95_ms,
        report.frame_time_ms.max_ms,
        report.loop_search_time_ms.median_ms,
        report.loop_search_time_ms.total_ms
    );
    Ok(())
}

/// Parses `METERS,DEGREES`.
fn parse_initial_error(text: &str) -> Result<(f64, f64)> {
    parse_pair(
        text,
        "--initial-error",
        &[','],
        "METERS,DEGREES",
        ["distance", "angle"],
        "a number",
    )
}

fn run_localize(args: &SlamArgs, world: &str, map: &Path, cfg: &Config) -> Result<()> {
    let cfg = sim_config(args, cfg)?;
    let (initial_error_m, initial_error_deg) = parse_initial_error(&args.initial_error)?;
    let opts = LocalizeSimOptions {
        world: world.to_string(),
        map: map.display().to_string(),
        duration_s: args.duration_s,
        initial_error_m,
        initial_error_deg,
        trials: args.trials,
        kidnap_at_s: args.kidnap_at,
        params: cfg.localize.clone(),
    };
    let r = run_localize_sim(&cfg, &opts)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let opt = |v: Option<f64>, unit: &str| v.map_or("never".to_string(), |x| format!("{x:.3} {unit}"));
    println!(
        "{} in {}: {} trials of {:.0} s from {} m / {} deg off; map_from_world ({:.3}, {:.3}, {:.4} rad), {:.0} % of walls agree",
        r.world,
        r.map,
        r.trials,
        r.duration_s,
        r.initial_error_m,
        r.initial_error_deg,
        r.map_from_world.x_m,
        r.map_from_world.y_m,
        r.map_from_world.yaw_rad,
        100.0 * r.registration_inlier_fraction
    );
    println!(
        "converged: median {}, {:.0} % within 3 s; tracking RMSE {}; lost {:.1} % of frames; confidently wrong {:.1} % of tracking frames",
        opt(r.converged_s, "s"),
        100.0 * r.converged_within_3s,
        opt(r.tracking_rmse_m, "m"),
        100.0 * r.lost_fraction,
        100.0 * r.false_tracking_fraction
    );
    if args.kidnap_at.is_some() {
        println!(
            "kidnapping: recovered in {} of {} trials, median {}",
            r.recovered_trials,
            r.trials,
            opt(r.recovered_s, "s")
        );
    }
    println!(
        "frame median {:.2} ms (p95 {:.2}, max {:.2})",
        r.frame_time_ms.median_ms, r.frame_time_ms.p95_ms, r.frame_time_ms.max_ms
    );
    Ok(())
}

fn run_g2o(args: &SlamArgs, path: &Path) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut g = parse_g2o(&text).with_context(|| format!("g2o file {}", path.display()))?;
    if !args.robust {
        for e in &mut g.graph.edges {
            e.robust = false;
        }
    }
    let params = OptimizerParams {
        max_iterations: args.iterations.max(1),
        kernel: if args.robust {
            RobustKernel::Cauchy
        } else {
            RobustKernel::None
        },
        ..OptimizerParams::default()
    };
    let report = g
        .graph
        .optimize(&params)
        .with_context(|| format!("optimising {}", path.display()))?;
    println!(
        "vertices {} edges {} (initial guess chained for {})",
        g.graph.len(),
        g.graph.edges.len(),
        g.guessed_vertices
    );
    println!("initial chi2 {:.6}", report.initial_chi2);
    println!(
        "final chi2 {:.6} after {} iterations",
        report.final_chi2, report.iterations
    );
    if let Some(out) = &args.out {
        write(out, write_g2o(&g.graph, &g.ids).as_bytes())?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
