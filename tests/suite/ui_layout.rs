//! The console rendered into ratatui's `TestBackend` with a hand-built telemetry snapshot: what
//! must be on screen at 80x24 and 160x48, the battery warning colour, the "too small" message
//! and the help overlay.

use std::sync::Arc;

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use dpoom::app::telemetry::{Blocker, Commander, DepthThumbnail, LaneStop, LaneView, SlamMode, TaskRate, Telemetry};
use dpoom::app::ui::keys::{help_rows, key_to_action, Context, BINDINGS};
use dpoom::app::ui::render::render;
use dpoom::app::ui::theme::{ColorMode, Role, Theme};
use dpoom::app::ui::update::update;
use dpoom::app::ui::widgets::buffer_lines;
use dpoom::app::ui::{ConsoleConfig, UiState};
use dpoom::nav::geom::Pose2;
use dpoom::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::Terminal;

/// A 4 m x 3 m room at 5 cm with a wall at x = 2 m, the robot at (1, 1.5) facing +x, a path
/// and goal beyond the wall's end, three lanes, rates with one task behind, battery low.
fn telemetry() -> Telemetry {
    let mut g = OccupancyGrid::new(MapLimits::new(80, 60, 0.05, 0.0, 0.0), CellState::Free);
    for r in 0..45 {
        g.set(Cell::new(40, r), CellState::Occupied);
    }
    let mut t = Telemetry::empty("sim");
    t.stamp_s = 12.5;
    t.pose = Pose2::new(1.0, 1.5, 0.0);
    t.commander = Commander::PathFollower;
    t.slam_mode = SlamMode::Localization;
    t.localized = true;
    t.battery_v = Some(10.8);
    t.blocker = Blocker::Blocked;
    t.goal = Some(Pose2::new(3.0, 2.5, 0.0));
    t.path = Arc::new(vec![
        Pose2::new(1.0, 1.5, 0.0),
        Pose2::new(2.0, 2.5, 0.0),
        Pose2::new(3.0, 2.5, 0.0),
    ]);
    t.distance_remaining_m = Some(2.41);
    t.eta_s = Some(9.3);
    t.replans = 3;
    t.map = Some(Arc::new(g));
    t.map_revision = 1;
    t.lanes = vec![
        LaneView {
            range_m: 0.9,
            lateral_m: -0.2,
            stop: LaneStop::Obstacle,
            column_px: 300.0,
            row_px: 300.0,
        },
        LaneView {
            range_m: 1.0,
            lateral_m: 0.0,
            stop: LaneStop::Obstacle,
            column_px: 424.0,
            row_px: 300.0,
        },
        LaneView {
            range_m: 3.0,
            lateral_m: 0.2,
            stop: LaneStop::Free,
            column_px: 548.0,
            row_px: 250.0,
        },
    ];
    let mut depth = vec![3.0f32; 32 * 18];
    depth[..32].fill(0.0);
    t.depth = Some(Arc::new(DepthThumbnail {
        width: 32,
        height: 18,
        depth_m: depth,
        source_width: 848,
        source_height: 480,
        max_range_m: 10.0,
    }));
    t.rates = vec![
        TaskRate {
            name: "camera".into(),
            target_hz: 30.0,
            achieved_hz: 29.9,
            staleness_s: 0.02,
            history_hz: vec![30.0; 20],
        },
        TaskRate {
            name: "slam".into(),
            target_hz: 10.0,
            achieved_hz: 6.0,
            staleness_s: 0.2,
            history_hz: vec![10.0, 8.0, 6.0],
        },
    ];
    t
}

fn state(mode: ColorMode) -> UiState {
    let mut s = UiState::new(ConsoleConfig::default(), mode, Arc::new(Telemetry::empty("sim")));
    update(
        &mut s,
        dpoom::app::ui::action::Action::Telemetry(Arc::new(telemetry())),
        1.0,
    );
    s
}

fn draw(s: &UiState, w: u16, h: u16) -> Buffer {
    let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
    term.draw(|f| render(s, f)).unwrap();
    term.backend().buffer().clone()
}

fn text(buf: &Buffer) -> String {
    buffer_lines(buf).join("\n")
}

/// The (x, y) of the first cell where `needle` starts.
fn find(buf: &Buffer, needle: &str) -> Option<(u16, u16)> {
    buffer_lines(buf)
        .iter()
        .enumerate()
        .find_map(|(y, l)| l.find(needle).map(|byte| (l[..byte].chars().count() as u16, y as u16)))
}

#[test]
fn status_bar_and_panes_at_80x24_and_160x48() {
    for (w, h) in [(80, 24), (160, 48)] {
        let s = state(ColorMode::TrueColor);
        let buf = draw(&s, w, h);
        let lines = buffer_lines(&buf);
        let all = text(&buf);
        assert!(lines[0].contains(" RUN "), "{w}x{h}: {}", lines[0]);
        assert!(lines[0].contains("path follower"), "{w}x{h}: {}", lines[0]);
        assert!(
            lines[0].contains("SLAM localization localized"),
            "{w}x{h}: {}",
            lines[0]
        );
        assert!(lines[0].contains("bat 10.80 V"), "{w}x{h}: {}", lines[0]);
        assert!(
            lines[1].contains("why: blocked: every lane ahead is closed"),
            "{w}x{h}: {}",
            lines[1]
        );
        for title in [" Map ", " Log ", " Depth ", " Nav ", " Rates "] {
            assert!(all.contains(title), "{w}x{h}: no pane {title:?}\n{all}");
        }
        assert!(all.contains("replans 3"), "{w}x{h}\n{all}");
        assert!(all.contains("camera"), "{w}x{h}\n{all}");
        // The wall (occupied cells) is drawn as half blocks in the map colour.
        let th = Theme::new(ColorMode::TrueColor);
        let occupied = buf
            .content()
            .iter()
            .filter(|c| c.symbol() == "▀" && c.fg == th.color(Role::MapOccupied))
            .count();
        assert!(occupied >= 5, "{w}x{h}: {occupied} wall cells");
        // The braille overlay (robot, path, lanes) is present.
        let braille = buf
            .content()
            .iter()
            .filter(|c| c.symbol().chars().all(|ch| ('\u{2801}'..='\u{28ff}').contains(&ch)))
            .count();
        assert!(braille >= 10, "{w}x{h}: {braille} braille cells");
        // The lagging task is red, the healthy one green.
        let (x, y) = find(&buf, "slam").unwrap();
        assert_eq!(buf[(x + 8, y)].fg, th.color(Role::Danger), "{w}x{h}");
        let (x, y) = find(&buf, "camera").unwrap();
        assert_eq!(buf[(x + 8, y)].fg, th.color(Role::Good), "{w}x{h}");
    }
}

#[test]
fn low_battery_is_drawn_in_the_warning_colour() {
    let s = state(ColorMode::TrueColor);
    let buf = draw(&s, 80, 24);
    let (x, y) = find(&buf, "bat 10.80 V").unwrap();
    let th = Theme::new(ColorMode::TrueColor);
    assert_eq!(buf[(x, y)].fg, th.color(Role::Danger));
    assert!(buffer_lines(&buf)[0].contains("LOW"));
    // Above the warning voltage it is not.
    let mut s2 = s.clone();
    let mut t = (*s2.telemetry).clone();
    t.battery_v = Some(12.2);
    s2.telemetry = Arc::new(t);
    let buf = draw(&s2, 80, 24);
    let (x, y) = find(&buf, "bat 12.20 V").unwrap();
    assert_eq!(buf[(x, y)].fg, th.color(Role::Good));
    assert!(!buffer_lines(&buf)[0].contains("LOW"));
}

#[test]
fn too_small_terminal_says_so() {
    let s = state(ColorMode::Ansi16);
    let buf = draw(&s, 40, 10);
    let all = text(&buf);
    assert!(all.contains("terminal too small"), "{all}");
    assert!(all.contains("(need 60x20, have 40x10)"), "{all}");
    assert!(!text(&draw(&s, 60, 20)).contains("too small"));
}

#[test]
fn help_overlay_lists_every_key_from_the_table() {
    let mut s = state(ColorMode::Ansi256);
    let a = key_to_action(KeyEvent::new(KeyCode::Char('?'), KeyModifiers::NONE), &s).unwrap();
    update(&mut s, a, 1.0);
    let all = text(&draw(&s, 160, 48));
    let mut rows = 0;
    for ctx in Context::ALL {
        assert!(all.contains(ctx.title()), "{:?} missing\n{all}", ctx.title());
        for (keys, help) in help_rows(ctx) {
            rows += 1;
            assert!(all.contains(help), "{keys} {help:?} missing\n{all}");
            assert!(all.contains(&keys), "{keys:?} missing\n{all}");
        }
    }
    assert_eq!(rows, BINDINGS.len());
    assert!(
        all.contains("teleop mode"),
        "the help says teleop keys need teleop mode"
    );
}

#[test]
fn confirmation_and_input_dialogs_are_drawn() {
    let mut s = state(ColorMode::None);
    let press = |s: &mut UiState, c: char| {
        let a = key_to_action(KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE), s).unwrap();
        update(s, a, 1.0)
    };
    press(&mut s, 'b');
    let all = text(&draw(&s, 80, 24));
    assert!(all.contains("Switch the local policy to MORP-IL"), "{all}");
    assert!(all.contains("[y] yes"), "{all}");
    press(&mut s, 'n');
    press(&mut s, 'G');
    for c in "9,x".chars() {
        press(&mut s, c);
    }
    let a = key_to_action(KeyEvent::new(KeyCode::Enter, KeyModifiers::NONE), &s).unwrap();
    update(&mut s, a, 1.0);
    let all = text(&draw(&s, 80, 24));
    assert!(all.contains("> 9,x"), "{all}");
    assert!(all.contains("error: `x` is not a number"), "{all}");
}

#[test]
fn estop_and_modes_show_in_the_status_bar_without_colour() {
    let mut s = state(ColorMode::None);
    let press = |s: &mut UiState, c: char| {
        let a = key_to_action(KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE), s).unwrap();
        update(s, a, 1.0)
    };
    press(&mut s, ' ');
    press(&mut s, 't');
    let buf = draw(&s, 80, 24);
    let lines = buffer_lines(&buf);
    assert!(lines[0].starts_with(" E-STOP (sent) "), "{}", lines[0]);
    assert!(lines[1].contains("TELEOP"), "{}", lines[1]);
    // No colour: the badge is reverse video.
    assert!(buf[(1, 0)].modifier.contains(ratatui::style::Modifier::REVERSED));
    press(&mut s, 'g');
    let lines = buffer_lines(&draw(&s, 80, 24));
    assert!(lines[23].starts_with("goal at (3.00, 2.50)"), "{}", lines[23]);
}
