//! Operator and system intents: what [`super::keys::key_to_action`] and the terminal loop turn
//! events into, and what [`super::update::update`] consumes.

use std::sync::Arc;

use crate::app::telemetry::{LogLine, Telemetry};

/// A teleop direction: signs of the linear and angular speed (teleop_twist_keyboard's
/// `moveBindings`, so `(1, 1)` is forward while turning counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Motion {
    pub linear: i8,
    pub angular: i8,
}

/// Which teleop speed a step key scales.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpeedTarget {
    Both,
    Linear,
    Angular,
}

/// What the replay keys do (see [`crate::app::replay::ReplayClock`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplayAction {
    TogglePlay,
    /// Seek by seconds (negative: back).
    SeekBy(f64),
    /// Step by navigation states (negative: back); pauses.
    Step(i32),
    Speed {
        faster: bool,
    },
    Start,
    End,
    /// Jump to the next bookmark (or back to the previous one).
    Bookmark {
        forward: bool,
    },
    /// Type a time to jump to.
    OpenSeekInput,
}

#[derive(Debug, Clone)]
pub enum Action {
    /// Engage the e-stop, or (when engaged) ask to release it.
    EStop,
    /// Leave now (Ctrl-C): no confirmation.
    QuitNow,
    /// Ask whether to quit.
    RequestQuit,
    ToggleTeleop,
    Teleop(Motion),
    /// Scale a teleop speed step: `up` multiplies by 1.1, otherwise by 0.9.
    SpeedStep {
        target: SpeedTarget,
        up: bool,
    },
    /// Place a goal or the initial pose with the map cursor.
    StartPlaceGoal,
    StartPlacePose,
    /// Move the map cursor by pixels (x right, y up).
    CursorMove {
        dx_px: i32,
        dy_px: i32,
    },
    /// Turn the cursor's heading by steps of 15 degrees (positive = counter-clockwise).
    CursorRotate(i32),
    CursorConfirm,
    CursorCancel,
    OpenGoalInput,
    OpenPoseInput,
    OpenBookmark,
    OpenLogFilter,
    CancelGoal,
    /// A configured waypoint by index (key `1` = 0).
    Waypoint(usize),
    ToggleLocalPolicy,
    ToggleSlamMode,
    /// Change the MORP step limit by this many 5 mm steps.
    MaxStep(i32),
    ToggleRecording,
    ToggleFollow,
    /// Pan the view by [`super::state::MapView::PAN_PX`] pixels per unit (x right, y up).
    Pan {
        dx: i32,
        dy: i32,
    },
    Zoom {
        zoom_in: bool,
    },
    ResetView,
    TogglePeople,
    FocusNext,
    FocusPrev,
    /// Scroll the log (positive = towards older lines); `i32::MIN` jumps to the newest.
    ScrollLog(i32),
    ToggleHelp,
    ScrollHelp(i32),
    CloseOverlay,
    ConfirmYes,
    ConfirmNo,
    InputChar(char),
    InputBackspace,
    InputSubmit,
    /// Bracketed paste into a text input (the only way to type a space: Space is the e-stop).
    InputPaste(String),
    /// Time passed (redraws ages and the teleop decay).
    Tick,
    Resize {
        cols: u16,
        rows: u16,
    },
    Telemetry(Arc<Telemetry>),
    /// Replay mode only.
    Replay(ReplayAction),
    /// The robot side's telemetry channel closed.
    LinkClosed,
    Log(LogLine),
}
