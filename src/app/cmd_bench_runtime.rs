//! `dpoom bench runtime`: the paper's Table II, per-step compute of each local policy on the
//! same depth frames in one process.
//!
//! Frames: whole 848x480 frames (the configured camera) rendered by the simulator in the first
//! world of the `paper-dynamic` suite while the robot drives ahead at 0.2 m/s, people walking
//! across. Every method runs on every frame, `--reps` times in turn (methods interleaved so
//! machine load hits them alike); the table shows medians over all frames and repetitions.
//!
//! Columns: "depth" is the perception stage (MORP-RB: the 7-lane MORP scan; ORCA: the
//! obstacle pipeline of [`crate::nav::obstacles`], voxel grid, clusters and tracking), "decision"
//! what follows (MORP-RB's rule; ORCA's linear program and the unicycle conversion), "total"
//! their sum, the ratio of totals to MORP-RB's, and the total times the platform factor (the
//! compute delay the navigation benchmark applies, standing for the target computer). CADRL and
//! SARL decide on the same tracked obstacles as ORCA (their depth column is ORCA's pipeline):
//! one-step lookahead over 81 actions, every obstacle in view a "human" of the value network.
//! A method whose model cannot be loaded (MORP-IL's `il.model`, `--cadrl`, `--sarl`) is listed
//! as not available, with the reason.

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::app::baselines::DetectionRobot;
use crate::app::episode::{EpisodeParams, RobotState};
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::hw::{Clock, DepthCamera, DriveBase, VelocityCommand};
use crate::nav::depth::DepthImage;
use crate::nav::geom::Pose2;
use crate::nav::morp::{MorpOutput, MorpScanner};
use crate::nav::obstacles::ObstaclePipeline;
use crate::nav::policy::rb::MorpRb;
use crate::nav::policy::value::net::Kind as ValueKind;
use crate::nav::policy::value::ValuePolicy;
use crate::nav::policy::{LocalPolicy, PolicyInput};

#[derive(Debug, Clone, Args)]
pub struct RuntimeArgs {
    /// How many frames to time on.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// How many times each method runs over all frames.
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Compute-time multiplier standing for the target computer.
    #[arg(long, default_value_t = EpisodeParams::default().platform_factor)]
    pub platform_factor: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The shared data folder (unused by the frames drawn now; kept for the suite builder).
    #[arg(long, default_value = "../shared/data")]
    pub data: std::path::PathBuf,
    #[arg(long)]
    pub json: bool,
    /// The CADRL model (default: the shipped `models/cadrl-crowdnav.safetensors`).
    #[arg(long, value_name = "FILE")]
    pub cadrl: Option<std::path::PathBuf>,
    /// The SARL model (default: the shipped `models/sarl-crowdnav.safetensors`).
    #[arg(long, value_name = "FILE")]
    pub sarl: Option<std::path::PathBuf>,
}

/// One method's row of Table II. Times in milliseconds; `None` where the method is not
/// available.
#[derive(Debug, Clone, Serialize)]
pub struct RuntimeRow {
    pub method: String,
    pub available: bool,
    pub note: Option<String>,
    pub depth_ms: Option<f64>,
    pub decision_ms: Option<f64>,
    pub total_ms: Option<f64>,
    pub ratio_to_rb: Option<f64>,
    pub total_on_platform_ms: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RuntimeReport {
    pub frames: usize,
    pub reps: usize,
    pub width_px: usize,
    pub height_px: usize,
    pub platform_factor: f64,
    /// Obstacles the detection pipeline reported per frame, on average (the value networks'
    /// crowd size).
    pub mean_obstacles: f64,
    pub rows: Vec<RuntimeRow>,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The frames the methods are timed on, with the robot pose at each.
pub fn capture_frames(
    cfg: &Config,
    count: usize,
    seed: u64,
    data: &std::path::Path,
) -> anyhow::Result<Vec<(f64, Pose2, DepthImage)>> {
    let episodes = crate::app::bench_nav::suites::build_suite("paper-dynamic", seed, Some(1), data)?;
    let ep = episodes
        .into_iter()
        .next()
        .context("the paper-dynamic suite is empty")?;
    let mut cfg = cfg.clone();
    cfg.sim.seed = ep.seed;
    let mut sim = Simulator::new(&cfg, ep.scenario).context("building the simulator")?;
    sim.set_depth_pixels(None);
    let mut frames = Vec::with_capacity(count);
    while frames.len() < count {
        let t = sim.next_frame_time_s();
        sim.run_until(t).context("stepping the simulator")?;
        // Keep the watchdog fed: the robot drives ahead slowly.
        let _ = sim.command(VelocityCommand::new(0.2, 0.0));
        if let Ok(Some(f)) = sim.poll_frame() {
            frames.push((f.stamp_s, sim.true_pose(), f.image));
        }
        if sim.now_s() > 600.0 {
            anyhow::bail!("the simulator gave only {} frames in 600 s", frames.len());
        }
    }
    Ok(frames)
}

/// Times every method on the frames.
pub fn measure(cfg: &Config, args: &RuntimeArgs) -> anyhow::Result<RuntimeReport> {
    if args.frames == 0 || args.reps == 0 {
        anyhow::bail!(
            "--frames {} and --reps {} must both be at least 1",
            args.frames,
            args.reps
        );
    }
    if !(args.platform_factor.is_finite() && args.platform_factor >= 0.0) {
        anyhow::bail!(
            "--platform-factor {} must be a non-negative number",
            args.platform_factor
        );
    }
    let frames = capture_frames(cfg, args.frames, args.seed, &args.data)?;
    let intr = cfg.camera.intrinsics();
    let mount = cfg.camera.mount();
    let scanner = MorpScanner::new(&intr, &mount, &cfg.morp).context("MORP scanner")?;
    let mut rb = MorpRb::new(cfg.rb.clone(), cfg.robot.clone()).context("MORP-RB")?;
    let mut orca = DetectionRobot::orca(&cfg.robot, &cfg.orca_robot, &cfg.obstacles)?;
    // MORP-IL from `il.model`; without a usable model its row says why.
    let mut il = crate::app::train::load_il_policy(cfg).map_err(|e| format!("{e:#}"));
    let mut il_dec = Vec::new();
    // CADRL and SARL on the detected obstacles; without a usable model the row says why.
    let mut value_robots: Vec<(&str, Result<DetectionRobot, String>, Vec<f64>)> = [
        ("CADRL (depth detection)", ValueKind::Cadrl, &args.cadrl),
        ("SARL (depth detection)", ValueKind::Sarl, &args.sarl),
    ]
    .into_iter()
    .map(|(name, kind, path)| {
        let path = path
            .clone()
            .unwrap_or_else(|| crate::app::bench_nav::default_value_model(kind));
        let robot = crate::app::train::rl::load_value_model(&path)
            .and_then(|net| {
                let policy = ValuePolicy::new(net.clone(), net.meta().v_pref_mps);
                Ok(DetectionRobot::value(
                    &cfg.robot,
                    &cfg.orca_robot,
                    &cfg.obstacles,
                    policy,
                )?)
            })
            .map_err(|e| format!("{e:#}"));
        (name, robot, Vec::new())
    })
    .collect();
    let mut obstacle_count = 0usize;
    let mut morp_out = MorpOutput::default();
    let (mut rb_depth, mut rb_dec) = (Vec::new(), Vec::new());
    let (mut orca_depth, mut orca_dec) = (Vec::new(), Vec::new());
    for _ in 0..args.reps {
        // A fresh tracker per repetition: each pass sees the frames as a live run would.
        let mut pipeline = ObstaclePipeline::new(&intr, &mount, &cfg.obstacles)?;
        for (stamp_s, pose, image) in &frames {
            let goal = pose.compose(&Pose2::new(5.0, 0.0, 0.0));
            let t0 = Instant::now();
            scanner.scan(image, &mut morp_out)?;
            let t1 = Instant::now();
            let input = PolicyInput {
                lanes: &morp_out.lanes,
                goal_in_robot: crate::app::autonomy::goal_in_robot(*pose, goal),
                velocity_now: VelocityCommand::new(0.2, 0.0),
                last_command: VelocityCommand::new(0.2, 0.0),
                dt_s: 1.0 / cfg.camera.rate_hz,
            };
            std::hint::black_box(rb.decide(&input));
            let t2 = Instant::now();
            rb_depth.push((t1 - t0).as_secs_f64());
            rb_dec.push((t2 - t1).as_secs_f64());
            // MORP-IL decides on the same lanes (its depth processing is MORP's, timed above).
            if let Ok(il) = &mut il {
                let t0 = Instant::now();
                std::hint::black_box(il.decide(&input));
                il_dec.push(t0.elapsed().as_secs_f64());
            }

            let t0 = Instant::now();
            let obstacles = pipeline.process(image, *stamp_s, *pose)?;
            let t1 = Instant::now();
            let state = RobotState {
                stamp_s: *stamp_s,
                pose: *pose,
                velocity: VelocityCommand::new(0.2, 0.0),
                goal: Some(goal),
                last_command: VelocityCommand::new(0.2, 0.0),
            };
            std::hint::black_box(orca.command(&state, obstacles));
            let t2 = Instant::now();
            orca_depth.push((t1 - t0).as_secs_f64());
            orca_dec.push((t2 - t1).as_secs_f64());
            obstacle_count += obstacles.len();
            for (_, robot, times) in value_robots.iter_mut() {
                if let Ok(robot) = robot {
                    let t0 = Instant::now();
                    std::hint::black_box(robot.command(&state, obstacles));
                    times.push(t0.elapsed().as_secs_f64());
                }
            }
        }
    }
    let ms = |v: &mut Vec<f64>| median(v) * 1e3;
    let (rbd, rbc) = (ms(&mut rb_depth), ms(&mut rb_dec));
    let (od, oc) = (ms(&mut orca_depth), ms(&mut orca_dec));
    let rb_total = rbd + rbc;
    let row = |method: &str, d: f64, c: f64| RuntimeRow {
        method: method.to_string(),
        available: true,
        note: None,
        depth_ms: Some(d),
        decision_ms: Some(c),
        total_ms: Some(d + c),
        ratio_to_rb: (rb_total > 0.0).then(|| (d + c) / rb_total),
        total_on_platform_ms: Some((d + c) * args.platform_factor),
    };
    let missing = |method: &str, why: &str| RuntimeRow {
        method: method.to_string(),
        available: false,
        note: Some(why.to_string()),
        depth_ms: None,
        decision_ms: None,
        total_ms: None,
        ratio_to_rb: None,
        total_on_platform_ms: None,
    };
    let mut rows = vec![
        row("MORP-RB", rbd, rbc),
        match &il {
            Ok(_) => row("MORP-IL", rbd, ms(&mut il_dec)),
            Err(why) => missing("MORP-IL", &format!("not available: {why}")),
        },
        row("ORCA (depth detection)", od, oc),
    ];
    for (name, robot, times) in value_robots.iter_mut() {
        rows.push(match robot {
            Ok(_) => row(name, od, ms(times)),
            Err(why) => missing(name, &format!("not available: {why}")),
        });
    }
    Ok(RuntimeReport {
        frames: frames.len(),
        reps: args.reps,
        width_px: intr.width,
        height_px: intr.height,
        platform_factor: args.platform_factor,
        mean_obstacles: obstacle_count as f64 / (frames.len() * args.reps) as f64,
        rows,
    })
}

/// The report as a markdown table.
pub fn markdown(r: &RuntimeReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Per-step compute, medians over {} frames x {} reps ({}x{}); platform factor {}; {:.1} obstacles \
         detected per frame.\n",
        r.frames, r.reps, r.width_px, r.height_px, r.platform_factor, r.mean_obstacles
    );
    let _ = writeln!(
        s,
        "| method | depth (ms) | decision (ms) | total (ms) | ratio to MORP-RB | total x platform (ms) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    let f = |v: Option<f64>, p: usize| v.map(|x| format!("{x:.p$}")).unwrap_or_else(|| "-".into());
    for row in &r.rows {
        if row.available {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                row.method,
                f(row.depth_ms, 3),
                f(row.decision_ms, 4),
                f(row.total_ms, 3),
                f(row.ratio_to_rb, 1),
                f(row.total_on_platform_ms, 2)
            );
        } else {
            let why = row.note.as_deref().unwrap_or("not available");
            let _ = writeln!(s, "| {} | {why} | | | | |", row.method);
        }
    }
    s
}

pub fn run(args: &RuntimeArgs, cfg: &Config) -> anyhow::Result<()> {
    let report = measure(cfg, args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", markdown(&report));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a small camera: every available row has numbers, the ratio of MORP-RB to itself is 1,
    /// the platform column is the total times the factor, and the table names every method.
    #[test]
    fn report_has_every_method_and_consistent_columns() {
        let mut cfg = Config::default();
        cfg.camera.width_px = 106;
        cfg.camera.height_px = 60;
        let args = RuntimeArgs {
            frames: 3,
            reps: 1,
            platform_factor: 4.0,
            seed: 1,
            data: "/nonexistent".into(),
            json: false,
            cadrl: None,
            sarl: Some("/nonexistent/sarl.safetensors".into()),
        };
        let r = measure(&cfg, &args).unwrap();
        assert_eq!(r.frames, 3);
        let rb = &r.rows[0];
        assert!((rb.ratio_to_rb.unwrap() - 1.0).abs() < 1e-12);
        for row in r.rows.iter().filter(|r| r.available) {
            let t = row.total_ms.unwrap();
            assert!((row.depth_ms.unwrap() + row.decision_ms.unwrap() - t).abs() < 1e-12);
            assert!((row.total_on_platform_ms.unwrap() - 4.0 * t).abs() < 1e-9);
        }
        let md = markdown(&r);
        for m in ["MORP-RB", "MORP-IL", "ORCA", "CADRL", "SARL", "not available"] {
            assert!(md.contains(m), "{m} missing from\n{md}");
        }
        // A model that is not there: its row says which file.
        let sarl = r.rows.iter().find(|r| r.method.starts_with("SARL")).unwrap();
        assert!(
            !sarl.available && sarl.note.as_deref().unwrap().contains("/nonexistent/sarl"),
            "{sarl:?}"
        );
        // A loadable model: timed like the others.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.safetensors");
        let net = crate::nav::policy::value::net::ValueNet::init(
            crate::nav::policy::value::net::ValueMeta::crowdnav(ValueKind::Cadrl, "test"),
            1,
        )
        .unwrap();
        crate::app::train::rl::save_value_model(&net, &path).unwrap();
        let r = measure(
            &cfg,
            &RuntimeArgs {
                cadrl: Some(path),
                ..args.clone()
            },
        )
        .unwrap();
        let cadrl = r.rows.iter().find(|r| r.method.starts_with("CADRL")).unwrap();
        assert!(cadrl.available && cadrl.decision_ms.unwrap() >= 0.0, "{cadrl:?}");
        assert!(measure(&cfg, &RuntimeArgs { frames: 0, ..args }).is_err());
    }
}
