//! The hardware backend: the real robot in real time, the counterpart of
//! [`run_sim_backend`](crate::app::backend::run_sim_backend).
//!
//! [`run_robot_backend`] owns a drive base (the Dynamixel wheels) and a depth camera with IMU
//! (the RealSense, or a recording of one) and publishes through the same channels as the
//! simulator backend ([`BackendOutputs`]), so the control side does not know which it talks to.
//! The camera runs on a thread of its own (opening or reopening a USB camera can block for
//! seconds, which must never delay the wheels); the wheel loop runs at `drive_period_s` on the
//! caller's thread. Safety lives in the wheel loop, closest to the motors: the wheels stop when
//! the e-stop is engaged, when the newest command is older than `command_timeout_s` (200 ms),
//! and while the camera is lost; a drive fault ends the loop after a stop, and dropping the
//! drive turns its torque off.
//!
//! [`run_robot`] is `dpoom run --backend robot`: it opens the wheels and the camera, runs the
//! backend and a headless control loop (wheel+gyro odometry, [`Autonomy`] on every frame) for
//! `--duration-s`, and prints a summary. Without the `realsense` feature it says how to build
//! with it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde::Serialize;
use tokio::sync::{mpsc, watch};

use crate::app::autonomy::Autonomy;
use crate::app::backend::{BackendOutputs, SensorMsg, Shared, StampedCommand, COMMAND_TIMEOUT_S};
use crate::app::pose_source::PoseSource;
use crate::app::run::RunArgs;
use crate::app::slam_task::SlamStart;
use crate::app::telemetry::{Blocker, Command};
use crate::config::Config;
use crate::hw::{Battery, Clock, DepthCamera, DriveBase, HwError, Imu, VelocityCommand};
use crate::nav::geom::Pose2;

/// A monotonic clock that can be shared: every copy reads the same epoch, so the wheels, the
/// camera and the control loop stamp on one time base.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    start: Instant,
}

impl WallClock {
    pub fn new() -> Self {
        Self { start: Instant::now() }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// Loop timing, seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotBackendParams {
    /// Stop when the newest command is older than this.
    pub command_timeout_s: f64,
    /// Wheel loop period (a Sync Write and a Sync Read per cycle: ~15 ms at 57600 bps).
    pub drive_period_s: f64,
    /// Battery voltage read interval.
    pub battery_period_s: f64,
    /// Camera thread nap when no frame was ready.
    pub camera_idle_s: f64,
}

impl Default for RobotBackendParams {
    fn default() -> Self {
        Self {
            command_timeout_s: COMMAND_TIMEOUT_S,
            drive_period_s: 0.02,
            battery_period_s: 1.0,
            camera_idle_s: 0.002,
        }
    }
}

/// What the backend reports besides the data: the camera's and the wheels' health.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RobotStatus {
    /// Frames are arriving (false from a camera error until the next frame).
    pub camera_ok: bool,
    /// The newest camera error, kept after recovery for the log.
    pub camera_error: Option<String>,
    /// Times the camera was lost.
    pub camera_dropouts: u64,
    /// Times it came back.
    pub camera_recoveries: u64,
    /// A drive fault, which ended the backend.
    pub drive_error: Option<String>,
    /// Wheel-loop cycles that stopped the robot because of a fault, the e-stop or a stale command.
    pub stopped_cycles: u64,
    /// Wheel-loop cycles in all.
    pub cycles: u64,
}

#[derive(Default)]
struct CameraHealth {
    ok: AtomicBool,
    dropouts: AtomicU64,
    recoveries: AtomicU64,
    error: Mutex<Option<String>>,
    /// The camera thread ended (panic or shutdown).
    ended: AtomicBool,
}

impl CameraHealth {
    fn set_error(&self, e: &HwError) {
        if self.ok.swap(false, Ordering::SeqCst) {
            self.dropouts.fetch_add(1, Ordering::Relaxed);
        }
        *self.error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
    }

    fn set_ok(&self, first: bool) {
        if !self.ok.swap(true, Ordering::SeqCst) && !first {
            self.recoveries.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn error(&self) -> Option<String> {
        self.error.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// The camera thread: frames to the watch channel, IMU samples to the sensor channel, health to
/// `health`, until `stop` is set.
fn camera_loop<C: DepthCamera + Imu>(
    mut camera: C,
    frames: watch::Sender<Option<Arc<crate::hw::DepthFrame>>>,
    sensors: mpsc::Sender<SensorMsg>,
    shared: Arc<Shared>,
    health: Arc<CameraHealth>,
    stop: Arc<AtomicBool>,
    idle: Duration,
) {
    let mut imu = Vec::new();
    let mut seen_frame = false;
    while !stop.load(Ordering::Relaxed) {
        let got = match camera.poll_frame() {
            Ok(Some(frame)) => {
                health.set_ok(!seen_frame);
                seen_frame = true;
                shared.frames.fetch_add(1, Ordering::Relaxed);
                frames.send_replace(Some(Arc::new(frame)));
                true
            }
            Ok(None) => false,
            Err(e) => {
                health.set_error(&e);
                false
            }
        };
        imu.clear();
        match camera.poll_imu(&mut imu) {
            Ok(()) => {
                for s in imu.drain(..) {
                    if sensors.try_send(SensorMsg::Imu(s)).is_err() {
                        shared.sensor_drops.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            Err(e) => health.set_error(&e),
        }
        if !got {
            std::thread::sleep(idle);
        }
    }
}

/// The backend's channels: commands in; data and status out.
pub struct RobotIo {
    pub commands: watch::Receiver<StampedCommand>,
    pub out: BackendOutputs,
    pub status: watch::Sender<RobotStatus>,
}

/// Runs the robot until `shared.shutdown` is set or the drive faults. Blocking: run it on its own
/// thread. The camera is moved to a thread of its own; the drive stays on this one.
///
/// The robot moves only while all of these hold: no e-stop, a command newer than
/// `command_timeout_s`, the camera delivering frames. Returns the final status; a drive fault is
/// an error (after a stop attempt).
pub fn run_robot_backend<D, C>(
    mut drive: D,
    camera: C,
    clock: WallClock,
    io: RobotIo,
    shared: Arc<Shared>,
    params: RobotBackendParams,
) -> anyhow::Result<RobotStatus>
where
    D: DriveBase + Battery,
    C: DepthCamera + Imu + Send + 'static,
{
    let RobotIo { commands, out, status } = io;
    let health = Arc::new(CameraHealth::default());
    let stop_camera = Arc::new(AtomicBool::new(false));
    let camera_thread = {
        let (frames, sensors, shared, health, stop) = (
            out.frames.clone(),
            out.sensors.clone(),
            shared.clone(),
            health.clone(),
            stop_camera.clone(),
        );
        let idle = Duration::from_secs_f64(params.camera_idle_s);
        std::thread::Builder::new().name("dpoom-camera".into()).spawn(move || {
            camera_loop(camera, frames, sensors, shared, health.clone(), stop, idle);
            health.ended.store(true, Ordering::SeqCst);
        })?
    };

    let mut st = RobotStatus::default();
    let period = Duration::from_secs_f64(params.drive_period_s);
    let mut next_battery_s = f64::NEG_INFINITY;
    let mut next_cycle = Instant::now();
    let result: anyhow::Result<()> = loop {
        if shared.shutdown.load(Ordering::Relaxed) {
            break Ok(());
        }
        let now = clock.now_s();
        shared.clock_s_bits.store(now.to_bits(), Ordering::Relaxed);
        let cmd = *commands.borrow();
        let stale = now - cmd.stamp_s > params.command_timeout_s;
        let camera_ok = health.ok.load(Ordering::SeqCst) && !health.ended.load(Ordering::SeqCst);
        let estop = shared.estop.load(Ordering::Relaxed);
        st.cycles += 1;
        let sent = if estop || stale || !camera_ok {
            st.stopped_cycles += 1;
            drive.stop()
        } else {
            drive.command(cmd.cmd)
        };
        let polled = sent.and_then(|()| drive.poll_wheels()).and_then(|w| {
            if let Some(w) = w {
                if out.sensors.try_send(SensorMsg::Wheels(w)).is_err() {
                    shared.sensor_drops.fetch_add(1, Ordering::Relaxed);
                }
            }
            if now >= next_battery_s {
                next_battery_s = now + params.battery_period_s;
                if let Some(b) = drive.poll_battery()? {
                    shared.battery_v_bits.store(b.voltage_v.to_bits(), Ordering::Relaxed);
                }
            }
            Ok(())
        });
        st.camera_ok = camera_ok;
        st.camera_error = health.error();
        st.camera_dropouts = health.dropouts.load(Ordering::Relaxed);
        st.camera_recoveries = health.recoveries.load(Ordering::Relaxed);
        if let Err(e) = polled {
            st.drive_error = Some(e.to_string());
            status.send_replace(st.clone());
            break Err(anyhow::anyhow!("wheels: {e}"));
        }
        status.send_replace(st.clone());
        next_cycle += period;
        let now_i = Instant::now();
        if next_cycle > now_i {
            std::thread::sleep(next_cycle - now_i);
        } else {
            // Late (a slow bus transaction): start the next cycle now rather than bursting.
            next_cycle = now_i;
        }
    };
    // Stop first, whatever happened; the drive's drop then turns the torque off.
    let _ = drive.stop();
    stop_camera.store(true, Ordering::SeqCst);
    if camera_thread.join().is_err() {
        st.camera_error = Some("the camera thread panicked".into());
    }
    drop(drive);
    status.send_replace(st.clone());
    result.map(|()| st)
}

/// What a headless robot run did.
#[derive(Debug, Clone, Serialize)]
pub struct RobotRunSummary {
    pub backend: String,
    /// The camera (`live`) or the recording played back.
    pub camera: String,
    pub wall_s: f64,
    pub frames: u64,
    pub decisions: u64,
    /// Path length from wheel+gyro odometry, meters.
    pub distance_m: f64,
    /// The navigation pose at the end: SLAM's, carried forward by odometry (`map` frame;
    /// mapping starts at the origin).
    pub final_pose: Pose2,
    /// SLAM's mode at the end, its localization state (`None` while mapping) and the frames
    /// it took (it skips frames while busy).
    pub slam_mode: crate::app::telemetry::SlamMode,
    pub localization: Option<crate::nav::localize::LocalizationState>,
    pub slam_frames: u64,
    pub goal: Option<[f64; 2]>,
    pub goal_reached: bool,
    pub battery_v: Option<f64>,
    /// The backend's final status: camera health, drive fault, stopped and total wheel cycles.
    #[serde(flatten)]
    pub status: RobotStatus,
    pub sensor_drops: u64,
    /// Why the run ended early, if it did (a drive fault, Ctrl-C).
    pub ended_by: Option<String>,
}

/// What a headless robot run does.
#[derive(Debug, Clone)]
pub struct HeadlessRun {
    /// How the camera is named in the summary (`live`, or the recording's path).
    pub camera_label: String,
    /// Goal in the map frame (mapping: where the robot started), if any.
    pub goal: Option<Pose2>,
    /// SLAM: mapping from scratch, or localization in a saved map.
    pub slam: SlamStart,
    /// Longest run, seconds of wall time.
    pub duration_s: f64,
    pub params: RobotBackendParams,
}

/// Runs the robot headless for `duration_s` (less if the goal is reached, the drive faults,
/// SLAM fails or `shared.shutdown` is set): the backend on its own thread, SLAM on another (the
/// console's SLAM task, taking a frame whenever it is idle), and on this one [`Autonomy`] on
/// every new depth frame, on SLAM's pose carried forward by wheel+gyro odometry as in the
/// console; goals wait while localization is lost. The command goes to the backend.
pub fn drive_headless<D, C>(
    drive: D,
    camera: C,
    clock: WallClock,
    cfg: &Config,
    run: &HeadlessRun,
    shared: Arc<Shared>,
) -> anyhow::Result<RobotRunSummary>
where
    D: DriveBase + Battery + Send + 'static,
    C: DepthCamera + Imu + Send + 'static,
{
    let (goal, duration_s, params) = (run.goal, run.duration_s, run.params);
    let mut autonomy = Autonomy::new(cfg).context("building the control stack")?;
    let (slam_log_tx, mut slam_log) = mpsc::channel(256);
    let (mut slam, worker, mut slam_rx) =
        crate::app::slam_task::start(cfg, &run.slam, None, Some(slam_log_tx)).context("starting SLAM")?;
    let slam_thread = std::thread::Builder::new()
        .name("dpoom-slam".into())
        .spawn(move || worker.run())?;
    let mut pose = PoseSource::new(cfg, run.slam.initial_pose(), slam_rx.borrow_and_update().clone());
    if let Some(p) = pose.on_slam(slam_rx.borrow().clone()) {
        autonomy
            .refresh_planning_map(p)
            .context("starting the planner thread")?;
    }
    if let Some(g) = goal {
        autonomy.handle(&Command::SetGoal(g), clock.now_s());
    }
    let (cmd_tx, cmd_rx) = watch::channel(StampedCommand {
        stamp_s: f64::NEG_INFINITY,
        cmd: VelocityCommand::STOP,
    });
    let (frame_tx, mut frame_rx) = watch::channel(None);
    let (sensor_tx, mut sensor_rx) = mpsc::channel(4096);
    let (truth_tx, _truth_rx) = watch::channel(Arc::new(Default::default()));
    let (status_tx, status_rx) = watch::channel(RobotStatus::default());
    let out = BackendOutputs {
        frames: frame_tx,
        sensors: sensor_tx,
        truth: truth_tx,
    };
    let backend_shared = shared.clone();
    let backend = std::thread::Builder::new().name("dpoom-robot".into()).spawn(move || {
        let io = RobotIo {
            commands: cmd_rx,
            out,
            status: status_tx,
        };
        run_robot_backend(drive, camera, clock, io, backend_shared, params)
    })?;

    let start_s = clock.now_s();
    let mut last_cmd = VelocityCommand::STOP;
    let (mut decisions, mut distance_m, mut goal_reached) = (0u64, 0.0, false);
    let mut last_pose = Pose2::IDENTITY;
    let mut ended_by = None;
    while clock.now_s() - start_s < duration_s {
        if backend.is_finished() {
            break;
        }
        if shared.shutdown.load(Ordering::Relaxed) {
            ended_by = Some("shutdown requested".to_string());
            break;
        }
        if slam_thread.is_finished() {
            // A fault in any task stops the robot (the reason comes from the join below).
            break;
        }
        while let Ok(line) = slam_log.try_recv() {
            eprintln!("dpoom: {:.3} s {:?}: {}", line.stamp_s, line.level, line.text);
        }
        while let Ok(m) = sensor_rx.try_recv() {
            // A rejected wheel sample (out of order, impossible jump) is skipped: odometry goes
            // on from the next one.
            if let Some(p) = pose.on_sensor(&m) {
                distance_m += p.distance_to(&last_pose);
                last_pose = p;
            }
            slam.send(crate::app::slam_task::SlamInput::Sensor(m));
        }
        if slam_rx.has_changed().unwrap_or(false) {
            let snap = slam_rx.borrow_and_update().clone();
            if let Some(p) = pose.on_slam(snap) {
                autonomy
                    .refresh_planning_map(p)
                    .context("starting the planner thread")?;
            }
        }
        if frame_rx.has_changed().unwrap_or(false) {
            let frame = frame_rx.borrow_and_update().clone();
            if let Some(frame) = frame {
                if !slam.offer_frame(&frame) {
                    break;
                }
                autonomy.set_localized(pose.slam.localized());
                let d = autonomy.decide_frame(&frame, pose.pose(), last_cmd, frame.stamp_s);
                decisions += 1;
                last_cmd = d.cmd;
                let _ = cmd_tx.send(StampedCommand {
                    stamp_s: clock.now_s(),
                    cmd: d.cmd,
                });
                if goal.is_some() && d.blocker == Blocker::GoalReached {
                    goal_reached = true;
                    break;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let _ = cmd_tx.send(StampedCommand {
        stamp_s: clock.now_s(),
        cmd: VelocityCommand::STOP,
    });
    shared.shutdown.store(true, Ordering::SeqCst);
    let joined = backend
        .join()
        .map_err(|_| anyhow::anyhow!("the robot backend panicked (the drive's drop stopped the wheels)"))?;
    let st = status_rx.borrow().clone();
    // The link's end stops the SLAM thread; its error, if it failed, is the reason the run ended.
    drop(slam);
    let slam_end = slam_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the SLAM thread panicked"))?;
    if let Err(e) = &slam_end {
        ended_by = Some(format!("SLAM failed: {e:#}; robot stopped"));
    }
    if let Err(e) = &joined {
        ended_by = Some(format!("{e:#}"));
    }
    let snap = slam_rx.borrow().clone();
    Ok(RobotRunSummary {
        backend: "robot".into(),
        camera: run.camera_label.clone(),
        wall_s: clock.now_s() - start_s,
        frames: shared.frames.load(Ordering::Relaxed),
        decisions,
        distance_m,
        final_pose: pose.pose(),
        slam_mode: snap.mode,
        localization: snap.localization.map(|e| e.state),
        slam_frames: snap.frames,
        goal: goal.map(|g| [g.x_m, g.y_m]),
        goal_reached,
        battery_v: shared.battery_v(),
        status: st,
        sensor_drops: shared.sensor_drops.load(Ordering::Relaxed),
        ended_by,
    })
}

/// `dpoom run --backend robot`: the wheels on `--port` (or `dynamixel.port`), the RealSense
/// camera (or `--camera-bag FILE`), headless for `--duration-s`.
pub fn run_robot(args: &RunArgs, cfg: &Config) -> anyhow::Result<()> {
    if args.headless && !(args.duration_s.is_finite() && args.duration_s > 0.0) {
        anyhow::bail!("--duration-s {} must be a positive number of seconds", args.duration_s);
    }
    if args.headless && (args.record.record || args.live.foxglove.is_some()) {
        anyhow::bail!(
            "the headless robot run neither records nor streams: run the console on the robot (leave out --headless) for --record and --foxglove"
        );
    }
    run_robot_with_camera(args, cfg)
}

/// The console's backend on the robot: [`run_robot_backend`] on the wheels and the camera. The
/// camera's and the wheels' health reach the console through its log (`health_log`): a lost
/// camera, its recovery, a drive fault.
pub fn robot_console_backend<D, C>(
    drive: D,
    camera: C,
    clock: WallClock,
    camera_label: &str,
    params: RobotBackendParams,
    health_log: Option<mpsc::Sender<crate::app::telemetry::LogLine>>,
) -> crate::app::console::ConsoleBackend
where
    D: DriveBase + Battery + Send + 'static,
    C: DepthCamera + Imu + Send + 'static,
{
    crate::app::console::ConsoleBackend {
        label: "robot".into(),
        world: format!("robot, camera {camera_label}"),
        has_truth: false,
        task: Box::new(move |commands, out, shared| {
            let (status_tx, mut status_rx) = watch::channel(RobotStatus::default());
            let io = RobotIo {
                commands,
                out,
                status: status_tx,
            };
            let reporter = health_log.map(|log| {
                std::thread::Builder::new()
                    .name("dpoom-health".into())
                    .spawn(move || report_health(&mut status_rx, &log, clock))
            });
            let r = run_robot_backend(drive, camera, clock, io, shared, params);
            if let Some(Ok(t)) = reporter {
                let _ = t.join();
            }
            r.map(|_| ())
        }),
    }
}

/// Logs the camera's losses and recoveries as they happen, until the backend ends.
fn report_health(
    status: &mut watch::Receiver<RobotStatus>,
    log: &mpsc::Sender<crate::app::telemetry::LogLine>,
    clock: WallClock,
) {
    use crate::app::telemetry::{LogLevel, LogLine};
    let mut seen = RobotStatus::default();
    while status.has_changed().is_ok() {
        if !status.has_changed().unwrap_or(false) {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        let st = status.borrow_and_update().clone();
        let line = |level, text| LogLine {
            stamp_s: clock.now_s(),
            level,
            text,
        };
        if st.camera_dropouts > seen.camera_dropouts {
            let why = st.camera_error.clone().unwrap_or_default();
            let _ = log.try_send(line(LogLevel::Error, format!("camera lost, wheels held: {why}")));
        }
        if st.camera_recoveries > seen.camera_recoveries {
            let _ = log.try_send(line(LogLevel::Info, "camera back".into()));
        }
        if st.drive_error.is_some() && seen.drive_error.is_none() {
            let e = st.drive_error.clone().unwrap_or_default();
            let _ = log.try_send(line(LogLevel::Error, format!("wheels: {e}")));
        }
        seen = st;
    }
}

#[cfg(not(feature = "realsense"))]
fn run_robot_with_camera(_args: &RunArgs, _cfg: &Config) -> anyhow::Result<()> {
    anyhow::bail!(
        "--backend robot needs the RealSense camera: {}",
        crate::hw::realsense::NOT_BUILT
    )
}

#[cfg(feature = "realsense")]
fn run_robot_with_camera(args: &RunArgs, cfg: &Config) -> anyhow::Result<()> {
    use crate::hw::dynamixel::DynamixelDrive;
    use crate::hw::realsense::{open_camera, CameraSource};

    let rs = cfg.realsense.clone();
    let mut dxl = cfg.dynamixel.clone();
    if let Some(p) = &args.port {
        dxl.port = p.clone();
    }
    let (source, label) = match &args.camera_bag {
        Some(p) => (
            CameraSource::Bag {
                path: p.clone(),
                repeat: false,
            },
            p.display().to_string(),
        ),
        None => (CameraSource::Device, "live".to_string()),
    };
    let clock = WallClock::new();
    let camera = open_camera(&cfg.camera, &rs, &source, Box::new(clock)).context("opening the camera")?;
    let drive = DynamixelDrive::open_serial(&dxl, &cfg.robot, Box::new(clock))
        .with_context(|| format!("bringing up the wheels on {}", dxl.port))?;
    if !args.headless {
        // No map known before SLAM starts: `--map FILE` localizes, otherwise SLAM maps.
        let slam = crate::app::console::slam_start(args, None)?;
        let (log_tx, log_rx) = mpsc::channel(256);
        let backend = robot_console_backend(
            drive,
            camera,
            clock,
            &label,
            RobotBackendParams::default(),
            Some(log_tx.clone()),
        );
        return crate::app::console::run_console_with_log(args, cfg.clone(), backend, slam, (log_tx, log_rx));
    }
    let shared = Arc::new(Shared::default());
    {
        // The loop then stops the wheels and turns the torque off before the process exits (a
        // second signal ends it at once; the motors' bus watchdog then stops them).
        let shared = shared.clone();
        crate::app::signals::on_stop_signal("dpoom-ctrl-c", None, move || {
            shared.shutdown.store(true, Ordering::SeqCst)
        })?;
    }
    let goal = args.goal.map(|(x, y)| Pose2::new(x, y, 0.0));
    let run = HeadlessRun {
        camera_label: label,
        goal,
        // As in the console: `--map FILE` localizes, otherwise SLAM maps from scratch.
        slam: crate::app::console::slam_start(args, None)?,
        duration_s: args.duration_s,
        params: RobotBackendParams::default(),
    };
    let summary = drive_headless(drive, camera, clock, cfg, &run, shared)?;
    use std::fmt::Write as _;
    let mut out = String::new();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        writeln!(
            out,
            "robot ({} camera): {:.1} s, {} frames, {} decisions, {:.2} m by odometry",
            summary.camera, summary.wall_s, summary.frames, summary.decisions, summary.distance_m
        )?;
        let slam_state = match summary.localization {
            Some(state) => format!("localization {state}"),
            None => "mapping".to_string(),
        };
        let p = summary.final_pose;
        writeln!(
            out,
            "SLAM: {slam_state}, {} frames; pose at the end ({:.2}, {:.2}) m, {:.0} deg",
            summary.slam_frames,
            p.x_m,
            p.y_m,
            p.yaw_rad.to_degrees()
        )?;
        writeln!(
            out,
            "camera lost {} times, back {} times{}",
            summary.status.camera_dropouts,
            summary.status.camera_recoveries,
            summary
                .status
                .camera_error
                .as_deref()
                .map(|e| format!(" (last: {e})"))
                .unwrap_or_default()
        )?;
        if let Some(v) = summary.battery_v {
            writeln!(out, "battery {v:.1} V")?;
        }
        if let Some(why) = &summary.ended_by {
            writeln!(out, "ended early: {why}")?;
        }
    }
    crate::app::cli::print_summary(&out)?;
    match summary.ended_by {
        Some(why) if why != "shutdown requested" => anyhow::bail!("robot run failed: {why}"),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RobotConfig;
    use crate::hw::dynamixel::emulator::{emulated_wheel_drive, PtyEmulator, Xm430Bus};
    use crate::hw::dynamixel::{DynamixelConfig, DynamixelDrive};
    use crate::hw::{DepthFrame, ImuSample};
    use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};

    /// A camera that sends a frame and an IMU sample per poll while `healthy`, and an error
    /// (what the RealSense camera reports when lost) otherwise.
    struct FakeCamera {
        healthy: Arc<AtomicBool>,
        clock: WallClock,
        last_frame_s: f64,
    }

    impl FakeCamera {
        /// A healthy camera, and the switch that makes it lose and regain its frames.
        fn new(clock: WallClock) -> (Self, Arc<AtomicBool>) {
            let healthy = Arc::new(AtomicBool::new(true));
            let camera = Self {
                healthy: healthy.clone(),
                clock,
                last_frame_s: f64::NEG_INFINITY,
            };
            (camera, healthy)
        }
    }

    impl DepthCamera for FakeCamera {
        fn intrinsics(&self) -> Intrinsics {
            Intrinsics::from_fov(8, 6, 1.5, 1.0)
        }
        fn mount(&self) -> CameraMount {
            crate::config::CameraConfig::default().mount()
        }
        fn poll_frame(&mut self) -> Result<Option<DepthFrame>, HwError> {
            let now = self.clock.now_s();
            if !self.healthy.load(Ordering::SeqCst) {
                return Err(HwError::Timeout {
                    device: "realsense".into(),
                    silent_s: now - self.last_frame_s,
                });
            }
            if now - self.last_frame_s < 1.0 / 30.0 {
                return Ok(None);
            }
            self.last_frame_s = now;
            Ok(Some(DepthFrame {
                stamp_s: now,
                image: DepthImage::from_vec(8, 6, vec![1.0; 48]).unwrap(),
                intrinsics: self.intrinsics(),
                mount: self.mount(),
            }))
        }
    }

    impl Imu for FakeCamera {
        fn poll_imu(&mut self, out: &mut Vec<ImuSample>) -> Result<(), HwError> {
            out.push(ImuSample {
                stamp_s: self.clock.now_s(),
                gyro_radps: [0.0; 3],
                accel_mps2: [0.0, 0.0, 9.81],
            });
            Ok(())
        }
    }

    /// The backend on its own thread with every channel it talks through.
    struct Harness {
        cmd_tx: watch::Sender<StampedCommand>,
        frame_rx: watch::Receiver<Option<Arc<DepthFrame>>>,
        sensor_rx: mpsc::Receiver<SensorMsg>,
        status_rx: watch::Receiver<RobotStatus>,
        backend: std::thread::JoinHandle<anyhow::Result<RobotStatus>>,
    }

    fn spawn_backend<D>(
        drive: D,
        camera: FakeCamera,
        clock: WallClock,
        shared: &Arc<Shared>,
        drive_period_s: f64,
    ) -> Harness
    where
        D: DriveBase + Battery + Send + 'static,
    {
        let (cmd_tx, cmd_rx) = watch::channel(StampedCommand {
            stamp_s: f64::NEG_INFINITY,
            cmd: VelocityCommand::STOP,
        });
        let (frame_tx, frame_rx) = watch::channel(None);
        let (sensor_tx, sensor_rx) = mpsc::channel(4096);
        let (truth_tx, _truth_rx) = watch::channel(Arc::new(Default::default()));
        let (status_tx, status_rx) = watch::channel(RobotStatus::default());
        let out = BackendOutputs {
            frames: frame_tx,
            sensors: sensor_tx,
            truth: truth_tx,
        };
        let params = RobotBackendParams {
            drive_period_s,
            ..Default::default()
        };
        let backend_shared = shared.clone();
        let backend = std::thread::spawn(move || {
            run_robot_backend(
                drive,
                camera,
                clock,
                RobotIo {
                    commands: cmd_rx,
                    out,
                    status: status_tx,
                },
                backend_shared,
                params,
            )
        });
        Harness {
            cmd_tx,
            frame_rx,
            sensor_rx,
            status_rx,
            backend,
        }
    }

    fn eventually(what: &str, mut cond: impl FnMut() -> bool) {
        let deadline = Instant::now() + Duration::from_millis(800);
        while !cond() {
            assert!(Instant::now() < deadline, "timed out waiting for: {what}");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn the_console_backend_drives_the_wheels_and_logs_the_camera_going_and_coming_back() {
        let clock = WallClock::new();
        let (bus, _, drive) = emulated_wheel_drive(clock).unwrap();
        let (camera, healthy) = FakeCamera::new(clock);
        let (log_tx, mut log_rx) = mpsc::channel(16);
        let params = RobotBackendParams {
            drive_period_s: 0.005,
            ..Default::default()
        };
        let backend = robot_console_backend(drive, camera, clock, "fake", params, Some(log_tx));
        assert_eq!(backend.label, "robot");
        assert!(!backend.has_truth, "no ground truth on the robot");
        let shared = Arc::new(Shared::default());
        let (cmd_tx, cmd_rx) = watch::channel(StampedCommand {
            stamp_s: f64::NEG_INFINITY,
            cmd: VelocityCommand::STOP,
        });
        let (frame_tx, frame_rx) = watch::channel(None);
        let (sensor_tx, _sensor_rx) = mpsc::channel(4096);
        let (truth_tx, _truth_rx) = watch::channel(Arc::new(Default::default()));
        let out = BackendOutputs {
            frames: frame_tx,
            sensors: sensor_tx,
            truth: truth_tx,
        };
        let task = backend.task;
        let thread_shared = shared.clone();
        let t = std::thread::spawn(move || task(cmd_rx, out, thread_shared));
        eventually("a frame", || frame_rx.borrow().is_some());
        let forward = VelocityCommand::new(0.1, 0.0);
        eventually("the wheels turn on a fresh command", || {
            cmd_tx.send_replace(StampedCommand {
                stamp_s: clock.now_s(),
                cmd: forward,
            });
            bus.lock().unwrap().motor(1).unwrap().goal_velocity() != 0
        });
        healthy.store(false, Ordering::SeqCst);
        let mut lines = Vec::new();
        eventually("the loss is logged", || {
            while let Ok(l) = log_rx.try_recv() {
                lines.push(l.text);
            }
            lines.iter().any(|l| l.starts_with("camera lost"))
        });
        healthy.store(true, Ordering::SeqCst);
        eventually("the recovery is logged", || {
            while let Ok(l) = log_rx.try_recv() {
                lines.push(l.text);
            }
            lines.iter().any(|l| l == "camera back")
        });
        shared.shutdown.store(true, Ordering::SeqCst);
        t.join().unwrap().unwrap();
        let b = bus.lock().unwrap();
        assert!(!b.motor(1).unwrap().torque_on(), "torque off at the end");
    }

    #[test]
    fn wheels_follow_fresh_commands_stop_while_the_camera_is_lost_and_resume_when_it_returns() {
        let clock = WallClock::new();
        // The motors on a pseudo-terminal: real serial file descriptors and timeouts.
        let (emu, slave) = PtyEmulator::spawn(Xm430Bus::wheel_pair()).expect("pty pair");
        let port: Box<dyn serialport::SerialPort> = Box::new(slave);
        let dxl = DynamixelConfig {
            response_timeout_ms: 20.0,
            retries: 2,
            ..Default::default()
        };
        let drive = DynamixelDrive::open(port, &dxl, &RobotConfig::default(), Box::new(clock)).unwrap();
        let (camera, healthy) = FakeCamera::new(clock);
        let shared = Arc::new(Shared::default());
        let Harness {
            cmd_tx,
            frame_rx,
            mut sensor_rx,
            status_rx,
            backend,
        } = spawn_backend(drive, camera, clock, &shared, 0.01);

        // A control loop stand-in: a fresh forward command every 10 ms while `commanding`.
        let commanding = Arc::new(AtomicBool::new(true));
        let commander = {
            let (commanding, shared) = (commanding.clone(), shared.clone());
            std::thread::spawn(move || {
                while !shared.shutdown.load(Ordering::Relaxed) {
                    if commanding.load(Ordering::SeqCst) {
                        let _ = cmd_tx.send(StampedCommand {
                            stamp_s: clock.now_s(),
                            cmd: VelocityCommand::new(0.2, 0.0),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            })
        };
        let goal = |id: u8| emu.bus().motor(id).unwrap().goal_velocity();
        let moving = || goal(1) != 0 && goal(2) != 0;

        eventually("the wheels turn on fresh commands", moving);
        assert!(goal(1) > 0 && goal(2) < 0, "forward on mirrored motors");
        assert!(frame_rx.borrow().is_some(), "frames are published");
        // The status is published at the end of the cycle that moved the wheels.
        eventually("the camera is reported healthy", || status_rx.borrow().camera_ok);

        healthy.store(false, Ordering::SeqCst);
        eventually("a lost camera stops the wheels", || goal(1) == 0 && goal(2) == 0);
        eventually("and is reported", || !status_rx.borrow().camera_ok);
        let s = status_rx.borrow().clone();
        assert_eq!(s.camera_dropouts, 1);
        assert!(
            s.camera_error
                .as_deref()
                .unwrap_or("")
                .contains("realsense sent nothing"),
            "{s:?}"
        );
        // Commands keep coming, but the wheels stay stopped while the camera is lost.
        std::thread::sleep(Duration::from_millis(60));
        assert!(goal(1) == 0 && goal(2) == 0);

        healthy.store(true, Ordering::SeqCst);
        eventually("the wheels turn again once frames are back", moving);
        eventually("the recovery is counted", || status_rx.borrow().camera_recoveries == 1);

        // No new command: the 200 ms watchdog stops the wheels.
        commanding.store(false, Ordering::SeqCst);
        let t0 = Instant::now();
        eventually("a stale command stops the wheels", || goal(1) == 0 && goal(2) == 0);
        let waited = t0.elapsed().as_secs_f64();
        assert!(waited > 0.1, "stopped after only {waited} s: the watchdog is 200 ms");

        shared.shutdown.store(true, Ordering::SeqCst);
        let st = backend.join().unwrap().unwrap();
        commander.join().unwrap();
        assert!(st.stopped_cycles > 0 && st.cycles > st.stopped_cycles);
        eventually("torque off at the end", || {
            let b = emu.bus();
            !b.motor(1).unwrap().torque_on() && !b.motor(2).unwrap().torque_on()
        });
        let mut wheels = 0;
        let mut imu = 0;
        while let Ok(m) = sensor_rx.try_recv() {
            match m {
                SensorMsg::Wheels(_) => wheels += 1,
                SensorMsg::Imu(_) => imu += 1,
            }
        }
        assert!(wheels > 10 && imu > 10, "{wheels} wheel and {imu} IMU messages");
        assert!(shared.battery_v().is_some_and(|v| (v - 12.0).abs() < 0.05));
    }

    #[test]
    fn the_e_stop_holds_the_wheels_and_a_dead_bus_ends_the_backend_with_an_error() {
        let clock = WallClock::new();
        let (bus, unplug, drive) = emulated_wheel_drive(clock).unwrap();
        let (camera, _) = FakeCamera::new(clock);
        let shared = Arc::new(Shared::default());
        shared.estop.store(true, Ordering::SeqCst);
        let Harness {
            cmd_tx,
            status_rx,
            backend,
            ..
        } = spawn_backend(drive, camera, clock, &shared, 0.005);
        for _ in 0..10 {
            cmd_tx
                .send(StampedCommand {
                    stamp_s: clock.now_s(),
                    cmd: VelocityCommand::new(0.2, 0.0),
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(bus.lock().unwrap().motor(1).unwrap().goal_velocity(), 0, "e-stop holds");
        assert!(status_rx.borrow().stopped_cycles > 0);
        unplug.store(true, Ordering::SeqCst);
        let r = backend.join().unwrap();
        let e = r.expect_err("a lost bus is a fault");
        assert!(e.to_string().starts_with("wheels:"), "{e}");
        assert!(status_rx.borrow().drive_error.is_some());
    }

    #[test]
    fn a_headless_run_decides_on_frames_and_ends_with_the_wheels_stopped_and_torque_off() {
        let clock = WallClock::new();
        let (bus, _, drive) = emulated_wheel_drive(clock).unwrap();
        let (camera, _) = FakeCamera::new(clock);
        let params = RobotBackendParams {
            drive_period_s: 0.005,
            ..Default::default()
        };
        let run = HeadlessRun {
            camera_label: "fake".into(),
            goal: None,
            slam: SlamStart::Mapping { from: Pose2::IDENTITY },
            duration_s: 0.4,
            params,
        };
        let s = drive_headless(
            drive,
            camera,
            clock,
            &Config::default(),
            &run,
            Arc::new(Shared::default()),
        )
        .unwrap();
        // 30 Hz for 0.4 s: about 12 frames, each decided at most once.
        assert!(s.frames >= 6 && s.decisions >= 6 && s.decisions <= s.frames, "{s:?}");
        assert!(s.ended_by.is_none() && !s.goal_reached, "{s:?}");
        assert!(s.battery_v.is_some_and(|v| (v - 12.0).abs() < 0.05), "{s:?}");
        assert!(s.wall_s >= 0.4 && s.status.cycles > 10, "{s:?}");
        // SLAM ran beside it, mapping from where the robot started.
        assert!(s.slam_frames >= 1 && s.slam_frames <= s.frames, "{s:?}");
        assert_eq!(
            (s.slam_mode, s.localization),
            (crate::app::telemetry::SlamMode::Mapping, None)
        );
        let b = bus.lock().unwrap();
        for id in [1, 2] {
            assert_eq!(b.motor(id).unwrap().goal_velocity(), 0);
            assert!(!b.motor(id).unwrap().torque_on());
        }
    }

    #[cfg(not(feature = "realsense"))]
    #[test]
    fn without_the_feature_the_robot_backend_says_how_to_build_it() {
        let args = RunArgs {
            headless: true,
            duration_s: 1.0,
            backend: "robot".into(),
            ..Default::default()
        };
        let e = crate::app::run::run(&args, Config::default()).unwrap_err().to_string();
        assert!(
            e.contains("--features realsense") && e.contains("realsense-sdk.sh"),
            "{e}"
        );
        let console = RunArgs {
            headless: false,
            ..args
        };
        let e = crate::app::run::run(&console, Config::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("--features realsense"), "the console says the same: {e}");
        let unknown = RunArgs {
            backend: "gazebo".into(),
            ..Default::default()
        };
        let e = crate::app::run::run(&unknown, Config::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`gazebo` is unknown (known: sim, robot)"), "{e}");
    }
}
