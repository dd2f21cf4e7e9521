//! Draws the whole console from a [`UiState`] (read-only): the status bar, the panes, the hint
//! line and whichever overlay is open. Entry point: [`render`].
//!
//! Layout (from 60x20 up): two status rows on top, one hint row at the bottom; between them the
//! map (left, ~62 % wide) over the log, and depth / nav / rates stacked on the right. Below the
//! minimum size only a "terminal too small" message is drawn.

use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, BorderType, Borders, Clear, Paragraph, Widget, Wrap};
use ratatui::Frame;

use super::keys::{help_rows, Context};
use super::state::{slam_label, Mode, Overlay, Pane, UiState};
use super::theme::Role;
use super::widgets::depth::DepthWidget;
use super::widgets::log::LogWidget;
use super::widgets::map::MapWidget;
use super::widgets::nav::NavWidget;
use super::widgets::rates::RatesWidget;

/// The smallest terminal the layout supports (columns, rows).
pub const MIN_SIZE: (u16, u16) = (60, 20);

/// Where each pane goes for a terminal area.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConsoleLayout {
    pub status: Rect,
    pub map: Rect,
    pub log: Rect,
    pub depth: Rect,
    pub nav: Rect,
    pub rates: Rect,
    pub hint: Rect,
}

impl ConsoleLayout {
    /// `None` below [`MIN_SIZE`].
    pub fn new(area: Rect) -> Option<Self> {
        if area.width < MIN_SIZE.0 || area.height < MIN_SIZE.1 {
            return None;
        }
        let [status, body, hint] =
            Layout::vertical([Constraint::Length(2), Constraint::Min(10), Constraint::Length(1)]).areas(area);
        let [left, right] = Layout::horizontal([Constraint::Percentage(62), Constraint::Percentage(38)]).areas(body);
        let log_h = (left.height / 4).max(5);
        let [map, log] = Layout::vertical([Constraint::Min(6), Constraint::Length(log_h)]).areas(left);
        let depth_h = (right.height * 35 / 100).max(5);
        let [depth, nav, rates] =
            Layout::vertical([Constraint::Length(depth_h), Constraint::Length(8), Constraint::Min(3)]).areas(right);
        Some(Self {
            status,
            map,
            log,
            depth,
            nav,
            rates,
            hint,
        })
    }
}

/// Draws everything.
pub fn render(state: &UiState, frame: &mut Frame) {
    let area = frame.area();
    let Some(layout) = ConsoleLayout::new(area) else {
        // Two lines, so it reads even on a very narrow terminal.
        let lines = vec![
            Line::from("terminal too small"),
            Line::from(format!(
                "(need {}x{}, have {}x{})",
                MIN_SIZE.0, MIN_SIZE.1, area.width, area.height
            )),
        ];
        let y = area.y + area.height.saturating_sub(2) / 2;
        let p = Paragraph::new(lines)
            .alignment(Alignment::Center)
            .wrap(Wrap { trim: true });
        frame.render_widget(p, Rect::new(area.x, y, area.width, 2.min(area.height)));
        return;
    };
    render_status(state, layout.status, frame);
    let th = &state.theme;
    let pane_block = |pane: Pane, title: String| {
        let focused = state.focus == pane;
        let style = if focused {
            th.fg(Role::Focus).add_modifier(Modifier::BOLD)
        } else {
            th.fg(Role::Dim)
        };
        Block::default()
            .borders(Borders::ALL)
            .border_type(if focused { BorderType::Thick } else { BorderType::Plain })
            .border_style(style)
            .title(Span::styled(title, style))
    };
    let view = &state.view;
    let mut map_title = format!(
        " Map {:.3} m/px{} ",
        view.m_per_px,
        if view.follow { " follow" } else { "" }
    );
    if state.show_people {
        map_title.push_str("people ");
    }
    let blocks = [
        (Pane::Map, map_title, layout.map),
        (Pane::Log, log_title(state), layout.log),
        (Pane::Depth, " Depth ".to_string(), layout.depth),
        (Pane::Nav, " Nav ".to_string(), layout.nav),
        (Pane::Rates, " Rates ".to_string(), layout.rates),
    ];
    for (pane, title, rect) in blocks {
        let block = pane_block(pane, title);
        let inner = block.inner(rect);
        frame.render_widget(block, rect);
        let buf = frame.buffer_mut();
        match pane {
            Pane::Map => MapWidget { state }.render(inner, buf),
            Pane::Log => LogWidget { state }.render(inner, buf),
            Pane::Depth => DepthWidget { state }.render(inner, buf),
            Pane::Nav => NavWidget { state }.render(inner, buf),
            Pane::Rates => RatesWidget { state }.render(inner, buf),
        }
    }
    render_hint(state, layout.hint, frame);
    match &state.overlay {
        Overlay::None => {}
        Overlay::Help { scroll } => render_help(state, *scroll, area, frame),
        Overlay::Confirm(kind) => {
            let text = vec![
                Line::from(kind.question()),
                Line::from(""),
                Line::from(Span::styled("[y] yes    [n] no", th.fg(Role::Accent))),
            ];
            render_dialog(state, " Confirm ", text, area, frame);
        }
        Overlay::Input(input) => {
            let mut text = vec![
                Line::from(Span::styled(input.purpose.prompt(), th.fg(Role::Dim))),
                Line::from(vec![
                    Span::raw("> "),
                    Span::raw(input.text.clone()),
                    Span::styled("█", th.fg(Role::Accent)),
                ]),
            ];
            match &input.error {
                Some(e) => text.push(Line::from(Span::styled(format!("error: {e}"), th.alert(Role::Danger)))),
                None => text.push(Line::from(Span::styled(
                    "Enter send · Esc cancel · Space = e-stop",
                    th.fg(Role::Dim),
                ))),
            }
            render_dialog(state, " Input ", text, area, frame);
        }
    }
}

fn log_title(state: &UiState) -> String {
    let mut t = " Log ".to_string();
    if !state.log.filter.is_empty() {
        t.push_str(&format!("[filter: {}] ", state.log.filter));
    }
    if state.log.scroll > 0 {
        t.push_str(&format!("[scrolled {}] ", state.log.scroll));
    }
    t
}

/// An 8-cell battery gauge.
pub fn battery_gauge(fraction: f64) -> String {
    let f = if fraction.is_finite() {
        fraction.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let full = (f * 8.0).round() as usize;
    format!("{}{}", "█".repeat(full), "░".repeat(8 - full))
}

/// Whether the pose can be driven on and, while localizing, how sure localization is.
pub fn localization_span(t: &crate::app::telemetry::Telemetry, th: &super::theme::Theme) -> Span<'static> {
    use crate::app::telemetry::LocalizationState as S;
    match t.localization {
        Some((state, sigma_xy_m)) => {
            let text = match state {
                S::Lost => "LOST (global localization)".to_string(),
                S::Converging => format!("converging ±{sigma_xy_m:.2} m"),
                S::Doubtful => format!("DOUBTFUL ±{sigma_xy_m:.2} m (scan fits the map poorly)"),
                S::Tracking => format!("tracking ±{sigma_xy_m:.2} m"),
            };
            let style = match state {
                S::Tracking => th.fg(Role::Good),
                S::Doubtful | S::Converging => th.alert(Role::Warn),
                S::Lost => th.alert(Role::Danger),
            };
            Span::styled(text, style)
        }
        None if t.localized => Span::styled("localized", th.fg(Role::Good)),
        None => Span::styled("NOT LOCALIZED", th.alert(Role::Warn)),
    }
}

fn render_status(state: &UiState, area: Rect, frame: &mut Frame) {
    let t = &state.telemetry;
    let th = &state.theme;
    let sep = || Span::styled(" │ ", th.fg(Role::Dim));
    let mut l1 = Vec::new();
    let pending = state.pending_estop.is_some();
    if state.estop_engaged() {
        l1.push(Span::styled(
            if pending { " E-STOP (sent) " } else { " E-STOP " },
            th.badge(Role::Danger),
        ));
    } else {
        l1.push(Span::styled(
            if pending { " RUN (sent) " } else { " RUN " },
            th.badge(Role::Good),
        ));
    }
    l1.push(Span::raw(" "));
    l1.push(Span::styled(
        t.commander.label(),
        th.fg(Role::Accent).add_modifier(Modifier::BOLD),
    ));
    l1.push(sep());
    l1.push(Span::raw(format!("SLAM {} ", slam_label(t.slam_mode))));
    l1.push(localization_span(t, th));
    l1.push(sep());
    match t.battery_v {
        Some(v) => {
            let span = (t.battery_full_v - t.battery_empty_v).max(1e-6);
            let frac = (v - t.battery_empty_v) / span;
            let low = v < t.battery_warn_v;
            let style = if low { th.alert(Role::Danger) } else { th.fg(Role::Good) };
            l1.push(Span::styled(format!("bat {v:.2} V "), style));
            l1.push(Span::styled(battery_gauge(frac), style));
            if low {
                l1.push(Span::styled(" LOW", th.alert(Role::Danger)));
            }
        }
        None => l1.push(Span::styled("bat --", th.fg(Role::Dim))),
    }
    l1.push(sep());
    l1.push(match &t.recording {
        Some(name) => Span::styled(format!("● REC {name}"), th.alert(Role::Danger)),
        None => Span::styled("rec off", th.fg(Role::Dim)),
    });
    if state.telemetry_stale() {
        l1.push(sep());
        let text = if state.link_closed {
            "LINK CLOSED".to_string()
        } else {
            match state.telemetry_age_s() {
                Some(a) => format!("NO TELEMETRY {a:.1} s"),
                None => "WAITING FOR TELEMETRY".to_string(),
            }
        };
        l1.push(Span::styled(text, th.badge(Role::Warn)));
    }
    let mode = match state.mode {
        Mode::Normal => Span::raw(""),
        Mode::Teleop => Span::styled(" TELEOP ", th.badge(Role::Warn)),
        Mode::Place(target) => Span::styled(
            format!(" PLACING {} ", target.label().to_uppercase()),
            th.badge(Role::Accent),
        ),
    };
    let blocker_style = match t.blocker {
        crate::app::telemetry::Blocker::None | crate::app::telemetry::Blocker::GoalReached => th.fg(Role::Good),
        _ => th.alert(Role::Warn),
    };
    let mut l2 = Vec::new();
    if let Some(r) = &state.replay {
        l2.extend(replay_status(r, th));
    }
    l2.extend([
        mode,
        Span::styled(" why: ", th.fg(Role::Dim)),
        Span::styled(t.blocker.describe(), blocker_style),
        Span::styled(format!("  [{}]", t.backend), th.fg(Role::Dim)),
    ]);
    frame.render_widget(Paragraph::new(vec![Line::from(l1), Line::from(l2)]), area);
}

/// The replay-mode status: `REPLAY ▶ 2x  12.34/56.78 s  file`.
pub fn replay_status(r: &super::state::ReplayState, th: &super::theme::Theme) -> Vec<Span<'static>> {
    let c = &r.clock;
    let icon = if c.playing() { "▶" } else { "⏸" };
    vec![
        Span::styled(format!(" REPLAY {icon} "), th.badge(Role::Accent)),
        Span::styled(
            format!(
                " {}x  {:.2}/{:.2} s  {} ",
                c.speed(),
                c.position_s(),
                c.duration_s(),
                r.file
            ),
            th.fg(Role::Accent),
        ),
    ]
}

fn render_hint(state: &UiState, area: Rect, frame: &mut Frame) {
    let th = &state.theme;
    // While placing, the cursor's coordinates matter more than a flash message.
    let placing = matches!(state.mode, Mode::Place(_));
    let line = if let Some(f) = state.flash.as_ref().filter(|f| state.now_s < f.until_s && !placing) {
        Line::from(Span::styled(
            f.text.clone(),
            if f.is_error {
                th.alert(Role::Danger)
            } else {
                th.fg(Role::Accent)
            },
        ))
    } else {
        let text = match state.mode {
            Mode::Normal if state.replay.is_some() => {
                "Space:play/pause  ←→:±5 s  , .:step  [ ]:speed  T:time  n/N:bookmark  ?:help  Q:quit".to_string()
            }
            Mode::Normal => {
                "?:help  Space:e-stop  t:teleop  g/G:goal  p/P:pose  C:cancel  Tab:pane  Q:quit".to_string()
            }
            Mode::Teleop => format!(
                "teleop  u i o / j k l / m , .   q/z w/x e/c speed   t/Esc leave   keys last {:.2} s",
                state.config.teleop_timeout_s
            ),
            Mode::Place(target) => {
                let c = &state.cursor;
                format!(
                    "{} at ({:.2}, {:.2}) {:.0}°  arrows move (Shift ×10)  , . turn  Enter send  Esc cancel",
                    target.label(),
                    c.x_m,
                    c.y_m,
                    c.yaw_rad.to_degrees()
                )
            }
        };
        Line::from(Span::styled(text, th.fg(Role::Dim)))
    };
    frame.render_widget(Paragraph::new(line), area);
}

/// A centred box of `width x height` inside `area` (clamped to it).
pub fn centered(area: Rect, width: u16, height: u16) -> Rect {
    let w = width.min(area.width);
    let h = height.min(area.height);
    Rect::new(area.x + (area.width - w) / 2, area.y + (area.height - h) / 2, w, h)
}

fn render_dialog(state: &UiState, title: &str, text: Vec<Line>, area: Rect, frame: &mut Frame) {
    let width = text
        .iter()
        .map(|l| l.width() as u16)
        .max()
        .unwrap_or(10)
        .saturating_add(4)
        .clamp(30, area.width);
    let rect = centered(area, width, text.len() as u16 + 2);
    let block = Block::default()
        .borders(Borders::ALL)
        .border_type(BorderType::Double)
        .border_style(state.theme.fg(Role::Accent))
        .title(title);
    frame.render_widget(Clear, rect);
    frame.render_widget(Paragraph::new(text).block(block).wrap(Wrap { trim: false }), rect);
}

/// Every binding, grouped by context, from the key table itself, with a blank line between
/// contexts.
pub fn help_lines(state: &UiState) -> Vec<Line<'static>> {
    help_lines_spaced(state, true)
}

fn help_lines_spaced(state: &UiState, spaced: bool) -> Vec<Line<'static>> {
    let th = &state.theme;
    let mut lines = Vec::new();
    for ctx in Context::ALL {
        lines.push(Line::from(Span::styled(
            ctx.title(),
            th.fg(Role::Accent).add_modifier(Modifier::BOLD),
        )));
        for (keys, help) in help_rows(ctx) {
            lines.push(Line::from(vec![
                Span::styled(format!("  {keys:<16}"), th.fg(Role::Text).add_modifier(Modifier::BOLD)),
                Span::styled(help, th.fg(Role::Text)),
            ]));
        }
        if spaced {
            lines.push(Line::from(""));
        }
    }
    lines.push(Line::from(Span::styled(
        format!(
            "Teleop: each key press drives for {:.2} s (the robot side decays it; SSH sends no key \
             releases). Waypoints: {}.",
            state.config.teleop_timeout_s,
            if state.config.waypoints.is_empty() {
                "none configured".to_string()
            } else {
                state
                    .config
                    .waypoints
                    .iter()
                    .enumerate()
                    .map(|(i, w)| format!("{} {}", i + 1, w.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        ),
        th.fg(Role::Dim),
    )));
    lines
}

fn render_help(state: &UiState, scroll: u16, area: Rect, frame: &mut Frame) {
    let rect = centered(area, area.width.saturating_sub(4), area.height.saturating_sub(2));
    let block = Block::default()
        .borders(Borders::ALL)
        .border_type(BorderType::Double)
        .border_style(state.theme.fg(Role::Accent))
        .title(" Keys (↑↓ scroll, Esc close) ");
    let inner = block.inner(rect);
    frame.render_widget(Clear, rect);
    frame.render_widget(block, rect);
    // As many 60-column columns as fit, filled top to bottom; the scroll applies to all.
    let ncols = (inner.width / 60).max(1) as usize;
    let rows = inner.height as usize;
    // Drop the blank separators when that makes everything fit without scrolling.
    let mut lines = help_lines(state);
    if lines.len() > ncols * rows {
        lines = help_lines_spaced(state, false);
    }
    let per_col = lines.len().div_ceil(ncols).max(1);
    let col_w = inner.width / ncols as u16;
    for (c, chunk) in lines.chunks(per_col).enumerate() {
        let rect = Rect::new(inner.x + c as u16 * col_w, inner.y, col_w, inner.height);
        let visible: Vec<Line> = chunk.iter().skip(scroll as usize).take(rows).cloned().collect();
        frame.render_widget(Paragraph::new(visible).style(Style::default()), rect);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_fits_inside_and_does_not_overlap_at_min_and_large() {
        for (w, h) in [(60, 20), (80, 24), (160, 48), (400, 120)] {
            let area = Rect::new(0, 0, w, h);
            let l = ConsoleLayout::new(area).unwrap();
            let all = [l.status, l.map, l.log, l.depth, l.nav, l.rates, l.hint];
            for (i, a) in all.iter().enumerate() {
                assert!(
                    area.contains(a.as_position()) && a.right() <= w && a.bottom() <= h,
                    "{w}x{h}: {a:?}"
                );
                assert!(a.width > 0 && a.height > 0, "{w}x{h}: {a:?}");
                for b in &all[i + 1..] {
                    assert!(!a.intersects(*b), "{w}x{h}: {a:?} overlaps {b:?}");
                }
            }
        }
        assert!(ConsoleLayout::new(Rect::new(0, 0, 59, 24)).is_none());
        assert!(ConsoleLayout::new(Rect::new(0, 0, 80, 19)).is_none());
    }

    #[test]
    fn the_status_line_says_how_sure_localization_is() {
        use crate::app::telemetry::{LocalizationState as S, Telemetry};
        let th = super::super::theme::Theme::new(super::super::theme::ColorMode::TrueColor);
        let mut t = Telemetry::empty("sim");
        t.localized = true;
        assert_eq!(localization_span(&t, &th).content, "localized");
        t.localized = false;
        assert_eq!(localization_span(&t, &th).content, "NOT LOCALIZED");
        for (state, want) in [
            (S::Tracking, "tracking ±0.04 m"),
            (S::Converging, "converging ±0.04 m"),
            (S::Doubtful, "DOUBTFUL ±0.04 m (scan fits the map poorly)"),
            (S::Lost, "LOST (global localization)"),
        ] {
            t.localization = Some((state, 0.041));
            let span = localization_span(&t, &th);
            assert_eq!(span.content, want);
            assert_eq!(span.style == th.fg(Role::Good), state == S::Tracking, "{state}");
        }
    }

    #[test]
    fn gauge_rounds_and_clamps() {
        assert_eq!(battery_gauge(0.5), "████░░░░");
        assert_eq!(battery_gauge(2.0), "████████");
        assert_eq!(battery_gauge(f64::NAN), "░░░░░░░░");
    }
}
