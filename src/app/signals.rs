//! Graceful stops for the long-running commands that are not the console (which folds its
//! signals into its own event loop, `ui::terminal`): the headless robot run and `train-rl`.
//!
//! The first SIGINT (Ctrl-C) or SIGTERM (systemd, `kill`) asks the command to stop cleanly
//! (wheels stopped and torque off; a training run's state written); a second one ends the
//! process at once with status 130, for when the clean stop itself hangs.

use anyhow::Context;

/// Runs `on_first` on a thread of its own when the first SIGINT or SIGTERM arrives, after
/// printing `message` (if any) to stderr; a second one of either exits the process (130).
///
/// The handlers are installed before this returns, so a signal right after is not lost.
pub fn on_stop_signal(
    thread_name: &str,
    message: Option<&'static str>,
    on_first: impl FnOnce() + Send + 'static,
) -> anyhow::Result<()> {
    use tokio::signal::unix::{signal, SignalKind};
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal watcher")?;
    let (mut int, mut term) = rt.block_on(async {
        anyhow::Ok((
            signal(SignalKind::interrupt()).context("installing the SIGINT handler")?,
            signal(SignalKind::terminate()).context("installing the SIGTERM handler")?,
        ))
    })?;
    std::thread::Builder::new()
        .name(thread_name.into())
        .spawn(move || {
            rt.block_on(async move {
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
                if let Some(m) = message {
                    eprintln!("\n{m}");
                }
                on_first();
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
                std::process::exit(130);
            })
        })
        .context("starting the signal watcher")?;
    Ok(())
}
