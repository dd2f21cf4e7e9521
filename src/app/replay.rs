//! Replaying a session recording: the console's views driven by the log, and re-running the
//! recorded sensor data through the stack.
//!
//! Entry points:
//! - [`Timeline::load`] reads a recording (finished or cut) into per-topic, time-sorted tracks;
//!   [`Timeline::telemetry_at`] rebuilds the [`Telemetry`] the console showed at a log time (the
//!   newest state, lanes, path, map, depth thumbnail, battery and rates at or before it), and
//!   [`Timeline::logs_between`] the log lines of an interval. The console's UI renders these
//!   unchanged ([`crate::app::ui::terminal::replay_loop`]).
//! - [`ReplayClock`]: play/pause, seek, step and speed over the recording's time, pure (wall time
//!   comes in as a value).
//! - [`rerun`]: feeds the recorded depth frames (recorded with `--record-depth full`), operator
//!   actions, wheel ticks and IMU samples through MORP, the arbitration/policy stack
//!   ([`Autonomy`]) and the wheel odometry again, with any configuration, and compares what comes
//!   out with what was recorded, per channel ([`RerunReport`]).
//!
//! Not re-run: SLAM (not yet in the control loop, so there is nothing recorded to compare with)
//! and the global planner's map updates beyond the recorded grids.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use anyhow::Context as _;
use base64::Engine as _;
use serde::{Deserialize, Serialize};

use crate::app::autonomy::Autonomy;
use crate::app::episode::RobotState;
use crate::app::recorder::convert::{self, PoseInFrame, PosesInFrame};
use crate::app::recorder::read::{self, Bookmark, MessageView, ScanEnd};
use crate::app::recorder::schema::{Topic, SESSION_METADATA_NAME};
use crate::app::telemetry::{Command, DepthThumbnail, LaneView, LogLevel, LogLine, SlamMode, TaskRate, Telemetry};
use crate::config::Config;
use crate::hw::{DepthFrame, ImuSample, VelocityCommand, WheelTicks};
use crate::nav::depth::{DepthImage, Intrinsics};
use crate::nav::geom::Pose2;
use crate::nav::grid::{MapLimits, OccupancyGrid};
use crate::nav::planner::PlanningMap;
use crate::nav::slam::mode::SlamEngine;
use crate::nav::slam::odometry::{WheelGeometry, WheelOdometry};

/// Width and height of the depth thumbnails the console's depth pane shows.
pub const THUMBNAIL_PX: (usize, usize) = (80, 30);
/// Shortest log-time gap between two depth frames decoded into thumbnails (4 Hz).
pub const THUMBNAIL_PERIOD_NS: u64 = 250_000_000;

// ---------------------------------------------------------------------------------------------
// Decoding the recorded messages.

#[derive(Debug, Deserialize)]
struct BlockerMsg {
    kind: String,
    detail: String,
}

/// `/dpoom/state` as recorded (see `dpoom.NavState`).
#[derive(Debug, Deserialize)]
struct StateMsg {
    /// Exact robot-clock stamp (absent in recordings made before it was added).
    stamp_s: Option<f64>,
    pose: Pose2,
    true_pose: Option<Pose2>,
    velocity: VelocityCommand,
    command: VelocityCommand,
    commander: String,
    local_policy: String,
    estop: bool,
    slam_mode: String,
    localized: bool,
    blocker: BlockerMsg,
    goal: Option<Pose2>,
    distance_remaining_m: Option<f64>,
    eta_s: Option<f64>,
    replans: u32,
    max_step_mm: f64,
}

/// One decoded navigation state.
#[derive(Debug, Clone, PartialEq)]
pub struct StateRec {
    pub log_time_ns: u64,
    pub stamp_s: f64,
    pub pose: Pose2,
    pub true_pose: Option<Pose2>,
    pub velocity: VelocityCommand,
    pub command: VelocityCommand,
    pub commander: crate::app::telemetry::Commander,
    pub local_policy: crate::app::telemetry::LocalPolicyKind,
    pub estop: bool,
    pub slam_mode: SlamMode,
    pub localized: bool,
    pub blocker: crate::app::telemetry::Blocker,
    pub goal: Option<Pose2>,
    pub distance_remaining_m: Option<f64>,
    pub eta_s: Option<f64>,
    pub replans: u32,
    pub max_step_mm: f64,
}

fn decode_state(log_time_ns: u64, data: &[u8]) -> Result<StateRec, String> {
    let m: StateMsg = serde_json::from_slice(data).map_err(|e| e.to_string())?;
    let bad = |what: &str, v: &str| format!("unknown {what} `{v}`");
    Ok(StateRec {
        log_time_ns,
        stamp_s: m.stamp_s.unwrap_or(log_time_ns as f64 * 1e-9),
        pose: m.pose,
        true_pose: m.true_pose,
        velocity: m.velocity,
        command: m.command,
        commander: convert::parse_commander(&m.commander).ok_or_else(|| bad("commander", &m.commander))?,
        local_policy: convert::parse_policy(&m.local_policy).ok_or_else(|| bad("local policy", &m.local_policy))?,
        estop: m.estop,
        slam_mode: convert::parse_slam_mode(&m.slam_mode).ok_or_else(|| bad("SLAM mode", &m.slam_mode))?,
        localized: m.localized,
        blocker: convert::parse_blocker(&m.blocker.kind, &m.blocker.detail)
            .ok_or_else(|| bad("blocker", &m.blocker.kind))?,
        goal: m.goal,
        distance_remaining_m: m.distance_remaining_m,
        eta_s: m.eta_s,
        replans: m.replans,
        max_step_mm: m.max_step_mm,
    })
}

#[derive(Debug, Deserialize)]
struct LaneMsg {
    range_m: f64,
    lateral_m: f64,
    stop: String,
    column_px: f64,
    row_px: f64,
}

#[derive(Debug, Deserialize)]
struct LanesMsg {
    lanes: Vec<LaneMsg>,
}

fn decode_lanes(data: &[u8]) -> Result<Vec<LaneView>, String> {
    let m: LanesMsg = serde_json::from_slice(data).map_err(|e| e.to_string())?;
    m.lanes
        .into_iter()
        .map(|l| {
            Ok(LaneView {
                range_m: l.range_m,
                lateral_m: l.lateral_m,
                stop: convert::parse_lane_stop(&l.stop).ok_or_else(|| format!("unknown lane stop `{}`", l.stop))?,
                column_px: l.column_px,
                row_px: l.row_px,
            })
        })
        .collect()
}

#[derive(Debug, Deserialize)]
struct CellSize {
    x: f64,
}

#[derive(Debug, Deserialize)]
struct GridMsg {
    pose: convert::Pose,
    column_count: usize,
    cell_size: CellSize,
    data: String,
}

fn b64(data: &str) -> Result<Vec<u8>, String> {
    base64::engine::general_purpose::STANDARD
        .decode(data)
        .map_err(|e| format!("bad base64: {e}"))
}

/// A recorded `foxglove.Grid` back into an [`OccupancyGrid`] (bit-exact limits and cells).
fn decode_grid(data: &[u8]) -> Result<OccupancyGrid, String> {
    let m: GridMsg = serde_json::from_slice(data).map_err(|e| e.to_string())?;
    let bytes = b64(&m.data)?;
    if m.column_count == 0 || bytes.len() % m.column_count != 0 {
        return Err(format!(
            "{} cells do not fill rows of {} columns",
            bytes.len(),
            m.column_count
        ));
    }
    if !(m.cell_size.x > 0.0 && m.cell_size.x.is_finite()) {
        return Err(format!("cell size {} is not a positive length", m.cell_size.x));
    }
    let limits = MapLimits::new(
        m.column_count,
        bytes.len() / m.column_count,
        m.cell_size.x,
        m.pose.position.x,
        m.pose.position.y,
    );
    let cells = bytes.iter().map(|b| convert::parse_occupancy(*b as i8)).collect();
    OccupancyGrid::from_cells(limits, cells).ok_or_else(|| "grid size mismatch".to_string())
}

#[derive(Debug, Deserialize)]
struct RawImageMsg {
    width: usize,
    height: usize,
    encoding: String,
    data: String,
}

/// A recorded `foxglove.RawImage` depth frame back into meters (0 = invalid).
fn decode_depth(data: &[u8]) -> Result<(DepthImage, String), String> {
    let m: RawImageMsg = serde_json::from_slice(data).map_err(|e| e.to_string())?;
    let bytes = b64(&m.data)?;
    let n = m.width * m.height;
    let depth: Vec<f32> = match m.encoding.as_str() {
        "16UC1" if bytes.len() == 2 * n => bytes
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]) as f32 / 1000.0)
            .collect(),
        "32FC1" if bytes.len() == 4 * n => bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        e => {
            return Err(format!(
                "depth image {}x{} {e} with {} bytes is not 16UC1 or 32FC1 of that size",
                m.width,
                m.height,
                bytes.len()
            ))
        }
    };
    let img = DepthImage::from_vec(m.width, m.height, depth).map_err(|e| e.to_string())?;
    Ok((img, m.encoding))
}

#[derive(Debug, Deserialize)]
struct CalibrationMsg {
    width: usize,
    height: usize,
    #[serde(rename = "K")]
    k: [f64; 9],
}

fn decode_calibration(data: &[u8]) -> Result<Intrinsics, String> {
    let m: CalibrationMsg = serde_json::from_slice(data).map_err(|e| e.to_string())?;
    Ok(Intrinsics {
        width: m.width,
        height: m.height,
        fx: m.k[0],
        fy: m.k[4],
        cx: m.k[2],
        cy: m.k[5],
    })
}

#[derive(Debug, Deserialize)]
struct BatteryMsg {
    voltage_v: f64,
    warn_v: f64,
    full_v: f64,
    empty_v: f64,
}

#[derive(Debug, Deserialize)]
struct TaskMsg {
    name: String,
    target_hz: f64,
    achieved_hz: f64,
    staleness_s: f64,
}

#[derive(Debug, Deserialize)]
struct TaskRatesMsg {
    tasks: Vec<TaskMsg>,
}

#[derive(Debug, Deserialize)]
struct LogMsg {
    level: u8,
    message: String,
}

#[derive(Debug, Deserialize)]
struct OperatorMsg {
    args: Command,
}

#[derive(Debug, Deserialize)]
struct WheelsMsg {
    left_ticks: i64,
    right_ticks: i64,
}

#[derive(Debug, Deserialize)]
struct ImuMsg {
    gyro_radps: [f64; 3],
    accel_mps2: [f64; 3],
}

fn log_level_of(v: u8) -> LogLevel {
    match v {
        0 | 1 => LogLevel::Debug,
        2 => LogLevel::Info,
        3 => LogLevel::Warn,
        _ => LogLevel::Error,
    }
}

fn decode_error(path: &Path, m: &MessageView<'_>, why: String) -> anyhow::Error {
    anyhow::anyhow!(
        "{}: message at {} ns on {} does not decode: {why}",
        path.display(),
        m.log_time_ns,
        m.channel.topic
    )
}

// ---------------------------------------------------------------------------------------------
// The timeline.

/// Battery fields of the telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryRec {
    pub voltage_v: f64,
    pub warn_v: f64,
    pub full_v: f64,
    pub empty_v: f64,
}

/// A recording loaded for replay: every track sorted by log time.
#[derive(Debug, Clone, Default)]
pub struct Timeline {
    pub file: String,
    pub end: ScanEnd,
    /// The `dpoom.session` metadata (config, version, git revision, world), if recorded.
    pub meta: BTreeMap<String, String>,
    /// Earliest and latest log time of any message.
    pub start_ns: u64,
    pub end_ns: u64,
    pub states: Vec<StateRec>,
    pub lanes: Vec<(u64, Vec<LaneView>)>,
    pub paths: Vec<(u64, Arc<Vec<Pose2>>)>,
    pub maps: Vec<(u64, Arc<OccupancyGrid>)>,
    pub depth: Vec<(u64, Arc<DepthThumbnail>)>,
    pub battery: Vec<(u64, BatteryRec)>,
    pub rates: Vec<(u64, Vec<TaskRate>)>,
    pub logs: Vec<(u64, LogLine)>,
    pub bookmarks: Vec<Bookmark>,
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
}

/// The index of the newest entry at or before `t` in a time-sorted track.
fn at_or_before<T>(track: &[(u64, T)], t: u64) -> Option<&T> {
    let n = track.partition_point(|(ts, _)| *ts <= t);
    n.checked_sub(1).map(|i| &track[i].1)
}

impl Timeline {
    /// Loads `path`. `thumbnails`: decode depth frames into the console's thumbnails (costs a
    /// few milliseconds a frame; a headless summary skips it).
    pub fn load(path: &Path, thumbnails: bool) -> anyhow::Result<Self> {
        let input = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let mut tl = Timeline {
            file: path.display().to_string(),
            start_ns: u64::MAX,
            ..Timeline::default()
        };
        // The depth pane's colour scale: the recorded camera's range (metadata comes first).
        let mut last_thumb_ns: Option<u64> = None;
        let max_range_m = std::cell::Cell::new(crate::config::CameraConfig::default().max_range_m as f32);
        let end = read::scan(
            std::io::BufReader::with_capacity(256 * 1024, input),
            |m| -> anyhow::Result<()> {
                let t = m.log_time_ns;
                tl.start_ns = tl.start_ns.min(t);
                tl.end_ns = tl.end_ns.max(t);
                *tl.counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
                let Some(topic) = Topic::from_name(&m.channel.topic) else {
                    return Ok(());
                };
                let err = |why: String| decode_error(path, &m, why);
                match topic {
                    Topic::State => tl.states.push(decode_state(t, m.data).map_err(err)?),
                    Topic::Lanes => tl.lanes.push((t, decode_lanes(m.data).map_err(err)?)),
                    Topic::Path => {
                        let p: PosesInFrame = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                        tl.paths
                            .push((t, Arc::new(p.poses.iter().map(|q| q.to_pose2()).collect())));
                    }
                    Topic::Map => tl.maps.push((t, Arc::new(decode_grid(m.data).map_err(err)?))),
                    // At most THUMBNAIL_RATE_HZ: a full-rate recording would otherwise cost
                    // minutes of decoding per hour of session for a pane the eye samples anyway.
                    Topic::Depth
                        if thumbnails && last_thumb_ns.is_none_or(|l: u64| t < l || t - l >= THUMBNAIL_PERIOD_NS) =>
                    {
                        last_thumb_ns = Some(t);
                        let (img, _) = decode_depth(m.data).map_err(err)?;
                        let (w, h) = THUMBNAIL_PX;
                        tl.depth.push((
                            t,
                            Arc::new(crate::app::console::thumbnail_image(&img, w, h, max_range_m.get())),
                        ));
                    }
                    Topic::Battery => {
                        let b: BatteryMsg = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                        tl.battery.push((
                            t,
                            BatteryRec {
                                voltage_v: b.voltage_v,
                                warn_v: b.warn_v,
                                full_v: b.full_v,
                                empty_v: b.empty_v,
                            },
                        ));
                    }
                    Topic::TaskRates => {
                        let r: TaskRatesMsg = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                        let rates = r
                            .tasks
                            .into_iter()
                            .map(|k| TaskRate {
                                name: k.name,
                                target_hz: k.target_hz,
                                achieved_hz: k.achieved_hz,
                                staleness_s: k.staleness_s,
                                history_hz: Vec::new(),
                            })
                            .collect();
                        tl.rates.push((t, rates));
                    }
                    Topic::Log => {
                        let l: LogMsg = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                        tl.logs.push((
                            t,
                            LogLine {
                                stamp_s: t as f64 * 1e-9,
                                level: log_level_of(l.level),
                                text: l.message,
                            },
                        ));
                    }
                    Topic::Bookmark => {
                        let v: serde_json::Value = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                        tl.bookmarks.push(Bookmark {
                            log_time_ns: t,
                            text: v["text"].as_str().unwrap_or("").to_string(),
                        });
                    }
                    _ => {}
                }
                Ok(())
            },
            |meta| {
                if meta.name == SESSION_METADATA_NAME {
                    if let Some(cfg) = meta
                        .metadata
                        .get("config_toml")
                        .and_then(|t| Config::from_toml_str(t, "recorded config").ok())
                    {
                        max_range_m.set(cfg.camera.max_range_m as f32);
                    }
                }
                Ok(())
            },
        )?;
        if let Some(meta) = end.metadata.get(SESSION_METADATA_NAME) {
            tl.meta = meta.clone();
        }
        tl.end = end;
        if tl.start_ns == u64::MAX {
            tl.start_ns = 0;
        }
        // Messages are written in arrival order, which is time order per source but not across
        // sources (the map can trail the state of the same instant): sort every track.
        tl.states.sort_by_key(|s| s.log_time_ns);
        tl.lanes.sort_by_key(|x| x.0);
        tl.paths.sort_by_key(|x| x.0);
        tl.maps.sort_by_key(|x| x.0);
        tl.depth.sort_by_key(|x| x.0);
        tl.battery.sort_by_key(|x| x.0);
        tl.rates.sort_by_key(|x| x.0);
        tl.logs.sort_by_key(|x| x.0);
        tl.bookmarks.sort_by_key(|b| b.log_time_ns);
        Ok(tl)
    }

    pub fn duration_s(&self) -> f64 {
        self.end_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }

    /// Log times of the navigation states: the replay's steps.
    pub fn step_times(&self) -> Vec<u64> {
        self.states.iter().map(|s| s.log_time_ns).collect()
    }

    /// The newest state at or before `t_ns`.
    pub fn state_at(&self, t_ns: u64) -> Option<&StateRec> {
        let n = self.states.partition_point(|s| s.log_time_ns <= t_ns);
        n.checked_sub(1).map(|i| &self.states[i])
    }

    /// The console's telemetry as of log time `t_ns`.
    pub fn telemetry_at(&self, t_ns: u64) -> Telemetry {
        let backend = self.meta.get("backend").cloned().unwrap_or_else(|| "replay".into());
        let mut t = Telemetry::empty(&format!("replay of {backend}"));
        t.stamp_s = t_ns as f64 * 1e-9;
        if let Some(s) = self.state_at(t_ns) {
            t.pose = s.pose;
            t.true_pose = s.true_pose;
            t.velocity = s.velocity;
            t.command = s.command;
            t.commander = s.commander;
            t.local_policy = s.local_policy;
            t.estop = s.estop;
            t.slam_mode = s.slam_mode;
            t.localized = s.localized;
            t.blocker = s.blocker.clone();
            t.goal = s.goal;
            t.distance_remaining_m = s.distance_remaining_m;
            t.eta_s = s.eta_s;
            t.replans = s.replans;
            t.max_step_mm = s.max_step_mm;
        }
        if let Some(l) = at_or_before(&self.lanes, t_ns) {
            t.lanes = l.clone();
        }
        if let Some(p) = at_or_before(&self.paths, t_ns) {
            t.path = p.clone();
        }
        if let Some(m) = at_or_before(&self.maps, t_ns) {
            t.map_revision = m.revision();
            t.map = Some(m.clone());
        }
        if let Some(d) = at_or_before(&self.depth, t_ns) {
            t.depth = Some(d.clone());
        }
        if let Some(b) = at_or_before(&self.battery, t_ns) {
            t.battery_v = Some(b.voltage_v);
            t.battery_warn_v = b.warn_v;
            t.battery_full_v = b.full_v;
            t.battery_empty_v = b.empty_v;
        }
        if let Some(r) = at_or_before(&self.rates, t_ns) {
            t.rates = r.clone();
        }
        t
    }

    /// Log lines with `from_ns < t <= to_ns` (`from_ns == None`: from the start), oldest first.
    pub fn logs_between(&self, from_ns: Option<u64>, to_ns: u64) -> Vec<LogLine> {
        let a = match from_ns {
            Some(f) => self.logs.partition_point(|(t, _)| *t <= f),
            None => 0,
        };
        let b = self.logs.partition_point(|(t, _)| *t <= to_ns);
        self.logs[a..b.max(a)].iter().map(|(_, l)| l.clone()).collect()
    }
}

// ---------------------------------------------------------------------------------------------
// The clock.

/// Replay speeds, slowest first.
pub const SPEEDS: [f64; 6] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

/// Where the replay is and how it moves: log time in nanoseconds between `start_ns` and
/// `end_ns`. Starts paused at the start, at 1x. Playing stops at the end.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayClock {
    start_ns: u64,
    end_ns: u64,
    pos_ns: u64,
    playing: bool,
    speed_idx: usize,
    /// Sorted step times (the navigation states), for [`Self::step`].
    steps: Arc<Vec<u64>>,
}

impl ReplayClock {
    pub fn new(start_ns: u64, end_ns: u64, mut steps: Vec<u64>) -> Self {
        steps.sort_unstable();
        steps.dedup();
        Self {
            start_ns,
            end_ns: end_ns.max(start_ns),
            pos_ns: start_ns,
            playing: false,
            speed_idx: 2,
            steps: Arc::new(steps),
        }
    }

    pub fn position_ns(&self) -> u64 {
        self.pos_ns
    }
    /// Seconds since the start of the recording.
    pub fn position_s(&self) -> f64 {
        (self.pos_ns - self.start_ns) as f64 / 1e9
    }
    pub fn duration_s(&self) -> f64 {
        (self.end_ns - self.start_ns) as f64 / 1e9
    }
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }
    pub fn playing(&self) -> bool {
        self.playing
    }
    pub fn speed(&self) -> f64 {
        SPEEDS[self.speed_idx]
    }
    pub fn at_end(&self) -> bool {
        self.pos_ns >= self.end_ns
    }

    /// Play or pause; playing from the end starts over.
    pub fn toggle_play(&mut self) {
        if self.playing {
            self.playing = false;
        } else {
            if self.at_end() {
                self.pos_ns = self.start_ns;
            }
            self.playing = true;
        }
    }

    pub fn pause(&mut self) {
        self.playing = false;
    }

    /// Advances by `wall_dt_s` of wall time at the current speed when playing; pauses at the
    /// end. Returns whether the position moved.
    pub fn advance(&mut self, wall_dt_s: f64) -> bool {
        if !self.playing || wall_dt_s.is_nan() || wall_dt_s <= 0.0 {
            return false;
        }
        let before = self.pos_ns;
        let d = (wall_dt_s * self.speed() * 1e9).round();
        let d = if d.is_finite() {
            d.min(u64::MAX as f64) as u64
        } else {
            u64::MAX
        };
        self.pos_ns = self.pos_ns.saturating_add(d).min(self.end_ns);
        if self.at_end() {
            self.playing = false;
        }
        self.pos_ns != before
    }

    /// Jumps to `offset_s` seconds from the start (clamped to the recording).
    pub fn seek_to(&mut self, offset_s: f64) {
        let s = if offset_s.is_finite() { offset_s.max(0.0) } else { 0.0 };
        let ns = (s * 1e9).round().min((self.end_ns - self.start_ns) as f64) as u64;
        self.pos_ns = self.start_ns + ns;
    }

    /// Moves by `delta_s` seconds (negative: back), clamped.
    pub fn seek_by(&mut self, delta_s: f64) {
        self.seek_to(self.position_s() + delta_s);
    }

    pub fn seek_start(&mut self) {
        self.pos_ns = self.start_ns;
    }
    pub fn seek_end(&mut self) {
        self.pos_ns = self.end_ns;
        self.playing = false;
    }

    /// Pauses and moves `n` steps (navigation states) forward, or back when negative; stays
    /// put when there is no further step. Returns whether it moved.
    pub fn step(&mut self, n: i32) -> bool {
        self.playing = false;
        let before = self.pos_ns;
        for _ in 0..n.unsigned_abs() {
            let next = if n > 0 {
                let i = self.steps.partition_point(|t| *t <= self.pos_ns);
                self.steps.get(i).copied()
            } else {
                let i = self.steps.partition_point(|t| *t < self.pos_ns);
                i.checked_sub(1).map(|i| self.steps[i])
            };
            match next {
                Some(t) => self.pos_ns = t.clamp(self.start_ns, self.end_ns),
                None => break,
            }
        }
        self.pos_ns != before
    }

    /// One speed up (`faster`) or down the [`SPEEDS`] ladder, clamped.
    pub fn change_speed(&mut self, faster: bool) {
        self.speed_idx = if faster {
            (self.speed_idx + 1).min(SPEEDS.len() - 1)
        } else {
            self.speed_idx.saturating_sub(1)
        };
    }
}

/// Parses a typed replay time: `12.5` (seconds from the start), `+5` / `-5` (relative), or
/// `m:ss(.s)`. Returns the absolute offset from the start in seconds.
pub fn parse_seek_text(text: &str, now_s: f64) -> Result<f64, String> {
    let t = text.trim();
    if t.is_empty() {
        return Err("type a time in seconds (12.5), +/-seconds, or m:ss".into());
    }
    let (rel, body) = match t.as_bytes()[0] {
        b'+' => (1.0, &t[1..]),
        b'-' => (-1.0, &t[1..]),
        _ => (0.0, t),
    };
    let secs = match body.split_once(':') {
        Some((m, s)) => {
            let m: f64 = m
                .trim()
                .parse()
                .map_err(|_| format!("`{m}` is not a number of minutes"))?;
            let s: f64 = s
                .trim()
                .parse()
                .map_err(|_| format!("`{s}` is not a number of seconds"))?;
            if !(0.0..60.0).contains(&s) {
                return Err(format!("`{s}` seconds must be in 0..60"));
            }
            m * 60.0 + s
        }
        None => body
            .trim()
            .parse()
            .map_err(|_| format!("`{body}` is not a number of seconds"))?,
    };
    if !secs.is_finite() || secs < 0.0 {
        return Err(format!("`{t}` is not a time"));
    }
    Ok(if rel == 0.0 { secs } else { now_s + rel * secs })
}

// ---------------------------------------------------------------------------------------------
// Headless summary.

/// One replayed pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReplayPose {
    pub stamp_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// What `dpoom replay FILE --headless` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplaySummary {
    pub file: String,
    pub finished: bool,
    pub stop_reason: Option<String>,
    pub duration_s: f64,
    pub start_s: f64,
    pub end_s: f64,
    pub messages: u64,
    pub channels: BTreeMap<String, u64>,
    pub meta: BTreeMap<String, String>,
    pub bookmarks: Vec<(f64, String)>,
    pub log_lines: usize,
    /// The pose of every navigation state, as the replayed telemetry shows it stepping through
    /// the recording with [`ReplayClock::step`].
    pub poses: Vec<ReplayPose>,
    pub final_pose: Option<Pose2>,
}

/// Steps the replay clock through every state and collects the replayed poses.
pub fn summarize(tl: &Timeline) -> ReplaySummary {
    let mut clock = ReplayClock::new(tl.start_ns, tl.end_ns, tl.step_times());
    let mut poses = Vec::with_capacity(tl.states.len());
    // The first state may sit exactly at the start; step() only moves past the position.
    let mut at_state = tl.states.first().is_some_and(|s| s.log_time_ns == clock.position_ns());
    loop {
        if at_state {
            let t = tl.telemetry_at(clock.position_ns());
            let stamp_s = tl.state_at(clock.position_ns()).map(|s| s.stamp_s).unwrap_or(t.stamp_s);
            poses.push(ReplayPose {
                stamp_s,
                x_m: t.pose.x_m,
                y_m: t.pose.y_m,
                yaw_rad: t.pose.yaw_rad,
            });
        }
        if !clock.step(1) {
            break;
        }
        at_state = true;
    }
    ReplaySummary {
        file: tl.file.clone(),
        finished: tl.end.finished,
        stop_reason: tl.end.stop_reason.clone(),
        duration_s: tl.duration_s(),
        start_s: tl.start_ns as f64 * 1e-9,
        end_s: tl.end_ns as f64 * 1e-9,
        messages: tl.end.messages,
        channels: tl.counts.clone(),
        meta: tl
            .meta
            .iter()
            .filter(|(k, _)| k.as_str() != "config_toml")
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect(),
        bookmarks: tl
            .bookmarks
            .iter()
            .map(|b| {
                (
                    (b.log_time_ns.saturating_sub(tl.start_ns)) as f64 * 1e-9,
                    b.text.clone(),
                )
            })
            .collect(),
        log_lines: tl.logs.len(),
        final_pose: tl.states.last().map(|s| s.pose),
        poses,
    }
}

// ---------------------------------------------------------------------------------------------
// Re-running the stack.

/// Differences on one channel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Diff {
    pub n: u64,
    pub rmse: f64,
    pub max_abs: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct DiffAcc {
    n: u64,
    sum_sq: f64,
    max_abs: f64,
}

impl DiffAcc {
    fn push(&mut self, recorded: f64, rerun: f64) {
        let (a, b) = (convert::finite_or_zero(recorded), convert::finite_or_zero(rerun));
        let d = (a - b).abs();
        self.n += 1;
        self.sum_sq += d * d;
        self.max_abs = self.max_abs.max(d);
    }
    fn done(&self) -> Diff {
        Diff {
            n: self.n,
            rmse: if self.n > 0 {
                (self.sum_sq / self.n as f64).sqrt()
            } else {
                0.0
            },
            max_abs: self.max_abs,
        }
    }
}

/// The per-channel accumulators of a rerun.
#[derive(Debug, Default)]
struct Accs {
    range: DiffAcc,
    lateral: DiffAcc,
    lin: DiffAcc,
    ang: DiffAcc,
    odom_xy: DiffAcc,
    odom_yaw: DiffAcc,
    slam_xy: DiffAcc,
    slam_yaw: DiffAcc,
}

impl Accs {
    fn lanes(&mut self, recorded: &[LaneView], rerun: &[LaneView], report: &mut RerunReport) {
        if recorded.len() != rerun.len() {
            report.lane_count_mismatches += 1;
        }
        for (a, b) in recorded.iter().zip(rerun) {
            self.range.push(a.range_m, b.range_m);
            self.lateral.push(a.lateral_m, b.lateral_m);
            if a.stop != b.stop {
                report.lane_stop_mismatches += 1;
            }
        }
    }
}

/// What `dpoom replay FILE --rerun` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RerunReport {
    pub file: String,
    /// Where the configuration came from: a file, "recorded" (the session's own) or "default".
    pub config: String,
    /// Recorded decisions (navigation states).
    pub decisions: u64,
    /// Decisions re-run (those with a recorded depth frame at their time).
    pub rerun: u64,
    /// Decisions without a full-rate depth frame (recorded throttled or dropped).
    pub missing_depth: u64,
    /// Encodings of the depth frames used (`32FC1` is exact, `16UC1` rounds to millimetres).
    pub depth_encodings: Vec<String>,
    /// Decisions whose lane count differs (a changed `morp.lanes`).
    pub lane_count_mismatches: u64,
    /// Lanes whose stop reason differs.
    pub lane_stop_mismatches: u64,
    /// Decisions whose commander differs.
    pub commander_mismatches: u64,
    /// Per channel: `lane_range_m`, `lane_lateral_m`, `cmd_linear_mps`, `cmd_angular_radps`,
    /// `odom_xy_m`, `odom_yaw_rad`.
    pub channels: BTreeMap<String, Diff>,
}

impl RerunReport {
    /// A human-readable table.
    pub fn render(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(s, "rerun of {} with the {} configuration", self.file, self.config);
        let _ = writeln!(
            s,
            "decisions: {} recorded, {} re-run, {} without a full-rate depth frame",
            self.decisions, self.rerun, self.missing_depth
        );
        if !self.depth_encodings.is_empty() {
            let _ = writeln!(s, "depth:     {}", self.depth_encodings.join(", "));
        }
        let _ = writeln!(
            s,
            "mismatches: lane count {}, lane stop {}, commander {}",
            self.lane_count_mismatches, self.lane_stop_mismatches, self.commander_mismatches
        );
        let _ = writeln!(s, "{:<20} {:>8} {:>12} {:>12}", "channel", "n", "rmse", "max");
        for (k, d) in &self.channels {
            let _ = writeln!(s, "{k:<20} {:>8} {:>12.3e} {:>12.3e}", d.n, d.rmse, d.max_abs);
        }
        s
    }
}

/// The configuration a rerun uses: `explicit` when given, else the one the session recorded.
pub fn rerun_config(
    tl_meta: &BTreeMap<String, String>,
    explicit: Option<(&Path, &Config)>,
) -> anyhow::Result<(Config, String)> {
    if let Some((path, cfg)) = explicit {
        return Ok((cfg.clone(), path.display().to_string()));
    }
    match tl_meta.get("config_toml") {
        Some(text) if !text.trim().is_empty() => {
            let cfg = Config::from_toml_str(text, "the recording's dpoom.session config_toml")?;
            Ok((cfg, "recorded".into()))
        }
        _ => Ok((Config::default(), "default".into())),
    }
}

/// Re-runs the recorded session at `path` through MORP, the policy stack, the wheel odometry and
/// SLAM with `cfg`, and compares with what was recorded.
///
/// Per recorded decision (a `/dpoom/state` at log time t): operator actions up to t are applied
/// first, then the recorded grid of time <= t (the first one before the first decision) becomes
/// the planning map, then the depth frame recorded at t (with its calibration; the mount comes
/// from `cfg`, as on the robot) is decided on with the recorded pose and velocity, and its lanes
/// and command are compared with the recorded `/dpoom/lanes` at t and the state's command.
/// Wheel ticks and IMU samples go through [`WheelOdometry`] and are compared with `/odom`.
///
/// SLAM ([`SlamEngine`]) starts at the first decision in the recorded mode, from the recorded
/// pose (localization: in the first recorded grid) and takes the wheels, the IMU and every
/// decided frame; its `map_from_base` is compared with the recorded pose. The console's SLAM
/// skips frames while busy and the recorded pose is carried forward by odometry, so this is a
/// comparison, not a reproduction (a headless recording's pose is the simulator's truth: then it
/// grades SLAM).
pub fn rerun(path: &Path, cfg: &Config, config_label: &str) -> anyhow::Result<RerunReport> {
    // Pass 1: the grids (the first is written with the first state, after its decision).
    let mut maps: Vec<(u64, OccupancyGrid)> = Vec::new();
    let open = || -> anyhow::Result<std::io::BufReader<std::fs::File>> {
        let f = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        Ok(std::io::BufReader::with_capacity(256 * 1024, f))
    };
    read::scan(
        open()?,
        |m| -> anyhow::Result<()> {
            if m.channel.topic == Topic::Map.name() {
                let g = decode_grid(m.data).map_err(|why| decode_error(path, &m, why))?;
                maps.push((m.log_time_ns, g));
            }
            Ok(())
        },
        |_| Ok(()),
    )?;
    maps.sort_by_key(|m| m.0);

    let mut autonomy = Autonomy::new(cfg)?;
    let mount = cfg.camera.mount();
    let mut odometry = WheelOdometry::new(WheelGeometry::from_robot(&cfg.robot), cfg.slam.odometry.clone());
    let mut next_map = 0usize;
    let mut frame: Option<(u64, DepthImage)> = None;
    let mut calib: Option<(u64, Intrinsics)> = None;
    let mut first_decision = true;
    // Re-run outputs waiting for their recorded lanes, and recomputed odometry by time.
    let mut pending_lanes: HashMap<u64, Vec<LaneView>> = HashMap::new();
    let mut odom_rerun: HashMap<u64, Pose2> = HashMap::new();
    let mut odom_recorded: Vec<(u64, Pose2)> = Vec::new();
    let mut encodings: Vec<String> = Vec::new();
    let mut report = RerunReport {
        file: path.display().to_string(),
        config: config_label.to_string(),
        decisions: 0,
        rerun: 0,
        missing_depth: 0,
        depth_encodings: Vec::new(),
        lane_count_mismatches: 0,
        lane_stop_mismatches: 0,
        commander_mismatches: 0,
        channels: BTreeMap::new(),
    };
    let mut acc = Accs::default();
    let mut slam: Option<SlamEngine> = None;
    read::scan(
        open()?,
        |m| -> anyhow::Result<()> {
            let t = m.log_time_ns;
            let Some(topic) = Topic::from_name(&m.channel.topic) else {
                return Ok(());
            };
            let err = |why: String| decode_error(path, &m, why);
            match topic {
                Topic::Depth => {
                    let (img, enc) = decode_depth(m.data).map_err(err)?;
                    if !encodings.contains(&enc) {
                        encodings.push(enc);
                    }
                    frame = Some((t, img));
                }
                Topic::DepthCalibration => calib = Some((t, decode_calibration(m.data).map_err(err)?)),
                Topic::Operator => {
                    let op: OperatorMsg = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                    // The stamp the control loop handled it with.
                    autonomy.handle(&op.args, t as f64 * 1e-9);
                }
                Topic::Wheels => {
                    let w: WheelsMsg = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                    let ticks = WheelTicks {
                        stamp_s: t as f64 * 1e-9,
                        left_ticks: w.left_ticks,
                        right_ticks: w.right_ticks,
                    };
                    if let Ok(p) = odometry.push_wheels(&ticks) {
                        odom_rerun.insert(t, p);
                    }
                    if let Some(e) = slam.as_mut() {
                        // A rejected sample is skipped, as on the robot.
                        let _ = e.push_wheels(&ticks);
                    }
                }
                Topic::Imu => {
                    let s: ImuMsg = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                    let sample = ImuSample {
                        stamp_s: t as f64 * 1e-9,
                        gyro_radps: s.gyro_radps,
                        accel_mps2: s.accel_mps2,
                    };
                    odometry.push_imu(&sample);
                    if let Some(e) = slam.as_mut() {
                        e.push_imu(&sample);
                    }
                }
                Topic::Odom => {
                    let p: PoseInFrame = serde_json::from_slice(m.data).map_err(|e| err(e.to_string()))?;
                    odom_recorded.push((t, p.pose.to_pose2()));
                }
                Topic::State => {
                    let s = decode_state(t, m.data).map_err(err)?;
                    report.decisions += 1;
                    // Grids of time <= t (the first one in any case) become the planning map.
                    let mut new_map = None;
                    while next_map < maps.len() && (maps[next_map].0 <= t || (first_decision && next_map == 0)) {
                        new_map = Some(next_map);
                        next_map += 1;
                    }
                    if let Some(i) = new_map {
                        autonomy.set_planning_map(Some(PlanningMap::new(maps[i].1.clone(), &cfg.planner)));
                    }
                    if slam.is_none() {
                        slam =
                            Some(start_slam(cfg, &s, maps.first().map(|m| &m.1)).map_err(|e| err(format!("{e:#}")))?);
                    }
                    let (Some((ft, img)), Some((ct, intr))) = (&frame, &calib) else {
                        report.missing_depth += 1;
                        return Ok(());
                    };
                    if *ft != t || *ct != t {
                        report.missing_depth += 1;
                        return Ok(());
                    }
                    let df = DepthFrame {
                        stamp_s: s.stamp_s,
                        image: img.clone(),
                        intrinsics: *intr,
                        mount,
                    };
                    let state = RobotState {
                        stamp_s: s.stamp_s,
                        pose: s.pose,
                        velocity: s.velocity,
                        goal: if first_decision { s.goal } else { None },
                        last_command: VelocityCommand::STOP,
                    };
                    first_decision = false;
                    let d = autonomy.decide_state(&df, &state);
                    report.rerun += 1;
                    if let Some(e) = slam.as_mut() {
                        let o = e
                            .push_depth_frame(&df)
                            .map_err(|e| err(format!("SLAM on the recorded frame: {e}")))?;
                        acc.slam_xy.push(0.0, o.map_from_base.distance_to(&s.pose));
                        acc.slam_yaw.push(
                            0.0,
                            crate::nav::geom::wrap_angle(o.map_from_base.yaw_rad - s.pose.yaw_rad),
                        );
                    }
                    acc.lin.push(s.command.linear_mps, d.cmd.linear_mps);
                    acc.ang.push(s.command.angular_radps, d.cmd.angular_radps);
                    if s.commander != d.commander {
                        report.commander_mismatches += 1;
                    }
                    pending_lanes.insert(t, d.lanes);
                }
                Topic::Lanes => {
                    if let Some(rerun) = pending_lanes.remove(&t) {
                        let recorded = decode_lanes(m.data).map_err(err)?;
                        acc.lanes(&recorded, &rerun, &mut report);
                    }
                }
                _ => {}
            }
            Ok(())
        },
        |_| Ok(()),
    )?;
    for (t, rec) in &odom_recorded {
        if let Some(p) = odom_rerun.get(t) {
            acc.odom_xy.push(0.0, (rec.x_m - p.x_m).hypot(rec.y_m - p.y_m));
            acc.odom_yaw
                .push(0.0, crate::nav::geom::wrap_angle(rec.yaw_rad - p.yaw_rad));
        }
    }
    report.depth_encodings = encodings;
    for (k, d) in [
        ("lane_range_m", &acc.range),
        ("lane_lateral_m", &acc.lateral),
        ("cmd_linear_mps", &acc.lin),
        ("cmd_angular_radps", &acc.ang),
        ("odom_xy_m", &acc.odom_xy),
        ("odom_yaw_rad", &acc.odom_yaw),
        ("slam_xy_m", &acc.slam_xy),
        ("slam_yaw_rad", &acc.slam_yaw),
    ] {
        report.channels.insert(k.to_string(), d.done());
    }
    // A few frames lost to a full queue are reported; a throttled recording cannot be re-run
    // (the policy's state would evolve on a fraction of its inputs).
    if report.decisions > 0 && report.missing_depth * 2 > report.decisions {
        anyhow::bail!(
            "{}: {} of its {} decisions have no depth frame recorded at their time; record with \
             `dpoom run --record --record-depth full` to re-run it",
            path.display(),
            report.missing_depth,
            report.decisions
        );
    }
    Ok(report)
}

/// The rerun's SLAM, as the session's first decision had it: localization in the first
/// recorded grid or mapping, from the recorded pose.
fn start_slam(cfg: &Config, first: &StateRec, map: Option<&OccupancyGrid>) -> anyhow::Result<SlamEngine> {
    let wheels = WheelGeometry::from_robot(&cfg.robot);
    let mut params = cfg.slam.clone();
    params.inline_loop_closure = true;
    Ok(match (first.slam_mode, map) {
        (SlamMode::Localization, Some(map)) => SlamEngine::localizing(
            map,
            "the recorded map",
            Some((first.pose, 0.05, 0.03)),
            params,
            cfg.localize.clone(),
            wheels,
            cfg.sim.seed,
        )?,
        _ => SlamEngine::mapping_from(first.pose, params, cfg.localize.clone(), wheels, cfg.sim.seed)?,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn clock() -> ReplayClock {
        // 10 s recording starting at 100 s, states every second from 101 s.
        let s = 1_000_000_000u64;
        ReplayClock::new(100 * s, 110 * s, (1..=9).map(|k| (100 + k) * s).collect())
    }

    #[test]
    fn clock_plays_at_its_speed_and_stops_at_the_end() {
        let mut c = clock();
        assert!(!c.advance(1.0), "paused at first");
        c.toggle_play();
        assert!(c.advance(0.5));
        assert!((c.position_s() - 0.5).abs() < 1e-9);
        c.change_speed(true);
        c.change_speed(true);
        assert_eq!(c.speed(), 4.0);
        c.advance(1.0);
        assert!((c.position_s() - 4.5).abs() < 1e-9);
        for _ in 0..10 {
            c.change_speed(true);
        }
        assert_eq!(c.speed(), 8.0, "clamped at the fastest");
        c.advance(100.0);
        assert!(c.at_end() && !c.playing(), "pauses at the end");
        assert_eq!(c.position_s(), 10.0);
        c.toggle_play();
        assert!(c.playing() && c.position_s() == 0.0, "play at the end starts over");
        for _ in 0..10 {
            c.change_speed(false);
        }
        assert_eq!(c.speed(), 0.25);
        c.advance(2.0);
        assert!((c.position_s() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn clock_seeks_and_clamps() {
        let mut c = clock();
        c.seek_by(5.0);
        assert_eq!(c.position_s(), 5.0);
        c.seek_by(-7.0);
        assert_eq!(c.position_s(), 0.0);
        c.seek_by(50.0);
        assert_eq!(c.position_s(), 10.0);
        c.seek_to(3.25);
        assert_eq!(c.position_ns(), 103_250_000_000);
        c.seek_to(f64::NAN);
        assert_eq!(c.position_s(), 0.0);
        c.seek_end();
        assert!(c.at_end());
        c.seek_start();
        assert_eq!(c.position_s(), 0.0);
    }

    #[test]
    fn clock_steps_between_states_and_pauses() {
        let mut c = clock();
        c.toggle_play();
        assert!(c.step(1));
        assert!(!c.playing(), "stepping pauses");
        assert_eq!(c.position_s(), 1.0);
        assert!(c.step(3));
        assert_eq!(c.position_s(), 4.0);
        c.seek_to(4.5);
        assert!(c.step(-1));
        assert_eq!(c.position_s(), 4.0, "back to the state before, not two");
        assert!(c.step(-10));
        assert_eq!(c.position_s(), 1.0, "stops at the first state");
        assert!(!c.step(-1));
        c.seek_to(9.5);
        assert!(!c.step(1), "no state after the last");
        assert_eq!(c.position_s(), 9.5);
    }

    #[test]
    fn typed_seek_times() {
        assert_eq!(parse_seek_text("12.5", 3.0), Ok(12.5));
        assert_eq!(parse_seek_text("+5", 3.0), Ok(8.0));
        assert_eq!(parse_seek_text("-2", 3.0), Ok(1.0));
        assert_eq!(parse_seek_text("1:30", 0.0), Ok(90.0));
        assert!(parse_seek_text("", 0.0).is_err());
        assert!(parse_seek_text("abc", 0.0).unwrap_err().contains("abc"));
        assert!(parse_seek_text("1:75", 0.0).is_err());
        assert!(parse_seek_text("inf", 0.0).is_err());
    }

    /// A finished 2 s synthetic recording in `dir`, loaded, with the poses it was driven through.
    pub(crate) fn synthetic_timeline(dir: &std::path::Path) -> (Timeline, Vec<Pose2>) {
        let (path, poses) = crate::app::recorder::synth::recording(dir, 2.0).unwrap();
        (Timeline::load(&path, true).unwrap(), poses)
    }

    #[test]
    fn a_synthetic_recording_replays_its_poses_and_tracks() {
        let dir = tempfile::tempdir().unwrap();
        let (tl, poses) = synthetic_timeline(dir.path());
        assert_eq!(tl.states.len(), poses.len());
        let summary = summarize(&tl);
        let replayed: Vec<Pose2> = summary
            .poses
            .iter()
            .map(|p| Pose2::new(p.x_m, p.y_m, p.yaw_rad))
            .collect();
        assert_eq!(replayed, poses, "bit-exact poses");
        assert_eq!(summary.bookmarks.len(), 1);
        assert_eq!(summary.bookmarks[0].1, "doorway");
        // Mid-session telemetry carries the tracks of that moment.
        let mid = tl.states[20].log_time_ns;
        let t = tl.telemetry_at(mid);
        assert_eq!(t.pose, poses[20]);
        // Recorded lanes are exact (serde_json's float_roundtrip).
        assert_eq!(t.lanes, crate::app::recorder::synth::lanes(tl.states[20].stamp_s));
        assert!(t.map.is_some() && t.depth.is_some() && t.battery_v.is_some() && !t.path.is_empty());
        // Log lines come in order and split cleanly at any instant.
        let all = tl.logs_between(None, tl.end_ns);
        assert_eq!(all.len(), tl.logs.len());
        let split = tl.logs_between(None, mid).len() + tl.logs_between(Some(mid), tl.end_ns).len();
        assert_eq!(split, all.len());
    }
}
