//! The console's runtime: the robot side as tokio tasks, and the UI.
//!
//! Tasks and channels:
//! - backend (a blocking thread): runs the simulator in real time, publishes the newest depth
//!   frame (`watch`: stale frames are overwritten), odometry/IMU (bounded `mpsc`, drops counted)
//!   and ground truth; applies the newest command; stops the wheels on e-stop, on a stale command
//!   and when it ends.
//! - control: MORP and the policy on every frame through [`Autonomy`], operator commands, the
//!   telemetry snapshot for the UI (`watch`: the UI only ever sees the newest).
//! - UI: the terminal loop; it sends [`Command`]s through a bounded channel and shows the robot
//!   side's log lines (bounded `mpsc`, dropped when full).
//! - recorder (a thread, while recording: `--record` or the `r` key): the control task taps its
//!   sensors, frames, decisions and operator commands into a [`RecordSink`] with `try_send`, so a
//!   slow disk drops messages (counted, shown in the status bar) instead of delaying a decision;
//!   a recorder error is logged, stops the recording and leaves the robot running.
//! - supervisor (this function): if any task fails or panics, it engages the e-stop at once
//!   (the backend checks it every physics slice, 5 ms), reports why on screen, and keeps the UI
//!   up so the operator can read it; quitting stops the robot, then restores the terminal.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use anyhow::Context;
use tokio::sync::{mpsc, watch};

use crate::app::autonomy::Autonomy;
use crate::app::backend::{run_sim_backend, BackendOutputs, SensorMsg, Shared, SimTruth, StampedCommand};
use crate::app::foxglove_ws::LiveStream;
use crate::app::pose_source::PoseSource;
use crate::app::rates::RateMeter;
use crate::app::recorder::session::{Backpressure, RecordSink};
use crate::app::recorder::tap::{PathPoses, StackTap};
use crate::app::recorder::RecorderParams;
use crate::app::run::{RunArgs, SlamChoice};
use crate::app::slam_task::{SlamInput, SlamLink, SlamSnapshot, SlamStart, SlamWorker};
use crate::app::telemetry::{Blocker, Command, DepthThumbnail, LogLevel, LogLine, Telemetry};
use crate::app::worlds::{load_scenario_with_people, true_map};
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::hw::{DepthFrame, VelocityCommand};
use crate::nav::geom::Pose2;
use crate::nav::grid::OccupancyGrid;

pub fn run_console_on_sim(args: &RunArgs, cfg: Config) -> anyhow::Result<()> {
    let scenario = load_scenario_with_people(&cfg.sim.world, cfg.sim.seed, cfg.sim.people_count)
        .with_context(|| format!("loading world `{}`", cfg.sim.world))?;
    // The world's true map stands for a map saved on an earlier visit: by default the console
    // localizes in it from the known start pose (`--slam mapping` maps from scratch instead).
    let world_map = Arc::new(true_map(&scenario.world, &cfg.robot));
    let known = KnownStart {
        pose: scenario.start,
        map: world_map,
        origin: format!("the map of world `{}`", cfg.sim.world),
    };
    let slam = slam_start(args, Some(known))?;
    let sim = Simulator::new(&cfg, scenario).context("building the simulator")?;
    let backend = ConsoleBackend {
        label: "sim".into(),
        world: cfg.sim.world.clone(),
        has_truth: true,
        task: Box::new(move |commands, out, shared| run_sim_backend(sim, commands, out, shared)),
    };
    run_console(args, cfg, backend, slam)
}

/// The robot side the console drives: a blocking function that runs the backend until
/// `shared.shutdown` is set, publishing through [`BackendOutputs`].
pub type BackendTask =
    Box<dyn FnOnce(watch::Receiver<StampedCommand>, BackendOutputs, Arc<Shared>) -> anyhow::Result<()> + Send>;

/// What the console runs on.
pub struct ConsoleBackend {
    /// `sim` or `robot`, shown in the status bar and recorded.
    pub label: String,
    /// The simulated world, or the hardware's description, for the recording's metadata.
    pub world: String,
    /// Whether the backend publishes ground truth (the simulator): only then are true poses
    /// shown and recorded.
    pub has_truth: bool,
    pub task: BackendTask,
}

/// A map and a start pose known before SLAM starts (the simulator's world and start).
pub struct KnownStart {
    pub pose: Pose2,
    pub map: Arc<OccupancyGrid>,
    pub origin: String,
}

/// How SLAM starts in the console:
/// - `--map FILE`: localization in that map, from the known start pose if there is one (the
///   simulator), else global localization (the operator can give a pose estimate with `p`);
/// - `--slam mapping`: mapping from scratch, from the known start pose or the origin;
/// - otherwise: localization in the known map (the simulator's world), or mapping when there is
///   none (the robot without `--map`).
pub fn slam_start(args: &RunArgs, known: Option<KnownStart>) -> anyhow::Result<SlamStart> {
    let from = known.as_ref().map(|k| k.pose);
    let initial = from.map(|p| (p, KNOWN_START_SIGMA.0, KNOWN_START_SIGMA.1));
    if let Some(path) = &args.map {
        if args.slam == Some(SlamChoice::Mapping) {
            anyhow::bail!(
                "--map {} localizes in a saved map; leave out --slam mapping (switch live with y)",
                path.display()
            );
        }
        let loaded = crate::app::maps::load_map(path).with_context(|| format!("loading the map {}", path.display()))?;
        return Ok(SlamStart::Localizing {
            map: Arc::new(loaded.grid),
            origin: path.display().to_string(),
            initial,
        });
    }
    match (args.slam, known) {
        (Some(SlamChoice::Mapping), _) | (None, None) => Ok(SlamStart::Mapping {
            from: from.unwrap_or(Pose2::IDENTITY),
        }),
        (_, Some(k)) => Ok(SlamStart::Localizing {
            map: k.map,
            origin: k.origin,
            initial,
        }),
        (Some(SlamChoice::Localization), None) => {
            anyhow::bail!("--slam localization needs a map to localize in: give it with --map FILE")
        }
    }
}

/// Spread of a known start pose (the simulator's), meters and radians.
const KNOWN_START_SIGMA: (f64, f64) = (0.05, 0.03);

/// The console on `backend` with SLAM started as `slam` (see [`slam_start`]).
pub fn run_console(args: &RunArgs, cfg: Config, backend: ConsoleBackend, slam: SlamStart) -> anyhow::Result<()> {
    run_console_with_log(args, cfg, backend, slam, mpsc::channel::<LogLine>(256))
}

/// [`run_console`] with the log channel made by the caller (a backend that logs its own
/// events, like the robot's camera health, sends into the same pane).
pub fn run_console_with_log(
    args: &RunArgs,
    cfg: Config,
    backend: ConsoleBackend,
    slam: SlamStart,
    (log_tx, log_rx): (mpsc::Sender<LogLine>, mpsc::Receiver<LogLine>),
) -> anyhow::Result<()> {
    let mut autonomy = Autonomy::new(&cfg).context("building the control stack")?;
    // MORP-IL is loaded here too (a file read), once; the operator switches to it live (`i`).
    let il_note = crate::app::run::install_il(&mut autonomy, &cfg, args.policy)?;
    // The likelihood field and the planning map of a building map take a while: build them
    // here, before the tasks start, not on the control loop.
    let (link, worker, slam_rx) = crate::app::slam_task::start(&cfg, &slam, None, Some(log_tx.clone()))?;
    let stack = Stack {
        autonomy,
        il_note,
        slam: SlamSide {
            link,
            rx: slam_rx,
            initial: slam.initial_pose(),
        },
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting tokio")?;
    // `--foxglove`: bound now, so a taken port is an error before the screen opens.
    let live = match args.live.foxglove {
        Some(addr) => {
            let (log, t0) = (log_tx.clone(), std::time::Instant::now());
            let params = args.record.params(&cfg.recorder);
            Some(crate::app::run::start_live_stream(
                addr,
                &cfg,
                &params,
                &backend.label,
                &backend.world,
                move |e| {
                    let _ = log.try_send(LogLine {
                        stamp_s: t0.elapsed().as_secs_f64(),
                        level: LogLevel::Info,
                        text: format!("Foxglove: {e}"),
                    });
                },
            )?)
        }
        None => None,
    };
    rt.block_on(console_main(
        args.clone(),
        cfg,
        backend,
        stack,
        worker,
        (log_tx, log_rx),
        live,
    ))
}

/// The control stack, built before the tasks start, and what loading MORP-IL had to say.
struct Stack {
    autonomy: Autonomy,
    il_note: Option<String>,
    slam: SlamSide,
}

/// The control task's end of SLAM.
struct SlamSide {
    link: SlamLink,
    rx: watch::Receiver<Arc<SlamSnapshot>>,
    initial: Pose2,
}

/// Channels between the tasks, created once.
struct Wiring {
    shared: Arc<Shared>,
    cmd_tx: watch::Sender<StampedCommand>,
    frame_rx: watch::Receiver<Option<Arc<DepthFrame>>>,
    sensor_rx: mpsc::Receiver<SensorMsg>,
    truth_rx: watch::Receiver<Arc<SimTruth>>,
    telemetry_tx: watch::Sender<Arc<Telemetry>>,
    op_rx: mpsc::Receiver<Command>,
    fault_rx: watch::Receiver<Option<String>>,
    log_tx: mpsc::Sender<LogLine>,
}

async fn console_main(
    args: RunArgs,
    cfg: Config,
    backend: ConsoleBackend,
    stack: Stack,
    slam_worker: SlamWorker,
    (log_tx, log_rx): (mpsc::Sender<LogLine>, mpsc::Receiver<LogLine>),
    live: Option<LiveStream>,
) -> anyhow::Result<()> {
    let shared = Arc::new(Shared::default());
    let (cmd_tx, cmd_rx) = watch::channel(StampedCommand {
        stamp_s: f64::NEG_INFINITY,
        cmd: VelocityCommand::STOP,
    });
    let (frame_tx, frame_rx) = watch::channel(None);
    let (sensor_tx, sensor_rx) = mpsc::channel(4096);
    let (truth_tx, truth_rx) = watch::channel(Arc::new(SimTruth::default()));
    let (telemetry_tx, telemetry_rx) = watch::channel(Arc::new(Telemetry::empty(&backend.label)));
    let (op_tx, op_rx) = mpsc::channel::<Command>(64);
    let (fault_tx, fault_rx) = watch::channel::<Option<String>>(None);

    let backend_shared = shared.clone();
    let ConsoleBackend {
        label,
        world,
        has_truth,
        task,
    } = backend;
    let backend = tokio::task::spawn_blocking(move || {
        task(
            cmd_rx,
            BackendOutputs {
                frames: frame_tx,
                sensors: sensor_tx,
                truth: truth_tx,
            },
            backend_shared,
        )
    });
    let slam = tokio::task::spawn_blocking(move || slam_worker.run());
    let wiring = Wiring {
        shared: shared.clone(),
        cmd_tx,
        frame_rx,
        sensor_rx,
        truth_rx,
        telemetry_tx,
        op_rx,
        fault_rx,
        log_tx,
    };
    let recording = Recording {
        params: args.record.params(&cfg.recorder),
        start: args.record.record,
        world,
        backend: label.clone(),
        has_truth,
        live,
    };
    let control = tokio::spawn(control_task(cfg.clone(), wiring, stack, recording));
    let ui_opts = crate::app::ui::terminal::ConsoleOptions {
        config: cfg.console.clone(),
        color: crate::app::ui::theme::ColorMode::from_env(args.color),
    };
    // The UI future stays on this thread (it holds non-Send terminal state); the robot side runs
    // on the runtime's workers, so a busy screen never delays a decision.
    let ui = crate::app::ui::terminal::run_console(ui_opts, telemetry_rx, op_tx, log_rx);

    // Supervise: the UI ends the session; any other task ending first is a fault.
    tokio::pin!(backend);
    tokio::pin!(control);
    tokio::pin!(slam);
    tokio::pin!(ui);
    let mut backend_done = false;
    let mut control_done = false;
    let mut slam_done = false;
    // A task that ends stops the robot and tells the control task (and so the screen) why.
    let task_ended = |task: &str, r: Result<anyhow::Result<()>, tokio::task::JoinError>| {
        shared.estop.store(true, Ordering::SeqCst);
        let why = describe_end(task, r.map_err(anyhow::Error::from).and_then(|x| x));
        let _ = fault_tx.send(Some(why.clone()));
        why
    };
    let ui_result = loop {
        tokio::select! {
            r = &mut ui => break r,
            r = &mut slam, if !slam_done => {
                slam_done = true;
                task_ended("SLAM", r);
            }
            r = &mut backend, if !backend_done => {
                backend_done = true;
                task_ended("backend", r);
            }
            r = &mut control, if !control_done => {
                control_done = true;
                // The control task publishes telemetry; with it gone, say so directly.
                eprintln!("dpoom: {}", task_ended("control", r));
            }
        }
    };
    shared.estop.store(true, Ordering::SeqCst);
    shared.shutdown.store(true, Ordering::SeqCst);
    if !backend_done {
        let _ = backend.await;
    }
    if !control_done {
        control.abort();
    }
    ui_result
}

fn describe_end(task: &str, r: anyhow::Result<()>) -> String {
    match r {
        Ok(()) => format!("{task} task stopped unexpectedly; robot stopped"),
        Err(e) => format!("{task} task failed: {e:#}; robot stopped"),
    }
}

/// How the control task records.
struct Recording {
    params: RecorderParams,
    /// Start at once (`--record`).
    start: bool,
    world: String,
    backend: String,
    has_truth: bool,
    /// The live Foxglove stream (`--foxglove`), for the whole session; the control task takes
    /// it into [`Sinks`] at start.
    live: Option<LiveStream>,
}

/// The recording (toggled by the operator) and the live stream (the whole session): fed by the
/// same calls, each through a tap of its own (own throttles and on-change state, so a
/// recording started mid-session gets its own goal, path and map).
#[derive(Default)]
struct Sinks {
    rec: Option<Active>,
    live: Option<(LiveStream, StackTap)>,
}

impl Sinks {
    /// Each sink with its tap.
    fn each(&mut self) -> impl Iterator<Item = (&RecordSink, &mut StackTap)> {
        let rec = self.rec.iter_mut().map(|a| (&a.sink, &mut a.tap));
        rec.chain(self.live.iter_mut().map(|(l, tap)| (l.sink(), tap)))
    }

    fn any(&self) -> bool {
        self.rec.is_some() || self.live.is_some()
    }
}

/// A running recording as the control task holds it.
struct Active {
    sink: RecordSink,
    tap: StackTap,
}

impl Active {
    /// The status bar's text: the file, and the losses if any.
    fn label(&self) -> String {
        let lost = self.tap.lost;
        if lost == 0 {
            self.sink.file_name()
        } else {
            format!("{} ({lost} dropped)", self.sink.file_name())
        }
    }
}

/// Sends a log line to the console (dropped if its queue is full: the UI is only slow), to the
/// recording and to the live stream.
fn log_line(w: &Wiring, sinks: &mut Sinks, stamp_s: f64, level: LogLevel, text: String) {
    for (sink, tap) in sinks.each() {
        tap.log(sink, stamp_s, level, text.clone());
    }
    let _ = w.log_tx.try_send(LogLine { stamp_s, level, text });
}

/// Starts recording; a failure is logged and recording stays off.
fn start_recording(cfg: &Config, r: &Recording, w: &Wiring, sinks: &mut Sinks, now_s: f64) {
    if sinks.rec.is_some() {
        return;
    }
    match crate::app::run::start_recording(cfg, &r.params, &r.backend, &r.world, Backpressure::Drop) {
        Ok(sink) => {
            let text = format!("recording to {}", sink.path().display());
            sinks.rec = Some(Active {
                tap: StackTap::new(cfg, &r.params),
                sink,
            });
            log_line(w, sinks, now_s, LogLevel::Info, text);
        }
        Err(e) => log_line(
            w,
            sinks,
            now_s,
            LogLevel::Error,
            format!("cannot start recording: {e:#}"),
        ),
    }
}

/// Takes the live stream (if any) into the sinks, with a tap of its own.
fn start_live(cfg: &Config, r: &mut Recording, w: &Wiring, sinks: &mut Sinks, now_s: f64) {
    let Some(live) = r.live.take() else { return };
    let text = format!("streaming to Foxglove on ws://{}", live.local_addr());
    sinks.live = Some((live, StackTap::new(cfg, &r.params)));
    log_line(w, sinks, now_s, LogLevel::Info, text);
}

/// Stops recording: the file is finished on a blocking thread (it flushes and fsyncs), which
/// logs the outcome when done. `why` says why when it was not the operator.
fn stop_recording(w: &Wiring, sinks: &mut Sinks, now_s: f64, why: Option<String>) {
    let Some(a) = sinks.rec.take() else { return };
    if let Some(why) = &why {
        let _ = w.log_tx.try_send(LogLine {
            stamp_s: now_s,
            level: LogLevel::Error,
            text: format!("recording failed, stopped: {why}"),
        });
    }
    let log_tx = w.log_tx.clone();
    let lost = a.tap.lost;
    tokio::task::spawn_blocking(move || {
        let r = a.sink.stop();
        let (level, text) = match &r.error {
            Some(e) => (
                LogLevel::Error,
                format!("recording {} ended with an error: {e}", r.path),
            ),
            None => (
                if lost > 0 { LogLevel::Warn } else { LogLevel::Info },
                format!("recording saved: {} ({} messages, {lost} dropped)", r.path, r.messages),
            ),
        };
        let _ = log_tx.blocking_send(LogLine {
            stamp_s: now_s,
            level,
            text,
        });
    });
}

/// The UI's snapshot period, seconds (15 Hz: enough for a terminal over SSH).
const UI_PERIOD_S: f64 = 1.0 / 15.0;

/// One odometry or IMU sample: to the pose, the recording and SLAM, in that order.
fn take_sensor(msg: SensorMsg, pose: &mut PoseSource, sinks: &mut Sinks, slam: &SlamLink) {
    pose.on_sensor(&msg);
    for (sink, tap) in sinks.each() {
        match &msg {
            SensorMsg::Wheels(t) => tap.on_wheels(sink, t),
            SensorMsg::Imu(s) => tap.on_imu(sink, s),
        }
    }
    slam.send(SlamInput::Sensor(msg));
}

/// MORP, the policy and the telemetry snapshot, on every frame.
async fn control_task(cfg: Config, mut w: Wiring, stack: Stack, mut recording: Recording) -> anyhow::Result<()> {
    let Stack {
        mut autonomy,
        il_note,
        slam: SlamSide {
            link: mut slam,
            rx: mut slam_rx,
            initial,
        },
    } = stack;
    let mut camera_rate = RateMeter::new("camera", cfg.camera.rate_hz);
    let mut decision_rate = RateMeter::new("MORP+policy", cfg.camera.rate_hz);
    let mut ui_rate = RateMeter::new("telemetry", 15.0);
    let mut last_publish_s = f64::NEG_INFINITY;
    let mut fault: Option<String> = None;
    let mut sinks = Sinks::default();
    let mut path_poses = PathPoses::default();
    // SLAM's input drops already reported (a full queue: SLAM has fallen far behind), and when;
    // at most one line every 5 s.
    let (mut slam_drops_seen, mut slam_drops_logged_s) = (0, f64::NEG_INFINITY);
    let mut pose = PoseSource::new(&cfg, initial, slam_rx.borrow_and_update().clone());
    if let Some(p) = pose.on_slam(slam_rx.borrow().clone()) {
        autonomy
            .refresh_planning_map(p)
            .context("starting the planner thread")?;
    }
    if recording.start {
        start_recording(&cfg, &recording, &w, &mut sinks, w.shared.clock_s());
    }
    if let Some(note) = il_note {
        log_line(&w, &mut sinks, w.shared.clock_s(), LogLevel::Warn, note);
    }
    start_live(&cfg, &mut recording, &w, &mut sinks, w.shared.clock_s());
    loop {
        // A recorder that died (disk full, I/O error) stops the recording, not the robot.
        if let Some(why) = sinks
            .rec
            .as_ref()
            .filter(|a| a.sink.is_closed())
            .map(|a| a.sink.error())
        {
            let why = why.unwrap_or_else(|| "the recorder thread ended".into());
            stop_recording(&w, &mut sinks, w.shared.clock_s(), Some(why));
        }
        if let Some(why) = sinks
            .live
            .as_ref()
            .filter(|(l, _)| l.sink().is_closed())
            .map(|(l, _)| l.sink().error())
        {
            sinks.live = None;
            let why = why.unwrap_or_else(|| "its recorder thread ended".into());
            log_line(
                &w,
                &mut sinks,
                w.shared.clock_s(),
                LogLevel::Error,
                format!("Foxglove stream stopped: {why}"),
            );
        }
        tokio::select! {
            changed = w.frame_rx.changed() => {
                if changed.is_err() {
                    anyhow::bail!("the backend closed the frame channel");
                }
                let Some(frame) = w.frame_rx.borrow_and_update().clone() else { continue };
                // Samples that came before this frame go first (`select!` takes ready branches
                // in random order): SLAM then matches the frame with the odometry of its moment,
                // which matters when turning (1.8 rad/s is 2 degrees in 20 ms).
                while let Ok(msg) = w.sensor_rx.try_recv() {
                    take_sensor(msg, &mut pose, &mut sinks, &slam);
                }
                if !slam.offer_frame(&frame) {
                    anyhow::bail!("the SLAM task is gone");
                }
                let truth = w.truth_rx.borrow().clone();
                let now = frame.stamp_s;
                camera_rate.tick(now);
                let here = pose.pose();
                autonomy.set_localized(pose.slam.localized());
                let decision = autonomy.decide_frame(&frame, here, VelocityCommand::STOP, now);
                decision_rate.tick(now);
                let _ = w.cmd_tx.send(StampedCommand { stamp_s: w.shared.clock_s(), cmd: decision.cmd });
                // At most 15 Hz; the slack keeps every other 30 Hz frame (two frame periods are
                // 66.7 ms give or take the stamps' rounding, which alone made it every third).
                let publish = now - last_publish_s >= UI_PERIOD_S - 0.25 / cfg.camera.rate_hz;
                if publish || sinks.any() {
                    if publish {
                        last_publish_s = now;
                        ui_rate.tick(now);
                        let drops = slam.drops();
                        if drops > slam_drops_seen && now - slam_drops_logged_s >= 5.0 {
                            let text = format!("SLAM's queue is full: {drops} samples dropped so far");
                            (slam_drops_seen, slam_drops_logged_s) = (drops, now);
                            log_line(&w, &mut sinks, now, LogLevel::Warn, text);
                        }
                    }
                    let rates = vec![
                        camera_rate.snapshot(now),
                        decision_rate.snapshot(now),
                        pose.slam_rate.snapshot(now),
                        ui_rate.snapshot(now),
                    ];
                    let view = View {
                        pose: here,
                        slam: &pose.slam,
                        truth: recording.has_truth.then_some(&*truth),
                        rates,
                        battery_v: w.shared.battery_v(),
                        fault: fault.as_deref(),
                        backend: &recording.backend,
                    };
                    let mut t = snapshot(&cfg, &autonomy, &decision, &frame, view);
                    t.path = path_poses.poses(autonomy.path());
                    t.recording = sinks.rec.as_ref().map(Active::label);
                    for (sink, tap) in sinks.each() {
                        // The decided frame first, then the state: a rerun pairs them by time.
                        tap.on_frame(sink, &frame);
                        tap.on_decision(sink, t.clone());
                    }
                    if publish {
                        publish_ui(&w, t, &frame, &cfg);
                    }
                }
            }
            changed = slam_rx.changed() => {
                if changed.is_err() {
                    anyhow::bail!("the SLAM task is gone");
                }
                let snap = slam_rx.borrow_and_update().clone();
                if let Some(p) = pose.on_slam(snap) {
                    autonomy.refresh_planning_map(p).context("starting the planner thread")?;
                }
            }
            op = w.op_rx.recv() => {
                let Some(op) = op else { return Ok(()) };
                let now = w.shared.clock_s();
                if let Command::EStop(on) = op {
                    // The backend acts on this within one physics slice, before any frame.
                    w.shared.estop.store(on, Ordering::SeqCst);
                }
                for (sink, tap) in sinks.each() {
                    tap.on_operator(sink, now, &op);
                }
                if let Some(msg) = autonomy.handle(&op, now) {
                    log_line(&w, &mut sinks, now, LogLevel::Warn, msg);
                }
                match op {
                    Command::SetRecording(true) => start_recording(&cfg, &recording, &w, &mut sinks, now),
                    Command::SetRecording(false) => stop_recording(&w, &mut sinks, now, None),
                    Command::SetSlamMode(m) => {
                        slam.send(SlamInput::SetMode(m));
                    }
                    Command::SetInitialPose(p) => {
                        slam.send(SlamInput::SetPose(p));
                    }
                    Command::Quit => {
                        w.shared.estop.store(true, Ordering::SeqCst);
                        // Finish the file before the runtime goes away.
                        let (rec, live) = (sinks.rec.take(), sinks.live.take());
                        let _ = tokio::task::spawn_blocking(move || {
                            if let Some(a) = rec {
                                a.sink.stop();
                            }
                            if let Some((l, _)) = live {
                                l.stop();
                            }
                        })
                        .await;
                        return Ok(());
                    }
                    _ => {}
                }
            }
            msg = w.sensor_rx.recv() => {
                if let Some(msg) = msg {
                    take_sensor(msg, &mut pose, &mut sinks, &slam);
                }
            }
            f = w.fault_rx.changed() => {
                if f.is_ok() {
                    fault = w.fault_rx.borrow().clone();
                    autonomy.set_fault(fault.clone());
                }
            }
        }
    }
}

/// Publishes a snapshot to the UI with the depth thumbnail (only the UI needs it).
fn publish_ui(w: &Wiring, mut t: Telemetry, frame: &DepthFrame, cfg: &Config) {
    t.depth = Some(Arc::new(thumbnail(frame, 80, 30, cfg.camera.max_range_m as f32)));
    w.telemetry_tx.send_replace(Arc::new(t));
}

/// What a telemetry snapshot shows besides the stack's own state.
struct View<'a> {
    /// The navigation pose (SLAM carried forward by odometry).
    pose: Pose2,
    slam: &'a SlamSnapshot,
    /// Ground truth, from the simulator only.
    truth: Option<&'a SimTruth>,
    rates: Vec<crate::app::telemetry::TaskRate>,
    battery_v: Option<f64>,
    fault: Option<&'a str>,
    backend: &'a str,
}

fn snapshot(
    cfg: &Config,
    autonomy: &Autonomy,
    decision: &crate::app::autonomy::Decision,
    frame: &DepthFrame,
    v: View<'_>,
) -> Telemetry {
    let mut t = Telemetry::empty(v.backend);
    t.stamp_s = frame.stamp_s;
    t.pose = v.pose;
    t.true_pose = v.truth.map(|tr| tr.pose);
    t.command = decision.cmd;
    t.commander = decision.commander;
    t.local_policy = autonomy.local_policy();
    t.estop = autonomy.estop();
    t.slam_mode = v.slam.mode;
    t.localized = v.slam.localized();
    t.localization = v.slam.localization.map(|e| (e.state, e.sigma_xy_m()));
    t.battery_v = v.battery_v;
    t.battery_warn_v = cfg.sim.battery.warn_v;
    t.battery_full_v = cfg.sim.battery.full_v;
    t.battery_empty_v = cfg.sim.battery.empty_v;
    t.blocker = match v.fault {
        Some(f) => Blocker::Fault(f.to_string()),
        None => match v.battery_v {
            Some(b) if b < cfg.sim.battery.warn_v && decision.blocker == Blocker::None => Blocker::BatteryLow,
            _ => decision.blocker.clone(),
        },
    };
    t.goal = autonomy.goal();
    t.distance_remaining_m = autonomy.goal().map(|g| g.distance_to(&v.pose));
    t.eta_s = t.distance_remaining_m.map(|d| d / cfg.robot.max_linear_mps.max(1e-3));
    if let Some(map) = &v.slam.map {
        t.map = Some(map.clone());
        t.map_revision = v.slam.map_version;
    }
    t.lanes = decision.lanes.clone();
    t.max_step_mm = autonomy.max_step_mm();
    t.rates = v.rates;
    if let Some(tr) = v.truth {
        t.people = tr.people.iter().map(|p| (p.x_m, p.y_m, p.radius_m)).collect();
    }
    t.footprint_length_m = cfg.robot.footprint_length_m;
    t.footprint_width_m = cfg.robot.footprint_width_m;
    t
}

/// Downsamples a depth frame by taking the nearest valid depth of each block (obstacles stay
/// visible at terminal resolution).
pub fn thumbnail(frame: &DepthFrame, width: usize, height: usize, max_range_m: f32) -> DepthThumbnail {
    thumbnail_image(&frame.image, width, height, max_range_m)
}

/// [`thumbnail`] of a bare image (the replay's recorded frames).
pub fn thumbnail_image(
    img: &crate::nav::depth::DepthImage,
    width: usize,
    height: usize,
    max_range_m: f32,
) -> DepthThumbnail {
    let (sw, sh) = (img.width(), img.height());
    let mut out = vec![0.0f32; width * height];
    for ty in 0..height {
        let y0 = ty * sh / height;
        let y1 = ((ty + 1) * sh / height).max(y0 + 1);
        for tx in 0..width {
            let x0 = tx * sw / width;
            let x1 = ((tx + 1) * sw / width).max(x0 + 1);
            let mut best = f32::INFINITY;
            // Sampling every other pixel keeps this well under a millisecond at 848x480.
            for y in (y0..y1).step_by(2) {
                for x in (x0..x1).step_by(2) {
                    if let Some(d) = img.get_m(x, y) {
                        best = best.min(d);
                    }
                }
            }
            out[ty * width + tx] = if best.is_finite() { best } else { 0.0 };
        }
    }
    DepthThumbnail {
        width,
        height,
        depth_m: out,
        source_width: sw,
        source_height: sh,
        max_range_m,
    }
}
