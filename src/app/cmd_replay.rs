//! `dpoom replay FILE`: a recorded session in the console, or re-run through the stack.
//!
//! - `dpoom replay FILE`: the console's views (map, pose, path, lanes, depth thumbnail, rates,
//!   log) driven by the recording, with play/pause, step, seek and speed keys (`?` lists them).
//! - `--headless [--json]`: no terminal; steps through every recorded state and prints a summary
//!   with the replayed poses (what the tests compare with the run that made the file).
//! - `--rerun [--config FILE] [--json]`: feeds the recorded depth frames, operator actions,
//!   wheel ticks and IMU samples through MORP, the policy stack and the wheel odometry with the
//!   given configuration (default: the one the session recorded) and prints per-channel
//!   differences from what was recorded (see [`crate::app::replay::rerun`]).

use std::path::PathBuf;

use anyhow::Context as _;

use crate::app::replay::{self, Timeline};

#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The .mcap session file (finished or cut).
    pub file: PathBuf,
    /// No terminal UI: step through the recording and print a summary.
    #[arg(long)]
    pub headless: bool,
    /// Print the summary or the rerun report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Re-run the recorded sensor data through MORP, the policy and the odometry and compare
    /// with the recording (needs depth recorded with `--record-depth full`). Uses `--config`
    /// when given, else the recording's own configuration.
    #[arg(long)]
    pub rerun: bool,
    /// Colours in the console (NO_COLOR is honoured in `auto`).
    #[arg(long, value_enum, default_value_t = crate::app::ui::theme::ColorChoice::Auto)]
    pub color: crate::app::ui::theme::ColorChoice,
    /// The `--config` file named on the command line, if any (set by the dispatcher: a rerun
    /// uses the recorded configuration unless one was named).
    #[arg(skip)]
    pub config_file: Option<PathBuf>,
}

pub fn run(args: &ReplayArgs, cfg: &crate::config::Config) -> anyhow::Result<()> {
    if args.rerun || args.headless {
        print!("{}", run_to_string(args, cfg)?);
        return Ok(());
    }
    let tl = Timeline::load(&args.file, true).with_context(|| format!("replay {}", args.file.display()))?;
    if tl.states.is_empty() {
        anyhow::bail!(
            "{} holds no navigation states (/dpoom/state): nothing to replay",
            args.file.display()
        );
    }
    let opts = crate::app::ui::terminal::ConsoleOptions {
        config: cfg.console.clone(),
        color: crate::app::ui::theme::ColorMode::from_env(args.color),
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting tokio")?;
    rt.block_on(crate::app::ui::terminal::run_replay(opts, std::sync::Arc::new(tl)))
}

/// What the headless and rerun modes print (for tests).
pub fn run_to_string(args: &ReplayArgs, cfg: &crate::config::Config) -> anyhow::Result<String> {
    let file = &args.file;
    if args.rerun {
        let tl = Timeline::load(file, false).with_context(|| format!("replay {}", file.display()))?;
        let explicit = args.config_file.as_deref().map(|p| (p, cfg));
        let (rcfg, label) = replay::rerun_config(&tl.meta, explicit)?;
        let report = replay::rerun(file, &rcfg, &label).with_context(|| format!("rerun {}", file.display()))?;
        return Ok(if args.json {
            serde_json::to_string_pretty(&report)? + "\n"
        } else {
            report.render()
        });
    }
    let tl = Timeline::load(file, false).with_context(|| format!("replay {}", file.display()))?;
    let s = replay::summarize(&tl);
    if args.json {
        return Ok(serde_json::to_string_pretty(&s)? + "\n");
    }
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(out, "replay of {}", s.file);
    let _ = writeln!(
        out,
        "{}, {:.3} s, {} messages, {} states, {} log lines, {} bookmarks",
        if s.finished { "finished" } else { "unfinished" },
        s.duration_s,
        s.messages,
        s.poses.len(),
        s.log_lines,
        s.bookmarks.len()
    );
    if let Some(p) = s.final_pose {
        let _ = writeln!(
            out,
            "final pose ({:.3}, {:.3}) {:.1}°",
            p.x_m,
            p.y_m,
            p.yaw_rad.to_degrees()
        );
    }
    for (t, text) in &s.bookmarks {
        let _ = writeln!(out, "  +{t:9.3} s  {text}");
    }
    Ok(out)
}
