//! The SLAM task: mapping or localization ([`SlamEngine`]) on a thread of its own, fed by the
//! control task, answering with the pose and the map.
//!
//! The control task forwards every wheel and IMU sample and offers every depth frame; a frame is
//! taken only when the task is idle ([`SlamLink::offer_frame`]), so a slow scan match or loop
//! search skips frames instead of queueing them, and the control loop never waits. The task
//! publishes a [`SlamSnapshot`] through a `watch` channel after every frame it processes: the
//! `map_from_base` at that frame's stamp (the control task carries it forward to the moment of a
//! decision with its own odometry: [`PoseExtrapolator`](crate::nav::slam::extrapolate)), the mode,
//! localization's state, and, when the map changed (mapping: at most once per
//! [`MAP_PERIOD_S`] of sensor time; localization: once), the map and a [`PlanningMap`] built from it
//! here, off the control loop.
//!
//! Operator commands reach it through the same queue, in order with the data: switch mapping <->
//! localization (a refused switch is logged and the engine keeps its mode), and the operator's
//! pose estimate while localizing.
//!
//! Errors: a depth frame SLAM cannot take ends the task with the error, which the console's
//! supervisor turns into a fault that stops the robot (a pose nobody can vouch for must not
//! drive it). A rejected odometry sample (out of order, impossible jump) is logged and skipped,
//! as the odometry itself recovers from the next one.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context as _;
use tokio::sync::{mpsc, watch};

use crate::app::backend::SensorMsg;
use crate::app::telemetry::{LogLevel, LogLine};
use crate::config::Config;
use crate::hw::DepthFrame;
use crate::nav::geom::Pose2;
use crate::nav::grid::OccupancyGrid;
use crate::nav::localize::{LocalizationState, PoseEstimate};
use crate::nav::planner::{PlannerParams, PlanningMap};
use crate::nav::slam::mode::{SlamEngine, SlamMode};
use crate::nav::slam::odometry::WheelGeometry;

/// The mapping map is published (and planned on) at most this often, seconds of sensor time.
pub const MAP_PERIOD_S: f64 = 1.0;

/// The operator's pose estimate is taken with this spread: AMCL's default initial covariance
/// (0.5 m, pi/12 rad).
pub const OPERATOR_POSE_SIGMA: (f64, f64) = (0.5, std::f64::consts::PI / 12.0);

/// Queue of samples and commands to the task; at ~300 samples per second this is seconds of
/// slack, and samples beyond it are dropped (counted).
const QUEUE: usize = 4096;

/// What the control task sends.
#[derive(Debug, Clone)]
pub enum SlamInput {
    Sensor(SensorMsg),
    Frame(Arc<DepthFrame>),
    SetMode(SlamMode),
    /// The operator's `map_from_base` (localization only).
    SetPose(Pose2),
}

/// How the engine starts.
#[derive(Debug, Clone)]
pub enum SlamStart {
    /// Mapping from scratch, the robot at this `map_from_base`.
    Mapping { from: Pose2 },
    /// Localization in a saved map (`origin` names it in messages); `initial` is
    /// `(map_from_base, sigma_xy_m, sigma_yaw_rad)`, or `None` for global localization.
    Localizing {
        map: Arc<OccupancyGrid>,
        origin: String,
        initial: Option<(Pose2, f64, f64)>,
    },
}

impl SlamStart {
    /// Where the pose estimate starts before the first frame.
    pub fn initial_pose(&self) -> Pose2 {
        match self {
            SlamStart::Mapping { from } => *from,
            SlamStart::Localizing { initial, .. } => initial.map(|(p, _, _)| p).unwrap_or(Pose2::IDENTITY),
        }
    }
}

/// What the task publishes.
#[derive(Debug, Clone)]
pub struct SlamSnapshot {
    /// The stamp of the frame the pose is for (`None` before the first frame).
    pub stamp_s: Option<f64>,
    pub map_from_base: Pose2,
    pub mode: SlamMode,
    /// Localization's estimate (state, covariance); `None` while mapping.
    pub localization: Option<PoseEstimate>,
    /// Bumped whenever `map` (and `planning`) are replaced.
    pub map_version: u64,
    pub map: Option<Arc<OccupancyGrid>>,
    pub planning: Option<Arc<PlanningMap>>,
    /// Frames processed.
    pub frames: u64,
    /// Time the last frame took, milliseconds.
    pub frame_ms: f64,
}

impl SlamSnapshot {
    /// Whether the pose can be driven on: mapping (its own map), or localization tracking or
    /// in doubt. A doubt is driven through: stopped in front of furniture the map lacks, the
    /// robot would keep the scan that caused it forever (MORP still avoids what the camera sees).
    pub fn localized(&self) -> bool {
        match self.mode {
            SlamMode::Mapping => true,
            SlamMode::Localization => matches!(
                self.localization.map(|e| e.state),
                Some(LocalizationState::Tracking | LocalizationState::Doubtful)
            ),
        }
    }
}

/// The control task's end of the link.
pub struct SlamLink {
    tx: SyncSender<SlamInput>,
    busy: Arc<AtomicBool>,
    drops: Arc<AtomicU64>,
    /// Frames not offered because the task was still busy.
    pub skipped_frames: u64,
}

impl SlamLink {
    /// A sample or a command. Never blocks; a full queue drops it (counted in [`Self::drops`]).
    /// Returns false once the task has ended.
    pub fn send(&self, input: SlamInput) -> bool {
        match self.tx.try_send(input) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.drops.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    /// Hands `frame` over when the task is idle; otherwise skips it (counted).
    pub fn offer_frame(&mut self, frame: &Arc<DepthFrame>) -> bool {
        if self.busy.swap(true, Ordering::AcqRel) {
            self.skipped_frames += 1;
            return true;
        }
        self.send(SlamInput::Frame(frame.clone()))
    }

    /// Samples and commands dropped because the queue was full.
    pub fn drops(&self) -> u64 {
        self.drops.load(Ordering::Relaxed)
    }
}

/// The task's end: run it with [`SlamWorker::run`] on a blocking thread.
pub struct SlamWorker {
    engine: SlamEngine,
    rx: Receiver<SlamInput>,
    busy: Arc<AtomicBool>,
    out: watch::Sender<Arc<SlamSnapshot>>,
    log: Option<mpsc::Sender<LogLine>>,
    planner: PlannerParams,
    snapshot: SlamSnapshot,
    next_map_s: f64,
    rejected_odometry: u64,
}

/// Builds the engine (a map's likelihood field takes a moment: do this before the tasks start)
/// and the two ends of the link, with the first snapshot already published. `planning` is the
/// planning map of a localization map when the caller has one already.
pub fn start(
    cfg: &Config,
    how: &SlamStart,
    planning: Option<Arc<PlanningMap>>,
    log: Option<mpsc::Sender<LogLine>>,
) -> anyhow::Result<(SlamLink, SlamWorker, watch::Receiver<Arc<SlamSnapshot>>)> {
    let mut slam_params = cfg.slam.clone();
    // Loop searches run inside the task (its thread is the worker the system would hand them to).
    slam_params.inline_loop_closure = true;
    let wheels = WheelGeometry::from_robot(&cfg.robot);
    let seed = cfg.sim.seed;
    let engine = match how {
        SlamStart::Mapping { from } => SlamEngine::mapping_from(*from, slam_params, cfg.localize.clone(), wheels, seed)
            .context("starting SLAM in mapping mode")?,
        SlamStart::Localizing { map, origin, initial } => {
            SlamEngine::localizing(map, origin, *initial, slam_params, cfg.localize.clone(), wheels, seed)
                .with_context(|| format!("starting localization in {origin}"))?
        }
    };
    let mut snapshot = SlamSnapshot {
        stamp_s: None,
        map_from_base: engine.pose(),
        mode: engine.mode(),
        localization: engine.localization().copied(),
        map_version: 0,
        map: None,
        planning: None,
        frames: 0,
        frame_ms: 0.0,
    };
    if let SlamStart::Localizing { map, .. } = how {
        snapshot.map_version = 1;
        snapshot.map = Some(map.clone());
        snapshot.planning = Some(match planning {
            Some(p) => p,
            None => Arc::new(PlanningMap::new((**map).clone(), &cfg.planner)),
        });
    }
    let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
    let (out, out_rx) = watch::channel(Arc::new(snapshot.clone()));
    let busy = Arc::new(AtomicBool::new(false));
    let link = SlamLink {
        tx,
        busy: busy.clone(),
        drops: Arc::new(AtomicU64::new(0)),
        skipped_frames: 0,
    };
    let worker = SlamWorker {
        engine,
        rx,
        busy,
        out,
        log,
        planner: cfg.planner.clone(),
        snapshot,
        next_map_s: f64::NEG_INFINITY,
        rejected_odometry: 0,
    };
    Ok((link, worker, out_rx))
}

impl SlamWorker {
    /// Runs until the link is dropped (the control task ended: `Ok`) or SLAM fails (`Err`).
    pub fn run(mut self) -> anyhow::Result<()> {
        while let Ok(input) = self.rx.recv() {
            let r = self.take(input);
            if r.is_err() {
                self.busy.store(false, Ordering::Release);
            }
            r?;
        }
        Ok(())
    }

    fn log(&self, stamp_s: f64, level: LogLevel, text: String) {
        if let Some(log) = &self.log {
            let _ = log.try_send(LogLine { stamp_s, level, text });
        }
    }

    fn stamp(&self) -> f64 {
        self.snapshot.stamp_s.unwrap_or(0.0)
    }

    fn take(&mut self, input: SlamInput) -> anyhow::Result<()> {
        match input {
            SlamInput::Sensor(SensorMsg::Imu(s)) => self.engine.push_imu(&s),
            SlamInput::Sensor(SensorMsg::Wheels(w)) => {
                if let Err(e) = self.engine.push_wheels(&w) {
                    self.rejected_odometry += 1;
                    // The first and then every hundredth: a flaky encoder should not flood the log.
                    if self.rejected_odometry % 100 == 1 {
                        let n = self.rejected_odometry;
                        self.log(
                            w.stamp_s,
                            LogLevel::Warn,
                            format!("SLAM skipped a wheel sample ({n} so far): {e}"),
                        );
                    }
                }
            }
            SlamInput::Frame(frame) => {
                let t0 = Instant::now();
                let outcome = self
                    .engine
                    .push_depth_frame(&frame)
                    .with_context(|| format!("SLAM on the frame at {:.3} s", frame.stamp_s))?;
                let s = &mut self.snapshot;
                s.stamp_s = Some(frame.stamp_s);
                s.map_from_base = outcome.map_from_base;
                s.mode = outcome.mode;
                s.localization = self.engine.localization().copied();
                s.frames += 1;
                if s.mode == SlamMode::Mapping && frame.stamp_s >= self.next_map_s {
                    self.next_map_s = frame.stamp_s + MAP_PERIOD_S;
                    self.publish_map();
                }
                self.snapshot.frame_ms = t0.elapsed().as_secs_f64() * 1e3;
                // Idle before the snapshot goes out: whoever sees this frame's snapshot can hand
                // over the next frame (the other way round, a frame offered right after the
                // snapshot was skipped, and a test that waits for each frame waited forever).
                self.busy.store(false, Ordering::Release);
                self.out.send_replace(Arc::new(self.snapshot.clone()));
            }
            SlamInput::SetMode(mode) => self.set_mode(mode),
            SlamInput::SetPose(pose) => {
                let stamp = self.stamp();
                match self.engine.localizer() {
                    Some(l) => {
                        let (sxy, syaw) = OPERATOR_POSE_SIGMA;
                        match l.set_pose(pose, sxy, syaw) {
                            Ok(()) => {
                                self.snapshot.map_from_base = pose;
                                self.snapshot.localization = self.engine.localization().copied();
                                self.out.send_replace(Arc::new(self.snapshot.clone()));
                                self.log(
                                    stamp,
                                    LogLevel::Info,
                                    format!(
                                        "localizing from the operator's pose ({:.2}, {:.2}, {:.0} deg)",
                                        pose.x_m,
                                        pose.y_m,
                                        pose.yaw_rad.to_degrees()
                                    ),
                                );
                            }
                            Err(e) => self.log(stamp, LogLevel::Warn, format!("pose estimate refused: {e}")),
                        }
                    }
                    None => self.log(
                        stamp,
                        LogLevel::Warn,
                        "a pose estimate is for localization; SLAM is mapping (switch with Y)".into(),
                    ),
                }
            }
        }
        Ok(())
    }

    fn set_mode(&mut self, mode: SlamMode) {
        let stamp = self.stamp();
        if mode == self.engine.mode() {
            return;
        }
        let switched = match mode {
            SlamMode::Localization => self.engine.switch_to_localization(),
            SlamMode::Mapping => self.engine.switch_to_mapping(),
        };
        match switched {
            Ok(()) => {
                self.snapshot.mode = self.engine.mode();
                self.snapshot.map_from_base = self.engine.pose();
                self.snapshot.localization = self.engine.localization().copied();
                // Localization's map is the mapping session's final map; mapping shows its own
                // from the next frame on.
                self.next_map_s = f64::NEG_INFINITY;
                if mode == SlamMode::Localization {
                    self.publish_map();
                }
                self.out.send_replace(Arc::new(self.snapshot.clone()));
                let what = match mode {
                    SlamMode::Localization => "SLAM: localizing in the map built so far",
                    SlamMode::Mapping => "SLAM: mapping, extending the map",
                };
                self.log(stamp, LogLevel::Info, what.into());
            }
            Err(e) => self.log(stamp, LogLevel::Warn, format!("SLAM stays in its mode: {e}")),
        }
    }

    /// Publishes the engine's current map and a planning map of it. This runs on the SLAM
    /// thread (every [`MAP_PERIOD_S`] while mapping, and at the switch to localization), so the
    /// planning map skips the landmark table: its floods of the map (0.4 s on Willow Garage)
    /// would make SLAM skip frames. Planning on it is plain octile A*; the map SLAM starts
    /// localizing in is prepared with the table before the thread starts.
    fn publish_map(&mut self) {
        let grid = self.engine.occupancy_grid().into_owned();
        let params = PlannerParams {
            landmarks: 0,
            ..self.planner.clone()
        };
        let planning = PlanningMap::new(grid.clone(), &params);
        self.snapshot.map = Some(Arc::new(grid));
        self.snapshot.planning = Some(Arc::new(planning));
        self.snapshot.map_version += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::worlds::{load_scenario_with_people, true_map};
    use crate::hw::sim::simulator::Simulator;
    use crate::hw::{DepthCamera, DriveBase, Imu, VelocityCommand};

    fn small_cfg() -> Config {
        let mut cfg = Config::default();
        // A small camera keeps the test fast; SLAM's virtual scan does not need 848 x 480.
        cfg.camera.width_px = 212;
        cfg.camera.height_px = 120;
        cfg.sim.seed = 4;
        cfg
    }

    /// Drives the simulator through `steps` frames with `cmd`, feeding the link like the console
    /// does, and waiting for the task after each frame (so every frame is processed).
    fn drive(
        sim: &mut Simulator,
        link: &mut SlamLink,
        rx: &mut watch::Receiver<Arc<SlamSnapshot>>,
        cmd: VelocityCommand,
        steps: usize,
    ) {
        let mut imu = Vec::new();
        for _ in 0..steps {
            sim.command(cmd).unwrap();
            sim.run_until(sim.next_frame_time_s()).unwrap();
            imu.clear();
            sim.poll_imu(&mut imu).unwrap();
            for s in &imu {
                assert!(link.send(SlamInput::Sensor(SensorMsg::Imu(*s))));
            }
            if let Some(w) = sim.poll_wheels().unwrap() {
                assert!(link.send(SlamInput::Sensor(SensorMsg::Wheels(w))));
            }
            if let Some(f) = sim.poll_frame().unwrap() {
                let before = rx.borrow().frames;
                assert!(link.offer_frame(&Arc::new(f)));
                // A hang guard, not a timing check.
                let deadline = Instant::now() + std::time::Duration::from_secs(60);
                while rx.borrow().frames == before {
                    assert!(Instant::now() < deadline, "the SLAM task did not answer");
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            }
        }
    }

    #[test]
    fn localizing_in_the_world_map_tracks_the_true_pose_and_switches_to_mapping_and_back() {
        let cfg = small_cfg();
        let scenario = load_scenario_with_people("room", cfg.sim.seed, 0).unwrap();
        let map = Arc::new(true_map(&scenario.world, &cfg.robot));
        let start_pose = scenario.start;
        let mut sim = Simulator::new(&cfg, scenario).unwrap();
        let (log_tx, mut log_rx) = mpsc::channel(64);
        let how = SlamStart::Localizing {
            map: map.clone(),
            origin: "the room".into(),
            initial: Some((start_pose, 0.05, 0.03)),
        };
        let (mut link, worker, mut rx) = start(&cfg, &how, None, Some(log_tx)).unwrap();
        assert_eq!(rx.borrow().mode, SlamMode::Localization);
        assert!(
            rx.borrow().planning.is_some(),
            "localization plans on its map from the start"
        );
        assert_eq!(rx.borrow().map_from_base, start_pose);
        let thread = std::thread::spawn(move || worker.run());
        drive(&mut sim, &mut link, &mut rx, VelocityCommand::new(0.2, 0.3), 60);
        let s = rx.borrow().clone();
        assert_eq!(s.frames, 60);
        // Turning in place at full rate, as the follower does towards a new goal behind it.
        for k in 0..60 {
            drive(&mut sim, &mut link, &mut rx, VelocityCommand::new(0.0, 1.82), 1);
            let s = rx.borrow().clone();
            let err = s.map_from_base.distance_to(&sim.true_pose());
            assert!(
                s.localized() && err < 0.1,
                "turn {k}: {:?} {err:.3} m off",
                s.localization
            );
        }
        let s = rx.borrow().clone();
        assert!(s.localized(), "{:?}", s.localization);
        let err = s.map_from_base.distance_to(&sim.true_pose());
        assert!(
            err < 0.1,
            "localization {:?} vs truth {:?}",
            s.map_from_base,
            sim.true_pose()
        );

        // Mapping from here extends the map in the same frame.
        assert!(link.send(SlamInput::SetMode(SlamMode::Mapping)));
        drive(&mut sim, &mut link, &mut rx, VelocityCommand::new(0.2, -0.3), 45);
        let s = rx.borrow().clone();
        assert_eq!(s.mode, SlamMode::Mapping);
        assert!(s.map_version >= 2, "mapping published its map: {}", s.map_version);
        assert!(s.planning.is_some());
        assert!(
            s.map_from_base.distance_to(&sim.true_pose()) < 0.15,
            "{:?}",
            s.map_from_base
        );
        // An operator pose while mapping is refused with a message, not an error.
        assert!(link.send(SlamInput::SetPose(Pose2::IDENTITY)));
        assert!(link.send(SlamInput::SetMode(SlamMode::Localization)));
        drive(&mut sim, &mut link, &mut rx, VelocityCommand::new(0.1, 0.0), 10);
        assert_eq!(rx.borrow().mode, SlamMode::Localization);
        drop(link);
        thread.join().unwrap().unwrap();
        let mut lines = Vec::new();
        while let Ok(l) = log_rx.try_recv() {
            lines.push(l.text);
        }
        assert!(lines.iter().any(|l| l.contains("mapping, extending")), "{lines:?}");
        assert!(
            lines.iter().any(|l| l.contains("pose estimate is for localization")),
            "{lines:?}"
        );
        assert!(
            lines.iter().any(|l| l.contains("localizing in the map built")),
            "{lines:?}"
        );
    }

    #[test]
    fn a_busy_task_skips_frames_and_ends_cleanly_when_the_link_is_dropped() {
        let cfg = small_cfg();
        let how = SlamStart::Mapping {
            from: Pose2::new(1.0, 2.0, 0.5),
        };
        let (mut link, worker, rx) = start(&cfg, &how, None, None).unwrap();
        assert_eq!(rx.borrow().map_from_base, Pose2::new(1.0, 2.0, 0.5));
        assert!(rx.borrow().map.is_none(), "mapping has no map before its first frame");
        let frame = Arc::new(crate::app::recorder::synth::depth_frame(0.0, 64, 48, 3.0));
        // Nobody runs the worker yet: the first frame is taken, the next ones are skipped.
        assert!(link.offer_frame(&frame));
        assert!(link.offer_frame(&frame));
        assert!(link.offer_frame(&frame));
        assert_eq!(link.skipped_frames, 2);
        drop(link);
        // With the link gone the queued frame is still processed, then the task ends cleanly.
        worker.run().unwrap();
        let s = rx.borrow().clone();
        assert_eq!(s.frames, 1);
        assert_eq!(s.stamp_s, Some(0.0));
        assert_eq!(s.map_version, 1, "the first mapping frame publishes a map");
    }

    #[test]
    fn a_full_queue_drops_and_counts_and_a_dead_task_is_reported() {
        let cfg = small_cfg();
        let (link, worker, _rx) = start(&cfg, &SlamStart::Mapping { from: Pose2::IDENTITY }, None, None).unwrap();
        let imu = crate::hw::ImuSample {
            stamp_s: 0.0,
            gyro_radps: [0.0; 3],
            accel_mps2: [0.0, 0.0, 9.81],
        };
        for _ in 0..QUEUE + 10 {
            assert!(link.send(SlamInput::Sensor(SensorMsg::Imu(imu))));
        }
        assert_eq!(link.drops(), 10);
        drop(worker);
        assert!(!link.send(SlamInput::Sensor(SensorMsg::Imu(imu))), "the task is gone");
    }

    #[test]
    fn goals_are_driven_on_while_tracking_or_in_doubt_and_wait_otherwise() {
        let estimate = |state| PoseEstimate {
            pose: Pose2::IDENTITY,
            filter_mean: Pose2::IDENTITY,
            covariance: [[0.0; 3]; 3],
            cluster_weight: 1.0,
            spread_m: 0.0,
            state,
            particles: 0,
            inlier_fraction: 1.0,
            refined: false,
        };
        let snap = |mode, localization: Option<LocalizationState>| SlamSnapshot {
            stamp_s: None,
            map_from_base: Pose2::IDENTITY,
            mode,
            localization: localization.map(estimate),
            map_version: 0,
            map: None,
            planning: None,
            frames: 0,
            frame_ms: 0.0,
        };
        assert!(snap(SlamMode::Mapping, None).localized());
        for (state, drive) in [
            (LocalizationState::Lost, false),
            (LocalizationState::Converging, false),
            (LocalizationState::Doubtful, true),
            (LocalizationState::Tracking, true),
        ] {
            assert_eq!(snap(SlamMode::Localization, Some(state)).localized(), drive, "{state}");
        }
        assert!(!snap(SlamMode::Localization, None).localized());
    }
}
