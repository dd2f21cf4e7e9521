//! `dpoom run`: the console on the chosen backend, or a headless run that prints a summary.
//!
//! Headless runs use the lockstep runner ([`crate::app::episode`]): simulated time as fast as the
//! machine allows, deterministic for a seed. The console runs the same stack in real time.
//!
//! `--record` records the session from the start ([`crate::app::recorder`]): headless, the
//! controller is wrapped in a [`RecordingController`] that taps every sensor batch and decision
//! (with [`Backpressure::Block`]: simulated time waits for the disk, so the log is complete).

use std::collections::BTreeMap;

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::app::autonomy::Autonomy;
use crate::app::episode::{run_episode, Controller, EpisodeParams, Outcome, RobotState, SensorBatch};
use crate::app::foxglove_ws::{exposure_warning, FoxgloveServer, LiveEvent, LiveStream, ServerInfo};
use crate::app::recorder::session::{session_meta, Backpressure, RecordSink, RecordingReport};
use crate::app::recorder::tap::StackTap;
use crate::app::recorder::RecorderParams;
use crate::app::recorder::{RecordOutput, SessionMeta};
use crate::app::telemetry::{Command, LocalPolicyKind, LogLevel, SlamMode, Telemetry};
use crate::app::worlds::load_scenario_with_people;
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::hw::{DepthFrame, VelocityCommand};
use crate::nav::depth::{CameraMount, Intrinsics};
use crate::nav::geom::Pose2;
use crate::nav::grid::OccupancyGrid;
use crate::nav::planner::PlanningMap;
use std::sync::Arc;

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
    /// The local policy at start: rb (MORP-RB) or il (MORP-IL, the `il.model` file); the
    /// console switches live with `i`.
    #[arg(long, value_enum, default_value_t = PolicyChoice::Rb)]
    pub policy: PolicyChoice,
    /// Backend: `sim` (default) or `robot` (needs the hardware features).
    #[arg(long, default_value = "sim")]
    pub backend: String,
    /// Robot backend: serial device of the wheel motors (overrides `dynamixel.port`).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Robot backend: play this RealSense `.bag` recording instead of the live camera.
    #[arg(long, value_name = "FILE")]
    pub camera_bag: Option<std::path::PathBuf>,
    /// Console: SLAM's mode at start. Default: localization when there is a map (`--map`, or
    /// the simulated world's own, which stands for a map saved on an earlier visit), mapping
    /// otherwise. The console switches live (`Y` / `y`).
    #[arg(long, value_enum, value_name = "MODE")]
    pub slam: Option<SlamChoice>,
    /// Console: a saved map to localize in (ROS map_server `.yaml`, or `.pgm`/`.png`).
    #[arg(long, value_name = "FILE")]
    pub map: Option<std::path::PathBuf>,
    /// Colours in the console (NO_COLOR is honoured in `auto`).
    #[arg(long, value_enum, default_value_t = crate::app::ui::theme::ColorChoice::Auto)]
    pub color: crate::app::ui::theme::ColorChoice,
    #[command(flatten)]
    pub record: RecordArgs,
    #[command(flatten)]
    pub live: crate::app::foxglove_ws::FoxgloveArgs,
}

/// SLAM's mode when the console starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SlamChoice {
    Mapping,
    Localization,
}

/// The local policy a run starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PolicyChoice {
    #[default]
    Rb,
    Il,
}

/// Installs MORP-IL from `il.model` in `stack` and, when `choice` asks for it, switches to it.
/// Asking for IL without a usable model is an error; otherwise a missing model is only reported
/// (MORP-RB drives, and switching to IL is refused with the reason).
pub fn install_il(stack: &mut Autonomy, cfg: &Config, choice: PolicyChoice) -> anyhow::Result<Option<String>> {
    match crate::app::train::load_il_policy(cfg) {
        Ok(il) => {
            stack.set_il_policy(Box::new(il));
            if choice == PolicyChoice::Il {
                if let Some(refused) = stack.handle(&Command::SetLocalPolicy(LocalPolicyKind::Il), 0.0) {
                    anyhow::bail!("{refused}");
                }
            }
            Ok(None)
        }
        Err(e) if choice == PolicyChoice::Il => Err(e.context("--policy il")),
        Err(e) => Ok(Some(format!("MORP-IL unavailable ({e:#}); MORP-RB drives"))),
    }
}

/// How depth frames are recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthRecording {
    /// None.
    Off,
    /// At `recorder.depth_rate_hz`, downsampled by `recorder.depth_downsample`.
    Throttled,
    /// Every decided frame at full resolution (32FC1), for `dpoom replay --rerun`.
    Full,
}

/// The recording flags of `dpoom run`.
#[derive(Debug, Clone, Args, Default)]
pub struct RecordArgs {
    /// Record the session to `DIR/dpoom-YYYYMMDD-HHMMSS.mcap` from the start (the console's
    /// `r` key toggles it too).
    #[arg(long)]
    pub record: bool,
    /// Folder for recordings (overrides `recorder.dir`).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<std::path::PathBuf>,
    /// Depth frames in the recording (default: as `recorder.depth_full` says, else throttled).
    #[arg(long, value_enum, value_name = "MODE")]
    pub record_depth: Option<DepthRecording>,
}

impl RecordArgs {
    /// The recorder parameters after the flags.
    pub fn params(&self, base: &RecorderParams) -> RecorderParams {
        let mut p = base.clone();
        if let Some(dir) = &self.log_dir {
            p.dir = dir.clone();
        }
        match self.record_depth {
            Some(DepthRecording::Off) => {
                p.depth_full = false;
                p.depth_rate_hz = 0.0;
            }
            Some(DepthRecording::Throttled) => p.depth_full = false,
            Some(DepthRecording::Full) => p.depth_full = true,
            None => {}
        }
        p
    }
}

/// The headless controller with the recorder tapped in: every sensor batch and decision is
/// also sent to the recorder. Decisions and poses are exactly those of the wrapped stack.
pub struct RecordingController<'a> {
    pub inner: &'a mut Autonomy,
    pub sink: &'a RecordSink,
    pub tap: StackTap,
    cfg: &'a Config,
    map: Arc<OccupancyGrid>,
    battery_v: Option<f64>,
    true_pose: Pose2,
    decisions: u64,
    last_plan_error: Option<String>,
}

impl<'a> RecordingController<'a> {
    pub fn new(inner: &'a mut Autonomy, sink: &'a RecordSink, cfg: &'a Config, map: Arc<OccupancyGrid>) -> Self {
        Self {
            inner,
            sink,
            tap: StackTap::new(cfg, &cfg.recorder),
            cfg,
            map,
            battery_v: None,
            true_pose: Pose2::IDENTITY,
            decisions: 0,
            last_plan_error: None,
        }
    }

    pub fn with_params(mut self, params: &RecorderParams) -> Self {
        self.tap = StackTap::new(self.cfg, params);
        self
    }
}

impl Controller for RecordingController<'_> {
    fn on_sensors(&mut self, batch: &SensorBatch<'_>, true_pose: Pose2) {
        self.inner.on_sensors(batch, true_pose);
        self.true_pose = true_pose;
        if let Some(w) = &batch.wheels {
            self.tap.on_wheels(self.sink, w);
        }
        for s in batch.imu {
            self.tap.on_imu(self.sink, s);
        }
        self.battery_v = batch.battery_v;
    }

    fn decide(&mut self, frame: &DepthFrame, state: &RobotState) -> VelocityCommand {
        let d = self.inner.decide_state(frame, state);
        self.decisions += 1;
        self.tap.on_frame_ref(self.sink, frame);
        let plan_error = self.inner.plan_failure().map(|e| e.to_string());
        if plan_error != self.last_plan_error {
            if let Some(e) = &plan_error {
                self.tap
                    .log(self.sink, state.stamp_s, LogLevel::Warn, format!("no path: {e}"));
            }
            self.last_plan_error = plan_error;
        }
        let mut t = Telemetry::empty("sim");
        t.stamp_s = state.stamp_s;
        t.pose = state.pose;
        t.true_pose = Some(self.true_pose);
        t.velocity = state.velocity;
        t.command = d.cmd;
        t.commander = d.commander;
        t.local_policy = self.inner.local_policy();
        t.estop = self.inner.estop();
        t.slam_mode = SlamMode::Mapping;
        t.localized = true;
        t.battery_v = self.battery_v;
        t.battery_warn_v = self.cfg.sim.battery.warn_v;
        t.battery_full_v = self.cfg.sim.battery.full_v;
        t.battery_empty_v = self.cfg.sim.battery.empty_v;
        t.blocker = d.blocker.clone();
        t.goal = self.inner.goal();
        t.path = self.tap.path(self.inner.path());
        t.distance_remaining_m = t.goal.map(|g| g.distance_to(&state.pose));
        t.eta_s = t
            .distance_remaining_m
            .map(|d| d / self.cfg.robot.max_linear_mps.max(1e-3));
        t.map = Some(self.map.clone());
        t.map_revision = self.map.revision();
        t.lanes = d.lanes;
        t.max_step_mm = self.inner.max_step_mm();
        t.footprint_length_m = self.cfg.robot.footprint_length_m;
        t.footprint_width_m = self.cfg.robot.footprint_width_m;
        t.rates = Vec::new();
        self.tap.on_decision(self.sink, t);
        d.cmd
    }

    fn pose_estimate(&self, true_pose: Pose2) -> Pose2 {
        self.inner.pose_estimate(true_pose)
    }

    fn depth_pixels(&mut self, intrinsics: &Intrinsics, mount: &CameraMount) -> Option<Vec<u32>> {
        self.inner.depth_pixels(intrinsics, mount)
    }
}

/// Starts a recording for a run on `world` and writes its first log line.
pub fn start_recording(
    cfg: &Config,
    params: &RecorderParams,
    backend: &str,
    world: &str,
    policy: Backpressure,
) -> anyhow::Result<RecordSink> {
    start_sink(cfg, params, backend, world, policy, true, Vec::new())
}

/// The session's metadata: the config, the backend and world, and how depth is recorded.
pub fn recording_meta(cfg: &Config, params: &RecorderParams, backend: &str, world: &str) -> SessionMeta {
    // The flags may override the configured recorder (config_toml holds the file's values).
    let depth = if params.depth_full {
        "full (every decided frame, 32FC1)".to_string()
    } else if params.depth_rate_hz > 0.0 {
        format!(
            "throttled ({} Hz, 1/{} size, {})",
            params.depth_rate_hz,
            params.depth_downsample,
            params.depth_encoding.name()
        )
    } else {
        "off".to_string()
    };
    session_meta(
        cfg,
        backend,
        world,
        &[("seed", cfg.sim.seed.to_string()), ("depth_recording", depth)],
    )
}

/// A recorder thread writing the session file (when `file`) and handing every message to
/// `outputs` (the live Foxglove stream): each message is built once for all of them.
pub fn start_sink(
    cfg: &Config,
    params: &RecorderParams,
    backend: &str,
    world: &str,
    policy: Backpressure,
    file: bool,
    outputs: Vec<Box<dyn RecordOutput>>,
) -> anyhow::Result<RecordSink> {
    params.validate()?;
    let meta = recording_meta(cfg, params, backend, world);
    let sink = RecordSink::start_with(file.then_some((params.dir.as_path(), &meta)), outputs, params, policy)
        .with_context(|| format!("starting the recording in {}", params.dir.display()))?;
    Ok(sink)
}

/// `--foxglove ADDR` for a run that records from start to end (headless): binds the live
/// stream's server, whose [`FoxgloveServer::output`] goes to the run's one recorder (see
/// [`start_sink`]), so each message is built once for the file and the stream.
pub fn start_live_server(
    addr: std::net::SocketAddr,
    cfg: &Config,
    params: &RecorderParams,
    backend: &str,
    world: &str,
    on_event: impl Fn(&LiveEvent) + Send + Sync + 'static,
) -> anyhow::Result<FoxgloveServer> {
    let meta = live_meta(addr, cfg, params, backend, world);
    let server = FoxgloveServer::start(addr, &ServerInfo::from_session(&meta), &cfg.foxglove, on_event)?;
    Ok(announced(server.local_addr(), server))
}

/// `--foxglove ADDR` for the console, whose recording comes and goes: the server with a
/// recorder thread of its own ([`LiveStream`]), which never waits for a slow client.
pub fn start_live_stream(
    addr: std::net::SocketAddr,
    cfg: &Config,
    params: &RecorderParams,
    backend: &str,
    world: &str,
    on_event: impl Fn(&LiveEvent) + Send + Sync + 'static,
) -> anyhow::Result<LiveStream> {
    let meta = live_meta(addr, cfg, params, backend, world);
    let live = LiveStream::start(addr, &meta, params, &cfg.foxglove, Backpressure::Drop, on_event)?;
    Ok(announced(live.local_addr(), live))
}

/// Says where the stream is (the port actually bound, for `:0`).
fn announced<T>(bound: std::net::SocketAddr, live: T) -> T {
    eprintln!("dpoom: streaming to Foxglove on ws://{bound}");
    live
}

/// The stream's session metadata, after the warning for an address other machines can reach.
fn live_meta(
    addr: std::net::SocketAddr,
    cfg: &Config,
    params: &RecorderParams,
    backend: &str,
    world: &str,
) -> SessionMeta {
    if let Some(w) = exposure_warning(&addr) {
        eprintln!("dpoom: {w}");
    }
    recording_meta(cfg, params, backend, world)
}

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
    /// The session file, when `--record` was given.
    pub recording: Option<RecordingReport>,
}

pub fn run(args: &RunArgs, mut cfg: Config) -> anyhow::Result<()> {
    if let Some(w) = &args.world {
        cfg.sim.world = w.clone();
    }
    if let Some(s) = args.seed {
        cfg.sim.seed = s;
    }
    cfg.validate()?;
    if args.backend == "robot" {
        return crate::app::backend_robot::run_robot(args, &cfg);
    }
    if args.backend != "sim" {
        anyhow::bail!("backend `{}` is unknown (known: sim, robot)", args.backend);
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
    let map_for_record = map.clone();
    let mut sim = Simulator::new(&cfg, scenario).context("building the simulator")?;
    let mut controller = Autonomy::new(&cfg).context("building the control stack")?;
    if let Some(note) = install_il(&mut controller, &cfg, args.policy)? {
        if !args.json {
            eprintln!("{note}");
        }
    }
    controller.set_planning_map(Some(PlanningMap::new(map, &cfg.planner)));
    let params = EpisodeParams {
        max_time_s: args.duration_s,
        platform_factor: 0.0,
        stop_on_collision: false,
        full_frames: args.full_frames,
        ..EpisodeParams::default()
    };
    let people = sim.people().len();
    let record_params = args.record.params(&cfg.recorder);
    let live = match args.live.foxglove {
        Some(addr) => Some(start_live_server(
            addr,
            &cfg,
            &record_params,
            &args.backend,
            &cfg.sim.world,
            |e| eprintln!("dpoom: {e}"),
        )?),
        None => None,
    };
    let (result, recording) = if args.record.record || live.is_some() {
        let outputs: Vec<Box<dyn RecordOutput>> = live
            .iter()
            .map(|l| Box::new(l.output()) as Box<dyn RecordOutput>)
            .collect();
        let sink = start_sink(
            &cfg,
            &record_params,
            &args.backend,
            &cfg.sim.world,
            Backpressure::Block,
            args.record.record,
            outputs,
        )?;
        let map = Arc::new(map_for_record);
        let result = {
            let mut rc = RecordingController::new(&mut controller, &sink, &cfg, map).with_params(&record_params);
            rc.tap.log(
                &sink,
                0.0,
                LogLevel::Info,
                format!("headless run on {} seed {}", cfg.sim.world, cfg.sim.seed),
            );
            let r = run_episode(&mut sim, &mut rc, goal, &params);
            rc.tap.log(
                &sink,
                r.sim_s,
                LogLevel::Info,
                format!(
                    "run ended: {:?} after {:.2} s, {:.2} m",
                    r.outcome, r.sim_s, r.path_length_m
                ),
            );
            r
        };
        let report = sink.stop();
        if let Some(e) = &report.error {
            eprintln!("dpoom: recording failed: {e} (the file reads up to its last flush)");
        }
        if let Some(server) = live {
            let st = server.shutdown();
            eprintln!(
                "dpoom: Foxglove stream: {} connections, {} messages sent, {} dropped",
                st.connections, st.sent, st.dropped
            );
        }
        (result, args.record.record.then_some(report))
    } else {
        (run_episode(&mut sim, &mut controller, goal, &params), None)
    };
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
        recording,
    };
    use std::fmt::Write as _;
    let mut out = String::new();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        writeln!(
            out,
            "world {} seed {}: {:.1} s simulated in {:.2} s ({:.0}x real time)",
            summary.world, summary.seed, summary.sim_s, summary.wall_s, summary.realtime_factor
        )?;
        writeln!(
            out,
            "distance {:.2} m, outcome {:?}, goal reached: {}",
            summary.distance_m, summary.outcome, summary.goal_reached
        )?;
        if let Some(c) = &summary.collision {
            writeln!(out, "collision: {c}")?;
        }
        for (k, v) in &summary.rates_hz {
            writeln!(out, "  {k:<8} {v:7.1} Hz")?;
        }
        if let Some(r) = &summary.recording {
            writeln!(
                out,
                "recorded {} messages to {} ({} dropped{})",
                r.messages,
                r.path,
                r.dropped,
                r.error.as_deref().map(|e| format!("; failed: {e}")).unwrap_or_default()
            )?;
        }
    }
    crate::app::cli::print_summary(&out)
}
