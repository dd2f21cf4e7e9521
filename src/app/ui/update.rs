//! The console's only state transition: `update(state, action, now_s) -> Vec<Command>`.
//!
//! Pure: no I/O, no clock (time comes in as `now_s`, seconds on the UI's monotonic clock). It
//! returns the commands for the robot side; the terminal loop sends them. Safety rules live
//! here: engaging the e-stop never asks, releasing it always does; leaving teleop mode sends a
//! stop instead of waiting for the robot side's decay; quitting e-stops the robot first, because
//! the operator is about to lose the e-stop key.

use thiserror::Error;

use super::action::{Action, Motion, ReplayAction, SpeedTarget};
use super::state::{
    policy_label, slam_label, ConfirmKind, Flash, InputPurpose, MapView, Mode, Overlay, Pending, PlaceTarget,
    TextInput, UiState,
};
use crate::app::telemetry::{Command, LocalPolicyKind, LogLevel, LogLine, SlamMode, Telemetry};
use crate::hw::VelocityCommand;
use crate::nav::geom::{wrap_angle, Pose2};
use crate::nav::grid::MapLimits;

/// Step of `[`/`]` on the MORP step limit, millimetres.
pub const MAX_STEP_INCREMENT_MM: f64 = 5.0;
/// Bounds of the MORP step limit the console will request, millimetres (as `robot.max_step_m`).
pub const MAX_STEP_RANGE_MM: (f64, f64) = (0.0, 500.0);
/// teleop_twist_keyboard's speed step factors.
pub const SPEED_UP: f64 = 1.1;
pub const SPEED_DOWN: f64 = 0.9;
/// Heading step of the map cursor, degrees.
pub const CURSOR_YAW_STEP_DEG: f64 = 15.0;
/// A sent e-stop change not reflected in telemetry within this time is forgotten, seconds.
pub const PENDING_TIMEOUT_S: f64 = 2.0;
/// How long a flash message stays on the hint line, seconds.
pub const FLASH_S: f64 = 4.0;

/// Why a typed pose was refused (shown inline under the text field).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PoseParseError {
    #[error("expected x,y or x,y,yaw_deg; got {count} value(s)")]
    WrongCount { count: usize },
    #[error("`{token}` is not a number")]
    NotANumber { token: String },
    #[error("`{token}` is not finite")]
    NotFinite { token: String },
    #[error("({x_m:.2}, {y_m:.2}) is outside the map: x in [{x_lo:.2}, {x_hi:.2}], y in [{y_lo:.2}, {y_hi:.2}]")]
    OutsideMap {
        x_m: f64,
        y_m: f64,
        x_lo: f64,
        x_hi: f64,
        y_lo: f64,
        y_hi: f64,
    },
}

/// Parses `x_m,y_m[,yaw_deg]` (commas, semicolons or whitespace separate; whitespace arrives by
/// paste only, since Space is the e-stop). With `map`, the point must lie on it.
pub fn parse_pose_text(text: &str, map: Option<&MapLimits>) -> Result<Pose2, PoseParseError> {
    let tokens: Vec<&str> = text
        .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .collect();
    if !(2..=3).contains(&tokens.len()) {
        return Err(PoseParseError::WrongCount { count: tokens.len() });
    }
    let mut values = [0.0f64; 3];
    for (v, t) in values.iter_mut().zip(&tokens) {
        let parsed: f64 = t
            .parse()
            .map_err(|_| PoseParseError::NotANumber { token: t.to_string() })?;
        if !parsed.is_finite() {
            return Err(PoseParseError::NotFinite { token: t.to_string() });
        }
        *v = parsed;
    }
    let [x_m, y_m, yaw_deg] = values;
    if let Some(m) = map {
        let (x_lo, y_lo) = (m.origin_x_m, m.origin_y_m);
        let (x_hi, y_hi) = (x_lo + m.width_m(), y_lo + m.height_m());
        if !(x_m >= x_lo && x_m < x_hi && y_m >= y_lo && y_m < y_hi) {
            return Err(PoseParseError::OutsideMap {
                x_m,
                y_m,
                x_lo,
                x_hi,
                y_lo,
                y_hi,
            });
        }
    }
    Ok(Pose2::new(x_m, y_m, wrap_angle(yaw_deg.to_radians())))
}

/// Formats a pose the way [`parse_pose_text`] reads it.
pub fn format_pose(p: &Pose2) -> String {
    format!("{:.2},{:.2},{:.0}", p.x_m, p.y_m, p.yaw_rad.to_degrees())
}

fn flash(state: &mut UiState, text: impl Into<String>, is_error: bool) {
    state.flash = Some(Flash {
        text: text.into(),
        is_error,
        until_s: state.now_s + FLASH_S,
    });
}

fn log_ui(state: &mut UiState, level: LogLevel, text: String) {
    let stamp_s = state.telemetry.stamp_s;
    state.log.push(LogLine { stamp_s, level, text });
}

/// Echoes a sent command to the hint line and the log, so the operator sees it was sent.
fn sent(state: &mut UiState, text: String) {
    log_ui(state, LogLevel::Info, format!("sent: {text}"));
    flash(state, text, false);
}

fn engage_estop(state: &mut UiState) -> Vec<Command> {
    state.pending_estop = Some(Pending {
        value: true,
        since_s: state.now_s,
    });
    sent(state, "e-stop engaged".into());
    vec![Command::EStop(true)]
}

fn quit(state: &mut UiState) -> Vec<Command> {
    state.quit = true;
    state.overlay = Overlay::None;
    vec![Command::EStop(true), Command::Quit]
}

/// Leaves teleop mode; if the last teleop command may still be alive, stops it now.
fn leave_teleop(state: &mut UiState, out: &mut Vec<Command>) {
    if state.mode == Mode::Teleop {
        state.mode = Mode::Normal;
        if state.teleop.last_key_s.is_some() {
            state.teleop.last_command = VelocityCommand::STOP;
            state.teleop.last_key_s = Some(state.now_s);
            out.push(Command::Teleop(VelocityCommand::STOP));
        }
    }
}

fn teleop_command(state: &UiState, m: Motion) -> VelocityCommand {
    VelocityCommand::new(
        m.linear as f64 * state.teleop.linear_mps,
        m.angular as f64 * state.teleop.angular_radps,
    )
}

fn scale_speed(state: &mut UiState, target: SpeedTarget, up: bool) {
    let f = if up { SPEED_UP } else { SPEED_DOWN };
    let t = &mut state.teleop;
    // Floors keep a step from collapsing to nothing after many presses of z.
    if matches!(target, SpeedTarget::Both | SpeedTarget::Linear) {
        t.linear_mps = (t.linear_mps * f).clamp(0.01, state.config.max_linear_mps);
    }
    if matches!(target, SpeedTarget::Both | SpeedTarget::Angular) {
        t.angular_radps = (t.angular_radps * f).clamp(0.05, state.config.max_angular_radps);
    }
    let msg = format!("teleop speed {:.3} m/s, {:.2} rad/s", t.linear_mps, t.angular_radps);
    flash(state, msg, false);
}

fn open_input(state: &mut UiState, purpose: InputPurpose) {
    let text = match purpose {
        InputPurpose::LogFilter => state.log.filter.clone(),
        _ => String::new(),
    };
    state.overlay = Overlay::Input(TextInput::new(purpose, text));
}

fn start_place(state: &mut UiState, target: PlaceTarget, out: &mut Vec<Command>) {
    leave_teleop(state, out);
    state.cursor = match (target, state.telemetry.goal) {
        (PlaceTarget::Goal, Some(g)) => g,
        _ => state.telemetry.pose,
    };
    state.mode = Mode::Place(target);
}

fn submit_input(state: &mut UiState, input: TextInput) -> Vec<Command> {
    let map_limits = state.telemetry.map.as_ref().map(|m| *m.limits());
    let retry = |state: &mut UiState, mut input: TextInput, err: String| {
        input.error = Some(err);
        state.overlay = Overlay::Input(input);
        Vec::new()
    };
    match input.purpose {
        InputPurpose::Goal | InputPurpose::InitialPose => match parse_pose_text(&input.text, map_limits.as_ref()) {
            Ok(pose) => {
                state.overlay = Overlay::None;
                if input.purpose == InputPurpose::Goal {
                    sent(state, format!("goal {}", format_pose(&pose)));
                    vec![Command::SetGoal(pose)]
                } else {
                    sent(state, format!("initial pose {}", format_pose(&pose)));
                    vec![Command::SetInitialPose(pose)]
                }
            }
            Err(e) => retry(state, input, e.to_string()),
        },
        InputPurpose::Bookmark => {
            let note = input.text.trim().to_string();
            if note.is_empty() {
                return retry(state, input, "type a note first".into());
            }
            state.overlay = Overlay::None;
            sent(state, format!("bookmark \"{note}\""));
            vec![Command::Bookmark(note)]
        }
        InputPurpose::LogFilter => {
            state.log.filter = input.text.trim().to_string();
            state.log.scroll = 0;
            state.overlay = Overlay::None;
            Vec::new()
        }
        InputPurpose::SeekTime => {
            let Some(r) = state.replay.as_mut() else {
                state.overlay = Overlay::None;
                return Vec::new();
            };
            match crate::app::replay::parse_seek_text(&input.text, r.clock.position_s()) {
                Ok(t) => {
                    r.clock.seek_to(t);
                    let at = r.clock.position_s();
                    state.overlay = Overlay::None;
                    flash(state, format!("at {at:.2} s"), false);
                    Vec::new()
                }
                Err(e) => retry(state, input, e),
            }
        }
    }
}

/// Whether an action would command a robot (refused in replay mode).
fn commands_robot(action: &Action) -> bool {
    matches!(
        action,
        Action::EStop
            | Action::ToggleTeleop
            | Action::Teleop(_)
            | Action::SpeedStep { .. }
            | Action::StartPlaceGoal
            | Action::StartPlacePose
            | Action::OpenGoalInput
            | Action::OpenPoseInput
            | Action::OpenBookmark
            | Action::CancelGoal
            | Action::Waypoint(_)
            | Action::ToggleLocalPolicy
            | Action::ToggleSlamMode
            | Action::MaxStep(_)
            | Action::ToggleRecording
    )
}

fn replay_action(state: &mut UiState, a: ReplayAction) {
    let Some(r) = state.replay.as_mut() else {
        return;
    };
    let c = &mut r.clock;
    let msg = match a {
        ReplayAction::TogglePlay => {
            c.toggle_play();
            None
        }
        ReplayAction::SeekBy(d) => {
            c.seek_by(d);
            None
        }
        ReplayAction::Step(n) => {
            if !c.step(n) {
                Some(
                    if n > 0 {
                        "no later decision"
                    } else {
                        "no earlier decision"
                    }
                    .to_string(),
                )
            } else {
                None
            }
        }
        ReplayAction::Speed { faster } => {
            c.change_speed(faster);
            Some(format!("speed {}x", c.speed()))
        }
        ReplayAction::Start => {
            c.seek_start();
            None
        }
        ReplayAction::End => {
            c.seek_end();
            None
        }
        ReplayAction::Bookmark { forward } => {
            let pos = c.position_ns();
            // A bookmark counts as passed once the position is on it.
            let found = if forward {
                r.bookmarks.iter().find(|(t, _)| *t > pos)
            } else {
                r.bookmarks.iter().rev().find(|(t, _)| *t < pos)
            };
            match found {
                Some((t, text)) => {
                    let offset = (t.saturating_sub(c.start_ns())) as f64 * 1e-9;
                    c.seek_to(offset);
                    Some(format!("bookmark \"{text}\" at {offset:.2} s"))
                }
                None => Some(
                    if forward {
                        "no later bookmark"
                    } else {
                        "no earlier bookmark"
                    }
                    .to_string(),
                ),
            }
        }
        ReplayAction::OpenSeekInput => {
            open_input(state, InputPurpose::SeekTime);
            None
        }
    };
    if let Some(m) = msg {
        flash(state, m, false);
    }
}

/// Log lines for what changed between two snapshots (telemetry carries no log of its own).
fn telemetry_events(old: &Telemetry, new: &Telemetry) -> Vec<(LogLevel, String)> {
    let mut ev = Vec::new();
    if old.estop != new.estop {
        ev.push(if new.estop {
            (LogLevel::Warn, "e-stop engaged".to_string())
        } else {
            (LogLevel::Info, "e-stop released".to_string())
        });
    }
    if old.commander != new.commander {
        ev.push((
            LogLevel::Info,
            format!("commander: {} -> {}", old.commander.label(), new.commander.label()),
        ));
    }
    if old.blocker != new.blocker {
        let level = match new.blocker {
            crate::app::telemetry::Blocker::Fault(_) | crate::app::telemetry::Blocker::LocalizationLost => {
                LogLevel::Error
            }
            crate::app::telemetry::Blocker::None | crate::app::telemetry::Blocker::GoalReached => LogLevel::Info,
            _ => LogLevel::Warn,
        };
        ev.push((level, new.blocker.describe()));
    }
    if old.slam_mode != new.slam_mode {
        ev.push((LogLevel::Info, format!("SLAM mode: {}", slam_label(new.slam_mode))));
    }
    let state_of = |t: &Telemetry| t.localization.map(|(s, _)| s);
    if let (Some(state), true) = (state_of(new), state_of(old) != state_of(new)) {
        use crate::app::telemetry::LocalizationState as S;
        ev.push(match state {
            S::Tracking => (LogLevel::Info, "localization: tracking".to_string()),
            S::Converging => (LogLevel::Info, "localization: converging".to_string()),
            S::Doubtful => (
                LogLevel::Warn,
                "localization: in doubt (the scan fits the map poorly here and no better elsewhere: \
                 moved furniture, or a look-alike place); driving on"
                    .to_string(),
            ),
            S::Lost => (LogLevel::Warn, "localization: lost, relocalizing globally".to_string()),
        });
    }
    if old.localized != new.localized {
        ev.push(if new.localized {
            (LogLevel::Info, "localized".to_string())
        } else {
            (LogLevel::Warn, "not localized".to_string())
        });
    }
    if old.local_policy != new.local_policy {
        ev.push((
            LogLevel::Info,
            format!("local policy: {}", policy_label(new.local_policy)),
        ));
    }
    if old.recording != new.recording {
        ev.push(match &new.recording {
            Some(name) => (LogLevel::Info, format!("recording to {name}")),
            None => (LogLevel::Info, "recording stopped".to_string()),
        });
    }
    if old.goal != new.goal {
        ev.push(match &new.goal {
            Some(g) => (LogLevel::Info, format!("goal {}", format_pose(g))),
            None => (LogLevel::Info, "goal cleared".to_string()),
        });
    }
    let was_low = old.battery_v.is_some_and(|v| v < old.battery_warn_v);
    let is_low = new.battery_v.is_some_and(|v| v < new.battery_warn_v);
    if is_low && !was_low {
        ev.push((
            LogLevel::Warn,
            format!("battery low: {:.2} V", new.battery_v.unwrap_or(f64::NAN)),
        ));
    }
    ev
}

/// Applies one action; returns the commands for the robot side.
pub fn update(state: &mut UiState, action: Action, now_s: f64) -> Vec<Command> {
    state.now_s = now_s;
    let mut out = Vec::new();
    let mut dirty = true;
    if state.replay.is_some() && commands_robot(&action) {
        flash(state, "replay: there is no robot to command", true);
        state.dirty = true;
        return out;
    }
    match action {
        Action::Replay(a) => replay_action(state, a),
        Action::EStop => {
            if state.estop_engaged() {
                if state.overlay == Overlay::Confirm(ConfirmKind::ReleaseEStop) {
                    // Space again while asked to release: keep it engaged.
                    state.overlay = Overlay::None;
                } else {
                    state.overlay = Overlay::Confirm(ConfirmKind::ReleaseEStop);
                }
            } else {
                out = engage_estop(state);
            }
        }
        Action::QuitNow => out = quit(state),
        Action::RequestQuit => state.overlay = Overlay::Confirm(ConfirmKind::Quit),
        Action::ToggleTeleop => {
            if state.mode == Mode::Teleop {
                leave_teleop(state, &mut out);
                flash(state, "teleop mode off", false);
            } else {
                state.mode = Mode::Teleop;
                let t = state.config.teleop_timeout_s;
                flash(state, format!("teleop mode: each key drives for {t:.2} s"), false);
            }
        }
        Action::Teleop(m) => {
            if state.mode == Mode::Teleop {
                let cmd = teleop_command(state, m);
                state.teleop.last_command = cmd;
                state.teleop.last_key_s = Some(now_s);
                out.push(Command::Teleop(cmd));
            }
        }
        Action::SpeedStep { target, up } => scale_speed(state, target, up),
        Action::StartPlaceGoal => start_place(state, PlaceTarget::Goal, &mut out),
        Action::StartPlacePose => start_place(state, PlaceTarget::InitialPose, &mut out),
        Action::CursorMove { dx_px, dy_px } => {
            if matches!(state.mode, Mode::Place(_)) {
                state.cursor.x_m += dx_px as f64 * state.view.m_per_px;
                state.cursor.y_m += dy_px as f64 * state.view.m_per_px;
            }
        }
        Action::CursorRotate(steps) => {
            if matches!(state.mode, Mode::Place(_)) {
                let d = steps as f64 * CURSOR_YAW_STEP_DEG.to_radians();
                state.cursor.yaw_rad = wrap_angle(state.cursor.yaw_rad + d);
            }
        }
        Action::CursorConfirm => {
            if let Mode::Place(target) = state.mode {
                state.mode = Mode::Normal;
                let pose = state.cursor;
                match target {
                    PlaceTarget::Goal => {
                        sent(state, format!("goal {}", format_pose(&pose)));
                        out.push(Command::SetGoal(pose));
                    }
                    PlaceTarget::InitialPose => {
                        sent(state, format!("initial pose {}", format_pose(&pose)));
                        out.push(Command::SetInitialPose(pose));
                    }
                }
            }
        }
        Action::CursorCancel => {
            if matches!(state.mode, Mode::Place(_)) {
                state.mode = Mode::Normal;
            }
        }
        Action::OpenGoalInput => open_input(state, InputPurpose::Goal),
        Action::OpenPoseInput => open_input(state, InputPurpose::InitialPose),
        Action::OpenBookmark => open_input(state, InputPurpose::Bookmark),
        Action::OpenLogFilter => open_input(state, InputPurpose::LogFilter),
        Action::CancelGoal => {
            sent(state, "cancel goal".into());
            out.push(Command::CancelGoal);
        }
        Action::Waypoint(i) => match state.config.waypoints.get(i) {
            Some(w) => {
                let (pose, name) = (w.pose(), w.name.clone());
                sent(
                    state,
                    format!("goal: waypoint {} \"{name}\" {}", i + 1, format_pose(&pose)),
                );
                out.push(Command::SetGoal(pose));
            }
            None => {
                let n = state.config.waypoints.len();
                flash(state, format!("no waypoint {} (config has {n})", i + 1), true);
            }
        },
        Action::ToggleLocalPolicy => {
            let other = match state.telemetry.local_policy {
                LocalPolicyKind::Rb => LocalPolicyKind::Il,
                LocalPolicyKind::Il => LocalPolicyKind::Rb,
            };
            state.overlay = Overlay::Confirm(ConfirmKind::LocalPolicy(other));
        }
        Action::ToggleSlamMode => {
            let other = match state.telemetry.slam_mode {
                SlamMode::Mapping => SlamMode::Localization,
                SlamMode::Localization => SlamMode::Mapping,
            };
            state.overlay = Overlay::Confirm(ConfirmKind::SlamMode(other));
        }
        Action::MaxStep(steps) => {
            let base = state.pending_max_step_mm.unwrap_or(state.telemetry.max_step_mm);
            let (lo, hi) = MAX_STEP_RANGE_MM;
            let v = (base + steps as f64 * MAX_STEP_INCREMENT_MM).clamp(lo, hi);
            if v != base {
                state.pending_max_step_mm = Some(v);
                sent(state, format!("MORP step limit {v:.0} mm"));
                out.push(Command::SetMaxStepMm(v));
            } else {
                flash(
                    state,
                    format!("step limit stays {v:.0} mm (range {lo:.0}..{hi:.0})"),
                    true,
                );
            }
        }
        Action::ToggleRecording => {
            let on = state.telemetry.recording.is_none();
            sent(
                state,
                if on {
                    "recording on".into()
                } else {
                    "recording off".into()
                },
            );
            out.push(Command::SetRecording(on));
        }
        Action::ToggleFollow => {
            if state.view.follow {
                let (x, y) = state.view_center();
                state.view.center_x_m = x;
                state.view.center_y_m = y;
            }
            state.view.follow = !state.view.follow;
        }
        Action::Pan { dx, dy } => {
            let (x, y) = state.view_center();
            let step = MapView::PAN_PX * state.view.m_per_px;
            state.view.follow = false;
            state.view.center_x_m = x + dx as f64 * step;
            state.view.center_y_m = y + dy as f64 * step;
        }
        Action::Zoom { zoom_in } => {
            let f = if zoom_in {
                1.0 / MapView::ZOOM_FACTOR
            } else {
                MapView::ZOOM_FACTOR
            };
            state.view.m_per_px = (state.view.m_per_px * f).clamp(MapView::MIN_M_PER_PX, MapView::MAX_M_PER_PX);
        }
        Action::ResetView => state.view = MapView::default(),
        Action::TogglePeople => state.show_people = !state.show_people,
        Action::FocusNext => state.focus = state.focus.next(true),
        Action::FocusPrev => state.focus = state.focus.next(false),
        Action::ScrollLog(n) => {
            let max = state.log.filtered().len().saturating_sub(1);
            state.log.scroll = if n == i32::MIN {
                0
            } else {
                (state.log.scroll as i64 + n as i64).clamp(0, max as i64) as usize
            };
        }
        Action::ToggleHelp => {
            state.overlay = match state.overlay {
                Overlay::Help { .. } => Overlay::None,
                _ => Overlay::Help { scroll: 0 },
            }
        }
        Action::ScrollHelp(n) => {
            if let Overlay::Help { scroll } = &mut state.overlay {
                *scroll = (*scroll as i32 + n).clamp(0, 200) as u16;
            }
        }
        Action::CloseOverlay | Action::ConfirmNo => state.overlay = Overlay::None,
        Action::ConfirmYes => {
            if let Overlay::Confirm(kind) = std::mem::replace(&mut state.overlay, Overlay::None) {
                match kind {
                    ConfirmKind::LocalPolicy(p) => {
                        sent(state, format!("local policy {}", policy_label(p)));
                        out.push(Command::SetLocalPolicy(p));
                    }
                    ConfirmKind::SlamMode(m) => {
                        sent(state, format!("SLAM {}", slam_label(m)));
                        out.push(Command::SetSlamMode(m));
                    }
                    ConfirmKind::ReleaseEStop => {
                        state.pending_estop = Some(Pending {
                            value: false,
                            since_s: now_s,
                        });
                        sent(state, "e-stop released".into());
                        out.push(Command::EStop(false));
                    }
                    ConfirmKind::Quit => out = quit(state),
                }
            }
        }
        Action::InputChar(c) => {
            if let Overlay::Input(input) = &mut state.overlay {
                input.text.push(c);
                input.error = None;
            }
        }
        Action::InputPaste(text) => {
            if let Overlay::Input(input) = &mut state.overlay {
                // One line only: a pasted newline must not submit half a coordinate.
                input.text.extend(text.chars().filter(|c| !c.is_control()));
                input.error = None;
            }
        }
        Action::InputBackspace => {
            if let Overlay::Input(input) = &mut state.overlay {
                input.text.pop();
                input.error = None;
            }
        }
        Action::InputSubmit => {
            if let Overlay::Input(input) = std::mem::replace(&mut state.overlay, Overlay::None) {
                out = submit_input(state, input);
            }
        }
        Action::Tick => {
            dirty = tick(state);
        }
        Action::Resize { cols, rows } => state.size = (cols, rows),
        Action::Telemetry(t) => {
            for (level, text) in telemetry_events(&state.telemetry, &t) {
                state.log.push(LogLine {
                    stamp_s: t.stamp_s,
                    level,
                    text,
                });
            }
            if state.pending_estop.is_some_and(|p| p.value == t.estop) {
                state.pending_estop = None;
            }
            state.pending_max_step_mm = None;
            state.telemetry = t;
            state.last_telemetry_s = Some(now_s);
            state.link_closed = false;
        }
        Action::LinkClosed => {
            if !state.link_closed {
                state.link_closed = true;
                log_ui(state, LogLevel::Error, "robot side closed the telemetry channel".into());
            }
        }
        Action::Log(line) => state.log.push(line),
    }
    state.dirty |= dirty;
    out
}

/// Expires time-limited state; answers whether anything visible changed.
fn tick(state: &mut UiState) -> bool {
    let now = state.now_s;
    let mut changed = false;
    if state.pending_estop.is_some_and(|p| now - p.since_s > PENDING_TIMEOUT_S) {
        state.pending_estop = None;
        log_ui(
            state,
            LogLevel::Warn,
            "the robot did not confirm the e-stop change".into(),
        );
        changed = true;
    }
    if state.flash.as_ref().is_some_and(|f| now >= f.until_s) {
        state.flash = None;
        changed = true;
    }
    // Ages and the teleop decay are on screen: refresh them at the tick rate while they matter.
    changed |= state
        .teleop
        .last_key_s
        .is_some_and(|t| now - t <= state.config.teleop_timeout_s + 1.0);
    changed |= state.last_telemetry_s.is_some();
    changed
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

    use super::*;
    use crate::app::telemetry::Telemetry;
    use crate::app::ui::keys::key_to_action;
    use crate::app::ui::state::{ConsoleConfig, Pane, Waypoint};
    use crate::app::ui::theme::ColorMode;
    use crate::nav::grid::{CellState, OccupancyGrid};

    fn state() -> UiState {
        let config = ConsoleConfig {
            waypoints: vec![Waypoint {
                name: "dock".into(),
                x_m: 1.0,
                y_m: 2.0,
                yaw_deg: 90.0,
            }],
            ..Default::default()
        };
        let mut t = Telemetry::empty("test");
        t.map = Some(Arc::new(OccupancyGrid::new(
            MapLimits::new(100, 80, 0.05, -1.0, -2.0),
            CellState::Free,
        )));
        UiState::new(config, ColorMode::None, Arc::new(t))
    }

    /// Presses a key through the real key map and update.
    fn key(s: &mut UiState, code: KeyCode, mods: KeyModifiers) -> Vec<Command> {
        match key_to_action(KeyEvent::new(code, mods), s) {
            Some(a) => update(s, a, 1.0),
            None => Vec::new(),
        }
    }

    fn ch(s: &mut UiState, c: char) -> Vec<Command> {
        key(s, KeyCode::Char(c), KeyModifiers::NONE)
    }

    fn typed(s: &mut UiState, text: &str) {
        for c in text.chars() {
            assert!(ch(s, c).is_empty());
        }
    }

    fn set_telemetry(s: &mut UiState, f: impl FnOnce(&mut Telemetry)) {
        let mut t = (*s.telemetry).clone();
        f(&mut t);
        update(s, Action::Telemetry(Arc::new(t)), 1.0);
    }

    #[test]
    fn space_engages_without_asking_and_release_asks() {
        let mut s = state();
        assert_eq!(ch(&mut s, ' '), vec![Command::EStop(true)]);
        assert!(s.estop_engaged());
        // Before telemetry confirms, Space again asks to release rather than sending anything.
        assert!(ch(&mut s, ' ').is_empty());
        assert_eq!(s.overlay, Overlay::Confirm(ConfirmKind::ReleaseEStop));
        assert!(ch(&mut s, 'n').is_empty());
        assert_eq!(s.overlay, Overlay::None);
        ch(&mut s, ' ');
        assert_eq!(ch(&mut s, 'y'), vec![Command::EStop(false)]);
        // Released but not yet confirmed: the next Space must engage immediately.
        assert!(!s.estop_engaged());
        assert_eq!(ch(&mut s, ' '), vec![Command::EStop(true)]);
    }

    #[test]
    fn space_in_the_release_dialog_keeps_it_engaged() {
        let mut s = state();
        set_telemetry(&mut s, |t| t.estop = true);
        assert!(ch(&mut s, ' ').is_empty());
        assert!(ch(&mut s, ' ').is_empty());
        assert_eq!(s.overlay, Overlay::None);
        assert!(s.estop_engaged());
    }

    #[test]
    fn space_engages_from_inside_every_overlay_and_mode() {
        for open in ['?', 'G', 'b', 'Q', '/', 'g', 't'] {
            let mut s = state();
            ch(&mut s, open);
            let before = s.overlay.clone();
            assert_eq!(ch(&mut s, ' '), vec![Command::EStop(true)], "after {open}");
            assert_eq!(s.overlay, before, "the overlay stays open after {open}");
        }
    }

    #[test]
    fn pending_estop_clears_on_confirmation_or_times_out() {
        let mut s = state();
        ch(&mut s, ' ');
        set_telemetry(&mut s, |t| t.estop = true);
        assert!(s.pending_estop.is_none());
        let mut s = state();
        ch(&mut s, ' ');
        update(&mut s, Action::Tick, 1.0 + PENDING_TIMEOUT_S + 0.1);
        assert!(s.pending_estop.is_none());
        assert!(!s.estop_engaged());
    }

    #[test]
    fn teleop_keys_only_drive_in_teleop_mode() {
        let mut s = state();
        assert!(ch(&mut s, 'i').is_empty());
        ch(&mut s, 't');
        assert_eq!(s.mode, Mode::Teleop);
        let lin = s.config.teleop_linear_mps;
        let ang = s.config.teleop_angular_radps;
        let cases = [
            ('i', 1.0, 0.0),
            (',', -1.0, 0.0),
            ('j', 0.0, 1.0),
            ('l', 0.0, -1.0),
            ('u', 1.0, 1.0),
            ('o', 1.0, -1.0),
            ('m', -1.0, -1.0),
            ('.', -1.0, 1.0),
            ('k', 0.0, 0.0),
        ];
        for (c, l, a) in cases {
            assert_eq!(
                ch(&mut s, c),
                vec![Command::Teleop(VelocityCommand::new(l * lin, a * ang))],
                "key {c}"
            );
        }
        ch(&mut s, 'i');
        assert!(s.teleop_alive());
        s.now_s = 1.0 + s.config.teleop_timeout_s + 0.01;
        assert!(!s.teleop_alive(), "shown as decayed after the timeout");
        // Leaving teleop sends an explicit stop.
        assert_eq!(ch(&mut s, 't'), vec![Command::Teleop(VelocityCommand::STOP)]);
        assert_eq!(s.mode, Mode::Normal);
    }

    #[test]
    fn speed_steps_scale_and_clamp() {
        let mut s = state();
        ch(&mut s, 't');
        let (l0, a0) = (s.teleop.linear_mps, s.teleop.angular_radps);
        ch(&mut s, 'q');
        assert!((s.teleop.linear_mps - l0 * 1.1).abs() < 1e-12 && (s.teleop.angular_radps - a0 * 1.1).abs() < 1e-12);
        ch(&mut s, 'z');
        assert!((s.teleop.linear_mps - l0 * 1.1 * 0.9).abs() < 1e-12);
        let (l1, a1) = (s.teleop.linear_mps, s.teleop.angular_radps);
        ch(&mut s, 'w');
        assert!((s.teleop.linear_mps - l1 * 1.1).abs() < 1e-12 && s.teleop.angular_radps == a1);
        ch(&mut s, 'x');
        ch(&mut s, 'e');
        assert!((s.teleop.angular_radps - a1 * 1.1).abs() < 1e-12);
        ch(&mut s, 'c');
        for _ in 0..50 {
            ch(&mut s, 'q');
        }
        assert_eq!(s.teleop.linear_mps, s.config.max_linear_mps);
        assert_eq!(s.teleop.angular_radps, s.config.max_angular_radps);
        let out = ch(&mut s, 'i');
        assert_eq!(out, vec![Command::Teleop(VelocityCommand::new(0.26, 0.0))]);
    }

    #[test]
    fn goal_cursor_moves_turns_and_confirms() {
        let mut s = state();
        ch(&mut s, 'g');
        assert_eq!(s.mode, Mode::Place(PlaceTarget::Goal));
        // Arrow keys now move the cursor, not the view.
        key(&mut s, KeyCode::Right, KeyModifiers::NONE);
        key(&mut s, KeyCode::Up, KeyModifiers::SHIFT);
        ch(&mut s, ',');
        assert!(s.view.follow);
        let m = s.view.m_per_px;
        let out = key(&mut s, KeyCode::Enter, KeyModifiers::NONE);
        let Some(Command::SetGoal(p)) = out.first() else {
            panic!("{out:?}")
        };
        assert!((p.x_m - m).abs() < 1e-12 && (p.y_m - 10.0 * m).abs() < 1e-12);
        assert!((p.yaw_rad - 15f64.to_radians()).abs() < 1e-12);
        assert_eq!(s.mode, Mode::Normal);
        // Esc cancels without a command.
        ch(&mut s, 'p');
        assert_eq!(s.mode, Mode::Place(PlaceTarget::InitialPose));
        assert!(key(&mut s, KeyCode::Esc, KeyModifiers::NONE).is_empty());
        assert_eq!(s.mode, Mode::Normal);
        ch(&mut s, 'p');
        assert!(matches!(
            key(&mut s, KeyCode::Enter, KeyModifiers::NONE)[..],
            [Command::SetInitialPose(_)]
        ));
    }

    #[test]
    fn typed_goal_parses_and_shows_errors_inline() {
        let mut s = state();
        ch(&mut s, 'G');
        typed(&mut s, "1.5,abc");
        assert!(key(&mut s, KeyCode::Enter, KeyModifiers::NONE).is_empty());
        let Overlay::Input(input) = &s.overlay else {
            panic!("{:?}", s.overlay)
        };
        assert_eq!(input.error.as_deref(), Some("`abc` is not a number"));
        for _ in 0..3 {
            key(&mut s, KeyCode::Backspace, KeyModifiers::NONE);
        }
        typed(&mut s, "0.5,90");
        let out = key(&mut s, KeyCode::Enter, KeyModifiers::NONE);
        let [Command::SetGoal(p)] = &out[..] else {
            panic!("{out:?}")
        };
        assert_eq!((p.x_m, p.y_m), (1.5, 0.5));
        assert!((p.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(s.overlay, Overlay::None);
        ch(&mut s, 'P');
        update(&mut s, Action::InputPaste("0 0\n".into()), 1.0);
        assert_eq!(
            key(&mut s, KeyCode::Enter, KeyModifiers::NONE),
            vec![Command::SetInitialPose(Pose2::new(0.0, 0.0, 0.0))]
        );
        ch(&mut s, 'G');
        assert!(key(&mut s, KeyCode::Esc, KeyModifiers::NONE).is_empty());
        assert_eq!(s.overlay, Overlay::None);
    }

    #[test]
    fn pose_parser_errors() {
        use PoseParseError as E;
        assert_eq!(parse_pose_text("1", None), Err(E::WrongCount { count: 1 }));
        assert_eq!(parse_pose_text("1,2,3,4", None), Err(E::WrongCount { count: 4 }));
        assert_eq!(parse_pose_text("", None), Err(E::WrongCount { count: 0 }));
        assert_eq!(
            parse_pose_text("1,inf", None),
            Err(E::NotFinite { token: "inf".into() })
        );
        let lim = MapLimits::new(10, 10, 0.1, 0.0, 0.0);
        let e = parse_pose_text("2,0.5", Some(&lim)).unwrap_err();
        assert!(matches!(e, E::OutsideMap { .. }));
        assert!(e.to_string().contains("x in [0.00, 1.00]"), "{e}");
        assert_eq!(
            parse_pose_text(" 0.5 ; 0.5 ", Some(&lim)),
            Ok(Pose2::new(0.5, 0.5, 0.0))
        );
        let p = parse_pose_text("0,0,270", None).unwrap();
        assert!((p.yaw_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn waypoints_and_cancel() {
        let mut s = state();
        let out = ch(&mut s, '1');
        assert_eq!(out, vec![Command::SetGoal(Pose2::new(1.0, 2.0, 90f64.to_radians()))]);
        assert!(ch(&mut s, '2').is_empty());
        assert!(s
            .flash
            .as_ref()
            .is_some_and(|f| f.is_error && f.text.contains("no waypoint 2")));
        assert_eq!(ch(&mut s, 'C'), vec![Command::CancelGoal]);
    }

    #[test]
    fn policy_switch_confirms_with_y_and_cancels_with_n() {
        let mut s = state();
        assert!(ch(&mut s, 'b').is_empty());
        assert_eq!(
            s.overlay,
            Overlay::Confirm(ConfirmKind::LocalPolicy(LocalPolicyKind::Il))
        );
        assert!(ch(&mut s, 'n').is_empty());
        assert_eq!(s.overlay, Overlay::None);
        ch(&mut s, 'b');
        // Other keys do nothing while the dialog is open.
        assert!(ch(&mut s, 's').is_empty());
        assert_eq!(ch(&mut s, 'y'), vec![Command::SetLocalPolicy(LocalPolicyKind::Il)]);
        set_telemetry(&mut s, |t| t.local_policy = LocalPolicyKind::Il);
        ch(&mut s, 'b');
        assert_eq!(
            key(&mut s, KeyCode::Enter, KeyModifiers::NONE),
            vec![Command::SetLocalPolicy(LocalPolicyKind::Rb)]
        );
    }

    #[test]
    fn slam_switch_confirms() {
        let mut s = state();
        ch(&mut s, 's');
        assert!(key(&mut s, KeyCode::Esc, KeyModifiers::NONE).is_empty());
        ch(&mut s, 's');
        assert_eq!(ch(&mut s, 'Y'), vec![Command::SetSlamMode(SlamMode::Localization)]);
        set_telemetry(&mut s, |t| t.slam_mode = SlamMode::Localization);
        ch(&mut s, 's');
        assert_eq!(ch(&mut s, 'y'), vec![Command::SetSlamMode(SlamMode::Mapping)]);
    }

    #[test]
    fn quit_asks_but_ctrl_c_does_not_and_both_estop_first() {
        let mut s = state();
        assert!(ch(&mut s, 'Q').is_empty());
        assert!(ch(&mut s, 'n').is_empty());
        assert!(!s.quit);
        ch(&mut s, 'Q');
        assert_eq!(ch(&mut s, 'y'), vec![Command::EStop(true), Command::Quit]);
        assert!(s.quit);
        let mut s = state();
        ch(&mut s, 'G');
        assert_eq!(
            key(&mut s, KeyCode::Char('c'), KeyModifiers::CONTROL),
            vec![Command::EStop(true), Command::Quit]
        );
    }

    #[test]
    fn max_step_moves_in_5_mm_and_stacks_until_telemetry() {
        let mut s = state();
        assert_eq!(ch(&mut s, ']'), vec![Command::SetMaxStepMm(25.0)]);
        assert_eq!(ch(&mut s, ']'), vec![Command::SetMaxStepMm(30.0)]);
        set_telemetry(&mut s, |t| t.max_step_mm = 30.0);
        assert_eq!(ch(&mut s, '['), vec![Command::SetMaxStepMm(25.0)]);
        set_telemetry(&mut s, |t| t.max_step_mm = 0.0);
        assert!(ch(&mut s, '[').is_empty(), "clamped at 0");
    }

    #[test]
    fn recording_and_bookmark() {
        let mut s = state();
        assert_eq!(ch(&mut s, 'r'), vec![Command::SetRecording(true)]);
        set_telemetry(&mut s, |t| t.recording = Some("run1".into()));
        assert_eq!(ch(&mut s, 'r'), vec![Command::SetRecording(false)]);
        ch(&mut s, 'B');
        assert!(key(&mut s, KeyCode::Enter, KeyModifiers::NONE).is_empty());
        let Overlay::Input(i) = &s.overlay else { panic!() };
        assert_eq!(i.error.as_deref(), Some("type a note first"));
        typed(&mut s, "door_stuck");
        assert_eq!(
            key(&mut s, KeyCode::Enter, KeyModifiers::NONE),
            vec![Command::Bookmark("door_stuck".into())]
        );
    }

    #[test]
    fn view_keys_follow_pan_zoom_people() {
        let mut s = state();
        set_telemetry(&mut s, |t| t.pose = Pose2::new(1.0, 1.0, 0.0));
        key(&mut s, KeyCode::Left, KeyModifiers::NONE);
        assert!(!s.view.follow);
        let step = MapView::PAN_PX * s.view.m_per_px;
        assert!((s.view.center_x_m - (1.0 - step)).abs() < 1e-12 && s.view.center_y_m == 1.0);
        ch(&mut s, 'f');
        assert!(s.view.follow);
        ch(&mut s, 'f');
        assert!(!s.view.follow);
        assert_eq!(
            s.view_center(),
            (1.0, 1.0),
            "turning follow off keeps the robot centred"
        );
        let m = s.view.m_per_px;
        ch(&mut s, '+');
        assert!(s.view.m_per_px < m);
        ch(&mut s, '-');
        ch(&mut s, '-');
        assert!(s.view.m_per_px > m);
        ch(&mut s, '0');
        assert_eq!(s.view, MapView::default());
        ch(&mut s, 'v');
        assert!(s.show_people);
    }

    #[test]
    fn tab_focus_log_pane_scroll_and_filter() {
        let mut s = state();
        for i in 0..20 {
            update(
                &mut s,
                Action::Log(LogLine {
                    stamp_s: i as f64,
                    level: LogLevel::Info,
                    text: format!("line {i}"),
                }),
                1.0,
            );
        }
        for _ in 0..4 {
            key(&mut s, KeyCode::Tab, KeyModifiers::NONE);
        }
        assert_eq!(s.focus, Pane::Log);
        key(&mut s, KeyCode::Up, KeyModifiers::NONE);
        key(&mut s, KeyCode::PageUp, KeyModifiers::NONE);
        assert_eq!(s.log.scroll, 11);
        assert!(s.view.follow, "arrows scroll the log, not the map, when it is focused");
        key(&mut s, KeyCode::End, KeyModifiers::NONE);
        assert_eq!(s.log.scroll, 0);
        ch(&mut s, '/');
        typed(&mut s, "1");
        key(&mut s, KeyCode::Enter, KeyModifiers::NONE);
        assert_eq!(s.log.filter, "1");
        assert_eq!(s.log.filtered().len(), 11, "line 1 and line 10..19");
        // Reopening starts from the current filter; Backspace edits it.
        ch(&mut s, '/');
        key(&mut s, KeyCode::Backspace, KeyModifiers::NONE);
        typed(&mut s, "line_");
        key(&mut s, KeyCode::Enter, KeyModifiers::NONE);
        assert_eq!(s.log.filter, "line_");
        assert_eq!(s.log.filtered().len(), 0);
        key(&mut s, KeyCode::BackTab, KeyModifiers::SHIFT);
        assert_eq!(s.focus, Pane::Nav);
    }

    #[test]
    fn help_toggles_and_closes() {
        let mut s = state();
        ch(&mut s, '?');
        assert!(matches!(s.overlay, Overlay::Help { .. }));
        key(&mut s, KeyCode::Down, KeyModifiers::NONE);
        assert_eq!(s.overlay, Overlay::Help { scroll: 1 });
        assert!(ch(&mut s, 'g').is_empty());
        assert_eq!(s.mode, Mode::Normal, "keys under the help do nothing");
        ch(&mut s, 'q');
        assert_eq!(s.overlay, Overlay::None);
    }

    #[test]
    fn telemetry_changes_are_logged() {
        let mut s = state();
        set_telemetry(&mut s, |t| {
            t.estop = true;
            t.battery_v = Some(10.0);
        });
        let texts: Vec<_> = s.log.lines.iter().map(|l| l.text.clone()).collect();
        assert!(texts.iter().any(|t| t == "e-stop engaged"), "{texts:?}");
        assert!(texts.iter().any(|t| t.starts_with("battery low")), "{texts:?}");
        let n = s.log.lines.len();
        set_telemetry(&mut s, |_| {});
        assert_eq!(s.log.lines.len(), n, "an unchanged snapshot logs nothing");
    }

    #[test]
    fn localization_state_changes_are_logged_once_each() {
        use crate::app::telemetry::LocalizationState as S;
        let mut s = state();
        let mut logged = Vec::new();
        for (state, sigma) in [
            (S::Tracking, 0.04),
            (S::Tracking, 0.05),
            (S::Doubtful, 0.05),
            (S::Lost, 3.0),
        ] {
            let n = s.log.lines.len();
            set_telemetry(&mut s, |t| t.localization = Some((state, sigma)));
            logged.extend(s.log.lines.iter().skip(n).map(|l| (l.level, l.text.clone())));
        }
        let texts: Vec<&str> = logged.iter().map(|(_, t)| t.as_str()).collect();
        assert_eq!(
            texts.iter().filter(|t| t.starts_with("localization: ")).count(),
            3,
            "{texts:?}"
        );
        assert!(texts.contains(&"localization: tracking"), "{texts:?}");
        assert!(
            logged
                .iter()
                .any(|(l, t)| *l == LogLevel::Warn && t.starts_with("localization: in doubt")),
            "{logged:?}"
        );
        assert!(
            texts.contains(&"localization: lost, relocalizing globally"),
            "{texts:?}"
        );
    }

    #[test]
    fn entering_goal_mode_from_teleop_stops_the_robot() {
        let mut s = state();
        ch(&mut s, 't');
        ch(&mut s, 'i');
        assert_eq!(ch(&mut s, 'g'), vec![Command::Teleop(VelocityCommand::STOP)]);
        assert_eq!(s.mode, Mode::Place(PlaceTarget::Goal));
    }

    fn replay_state() -> UiState {
        let mut s = state();
        let sec = 1_000_000_000u64;
        s.replay = Some(crate::app::ui::state::ReplayState {
            clock: crate::app::replay::ReplayClock::new(10 * sec, 40 * sec, (11..40).map(|k| k * sec).collect()),
            file: "dpoom-x.mcap".into(),
            bookmarks: vec![(15 * sec, "door".into()), (30 * sec, "stuck".into())],
        });
        s
    }

    fn pos(s: &UiState) -> f64 {
        s.replay.as_ref().unwrap().clock.position_s()
    }

    #[test]
    fn replay_keys_move_the_clock_and_robot_keys_send_nothing() {
        let mut s = replay_state();
        for c in ['t', 'g', 'G', 'p', 'C', '1', 'b', 's', 'r', 'B'] {
            assert!(ch(&mut s, c).is_empty(), "{c} sent a command in replay");
            assert_eq!(s.mode, Mode::Normal, "{c}");
            assert_eq!(s.overlay, Overlay::None, "{c} opened something");
        }
        assert!(s.flash.as_ref().unwrap().text.contains("no robot"));
        ch(&mut s, ' ');
        assert!(s.replay.as_ref().unwrap().clock.playing());
        ch(&mut s, ' ');
        assert!(!s.replay.as_ref().unwrap().clock.playing());
        key(&mut s, KeyCode::Right, KeyModifiers::NONE);
        assert_eq!(pos(&s), 5.0);
        key(&mut s, KeyCode::Left, KeyModifiers::SHIFT);
        assert_eq!(pos(&s), 0.0);
        ch(&mut s, '.');
        ch(&mut s, '.');
        assert_eq!(pos(&s), 2.0, "two steps of one-second decisions");
        ch(&mut s, ',');
        assert_eq!(pos(&s), 1.0);
        ch(&mut s, ']');
        assert_eq!(s.replay.as_ref().unwrap().clock.speed(), 2.0);
        assert_eq!(s.flash.as_ref().unwrap().text, "speed 2x");
        ch(&mut s, 'n');
        assert_eq!(pos(&s), 5.0, "next bookmark");
        ch(&mut s, 'n');
        assert_eq!(pos(&s), 20.0);
        ch(&mut s, 'n');
        assert_eq!(s.flash.as_ref().unwrap().text, "no later bookmark");
        ch(&mut s, 'N');
        assert_eq!(pos(&s), 5.0);
        // A typed time, with an inline error first.
        ch(&mut s, 'T');
        typed(&mut s, "x");
        key(&mut s, KeyCode::Enter, KeyModifiers::NONE);
        let Overlay::Input(i) = &s.overlay else {
            panic!("input closed on an error")
        };
        assert!(i.error.as_deref().unwrap().contains('x'));
        key(&mut s, KeyCode::Backspace, KeyModifiers::NONE);
        typed(&mut s, "1:05");
        key(&mut s, KeyCode::Enter, KeyModifiers::NONE);
        assert_eq!(s.overlay, Overlay::None);
        assert_eq!(pos(&s), 30.0, "clamped to the 30 s recording");
        key(&mut s, KeyCode::Home, KeyModifiers::NONE);
        assert_eq!(pos(&s), 0.0);
        // Quitting still works.
        ch(&mut s, 'Q');
        ch(&mut s, 'y');
        assert!(s.quit);
    }
}
