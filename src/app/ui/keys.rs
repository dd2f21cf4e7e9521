//! The key map: one table ([`BINDINGS`]) that both [`key_to_action`] and the help overlay read,
//! so the help cannot drift from what the keys do.
//!
//! In replay mode (`dpoom replay`) the replay keys come first when no overlay is open (Space
//! plays and pauses there: there is no robot to stop), and [`super::update::update`] refuses
//! every key that would command a robot.
//!
//! Lookup order: always-on keys (Space = e-stop, Ctrl-C = quit) first, then the open overlay's
//! keys (nothing else while an overlay is open), then the map cursor's keys (exclusive while
//! placing a goal or pose), then teleop keys (in teleop mode), then the focused pane's keys, then
//! the normal keys. Space is the e-stop even inside text fields, which is why coordinates are
//! separated by commas.

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

use super::action::{Action, Motion, ReplayAction, SpeedTarget};
use super::state::{Mode, Overlay, Pane, UiState};

/// Where a binding applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Context {
    Replay,
    Always,
    Normal,
    Teleop,
    Place,
    LogPane,
    Help,
    Confirm,
    Input,
}

impl Context {
    pub const ALL: [Context; 9] = [
        Context::Replay,
        Context::Always,
        Context::Normal,
        Context::Teleop,
        Context::Place,
        Context::LogPane,
        Context::Confirm,
        Context::Input,
        Context::Help,
    ];

    pub fn title(self) -> &'static str {
        match self {
            Context::Replay => "Replay (dpoom replay; robot keys are off)",
            Context::Always => "Always (also in dialogs and text fields)",
            Context::Normal => "Normal",
            Context::Teleop => "Teleop mode (t; letters drive, other keys as normal)",
            Context::Place => "Placing a goal/pose on the map (g, p)",
            Context::LogPane => "Log pane focused (Tab)",
            Context::Confirm => "Confirmation dialog",
            Context::Input => "Text field",
            Context::Help => "This help",
        }
    }
}

/// A key pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyPat {
    /// A character, whatever the Shift state (the character carries the case).
    Char(char),
    /// A non-character key without modifiers.
    Code(KeyCode),
    /// A non-character key with Shift.
    Shift(KeyCode),
    /// Ctrl + a letter.
    Ctrl(char),
    /// Any printable character (text fields).
    AnyChar,
}

impl KeyPat {
    pub fn matches(&self, key: &KeyEvent) -> bool {
        let ctrl_alt = key.modifiers.intersects(KeyModifiers::CONTROL | KeyModifiers::ALT);
        let shift = key.modifiers.contains(KeyModifiers::SHIFT);
        match (self, key.code) {
            (KeyPat::Char(c), KeyCode::Char(k)) => *c == k && !ctrl_alt,
            // crossterm reports Shift-Tab as BackTab, usually with SHIFT set.
            (KeyPat::Code(KeyCode::BackTab), KeyCode::BackTab) => !ctrl_alt,
            (KeyPat::Code(c), k) => *c == k && !ctrl_alt && !shift,
            (KeyPat::Shift(c), k) => *c == k && shift && !ctrl_alt,
            (KeyPat::Ctrl(c), KeyCode::Char(k)) => {
                key.modifiers.contains(KeyModifiers::CONTROL) && k.eq_ignore_ascii_case(c)
            }
            (KeyPat::AnyChar, KeyCode::Char(k)) => !ctrl_alt && !k.is_control(),
            _ => false,
        }
    }

    /// How the help overlay names the key.
    pub fn label(&self) -> String {
        match self {
            KeyPat::Char(' ') => "Space".into(),
            KeyPat::Char(c) => c.to_string(),
            KeyPat::Code(c) => code_label(*c),
            KeyPat::Shift(c) => format!("Shift-{}", code_label(*c)),
            KeyPat::Ctrl(c) => format!("Ctrl-{}", c.to_ascii_uppercase()),
            KeyPat::AnyChar => "any character".into(),
        }
    }
}

fn code_label(c: KeyCode) -> String {
    match c {
        KeyCode::Up => "↑".into(),
        KeyCode::Down => "↓".into(),
        KeyCode::Left => "←".into(),
        KeyCode::Right => "→".into(),
        KeyCode::Enter => "Enter".into(),
        KeyCode::Esc => "Esc".into(),
        KeyCode::Tab => "Tab".into(),
        KeyCode::BackTab => "Shift-Tab".into(),
        KeyCode::Backspace => "Backspace".into(),
        KeyCode::PageUp => "PgUp".into(),
        KeyCode::PageDown => "PgDn".into(),
        KeyCode::End => "End".into(),
        KeyCode::Home => "Home".into(),
        other => format!("{other:?}"),
    }
}

/// One row of the key map.
pub struct Binding {
    pub context: Context,
    pub keys: &'static [KeyPat],
    pub help: &'static str,
    pub action: fn(&KeyEvent) -> Action,
}

const fn mv(linear: i8, angular: i8) -> Action {
    Action::Teleop(Motion { linear, angular })
}

fn waypoint_of(key: &KeyEvent) -> Action {
    match key.code {
        KeyCode::Char(c @ '1'..='9') => Action::Waypoint(c as usize - '1' as usize),
        _ => Action::Tick,
    }
}

fn char_of(key: &KeyEvent) -> Action {
    match key.code {
        KeyCode::Char(c) => Action::InputChar(c),
        _ => Action::Tick,
    }
}

use KeyCode::{Down, Left, Right, Up};
use KeyPat::{Char as C, Code, Ctrl, Shift};

const fn rp(a: ReplayAction) -> Action {
    Action::Replay(a)
}

/// The whole key map.
pub static BINDINGS: &[Binding] = &[
    // Replay (before Always: Space plays and pauses a recording).
    Binding {
        context: Context::Replay,
        keys: &[C(' ')],
        help: "play / pause",
        action: |_| rp(ReplayAction::TogglePlay),
    },
    Binding {
        context: Context::Replay,
        keys: &[Code(Left), Code(Right)],
        help: "seek 5 s back / forward",
        action: replay_seek,
    },
    Binding {
        context: Context::Replay,
        keys: &[Shift(Left), Shift(Right)],
        help: "seek 30 s back / forward",
        action: replay_seek,
    },
    Binding {
        context: Context::Replay,
        keys: &[C(','), C('.')],
        help: "step one decision back / forward (pauses)",
        action: |k| rp(ReplayAction::Step(if k.code == KeyCode::Char(',') { -1 } else { 1 })),
    },
    Binding {
        context: Context::Replay,
        keys: &[C('['), C(']')],
        help: "slower / faster (0.25x .. 8x)",
        action: |k| {
            rp(ReplayAction::Speed {
                faster: k.code == KeyCode::Char(']'),
            })
        },
    },
    Binding {
        context: Context::Replay,
        keys: &[Code(KeyCode::Home), Code(KeyCode::End)],
        help: "jump to the start / end",
        action: |k| {
            rp(if k.code == KeyCode::Home {
                ReplayAction::Start
            } else {
                ReplayAction::End
            })
        },
    },
    Binding {
        context: Context::Replay,
        keys: &[C('n'), C('N')],
        help: "next / previous bookmark",
        action: |k| {
            rp(ReplayAction::Bookmark {
                forward: k.code == KeyCode::Char('n'),
            })
        },
    },
    Binding {
        context: Context::Replay,
        keys: &[C('T')],
        help: "type a time to jump to (12.5, +5, -5, 1:30)",
        action: |_| rp(ReplayAction::OpenSeekInput),
    },
    // Always.
    Binding {
        context: Context::Always,
        keys: &[C(' ')],
        help: "e-stop: engage now; when engaged, ask to release",
        action: |_| Action::EStop,
    },
    Binding {
        context: Context::Always,
        keys: &[Ctrl('c')],
        help: "quit now (e-stops the robot)",
        action: |_| Action::QuitNow,
    },
    // Help overlay.
    Binding {
        context: Context::Help,
        keys: &[Code(KeyCode::Esc), C('?'), C('q')],
        help: "close help",
        action: |_| Action::CloseOverlay,
    },
    Binding {
        context: Context::Help,
        keys: &[Code(Up)],
        help: "scroll up",
        action: |_| Action::ScrollHelp(-1),
    },
    Binding {
        context: Context::Help,
        keys: &[Code(Down)],
        help: "scroll down",
        action: |_| Action::ScrollHelp(1),
    },
    // Confirmation dialog.
    Binding {
        context: Context::Confirm,
        keys: &[C('y'), C('Y'), Code(KeyCode::Enter)],
        help: "yes",
        action: |_| Action::ConfirmYes,
    },
    Binding {
        context: Context::Confirm,
        keys: &[C('n'), C('N'), Code(KeyCode::Esc)],
        help: "no",
        action: |_| Action::ConfirmNo,
    },
    // Text input.
    Binding {
        context: Context::Input,
        keys: &[Code(KeyCode::Enter)],
        help: "submit",
        action: |_| Action::InputSubmit,
    },
    Binding {
        context: Context::Input,
        keys: &[Code(KeyCode::Esc)],
        help: "cancel",
        action: |_| Action::CloseOverlay,
    },
    Binding {
        context: Context::Input,
        keys: &[Code(KeyCode::Backspace)],
        help: "delete the last character",
        action: |_| Action::InputBackspace,
    },
    Binding {
        context: Context::Input,
        keys: &[KeyPat::AnyChar],
        help: "type (Space = e-stop: use commas; paste works)",
        action: char_of,
    },
    // Placing a goal or pose.
    Binding {
        context: Context::Place,
        keys: &[Code(Up), Code(Down), Code(Left), Code(Right)],
        help: "move the cursor one pixel",
        action: place_move,
    },
    Binding {
        context: Context::Place,
        keys: &[Shift(Up), Shift(Down), Shift(Left), Shift(Right)],
        help: "move the cursor ten pixels",
        action: place_move,
    },
    Binding {
        context: Context::Place,
        keys: &[C(','), C('<')],
        help: "turn the heading 15° counter-clockwise",
        action: |_| Action::CursorRotate(1),
    },
    Binding {
        context: Context::Place,
        keys: &[C('.'), C('>')],
        help: "turn the heading 15° clockwise",
        action: |_| Action::CursorRotate(-1),
    },
    Binding {
        context: Context::Place,
        keys: &[C('+'), C('=')],
        help: "zoom in",
        action: |_| Action::Zoom { zoom_in: true },
    },
    Binding {
        context: Context::Place,
        keys: &[C('-')],
        help: "zoom out",
        action: |_| Action::Zoom { zoom_in: false },
    },
    Binding {
        context: Context::Place,
        keys: &[Code(KeyCode::Enter)],
        help: "send it",
        action: |_| Action::CursorConfirm,
    },
    Binding {
        context: Context::Place,
        keys: &[Code(KeyCode::Esc)],
        help: "cancel",
        action: |_| Action::CursorCancel,
    },
    // Teleop (teleop_twist_keyboard layout).
    Binding {
        context: Context::Teleop,
        keys: &[C('i')],
        help: "forward",
        action: |_| mv(1, 0),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C(',')],
        help: "back",
        action: |_| mv(-1, 0),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('j')],
        help: "turn left on the spot",
        action: |_| mv(0, 1),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('l')],
        help: "turn right on the spot",
        action: |_| mv(0, -1),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('u')],
        help: "forward, turning left",
        action: |_| mv(1, 1),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('o')],
        help: "forward, turning right",
        action: |_| mv(1, -1),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('m')],
        help: "back, yaw rate − (as teleop_twist_keyboard)",
        action: |_| mv(-1, -1),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('.')],
        help: "back, yaw rate + (as teleop_twist_keyboard)",
        action: |_| mv(-1, 1),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('k')],
        help: "stop",
        action: |_| mv(0, 0),
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('q')],
        help: "both speeds ×1.1",
        action: |_| Action::SpeedStep {
            target: SpeedTarget::Both,
            up: true,
        },
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('z')],
        help: "both speeds ×0.9",
        action: |_| Action::SpeedStep {
            target: SpeedTarget::Both,
            up: false,
        },
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('w')],
        help: "linear speed ×1.1",
        action: |_| Action::SpeedStep {
            target: SpeedTarget::Linear,
            up: true,
        },
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('x')],
        help: "linear speed ×0.9",
        action: |_| Action::SpeedStep {
            target: SpeedTarget::Linear,
            up: false,
        },
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('e')],
        help: "angular speed ×1.1",
        action: |_| Action::SpeedStep {
            target: SpeedTarget::Angular,
            up: true,
        },
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('c')],
        help: "angular speed ×0.9",
        action: |_| Action::SpeedStep {
            target: SpeedTarget::Angular,
            up: false,
        },
    },
    Binding {
        context: Context::Teleop,
        keys: &[C('t'), Code(KeyCode::Esc)],
        help: "leave teleop mode (sends stop)",
        action: |_| Action::ToggleTeleop,
    },
    // Log pane focused.
    Binding {
        context: Context::LogPane,
        keys: &[Code(Up)],
        help: "scroll to older lines",
        action: |_| Action::ScrollLog(1),
    },
    Binding {
        context: Context::LogPane,
        keys: &[Code(Down)],
        help: "scroll to newer lines",
        action: |_| Action::ScrollLog(-1),
    },
    Binding {
        context: Context::LogPane,
        keys: &[Code(KeyCode::PageUp)],
        help: "scroll a page older",
        action: |_| Action::ScrollLog(10),
    },
    Binding {
        context: Context::LogPane,
        keys: &[Code(KeyCode::PageDown)],
        help: "scroll a page newer",
        action: |_| Action::ScrollLog(-10),
    },
    Binding {
        context: Context::LogPane,
        keys: &[Code(KeyCode::End)],
        help: "jump to the newest line",
        action: |_| Action::ScrollLog(i32::MIN),
    },
    // Normal.
    Binding {
        context: Context::Normal,
        keys: &[C('t')],
        help: "teleop mode on (drive with the letters)",
        action: |_| Action::ToggleTeleop,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('g')],
        help: "place a goal on the map",
        action: |_| Action::StartPlaceGoal,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('G')],
        help: "type a goal",
        action: |_| Action::OpenGoalInput,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('p')],
        help: "place the initial pose on the map",
        action: |_| Action::StartPlacePose,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('P')],
        help: "type the initial pose",
        action: |_| Action::OpenPoseInput,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('C')],
        help: "cancel the goal",
        action: |_| Action::CancelGoal,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('1'), C('2'), C('3'), C('4'), C('5'), C('6'), C('7'), C('8'), C('9')],
        help: "go to waypoint 1..9",
        action: waypoint_of,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('b')],
        help: "switch local policy RB/IL (asks)",
        action: |_| Action::ToggleLocalPolicy,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('s')],
        help: "switch SLAM mapping/localization (asks)",
        action: |_| Action::ToggleSlamMode,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('[')],
        help: "MORP step limit −5 mm",
        action: |_| Action::MaxStep(-1),
    },
    Binding {
        context: Context::Normal,
        keys: &[C(']')],
        help: "MORP step limit +5 mm",
        action: |_| Action::MaxStep(1),
    },
    Binding {
        context: Context::Normal,
        keys: &[C('r')],
        help: "recording on/off",
        action: |_| Action::ToggleRecording,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('B')],
        help: "drop a bookmark (type a note)",
        action: |_| Action::OpenBookmark,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('f')],
        help: "map follows the robot on/off",
        action: |_| Action::ToggleFollow,
    },
    Binding {
        context: Context::Normal,
        keys: &[Code(Up), Code(Down), Code(Left), Code(Right)],
        help: "pan the map",
        action: pan,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('+'), C('=')],
        help: "zoom in",
        action: |_| Action::Zoom { zoom_in: true },
    },
    Binding {
        context: Context::Normal,
        keys: &[C('-')],
        help: "zoom out",
        action: |_| Action::Zoom { zoom_in: false },
    },
    Binding {
        context: Context::Normal,
        keys: &[C('0')],
        help: "reset zoom and follow the robot",
        action: |_| Action::ResetView,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('v')],
        help: "true people positions on/off (sim)",
        action: |_| Action::TogglePeople,
    },
    Binding {
        context: Context::Normal,
        keys: &[Code(KeyCode::Tab)],
        help: "focus the next pane",
        action: |_| Action::FocusNext,
    },
    Binding {
        context: Context::Normal,
        keys: &[Code(KeyCode::BackTab)],
        help: "focus the previous pane",
        action: |_| Action::FocusPrev,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('/')],
        help: "filter the log",
        action: |_| Action::OpenLogFilter,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('?')],
        help: "this help",
        action: |_| Action::ToggleHelp,
    },
    Binding {
        context: Context::Normal,
        keys: &[C('Q')],
        help: "quit (asks; e-stops the robot)",
        action: |_| Action::RequestQuit,
    },
];

fn arrow(code: KeyCode) -> (i32, i32) {
    match code {
        Up => (0, 1),
        Down => (0, -1),
        Left => (-1, 0),
        Right => (1, 0),
        _ => (0, 0),
    }
}

fn replay_seek(key: &KeyEvent) -> Action {
    let step = if key.modifiers.contains(KeyModifiers::SHIFT) {
        30.0
    } else {
        5.0
    };
    rp(ReplayAction::SeekBy(if key.code == Left { -step } else { step }))
}

fn place_move(key: &KeyEvent) -> Action {
    let (dx, dy) = arrow(key.code);
    let k = if key.modifiers.contains(KeyModifiers::SHIFT) {
        10
    } else {
        1
    };
    Action::CursorMove {
        dx_px: dx * k,
        dy_px: dy * k,
    }
}

fn pan(key: &KeyEvent) -> Action {
    let (dx, dy) = arrow(key.code);
    Action::Pan { dx, dy }
}

fn lookup(context: Context, key: &KeyEvent) -> Option<Action> {
    BINDINGS
        .iter()
        .filter(|b| b.context == context)
        .find(|b| b.keys.iter().any(|k| k.matches(key)))
        .map(|b| (b.action)(key))
}

/// The contexts that are live for a state, in lookup order.
pub fn active_contexts(state: &UiState) -> Vec<Context> {
    let mut out = Vec::with_capacity(4);
    if state.replay.is_some() && state.overlay == Overlay::None {
        out.push(Context::Replay);
    }
    out.push(Context::Always);
    match state.overlay {
        Overlay::Help { .. } => out.push(Context::Help),
        Overlay::Confirm(_) => out.push(Context::Confirm),
        Overlay::Input(_) => out.push(Context::Input),
        Overlay::None => match state.mode {
            Mode::Place(_) => out.push(Context::Place),
            Mode::Teleop | Mode::Normal => {
                if state.mode == Mode::Teleop {
                    out.push(Context::Teleop);
                }
                if state.focus == Pane::Log {
                    out.push(Context::LogPane);
                }
                out.push(Context::Normal);
            }
        },
    }
    out
}

/// The action a key press means in this state, if any. Key releases are ignored (SSH sends
/// none anyway, and kitty-protocol terminals would double every key).
pub fn key_to_action(key: KeyEvent, state: &UiState) -> Option<Action> {
    if key.kind == KeyEventKind::Release {
        return None;
    }
    active_contexts(state).into_iter().find_map(|c| lookup(c, &key))
}

/// Help rows for one context: (keys, description), from [`BINDINGS`].
pub fn help_rows(context: Context) -> Vec<(String, &'static str)> {
    BINDINGS
        .iter()
        .filter(|b| b.context == context)
        .map(|b| {
            let keys = match b.keys {
                [C('1'), .., C('9')] => "1..9".to_string(),
                [Code(Up), Code(Down), Code(Left), Code(Right)] => "↑↓←→".to_string(),
                [Shift(Up), Shift(Down), Shift(Left), Shift(Right)] => "Shift-↑↓←→".to_string(),
                keys => keys.iter().map(|k| k.label()).collect::<Vec<_>>().join(" "),
            };
            (keys, b.help)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn press(code: KeyCode, mods: KeyModifiers) -> KeyEvent {
        KeyEvent::new(code, mods)
    }

    #[test]
    fn no_key_is_bound_twice_in_one_context() {
        // Every key a binding lists must resolve to that binding within its context, or the
        // help would describe a key that does something else.
        for b in BINDINGS {
            for k in b.keys {
                let ev = match k {
                    KeyPat::Char(c) => press(KeyCode::Char(*c), KeyModifiers::NONE),
                    KeyPat::Code(c) => press(*c, KeyModifiers::NONE),
                    KeyPat::Shift(c) => press(*c, KeyModifiers::SHIFT),
                    KeyPat::Ctrl(c) => press(KeyCode::Char(*c), KeyModifiers::CONTROL),
                    KeyPat::AnyChar => continue,
                };
                let first = BINDINGS
                    .iter()
                    .filter(|o| o.context == b.context)
                    .find(|o| o.keys.iter().any(|p| p.matches(&ev)))
                    .map(|o| o.help);
                assert_eq!(first, Some(b.help), "{:?} in {:?}", k.label(), b.context);
            }
        }
    }

    #[test]
    fn char_patterns_ignore_shift_but_not_ctrl() {
        assert!(C('G').matches(&press(KeyCode::Char('G'), KeyModifiers::SHIFT)));
        assert!(!C('g').matches(&press(KeyCode::Char('g'), KeyModifiers::CONTROL)));
        assert!(Ctrl('c').matches(&press(KeyCode::Char('c'), KeyModifiers::CONTROL)));
        assert!(!Code(Up).matches(&press(Up, KeyModifiers::SHIFT)));
        assert!(Shift(Up).matches(&press(Up, KeyModifiers::SHIFT)));
        assert!(Code(KeyCode::BackTab).matches(&press(KeyCode::BackTab, KeyModifiers::SHIFT)));
    }

    fn replay_state() -> UiState {
        use crate::app::replay::ReplayClock;
        use crate::app::telemetry::Telemetry;
        let mut s = UiState::new(
            crate::app::ui::state::ConsoleConfig::default(),
            crate::app::ui::theme::ColorMode::None,
            std::sync::Arc::new(Telemetry::empty("test")),
        );
        s.replay = Some(crate::app::ui::state::ReplayState {
            clock: ReplayClock::new(0, 10_000_000_000, vec![]),
            file: "x.mcap".into(),
            bookmarks: vec![],
        });
        s
    }

    fn act(s: &UiState, code: KeyCode, mods: KeyModifiers) -> Option<Action> {
        key_to_action(press(code, mods), s)
    }

    #[test]
    fn replay_keys_shadow_the_robot_keys_only_in_replay_mode() {
        let mut s = replay_state();
        let none = KeyModifiers::NONE;
        let is = |a: Option<Action>, want: ReplayAction| matches!(a, Some(Action::Replay(r)) if r == want);
        assert!(is(act(&s, KeyCode::Char(' '), none), ReplayAction::TogglePlay));
        assert!(is(act(&s, Right, none), ReplayAction::SeekBy(5.0)));
        assert!(is(act(&s, Left, none), ReplayAction::SeekBy(-5.0)));
        assert!(is(act(&s, Left, KeyModifiers::SHIFT), ReplayAction::SeekBy(-30.0)));
        assert!(is(act(&s, KeyCode::Char('.'), none), ReplayAction::Step(1)));
        assert!(is(act(&s, KeyCode::Char(','), none), ReplayAction::Step(-1)));
        assert!(is(
            act(&s, KeyCode::Char(']'), none),
            ReplayAction::Speed { faster: true }
        ));
        assert!(is(
            act(&s, KeyCode::Char('['), none),
            ReplayAction::Speed { faster: false }
        ));
        assert!(is(
            act(&s, KeyCode::Char('T'), KeyModifiers::SHIFT),
            ReplayAction::OpenSeekInput
        ));
        assert!(is(act(&s, KeyCode::Home, none), ReplayAction::Start));
        assert!(is(act(&s, KeyCode::End, none), ReplayAction::End));
        assert!(is(
            act(&s, KeyCode::Char('N'), KeyModifiers::SHIFT),
            ReplayAction::Bookmark { forward: false }
        ));
        assert!(is(act(&s, Right, KeyModifiers::SHIFT), ReplayAction::SeekBy(30.0)));
        // View keys still work; Ctrl-C still quits.
        assert!(matches!(
            act(&s, KeyCode::Char('+'), none),
            Some(Action::Zoom { zoom_in: true })
        ));
        assert!(matches!(
            act(&s, KeyCode::Char('c'), KeyModifiers::CONTROL),
            Some(Action::QuitNow)
        ));
        // In a text field Space is not play/pause.
        s.overlay = Overlay::Input(crate::app::ui::state::TextInput::new(
            crate::app::ui::state::InputPurpose::SeekTime,
            String::new(),
        ));
        assert!(matches!(act(&s, KeyCode::Char(' '), none), Some(Action::EStop)));
        // Outside replay mode the same keys are the console's.
        let mut live = replay_state();
        live.replay = None;
        assert!(matches!(act(&live, KeyCode::Char(' '), none), Some(Action::EStop)));
        assert!(matches!(act(&live, KeyCode::Char(']'), none), Some(Action::MaxStep(1))));
        assert!(matches!(act(&live, Right, none), Some(Action::Pan { dx: 1, dy: 0 })));
    }

    #[test]
    fn help_rows_name_every_binding() {
        let total: usize = Context::ALL.iter().map(|c| help_rows(*c).len()).sum();
        assert_eq!(total, BINDINGS.len());
        let normal = help_rows(Context::Normal);
        assert!(normal.iter().any(|(k, _)| k == "1..9"));
        assert!(normal.iter().any(|(k, h)| k == "Q" && h.contains("quit")));
        let replay = help_rows(Context::Replay);
        for (k, what) in [
            ("Space", "play"),
            ("← →", "seek 5 s"),
            (", .", "step"),
            ("[ ]", "faster"),
            ("T", "time"),
        ] {
            assert!(
                replay.iter().any(|(key, h)| key == k && h.contains(what)),
                "{k} {what}: {replay:?}"
            );
        }
    }
}
