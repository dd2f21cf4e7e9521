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
use crate::app::rates::RateMeter;
use crate::app::recorder::session::{Backpressure, RecordSink};
use crate::app::recorder::tap::{PathPoses, StackTap};
use crate::app::recorder::RecorderParams;
use crate::app::run::RunArgs;
use crate::app::telemetry::{Blocker, Command, DepthThumbnail, LogLevel, LogLine, SlamMode, Telemetry};
use crate::app::worlds::{load_scenario_with_people, true_map};
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::hw::{DepthFrame, VelocityCommand};
use crate::nav::grid::OccupancyGrid;
use crate::nav::planner::PlanningMap;

pub fn run_console_on_sim(args: &RunArgs, cfg: Config) -> anyhow::Result<()> {
    let scenario = load_scenario_with_people(&cfg.sim.world, cfg.sim.seed, cfg.sim.people_count)
        .with_context(|| format!("loading world `{}`", cfg.sim.world))?;
    // Until SLAM provides one, the console shows the world's true map, labelled as such.
    let map = Arc::new(true_map(&scenario.world, &cfg.robot));
    // The distance field and costs of a building map take a while: build them here, before the
    // tasks start, not on the control loop.
    let planning = PlanningMap::new((*map).clone(), &cfg.planner);
    let sim = Simulator::new(&cfg, scenario).context("building the simulator")?;
    let mut autonomy = Autonomy::new(&cfg).context("building the control stack")?;
    // The world's true map stands for a saved map until localization runs in the loop.
    // On its own thread: one A* must not hold up the next frame's decision.
    autonomy.set_planning_map_background(planning)?;
    // MORP-IL is loaded here too (a file read), once; the operator switches to it live (`i`).
    let il_note = crate::app::run::install_il(&mut autonomy, &cfg, args.policy)?;
    let stack = Stack { autonomy, il_note };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting tokio")?;
    rt.block_on(console_main(args.clone(), cfg, sim, map, stack))
}

/// The control stack, built before the tasks start, and what loading MORP-IL had to say.
struct Stack {
    autonomy: Autonomy,
    il_note: Option<String>,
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
    sim: Simulator,
    map: Arc<OccupancyGrid>,
    stack: Stack,
) -> anyhow::Result<()> {
    let shared = Arc::new(Shared::default());
    let (cmd_tx, cmd_rx) = watch::channel(StampedCommand {
        stamp_s: f64::NEG_INFINITY,
        cmd: VelocityCommand::STOP,
    });
    let (frame_tx, frame_rx) = watch::channel(None);
    let (sensor_tx, sensor_rx) = mpsc::channel(4096);
    let (truth_tx, truth_rx) = watch::channel(Arc::new(SimTruth::default()));
    let (telemetry_tx, telemetry_rx) = watch::channel(Arc::new(Telemetry::empty("sim")));
    let (op_tx, op_rx) = mpsc::channel::<Command>(64);
    let (fault_tx, fault_rx) = watch::channel::<Option<String>>(None);
    let (log_tx, log_rx) = mpsc::channel::<LogLine>(256);

    let backend_shared = shared.clone();
    let backend = tokio::task::spawn_blocking(move || {
        run_sim_backend(
            sim,
            cmd_rx,
            BackendOutputs {
                frames: frame_tx,
                sensors: sensor_tx,
                truth: truth_tx,
            },
            backend_shared,
        )
    });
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
        world: cfg.sim.world.clone(),
    };
    let control = tokio::spawn(control_task(cfg.clone(), wiring, map, stack, recording));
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
    tokio::pin!(ui);
    let mut backend_done = false;
    let mut control_done = false;
    let ui_result = loop {
        tokio::select! {
            r = &mut ui => break r,
            r = &mut backend, if !backend_done => {
                backend_done = true;
                shared.estop.store(true, Ordering::SeqCst);
                let why = describe_end("backend", r.map_err(anyhow::Error::from).and_then(|x| x));
                let _ = fault_tx.send(Some(why));
            }
            r = &mut control, if !control_done => {
                control_done = true;
                shared.estop.store(true, Ordering::SeqCst);
                let why = describe_end("control", r.map_err(anyhow::Error::from).and_then(|x| x));
                let _ = fault_tx.send(Some(why.clone()));
                // The control task publishes telemetry; with it gone, say so directly.
                eprintln!("dpoom: {why}");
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

/// Sends a log line to the console (dropped if its queue is full: the UI is only slow) and to
/// the recording.
fn log_line(w: &Wiring, rec: &mut Option<Active>, stamp_s: f64, level: LogLevel, text: String) {
    if let Some(a) = rec.as_mut() {
        a.tap.log(&a.sink, stamp_s, level, text.clone());
    }
    let _ = w.log_tx.try_send(LogLine { stamp_s, level, text });
}

/// Starts recording; a failure is logged and recording stays off.
fn start_recording(cfg: &Config, r: &Recording, w: &Wiring, rec: &mut Option<Active>, now_s: f64) {
    if rec.is_some() {
        return;
    }
    match crate::app::run::start_recording(cfg, &r.params, "sim", &r.world, Backpressure::Drop) {
        Ok(sink) => {
            let text = format!("recording to {}", sink.path().display());
            *rec = Some(Active {
                tap: StackTap::new(cfg, &r.params),
                sink,
            });
            log_line(w, rec, now_s, LogLevel::Info, text);
        }
        Err(e) => log_line(w, rec, now_s, LogLevel::Error, format!("cannot start recording: {e:#}")),
    }
}

/// Stops recording: the file is finished on a blocking thread (it flushes and fsyncs), which
/// logs the outcome when done. `why` says why when it was not the operator.
fn stop_recording(w: &Wiring, rec: &mut Option<Active>, now_s: f64, why: Option<String>) {
    let Some(a) = rec.take() else { return };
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

/// MORP, the policy and the telemetry snapshot, on every frame.
async fn control_task(
    cfg: Config,
    mut w: Wiring,
    map: Arc<OccupancyGrid>,
    stack: Stack,
    recording: Recording,
) -> anyhow::Result<()> {
    let Stack { mut autonomy, il_note } = stack;
    let mut camera_rate = RateMeter::new("camera", cfg.camera.rate_hz);
    let mut decision_rate = RateMeter::new("MORP+policy", cfg.camera.rate_hz);
    let mut ui_rate = RateMeter::new("telemetry", 15.0);
    let mut last_publish_s = f64::NEG_INFINITY;
    let mut fault: Option<String> = None;
    let backend_label = "sim".to_string();
    let mut rec: Option<Active> = None;
    let mut path_poses = PathPoses::default();
    if recording.start {
        start_recording(&cfg, &recording, &w, &mut rec, w.shared.clock_s());
    }
    if let Some(note) = il_note {
        log_line(&w, &mut rec, w.shared.clock_s(), LogLevel::Warn, note);
    }
    loop {
        // A recorder that died (disk full, I/O error) stops the recording, not the robot.
        if let Some(why) = rec.as_ref().filter(|a| a.sink.is_closed()).map(|a| a.sink.error()) {
            let why = why.unwrap_or_else(|| "the recorder thread ended".into());
            stop_recording(&w, &mut rec, w.shared.clock_s(), Some(why));
        }
        tokio::select! {
            changed = w.frame_rx.changed() => {
                if changed.is_err() {
                    anyhow::bail!("the backend closed the frame channel");
                }
                let Some(frame) = w.frame_rx.borrow_and_update().clone() else { continue };
                let truth = w.truth_rx.borrow().clone();
                let now = frame.stamp_s;
                camera_rate.tick(now);
                // Navigation pose: ground truth until SLAM provides an estimate (labelled in the UI).
                let decision = autonomy.decide_frame(&frame, truth.pose, VelocityCommand::STOP, now);
                decision_rate.tick(now);
                let _ = w.cmd_tx.send(StampedCommand { stamp_s: w.shared.clock_s(), cmd: decision.cmd });
                let publish = now - last_publish_s >= 1.0 / 15.0;
                if publish || rec.is_some() {
                    if publish {
                        last_publish_s = now;
                        ui_rate.tick(now);
                    }
                    let rates = vec![camera_rate.snapshot(now), decision_rate.snapshot(now), ui_rate.snapshot(now)];
                    let mut t = snapshot(&cfg, &autonomy, &decision, &frame, &truth, &map, rates, w.shared.battery_v(), fault.as_deref(), &backend_label);
                    t.path = path_poses.poses(autonomy.path());
                    if let Some(a) = rec.as_mut() {
                        // The decided frame first, then the state: a rerun pairs them by time.
                        a.tap.on_frame(&a.sink, &frame);
                        t.recording = Some(a.label());
                        let ui_copy = publish.then(|| t.clone());
                        a.tap.on_decision(&a.sink, t);
                        if let Some(t) = ui_copy {
                            publish_ui(&w, t, &frame, &cfg);
                        }
                    } else {
                        publish_ui(&w, t, &frame, &cfg);
                    }
                }
            }
            op = w.op_rx.recv() => {
                let Some(op) = op else { return Ok(()) };
                let now = w.shared.clock_s();
                if let Command::EStop(on) = op {
                    // The backend acts on this within one physics slice, before any frame.
                    w.shared.estop.store(on, Ordering::SeqCst);
                }
                if let Some(a) = rec.as_mut() {
                    a.tap.on_operator(&a.sink, now, &op);
                }
                if let Some(msg) = autonomy.handle(&op, now) {
                    log_line(&w, &mut rec, now, LogLevel::Warn, msg);
                }
                match op {
                    Command::SetRecording(true) => start_recording(&cfg, &recording, &w, &mut rec, now),
                    Command::SetRecording(false) => stop_recording(&w, &mut rec, now, None),
                    Command::Quit => {
                        w.shared.estop.store(true, Ordering::SeqCst);
                        // Finish the file before the runtime goes away.
                        if let Some(a) = rec.take() {
                            let _ = tokio::task::spawn_blocking(move || a.sink.stop()).await;
                        }
                        return Ok(());
                    }
                    _ => {}
                }
            }
            msg = w.sensor_rx.recv() => {
                if let (Some(msg), Some(a)) = (msg, rec.as_mut()) {
                    match msg {
                        SensorMsg::Wheels(t) => a.tap.on_wheels(&a.sink, &t),
                        SensorMsg::Imu(s) => a.tap.on_imu(&a.sink, &s),
                    }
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

#[allow(clippy::too_many_arguments)]
fn snapshot(
    cfg: &Config,
    autonomy: &Autonomy,
    decision: &crate::app::autonomy::Decision,
    frame: &DepthFrame,
    truth: &SimTruth,
    map: &Arc<OccupancyGrid>,
    rates: Vec<crate::app::telemetry::TaskRate>,
    battery_v: Option<f64>,
    fault: Option<&str>,
    backend: &str,
) -> Telemetry {
    let mut t = Telemetry::empty(backend);
    t.stamp_s = frame.stamp_s;
    t.pose = truth.pose;
    t.true_pose = Some(truth.pose);
    t.command = decision.cmd;
    t.commander = decision.commander;
    t.local_policy = autonomy.local_policy();
    t.estop = autonomy.estop();
    t.slam_mode = SlamMode::Mapping;
    t.localized = true;
    t.battery_v = battery_v;
    t.battery_warn_v = cfg.sim.battery.warn_v;
    t.battery_full_v = cfg.sim.battery.full_v;
    t.battery_empty_v = cfg.sim.battery.empty_v;
    t.blocker = match fault {
        Some(f) => Blocker::Fault(f.to_string()),
        None => match battery_v {
            Some(v) if v < cfg.sim.battery.warn_v && decision.blocker == Blocker::None => Blocker::BatteryLow,
            _ => decision.blocker.clone(),
        },
    };
    t.goal = autonomy.goal();
    t.distance_remaining_m = autonomy.goal().map(|g| g.distance_to(&truth.pose));
    t.eta_s = t.distance_remaining_m.map(|d| d / cfg.robot.max_linear_mps.max(1e-3));
    t.map = Some(map.clone());
    t.map_revision = map.revision();
    t.lanes = decision.lanes.clone();
    t.max_step_mm = autonomy.max_step_mm();
    t.rates = rates;
    t.people = truth.people.iter().map(|p| (p.x_m, p.y_m, p.radius_m)).collect();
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
