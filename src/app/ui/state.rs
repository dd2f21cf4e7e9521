//! The console's plain-data state: the newest telemetry plus everything the operator has set up
//! (view, mode, overlays, log, teleop speeds). [`super::update::update`] is the only writer;
//! rendering only reads it.

use std::collections::VecDeque;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::theme::{ColorMode, Theme};
use crate::app::replay::ReplayClock;
use crate::app::telemetry::{LocalPolicyKind, LogLevel, LogLine, SlamMode, Telemetry};
use crate::config::{check_count, check_positive, check_range, ConfigError};
use crate::hw::VelocityCommand;
use crate::nav::geom::Pose2;

/// A named place the operator can send the robot to with the keys `1`..`9`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub name: String,
    pub x_m: f64,
    pub y_m: f64,
    /// Heading at arrival, degrees counter-clockwise from the map's x axis.
    #[serde(default)]
    pub yaw_deg: f64,
}

impl Waypoint {
    pub fn pose(&self) -> Pose2 {
        Pose2::new(self.x_m, self.y_m, self.yaw_deg.to_radians())
    }
}

/// The console's tunables (`[console]` in the config file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConsoleConfig {
    /// How long the robot side keeps a teleop command alive without a new key press, seconds.
    /// Must match the robot side's decay; the console only shows it.
    pub teleop_timeout_s: f64,
    /// Initial teleop linear speed step, m/s.
    pub teleop_linear_mps: f64,
    /// Initial teleop angular speed step, rad/s.
    pub teleop_angular_radps: f64,
    /// Upper bound of the linear step (the robot's max speed), m/s.
    pub max_linear_mps: f64,
    /// Upper bound of the angular step, rad/s.
    pub max_angular_radps: f64,
    /// Redraw cap, frames per second.
    pub max_fps: f64,
    /// Log lines kept in the log pane.
    pub log_capacity: usize,
    /// A task's rate is shown as failing when below `(1 - rate_tolerance) * target`; a small
    /// tolerance keeps a 29.9 Hz camera on a 30 Hz target from flickering red.
    pub rate_tolerance: f64,
    /// Seconds without telemetry after which the status bar says the link is lost.
    pub telemetry_stale_s: f64,
    /// Named goals for the keys `1`..`9`, in order.
    pub waypoints: Vec<Waypoint>,
}

impl Default for ConsoleConfig {
    fn default() -> Self {
        Self {
            teleop_timeout_s: 0.5,
            teleop_linear_mps: 0.13,
            teleop_angular_radps: 0.9,
            max_linear_mps: 0.26,
            max_angular_radps: 1.82,
            max_fps: 15.0,
            log_capacity: 2000,
            rate_tolerance: 0.05,
            telemetry_stale_s: 1.0,
            waypoints: Vec::new(),
        }
    }
}

impl ConsoleConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("console.teleop_timeout_s", self.teleop_timeout_s, 0.05, 10.0)?;
        check_range("console.max_linear_mps", self.max_linear_mps, 0.01, 5.0)?;
        check_range("console.max_angular_radps", self.max_angular_radps, 0.01, 20.0)?;
        check_range(
            "console.teleop_linear_mps",
            self.teleop_linear_mps,
            0.001,
            self.max_linear_mps,
        )?;
        check_range(
            "console.teleop_angular_radps",
            self.teleop_angular_radps,
            0.001,
            self.max_angular_radps,
        )?;
        check_range("console.max_fps", self.max_fps, 1.0, 60.0)?;
        check_count("console.log_capacity", self.log_capacity, 10, 1_000_000)?;
        check_range("console.rate_tolerance", self.rate_tolerance, 0.0, 0.9)?;
        check_positive("console.telemetry_stale_s", self.telemetry_stale_s)?;
        check_count("console.waypoints (count)", self.waypoints.len(), 0, 9)?;
        for (i, w) in self.waypoints.iter().enumerate() {
            if w.name.trim().is_empty() {
                return Err(ConfigError::Invalid {
                    key: format!("console.waypoints[{i}].name"),
                    value: format!("{:?}", w.name),
                    rule: "must not be empty".into(),
                });
            }
            check_range(&format!("console.waypoints[{i}].x_m"), w.x_m, -1e6, 1e6)?;
            check_range(&format!("console.waypoints[{i}].y_m"), w.y_m, -1e6, 1e6)?;
            check_range(&format!("console.waypoints[{i}].yaw_deg"), w.yaw_deg, -360.0, 360.0)?;
        }
        Ok(())
    }
}

/// The console's panes, in `Tab` order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pane {
    Map,
    Depth,
    Rates,
    Nav,
    Log,
}

impl Pane {
    pub const ALL: [Pane; 5] = [Pane::Map, Pane::Depth, Pane::Rates, Pane::Nav, Pane::Log];

    pub fn next(self, forward: bool) -> Pane {
        let i = Pane::ALL.iter().position(|p| *p == self).unwrap_or(0);
        let n = Pane::ALL.len();
        Pane::ALL[if forward { (i + 1) % n } else { (i + n - 1) % n }]
    }
}

/// What a map cursor is placing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlaceTarget {
    Goal,
    InitialPose,
}

impl PlaceTarget {
    pub fn label(self) -> &'static str {
        match self {
            PlaceTarget::Goal => "goal",
            PlaceTarget::InitialPose => "initial pose",
        }
    }
}

/// How keys are interpreted outside overlays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Normal,
    /// Letters drive the robot (teleop_twist_keyboard layout).
    Teleop,
    /// Arrow keys move a cursor on the map.
    Place(PlaceTarget),
}

/// A question that needs y/n before its command is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfirmKind {
    LocalPolicy(LocalPolicyKind),
    SlamMode(SlamMode),
    ReleaseEStop,
    Quit,
}

impl ConfirmKind {
    pub fn question(&self) -> String {
        match self {
            ConfirmKind::LocalPolicy(p) => {
                format!("Switch the local policy to {}?", policy_label(*p))
            }
            ConfirmKind::SlamMode(m) => format!("Switch SLAM to {}?", slam_label(*m)),
            ConfirmKind::ReleaseEStop => "Release the e-stop? The robot may start moving.".into(),
            ConfirmKind::Quit => "Quit the console? The robot will be e-stopped.".into(),
        }
    }
}

pub fn policy_label(p: LocalPolicyKind) -> &'static str {
    match p {
        LocalPolicyKind::Rb => "MORP-RB (rule-based)",
        LocalPolicyKind::Il => "MORP-IL (imitation-learned)",
    }
}

pub fn slam_label(m: SlamMode) -> &'static str {
    match m {
        SlamMode::Mapping => "mapping",
        SlamMode::Localization => "localization",
    }
}

/// What a text input is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputPurpose {
    Goal,
    InitialPose,
    Bookmark,
    LogFilter,
    /// Replay: a time to jump to.
    SeekTime,
}

impl InputPurpose {
    pub fn prompt(self) -> &'static str {
        match self {
            InputPurpose::Goal => "goal x_m,y_m[,yaw_deg]",
            InputPurpose::InitialPose => "initial pose x_m,y_m[,yaw_deg]",
            InputPurpose::Bookmark => "bookmark note",
            InputPurpose::LogFilter => "log filter (empty = all)",
            InputPurpose::SeekTime => "jump to: seconds from the start, +/-seconds, or m:ss",
        }
    }
}

/// A one-line text field with its inline error.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextInput {
    pub purpose: InputPurpose,
    pub text: String,
    pub error: Option<String>,
}

impl TextInput {
    pub fn new(purpose: InputPurpose, text: String) -> Self {
        Self {
            purpose,
            text,
            error: None,
        }
    }
}

/// What is drawn over the panes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Overlay {
    None,
    Help { scroll: u16 },
    Confirm(ConfirmKind),
    Input(TextInput),
}

/// Map view: follow the robot, or a fixed centre; zoom as meters per half-block pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapView {
    pub follow: bool,
    pub center_x_m: f64,
    pub center_y_m: f64,
    /// Meters per pixel; a terminal cell is one pixel wide and two tall (half blocks), which is
    /// about square on a usual 1:2 font.
    pub m_per_px: f64,
}

impl MapView {
    pub const DEFAULT_M_PER_PX: f64 = 0.05;
    pub const MIN_M_PER_PX: f64 = 0.005;
    pub const MAX_M_PER_PX: f64 = 1.0;
    pub const ZOOM_FACTOR: f64 = 1.5;
    /// Pixels a pan key moves the view.
    pub const PAN_PX: f64 = 8.0;
}

impl Default for MapView {
    fn default() -> Self {
        Self {
            follow: true,
            center_x_m: 0.0,
            center_y_m: 0.0,
            m_per_px: Self::DEFAULT_M_PER_PX,
        }
    }
}

/// Teleop speeds and the last key, for the decay display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleopState {
    pub linear_mps: f64,
    pub angular_radps: f64,
    pub last_key_s: Option<f64>,
    pub last_command: VelocityCommand,
}

/// The log pane's lines, filter and scroll.
#[derive(Debug, Clone, PartialEq)]
pub struct LogBuffer {
    pub lines: VecDeque<LogLine>,
    pub capacity: usize,
    /// Case-insensitive substring; empty shows all.
    pub filter: String,
    /// Lines scrolled up from the newest (0 = follow the newest).
    pub scroll: usize,
}

impl LogBuffer {
    pub fn new(capacity: usize) -> Self {
        Self {
            lines: VecDeque::new(),
            capacity: capacity.max(1),
            filter: String::new(),
            scroll: 0,
        }
    }

    pub fn push(&mut self, line: LogLine) {
        if self.lines.len() >= self.capacity {
            self.lines.pop_front();
        }
        self.lines.push_back(line);
    }

    /// The lines that pass the filter, oldest first.
    pub fn filtered(&self) -> Vec<&LogLine> {
        let needle = self.filter.to_lowercase();
        self.lines
            .iter()
            .filter(|l| {
                needle.is_empty() || l.text.to_lowercase().contains(&needle) || level_label(l.level).contains(&needle)
            })
            .collect()
    }
}

pub fn level_label(l: LogLevel) -> &'static str {
    match l {
        LogLevel::Debug => "debug",
        LogLevel::Info => "info",
        LogLevel::Warn => "warn",
        LogLevel::Error => "error",
    }
}

/// A short message on the hint line, e.g. a command's echo.
#[derive(Debug, Clone, PartialEq)]
pub struct Flash {
    pub text: String,
    pub is_error: bool,
    pub until_s: f64,
}

/// A command sent but not yet reflected in telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pending<T> {
    pub value: T,
    pub since_s: f64,
}

/// Replay mode (`dpoom replay`): the clock over the recording and what the status line names.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayState {
    pub clock: ReplayClock,
    /// The recording's file name.
    pub file: String,
    /// Bookmarks: log time (ns) and note, in time order.
    pub bookmarks: Vec<(u64, String)>,
}

/// Everything the console knows.
#[derive(Debug, Clone)]
pub struct UiState {
    pub config: ConsoleConfig,
    pub telemetry: Arc<Telemetry>,
    /// UI-clock time the last telemetry arrived (`None` before the first).
    pub last_telemetry_s: Option<f64>,
    /// The robot side's channel closed.
    pub link_closed: bool,
    /// UI-clock time of the last update (rendering reads ages from it).
    pub now_s: f64,
    pub mode: Mode,
    pub overlay: Overlay,
    pub focus: Pane,
    pub view: MapView,
    /// The map cursor in goal/pose mode.
    pub cursor: Pose2,
    pub teleop: TeleopState,
    pub log: LogBuffer,
    pub theme: Theme,
    pub show_people: bool,
    pub pending_estop: Option<Pending<bool>>,
    pub pending_max_step_mm: Option<f64>,
    pub flash: Option<Flash>,
    pub quit: bool,
    /// Something visible changed since the last draw.
    pub dirty: bool,
    /// Terminal size as last reported (columns, rows).
    pub size: (u16, u16),
    /// Set when the console shows a recording instead of a robot: the robot keys are off.
    pub replay: Option<ReplayState>,
}

impl UiState {
    pub fn new(config: ConsoleConfig, color: ColorMode, telemetry: Arc<Telemetry>) -> Self {
        let teleop = TeleopState {
            linear_mps: config.teleop_linear_mps,
            angular_radps: config.teleop_angular_radps,
            last_key_s: None,
            last_command: VelocityCommand::STOP,
        };
        let log = LogBuffer::new(config.log_capacity);
        let cursor = telemetry.pose;
        Self {
            config,
            telemetry,
            last_telemetry_s: None,
            link_closed: false,
            now_s: 0.0,
            mode: Mode::Normal,
            overlay: Overlay::None,
            focus: Pane::Map,
            view: MapView::default(),
            cursor,
            teleop,
            log,
            theme: Theme::new(color),
            show_people: false,
            pending_estop: None,
            pending_max_step_mm: None,
            flash: None,
            quit: false,
            dirty: true,
            size: (0, 0),
            replay: None,
        }
    }

    /// The e-stop as the operator should think of it: what was last sent, until telemetry agrees.
    pub fn estop_engaged(&self) -> bool {
        match self.pending_estop {
            Some(p) => p.value,
            None => self.telemetry.estop,
        }
    }

    /// The map point the view is centred on.
    pub fn view_center(&self) -> (f64, f64) {
        if self.view.follow {
            (self.telemetry.pose.x_m, self.telemetry.pose.y_m)
        } else {
            (self.view.center_x_m, self.view.center_y_m)
        }
    }

    /// Whether the last teleop key is still keeping the robot moving (per the configured decay).
    pub fn teleop_alive(&self) -> bool {
        self.teleop
            .last_key_s
            .is_some_and(|t| self.now_s - t <= self.config.teleop_timeout_s)
            && self.teleop.last_command != VelocityCommand::STOP
    }

    /// Seconds since the last telemetry, `None` before the first.
    pub fn telemetry_age_s(&self) -> Option<f64> {
        self.last_telemetry_s.map(|t| (self.now_s - t).max(0.0))
    }

    pub fn telemetry_stale(&self) -> bool {
        // A replay's telemetry is as old as the recording says, never stale.
        if self.replay.is_some() {
            return false;
        }
        self.link_closed || self.telemetry_age_s().is_none_or(|a| a > self.config.telemetry_stale_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid_and_limits_are_named() {
        ConsoleConfig::default().validate().unwrap();
        let mut c = ConsoleConfig {
            teleop_linear_mps: 0.5,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("console.teleop_linear_mps") && e.contains("0.5"), "{e}");
        c.teleop_linear_mps = 0.1;
        c.waypoints = (0..10)
            .map(|i| Waypoint {
                name: format!("w{i}"),
                x_m: 0.0,
                y_m: 0.0,
                yaw_deg: 0.0,
            })
            .collect();
        assert!(c.validate().unwrap_err().to_string().contains("waypoints"));
        c.waypoints = vec![Waypoint {
            name: " ".into(),
            x_m: 0.0,
            y_m: 0.0,
            yaw_deg: 0.0,
        }];
        assert!(c.validate().unwrap_err().to_string().contains("waypoints[0].name"));
    }

    #[test]
    fn config_parses_from_toml_with_waypoints_and_rejects_unknown_keys() {
        let c: ConsoleConfig =
            toml::from_str("teleop_timeout_s = 0.3\n[[waypoints]]\nname = \"dock\"\nx_m = 1.0\ny_m = 2.0\n").unwrap();
        assert_eq!(c.teleop_timeout_s, 0.3);
        assert_eq!(c.waypoints[0].pose(), Pose2::new(1.0, 2.0, 0.0));
        assert!(toml::from_str::<ConsoleConfig>("teleop_timeout = 0.3\n").is_err());
    }

    #[test]
    fn log_buffer_drops_oldest_and_filters_case_insensitively() {
        let mut b = LogBuffer::new(2);
        for (i, t) in ["Alpha", "beta", "GAMMA"].iter().enumerate() {
            b.push(LogLine {
                stamp_s: i as f64,
                level: LogLevel::Info,
                text: t.to_string(),
            });
        }
        assert_eq!(b.lines.len(), 2);
        b.filter = "gam".into();
        let f = b.filtered();
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].text, "GAMMA");
    }

    #[test]
    fn panes_cycle_both_ways() {
        let mut p = Pane::Map;
        for _ in 0..Pane::ALL.len() {
            p = p.next(true);
        }
        assert_eq!(p, Pane::Map);
        assert_eq!(Pane::Map.next(false), Pane::Log);
    }
}
