//! The command line: one clap parser, one subcommand per capability, `run` by default.
//!
//! Errors are reported once, here, with their context chain, and end with exit code 1.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use crate::config::Config;

#[derive(Debug, Parser)]
#[command(
    name = "dpoom",
    version,
    about = "Navigation stack and field console for low-cost RGB-D robots"
)]
pub struct Cli {
    /// Configuration file (TOML); built-in DPoom defaults when absent.
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Option<Cmd>,
}

#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Run the robot: the console on the simulator by default, or headless with --headless.
    Run(crate::app::run::RunArgs),
    /// Run MORP ground segmentation on a 16-bit depth PNG and print the lanes' dead-ends.
    Morp(crate::app::cmd_morp::MorpArgs),
    /// Plan a path on a map (modified A* on a fast-marching distance field).
    Plan(crate::app::cmd_plan::PlanArgs),
    /// SLAM: optimise a g2o pose graph, map a CARMEN laser log, or run in the simulator.
    Slam(crate::app::cmd_slam::SlamArgs),
    /// Benchmarks: navigation success rates, per-step runtime (Table II), planning and distance fields.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Inspect and repair session logs (MCAP).
    Log(crate::app::cmd_log::LogArgs),
    /// Replay a session log in the console, summarize it, or re-run it through the stack.
    Replay(crate::app::cmd_replay::ReplayArgs),
    /// Check the robot before driving: config, motors, camera, disk.
    Preflight(crate::app::cmd_preflight::PreflightArgs),
    /// MORP-IL models: import the original network, evaluate on demonstrations, inspect.
    Policy(crate::app::cmd_policy::PolicyArgs),
    /// Train MORP-IL: behaviour cloning on demonstrations, expert demonstrations, DAgger.
    Train(crate::app::train::TrainArgs),
    /// Train a CADRL or SARL value network in CrowdNav's environment (imitation of ORCA, then
    /// reinforcement learning).
    TrainRl(crate::app::train::rl::TrainRlArgs),
    /// Check a configuration file and print the resolved configuration.
    Config(ConfigArgs),
}

#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// The crowd-navigation benchmark (the paper's Table III).
    Nav(crate::app::bench_nav::NavBenchArgs),
    /// Distance fields against scikit-fmm, and A* on a building map.
    Planning(crate::app::bench_planning::BenchArgs),
    /// Per-step compute of each local policy on the same frames (the paper's Table II).
    Runtime(crate::app::cmd_bench_runtime::RuntimeArgs),
}

#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// Print the resolved configuration as TOML.
    #[arg(long)]
    pub print: bool,
}

/// Loads the configuration named on the command line, or the defaults.
pub fn load_config(path: Option<&PathBuf>) -> anyhow::Result<Config> {
    match path {
        Some(p) => Config::load(p).map_err(anyhow::Error::from),
        None => Ok(Config::default()),
    }
}

/// candle (MORP-IL's training, CADRL and SARL) reads RAYON_NUM_THREADS at every matrix product
/// and otherwise spreads each product over every core. These networks' products are small, so
/// the extra threads mostly wait for a core the rest of the stack is using: `bench runtime` at
/// load 4-5 measured a CADRL decision at 2.3-2.7 ms with two threads and 0.18-0.22 ms with one
/// (SARL 2.9-3.7 against 0.60-0.72 ms), and a short SARL training run 62 s against 48 s on an
/// idle 2-core machine. One thread unless the user says otherwise; set before any thread starts.
fn one_candle_thread() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

pub fn main() -> ExitCode {
    one_candle_thread();
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dpoom: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Lets a command whose output is piped into `head` (or any reader that stops early) end as
/// Unix tools do, by SIGPIPE, instead of panicking in `println!` (Rust ignores SIGPIPE, so a
/// closed pipe is an error at every print). Not for `run`, which may drive a robot: a signal
/// must not end it before its stop commands are sent; it prints through [`print_summary`].
fn end_quietly_on_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: restores the default disposition of one signal before any thread is started;
    // no handler code runs.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Writes a run's closing summary to stdout; a reader that has gone (a closed pipe) is not an
/// error, since the run itself is over and its robot stopped.
pub fn print_summary(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    match stdout.write_all(text.as_bytes()).and_then(|()| stdout.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::from(e).context("writing the summary"))
        }
        _ => Ok(()),
    }
}

fn dispatch(cli: Cli) -> anyhow::Result<()> {
    let cfg = load_config(cli.config.as_ref())?;
    if !matches!(cli.command, None | Some(Cmd::Run(_))) {
        end_quietly_on_closed_pipe();
    }
    let cli_config = cli.config.clone();
    match cli.command.unwrap_or(Cmd::Run(crate::app::run::RunArgs::default())) {
        Cmd::Run(args) => crate::app::run::run(&args, cfg),
        Cmd::Morp(args) => crate::app::cmd_morp::run(&args, &cfg),
        Cmd::Plan(args) => crate::app::cmd_plan::run(&args, &cfg),
        Cmd::Slam(args) => crate::app::cmd_slam::run(&args, &cfg),
        Cmd::Log(args) => crate::app::cmd_log::run(&args, &cfg),
        Cmd::Replay(mut args) => {
            args.config_file = cli_config;
            crate::app::cmd_replay::run(&args, &cfg)
        }
        Cmd::Preflight(args) => crate::app::cmd_preflight::run(&args, &cfg),
        Cmd::Policy(args) => crate::app::cmd_policy::run(&args, &cfg),
        Cmd::Train(args) => crate::app::train::run(&args, &cfg),
        Cmd::TrainRl(args) => crate::app::train::rl::run(&args, &cfg),
        Cmd::Bench(BenchCmd::Nav(args)) => crate::app::bench_nav::run(&args, &cfg),
        Cmd::Bench(BenchCmd::Planning(args)) => crate::app::bench_planning::run(&args, &cfg),
        Cmd::Bench(BenchCmd::Runtime(args)) => crate::app::cmd_bench_runtime::run(&args, &cfg),
        Cmd::Config(args) => {
            if args.print {
                let text = toml::to_string_pretty(&cfg).context("serialising the configuration")?;
                print!("{text}");
            } else {
                println!("configuration ok");
            }
            Ok(())
        }
    }
}
