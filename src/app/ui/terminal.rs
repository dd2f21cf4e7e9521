//! The console's event loop over a real terminal. Entry point: [`run_console`].
//!
//! One task selects over terminal input (crossterm's `EventStream`), telemetry changes (a
//! `watch` channel holding the newest snapshot), a frame tick and SIGHUP/SIGTERM/SIGINT. Every
//! event becomes an [`Action`] for [`update`], whose commands go to the robot side. The screen is
//! redrawn only when something changed, at most `max_fps` times a second.
//!
//! Whatever ends the console (quit, a signal, a broken terminal, a panic) the robot side first
//! gets `EStop(true)` and `Quit`, because the operator is losing the e-stop key, and the terminal
//! is restored (raw mode off, main screen back, cursor shown). The loop itself
//! ([`event_loop`]) is generic over the ratatui backend and the event stream so tests can run it
//! against a `TestBackend` with scripted keys.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use crossterm::event::{DisableBracketedPaste, EnableBracketedPaste, Event, EventStream};
use crossterm::terminal::{disable_raw_mode, enable_raw_mode, EnterAlternateScreen, LeaveAlternateScreen};
use futures_core::Stream;
use ratatui::backend::{Backend, CrosstermBackend};
use ratatui::Terminal;
use tokio::sync::{mpsc, watch};

use super::action::Action;
use super::keys::key_to_action;
use super::render::render;
use super::state::{ConsoleConfig, ReplayState, UiState};
use super::theme::ColorMode;
use super::update::update;
use crate::app::replay::{ReplayClock, Timeline};
use crate::app::telemetry::{Command, LogLevel, LogLine, Telemetry};

/// How the console is set up (the lead builds it from `[console]` and `--color`).
#[derive(Debug, Clone)]
pub struct ConsoleOptions {
    pub config: ConsoleConfig,
    pub color: ColorMode,
}

/// Why the loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ExitReason {
    /// The operator quit (the commands were already sent by `update`).
    Quit,
    /// A signal (its name); the stop commands are still to be sent.
    Signal(&'static str),
    /// Terminal input ended (e.g. the SSH session went away).
    InputClosed,
}

/// Sends one command, giving up after a second so a stuck robot side cannot freeze the console
/// (its own watchdog must stop the robot then). Failures are logged into the console.
async fn send(cmd_tx: &mpsc::Sender<Command>, cmd: Command, state: Option<&mut UiState>) {
    let what = format!("{cmd:?}");
    let err = match tokio::time::timeout(Duration::from_secs(1), cmd_tx.send(cmd)).await {
        Ok(Ok(())) => return,
        Ok(Err(_)) => "the robot side is not listening",
        Err(_) => "the command channel stayed full for 1 s",
    };
    if let Some(state) = state {
        state.log.push(LogLine {
            stamp_s: state.telemetry.stamp_s,
            level: LogLevel::Error,
            text: format!("{what} not sent: {err}"),
        });
        state.dirty = true;
    }
}

async fn next_event<S: Stream<Item = io::Result<Event>> + Unpin>(events: &mut S) -> Option<io::Result<Event>> {
    std::future::poll_fn(|cx| Pin::new(&mut *events).poll_next(cx)).await
}

/// Resolves with the name of the first of SIGHUP (the SSH link dropped), SIGTERM or SIGINT.
fn shutdown_signal() -> anyhow::Result<impl Future<Output = &'static str>> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut hup = signal(SignalKind::hangup()).context("installing the SIGHUP handler")?;
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    Ok(async move {
        tokio::select! {
            _ = hup.recv() => "SIGHUP",
            _ = term.recv() => "SIGTERM",
            _ = int.recv() => "SIGINT",
        }
    })
}

/// One terminal event as an action (`Ok(None)`: nothing to do), or the end of input.
fn input_action(ev: Option<io::Result<Event>>, state: &UiState) -> anyhow::Result<Result<Option<Action>, ExitReason>> {
    Ok(match ev {
        Some(Ok(Event::Key(k))) => Ok(key_to_action(k, state)),
        Some(Ok(Event::Resize(cols, rows))) => Ok(Some(Action::Resize { cols, rows })),
        Some(Ok(Event::Paste(text))) => Ok(Some(Action::InputPaste(text))),
        Some(Ok(_)) => Ok(None),
        Some(Err(e)) => return Err(e).context("reading terminal input"),
        None => Err(ExitReason::InputClosed),
    })
}

/// The loop: runs until quit, `shutdown` resolves (with a signal name), or input ends.
// Each argument is one independent channel or handle the tests script separately.
#[allow(clippy::too_many_arguments)]
pub async fn event_loop<B, S>(
    terminal: &mut Terminal<B>,
    events: &mut S,
    state: &mut UiState,
    telemetry_rx: &mut watch::Receiver<Arc<Telemetry>>,
    cmd_tx: &mpsc::Sender<Command>,
    log_rx: &mut mpsc::Receiver<LogLine>,
    mut shutdown: Pin<&mut (dyn Future<Output = &'static str> + Send)>,
    clock: &dyn Fn() -> f64,
) -> anyhow::Result<ExitReason>
where
    B: Backend,
    S: Stream<Item = io::Result<Event>> + Unpin,
{
    let frame_s = 1.0 / state.config.max_fps;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(frame_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let size = terminal.size().context("cannot read the terminal size")?;
    update(
        state,
        Action::Resize {
            cols: size.width,
            rows: size.height,
        },
        clock(),
    );
    let mut telemetry_open = true;
    let mut logs_open = true;
    let mut last_draw_s: Option<f64> = None;
    loop {
        // Biased: a signal first, then the operator's keys (the e-stop must not wait behind a
        // burst of telemetry), then telemetry, then the tick.
        let action = tokio::select! {
            biased;
            name = shutdown.as_mut() => return Ok(ExitReason::Signal(name)),
            ev = next_event(events) => match input_action(ev, state)? {
                Ok(action) => action,
                Err(exit) => return Ok(exit),
            },
            changed = telemetry_rx.changed(), if telemetry_open => match changed {
                Ok(()) => Some(Action::Telemetry(telemetry_rx.borrow_and_update().clone())),
                Err(_) => {
                    telemetry_open = false;
                    Some(Action::LinkClosed)
                }
            },
            line = log_rx.recv(), if logs_open => match line {
                Some(l) => Some(Action::Log(l)),
                None => {
                    logs_open = false;
                    None
                }
            },
            _ = tick.tick() => Some(Action::Tick),
        };
        if let Some(action) = action {
            let resized = matches!(action, Action::Resize { .. });
            for cmd in update(state, action, clock()) {
                send(cmd_tx, cmd, Some(state)).await;
            }
            if resized {
                terminal.autoresize().context("resizing the terminal")?;
            }
        }
        if state.quit {
            return Ok(ExitReason::Quit);
        }
        let now = clock();
        if state.dirty && last_draw_s.is_none_or(|t| now - t >= frame_s) {
            terminal.draw(|f| render(state, f)).context("drawing the console")?;
            state.dirty = false;
            last_draw_s = Some(now);
        }
    }
}

/// Shows the recording's telemetry at the clock's position, and the log lines up to it.
/// `shown` is the position last shown (`None`: nothing yet).
fn show_replay_position(state: &mut UiState, tl: &Timeline, shown: &mut Option<u64>, now_s: f64) {
    let Some(pos) = state.replay.as_ref().map(|r| r.clock.position_ns()) else {
        return;
    };
    if *shown == Some(pos) {
        return;
    }
    match *shown {
        Some(prev) if pos > prev => {
            for line in tl.logs_between(Some(prev), pos) {
                update(state, Action::Log(line), now_s);
            }
        }
        _ => {
            // Backwards (or the first time): the log as it stood at `pos`.
            state.log.lines.clear();
            state.log.scroll = 0;
            for line in tl.logs_between(None, pos) {
                state.log.push(line);
            }
        }
    }
    update(state, Action::Telemetry(Arc::new(tl.telemetry_at(pos))), now_s);
    *shown = Some(pos);
}

/// The replay's loop: like [`event_loop`] with the recording as the robot side. Keys move the
/// [`crate::app::replay::ReplayClock`] in `state.replay` (which must be set); every tick
/// advances it by the wall time passed and shows the telemetry at its position. Commands that
/// `update` returns are dropped: there is no robot (and `update` refuses the robot keys).
pub async fn replay_loop<B, S>(
    terminal: &mut Terminal<B>,
    events: &mut S,
    state: &mut UiState,
    tl: &Timeline,
    mut shutdown: Pin<&mut (dyn Future<Output = &'static str> + Send)>,
    clock: &dyn Fn() -> f64,
) -> anyhow::Result<ExitReason>
where
    B: Backend,
    S: Stream<Item = io::Result<Event>> + Unpin,
{
    anyhow::ensure!(state.replay.is_some(), "replay_loop needs a replay state");
    let frame_s = 1.0 / state.config.max_fps;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(frame_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let size = terminal.size().context("cannot read the terminal size")?;
    let mut last_wall_s = clock();
    update(
        state,
        Action::Resize {
            cols: size.width,
            rows: size.height,
        },
        last_wall_s,
    );
    let mut shown = None;
    show_replay_position(state, tl, &mut shown, last_wall_s);
    let mut last_draw_s: Option<f64> = None;
    loop {
        let action = tokio::select! {
            biased;
            name = shutdown.as_mut() => return Ok(ExitReason::Signal(name)),
            ev = next_event(events) => match input_action(ev, state)? {
                Ok(action) => action,
                Err(exit) => return Ok(exit),
            },
            _ = tick.tick() => Some(Action::Tick),
        };
        let now = clock();
        if let Some(action) = action {
            let resized = matches!(action, Action::Resize { .. });
            // No robot: whatever commands come back have nowhere to go.
            let _ = update(state, action, now);
            if resized {
                terminal.autoresize().context("resizing the terminal")?;
            }
        }
        if state.quit {
            return Ok(ExitReason::Quit);
        }
        if let Some(r) = state.replay.as_mut() {
            if r.clock.advance(now - last_wall_s) {
                state.dirty = true;
            }
        }
        last_wall_s = now;
        show_replay_position(state, tl, &mut shown, now);
        if state.dirty && last_draw_s.is_none_or(|t| now - t >= frame_s) {
            terminal.draw(|f| render(state, f)).context("drawing the replay")?;
            state.dirty = false;
            last_draw_s = Some(now);
        }
    }
}

/// Runs `dpoom replay` on this process's terminal until the operator quits or a signal arrives.
pub async fn run_replay(opts: ConsoleOptions, tl: Arc<Timeline>) -> anyhow::Result<()> {
    opts.config.validate()?;
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    let mut state = UiState::new(opts.config.clone(), opts.color, Arc::new(tl.telemetry_at(tl.start_ns)));
    state.replay = Some(ReplayState {
        clock: ReplayClock::new(tl.start_ns, tl.end_ns, tl.step_times()),
        file: std::path::Path::new(&tl.file)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| tl.file.clone()),
        bookmarks: tl.bookmarks.iter().map(|b| (b.log_time_ns, b.text.clone())).collect(),
    });
    let mut shutdown = std::pin::pin!(shutdown_signal()?);
    // A panic must not leave the terminal raw; there is no robot to stop.
    let previous: Arc<PanicHook> = Arc::new(std::panic::take_hook());
    let prev = previous.clone();
    std::panic::set_hook(Box::new(move |info| {
        restore_terminal();
        prev(info);
    }));
    let result = async {
        let _guard = TerminalGuard::enter()?;
        let mut terminal = Terminal::new(CrosstermBackend::new(io::stdout())).context("opening the terminal")?;
        terminal.clear().context("clearing the terminal")?;
        let mut events = EventStream::new();
        replay_loop(&mut terminal, &mut events, &mut state, &tl, shutdown.as_mut(), &clock).await
    }
    .await;
    uninstall_panic_hook(previous);
    result.map(|_| ())
}

fn restore_terminal() {
    // Best effort, each step on its own: a failure of one must not skip the others.
    let _ = disable_raw_mode();
    let _ = crossterm::execute!(
        io::stdout(),
        DisableBracketedPaste,
        LeaveAlternateScreen,
        crossterm::cursor::Show
    );
}

/// Restores the terminal when dropped, on every exit path.
struct TerminalGuard;

impl TerminalGuard {
    fn enter() -> anyhow::Result<Self> {
        enable_raw_mode().context("cannot put the terminal in raw mode (is stdin a terminal?)")?;
        let guard = TerminalGuard;
        crossterm::execute!(
            io::stdout(),
            EnterAlternateScreen,
            EnableBracketedPaste,
            crossterm::cursor::Hide
        )
        .context("cannot switch to the alternate screen")?;
        Ok(guard)
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

type PanicHook = Box<dyn Fn(&std::panic::PanicHookInfo<'_>) + Send + Sync + 'static>;

/// Installs a panic hook that stops the robot and restores the terminal before the default
/// report (which would otherwise be printed into the raw alternate screen and lost). Returns the
/// previous hook for [`uninstall_panic_hook`].
fn install_panic_hook(cmd_tx: mpsc::Sender<Command>) -> Arc<PanicHook> {
    let previous: Arc<PanicHook> = Arc::new(std::panic::take_hook());
    let prev = previous.clone();
    std::panic::set_hook(Box::new(move |info| {
        // try_send: a panic hook cannot await; the channel is rarely full.
        let _ = cmd_tx.try_send(Command::EStop(true));
        let _ = cmd_tx.try_send(Command::Quit);
        restore_terminal();
        prev(info);
    }));
    previous
}

fn uninstall_panic_hook(previous: Arc<PanicHook>) {
    // Dropping our hook also drops its clone of the command sender.
    let _ = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| previous(info)));
}

/// Runs the console on this process's terminal until the operator quits or a signal arrives.
///
/// Needs a tokio runtime with I/O and time enabled (signals and the tick).
pub async fn run_console(
    opts: ConsoleOptions,
    mut telemetry_rx: watch::Receiver<Arc<Telemetry>>,
    cmd_tx: mpsc::Sender<Command>,
    mut log_rx: mpsc::Receiver<LogLine>,
) -> anyhow::Result<()> {
    opts.config.validate()?;
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    let initial = telemetry_rx.borrow_and_update().clone();
    let mut state = UiState::new(opts.config.clone(), opts.color, initial);

    let mut shutdown = std::pin::pin!(shutdown_signal()?);

    let previous_hook = install_panic_hook(cmd_tx.clone());
    let result = async {
        let _guard = TerminalGuard::enter()?;
        let mut terminal = Terminal::new(CrosstermBackend::new(io::stdout())).context("opening the terminal")?;
        terminal.clear().context("clearing the terminal")?;
        let mut events = EventStream::new();
        event_loop(
            &mut terminal,
            &mut events,
            &mut state,
            &mut telemetry_rx,
            &cmd_tx,
            &mut log_rx,
            shutdown.as_mut(),
            &clock,
        )
        .await
    }
    .await;
    uninstall_panic_hook(previous_hook);
    // Quit already sent EStop + Quit from update; every other ending sends them here.
    if !matches!(result, Ok(ExitReason::Quit)) {
        send(&cmd_tx, Command::EStop(true), None).await;
        send(&cmd_tx, Command::Quit, None).await;
    }
    match result {
        Ok(ExitReason::Signal(name)) => {
            eprintln!("dpoom console: {name} received; robot e-stopped");
            Ok(())
        }
        Ok(ExitReason::InputClosed) => {
            eprintln!("dpoom console: terminal input closed; robot e-stopped");
            Ok(())
        }
        Ok(ExitReason::Quit) => Ok(()),
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::task::{Context, Poll};

    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    use ratatui::backend::TestBackend;

    use super::*;
    use crate::app::ui::widgets::buffer_lines;

    /// Scripted input: yields its events (`None` = nothing this round, so the loop serves
    /// telemetry), then stays pending forever like an idle terminal.
    struct Script(VecDeque<Option<Event>>);

    impl Stream for Script {
        type Item = io::Result<Event>;
        fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
            match self.0.pop_front() {
                Some(Some(e)) => Poll::Ready(Some(Ok(e))),
                Some(None) => {
                    cx.waker().wake_by_ref();
                    Poll::Pending
                }
                None => Poll::Pending,
            }
        }
    }

    fn key(c: char) -> Event {
        Event::Key(KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE))
    }

    fn run(events: Vec<Option<Event>>, telemetry: Telemetry) -> (anyhow::Result<ExitReason>, Vec<Command>, UiState) {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        rt.block_on(async move {
            let (ttx, mut trx) = watch::channel(Arc::new(Telemetry::empty("test")));
            let (ctx, mut crx) = mpsc::channel(16);
            let (ltx, mut lrx) = mpsc::channel(16);
            ltx.send(LogLine {
                stamp_s: 0.0,
                level: LogLevel::Warn,
                text: "from the robot side".into(),
            })
            .await
            .unwrap();
            ttx.send(Arc::new(telemetry)).unwrap();
            let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
            let mut state = UiState::new(
                ConsoleConfig::default(),
                ColorMode::None,
                Arc::new(Telemetry::empty("test")),
            );
            let mut script = Script(events.into());
            let mut never = std::pin::pin!(std::future::pending::<&'static str>());
            let start = Instant::now();
            let clock = move || start.elapsed().as_secs_f64();
            let r = event_loop(
                &mut terminal,
                &mut script,
                &mut state,
                &mut trx,
                &ctx,
                &mut lrx,
                never.as_mut(),
                &clock,
            )
            .await;
            let mut cmds = Vec::new();
            while let Ok(c) = crx.try_recv() {
                cmds.push(c);
            }
            let screen = buffer_lines(terminal.backend().buffer());
            assert!(
                screen[0].contains("E-STOP") || screen[0].contains("RUN"),
                "a frame was drawn: {screen:?}"
            );
            (r, cmds, state)
        })
    }

    #[test]
    fn scripted_keys_reach_the_robot_side_and_quit_estops() {
        let ctrl_c = Event::Key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
        let script = vec![Some(key('b')), Some(key('y')), Some(key(']')), Some(ctrl_c)];
        let (r, cmds, state) = run(script, Telemetry::empty("scripted"));
        assert_eq!(r.unwrap(), ExitReason::Quit);
        assert_eq!(
            cmds,
            vec![
                Command::SetLocalPolicy(crate::app::telemetry::LocalPolicyKind::Il),
                Command::SetMaxStepMm(25.0),
                Command::EStop(true),
                Command::Quit
            ]
        );
        assert!(state.quit);
    }

    #[test]
    fn telemetry_is_served_between_keys() {
        let mut t = Telemetry::empty("scripted");
        t.blocker = crate::app::telemetry::Blocker::Blocked;
        t.max_step_mm = 40.0;
        let (r, cmds, state) = run(vec![None, None, Some(key(']')), Some(key('Q')), Some(key('y'))], t);
        assert_eq!(r.unwrap(), ExitReason::Quit);
        assert_eq!(state.telemetry.blocker, crate::app::telemetry::Blocker::Blocked);
        assert!(state.last_telemetry_s.is_some());
        assert!(state
            .log
            .lines
            .iter()
            .any(|l| l.text == "blocked: every lane ahead is closed"));
        // The step key used the new telemetry's value.
        assert_eq!(cmds[0], Command::SetMaxStepMm(45.0));
        assert!(
            state.log.lines.iter().any(|l| l.text == "from the robot side"),
            "robot-side log lines reach the log pane"
        );
    }

    #[test]
    fn input_end_is_reported() {
        struct Closed;
        impl Stream for Closed {
            type Item = io::Result<Event>;
            fn poll_next(self: Pin<&mut Self>, _cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
                Poll::Ready(None)
            }
        }
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let r = rt.block_on(async {
            let (_ttx, mut trx) = watch::channel(Arc::new(Telemetry::empty("test")));
            let (ctx, _crx) = mpsc::channel(4);
            let (_ltx, mut lrx) = mpsc::channel::<LogLine>(4);
            let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
            let mut state = UiState::new(
                ConsoleConfig::default(),
                ColorMode::None,
                Arc::new(Telemetry::empty("t")),
            );
            let mut never = std::pin::pin!(std::future::pending::<&'static str>());
            let clock = || 0.0;
            event_loop(
                &mut terminal,
                &mut Closed,
                &mut state,
                &mut trx,
                &ctx,
                &mut lrx,
                never.as_mut(),
                &clock,
            )
            .await
        });
        assert_eq!(r.unwrap(), ExitReason::InputClosed);
    }

    #[test]
    fn replay_loop_shows_the_recording_and_steps_through_it() {
        let dir = tempfile::tempdir().unwrap();
        let (tl, poses) = crate::app::replay::tests::synthetic_timeline(dir.path());
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let (r, state, screen) = rt.block_on(async {
            let mut terminal = Terminal::new(TestBackend::new(100, 30)).unwrap();
            let mut state = UiState::new(
                ConsoleConfig::default(),
                ColorMode::None,
                Arc::new(Telemetry::empty("t")),
            );
            state.replay = Some(ReplayState {
                clock: ReplayClock::new(tl.start_ns, tl.end_ns, tl.step_times()),
                file: "synth.mcap".into(),
                bookmarks: vec![],
            });
            // Five steps forward, one back, then quit (y confirms).
            let keys = vec![
                Some(key('.')),
                Some(key('.')),
                Some(key('.')),
                Some(key('.')),
                Some(key('.')),
                Some(key(',')),
                None,
                Some(key('Q')),
                Some(key('y')),
            ];
            let mut never = std::pin::pin!(std::future::pending::<&'static str>());
            let clock = || 0.0;
            let r = replay_loop(
                &mut terminal,
                &mut Script(keys.into()),
                &mut state,
                &tl,
                never.as_mut(),
                &clock,
            )
            .await;
            let screen = buffer_lines(terminal.backend().buffer()).join("\n");
            (r, state, screen)
        });
        assert_eq!(r.unwrap(), ExitReason::Quit);
        // The synthetic log starts at 0 with a state every 50 ms from 50 ms: four steps from
        // the start land on the fourth state.
        assert_eq!(state.telemetry.pose, poses[3]);
        assert!(screen.contains("REPLAY") && screen.contains("synth.mcap"), "{screen}");
        assert!(
            state.log.lines.iter().any(|l| l.text == "session start"),
            "the recorded log line is in the log pane"
        );
    }

    #[test]
    fn a_signal_ends_the_loop() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let r = rt.block_on(async {
            let (_ttx, mut trx) = watch::channel(Arc::new(Telemetry::empty("test")));
            let (ctx, _crx) = mpsc::channel(4);
            let (_ltx, mut lrx) = mpsc::channel::<LogLine>(4);
            let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
            let mut state = UiState::new(
                ConsoleConfig::default(),
                ColorMode::None,
                Arc::new(Telemetry::empty("t")),
            );
            let mut sig = std::pin::pin!(async {
                tokio::time::sleep(Duration::from_millis(50)).await;
                "SIGTERM"
            });
            let clock = || 0.0;
            event_loop(
                &mut terminal,
                &mut Script(VecDeque::new()),
                &mut state,
                &mut trx,
                &ctx,
                &mut lrx,
                sig.as_mut(),
                &clock,
            )
            .await
        });
        assert_eq!(r.unwrap(), ExitReason::Signal("SIGTERM"));
    }
}
