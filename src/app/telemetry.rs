//! What the robot side tells the console (and the recorder): plain-data snapshots.
//!
//! The control loop publishes a [`Telemetry`] after every decision through a channel that keeps
//! only the newest value, so the UI never slows the robot down. Large, slowly-changing data
//! (the map) travel as `Arc`s with a revision counter so the UI redraws them only on change.
//! Operator intents flow back as [`Command`]s.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::hw::VelocityCommand;
use crate::nav::geom::Pose2;
use crate::nav::grid::OccupancyGrid;

/// Who produces the velocity command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Commander {
    /// Nobody: the robot holds still.
    Idle,
    Teleop,
    PathFollower,
    MorpRb,
    MorpIl,
}

impl Commander {
    pub fn label(&self) -> &'static str {
        match self {
            Commander::Idle => "idle",
            Commander::Teleop => "teleop",
            Commander::PathFollower => "path follower",
            Commander::MorpRb => "MORP-RB",
            Commander::MorpIl => "MORP-IL",
        }
    }
}

/// Which local policy takes over when MORP sees an obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LocalPolicyKind {
    Rb,
    Il,
}

/// SLAM's mode: the engine's own type, so the console, the recorder and SLAM cannot disagree.
pub use crate::nav::localize::LocalizationState;
pub use crate::nav::slam::mode::SlamMode;

/// The one-line answer to "why is it not moving?".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Blocker {
    /// It is moving (or has nothing to explain).
    None,
    NoGoal,
    EStop,
    GoalReached,
    LocalizationLost,
    Blocked,
    NoPath(String),
    BatteryLow,
    Fault(String),
}

impl Blocker {
    pub fn describe(&self) -> String {
        match self {
            Blocker::None => "moving".into(),
            Blocker::NoGoal => "no goal: press g to set one".into(),
            Blocker::EStop => "e-stop engaged: press space to release".into(),
            Blocker::GoalReached => "goal reached".into(),
            Blocker::LocalizationLost => "localization lost: set the pose with p".into(),
            Blocker::Blocked => "blocked: every lane ahead is closed".into(),
            Blocker::NoPath(why) => format!("no path: {why}"),
            Blocker::BatteryLow => "battery low".into(),
            Blocker::Fault(why) => format!("fault: {why}"),
        }
    }
}

/// Why a lane's scan stopped (mirrors MORP's reasons, kept here so the UI does not depend on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LaneStop {
    Obstacle,
    Drop,
    Invalid,
    Free,
}

/// One lane's dead-end in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaneView {
    pub range_m: f64,
    pub lateral_m: f64,
    pub stop: LaneStop,
    /// Image column (at the dead-end row) and row of the dead-end, for the depth view.
    pub column_px: f64,
    pub row_px: f64,
}

/// A task's achieved rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskRate {
    pub name: String,
    pub target_hz: f64,
    pub achieved_hz: f64,
    /// Seconds since its last output.
    pub staleness_s: f64,
    /// Recent rates, oldest first (for a sparkline).
    pub history_hz: Vec<f64>,
}

/// A downsampled depth image for the console's depth view.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthThumbnail {
    pub width: usize,
    pub height: usize,
    /// Meters, 0 = invalid.
    pub depth_m: Vec<f32>,
    /// Width and height of the source image (lane columns are in its pixels).
    pub source_width: usize,
    pub source_height: usize,
    pub max_range_m: f32,
}

/// A log line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    pub stamp_s: f64,
    pub level: LogLevel,
    pub text: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum LogLevel {
    Debug,
    Info,
    Warn,
    Error,
}

/// Everything the console shows, as of one moment.
#[derive(Debug, Clone)]
pub struct Telemetry {
    pub stamp_s: f64,
    /// The estimated `map_from_base` (from SLAM, or odometry when SLAM has none).
    pub pose: Pose2,
    /// Ground truth, in the simulator only.
    pub true_pose: Option<Pose2>,
    pub velocity: VelocityCommand,
    pub command: VelocityCommand,
    pub commander: Commander,
    pub local_policy: LocalPolicyKind,
    pub estop: bool,
    pub slam_mode: SlamMode,
    /// The pose can be driven on (mapping, or localization tracking or in doubt).
    pub localized: bool,
    /// Localization's state and position standard deviation (m); `None` while mapping.
    pub localization: Option<(LocalizationState, f64)>,
    pub battery_v: Option<f64>,
    pub battery_warn_v: f64,
    pub battery_full_v: f64,
    pub battery_empty_v: f64,
    pub recording: Option<String>,
    pub blocker: Blocker,
    pub goal: Option<Pose2>,
    /// The global path in the map frame.
    pub path: Arc<Vec<Pose2>>,
    pub distance_remaining_m: Option<f64>,
    pub eta_s: Option<f64>,
    pub replans: u32,
    pub map: Option<Arc<OccupancyGrid>>,
    pub map_revision: u64,
    pub lanes: Vec<LaneView>,
    /// The MORP step limit, millimetres.
    pub max_step_mm: f64,
    pub depth: Option<Arc<DepthThumbnail>>,
    pub rates: Vec<TaskRate>,
    /// True positions and radii of people (simulator only).
    pub people: Vec<(f64, f64, f64)>,
    pub footprint_length_m: f64,
    pub footprint_width_m: f64,
    pub backend: String,
}

impl Telemetry {
    /// An empty snapshot for before the first message arrives.
    pub fn empty(backend: &str) -> Self {
        Self {
            stamp_s: 0.0,
            pose: Pose2::IDENTITY,
            true_pose: None,
            velocity: VelocityCommand::STOP,
            command: VelocityCommand::STOP,
            commander: Commander::Idle,
            local_policy: LocalPolicyKind::Rb,
            estop: false,
            slam_mode: SlamMode::Mapping,
            localized: false,
            localization: None,
            battery_v: None,
            battery_warn_v: 11.1,
            battery_full_v: 12.6,
            battery_empty_v: 9.9,
            recording: None,
            blocker: Blocker::NoGoal,
            goal: None,
            path: Arc::new(Vec::new()),
            distance_remaining_m: None,
            eta_s: None,
            replans: 0,
            map: None,
            map_revision: 0,
            lanes: Vec::new(),
            max_step_mm: 20.0,
            depth: None,
            rates: Vec::new(),
            people: Vec::new(),
            footprint_length_m: 0.330,
            footprint_width_m: 0.335,
            backend: backend.to_string(),
        }
    }
}

/// An operator intent sent from the console to the robot side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Engage (true) or release (false) the e-stop.
    EStop(bool),
    /// Drive by hand; the robot side lets it decay to zero when no new one comes.
    Teleop(VelocityCommand),
    SetGoal(Pose2),
    CancelGoal,
    SetLocalPolicy(LocalPolicyKind),
    SetSlamMode(SlamMode),
    /// The operator's estimate of the robot's pose in the map (for localization).
    SetInitialPose(Pose2),
    SetMaxStepMm(f64),
    SetRecording(bool),
    Bookmark(String),
    Quit,
}
