//! The console, the headless runner and the tasks that wire `hw` to `nav`.
//!
//! - [`cli`]: the command line; each `cmd_*` module is one subcommand.
//! - [`run`]: `dpoom run`, headless or with the console ([`console`], UI in [`ui`]).
//! - [`autonomy`]: who commands the wheels, decided per depth frame.
//! - [`episode`]: the lockstep simulator runner used by headless runs and benchmarks;
//!   [`bench_nav`]: the navigation benchmark on top of it.
//! - [`backend`]: the real-time backend task; [`telemetry`]: what the robot side tells the UI.
//! - [`maps`], [`worlds`]: map files and simulated worlds at the file-system edge.

pub mod autonomy;
pub mod backend;
pub mod backend_robot;
pub mod baselines;
pub mod bench_nav;
pub mod bench_planning;
pub mod cli;
pub mod cmd_bench_runtime;
pub mod cmd_log;
pub mod cmd_morp;
pub mod cmd_plan;
pub mod cmd_policy;
pub mod cmd_preflight;
pub mod cmd_replay;
pub mod cmd_slam;
pub mod console;
pub mod episode;
pub mod foxglove_ws;
pub mod il_original;
pub mod localize_sim;
pub mod maps;
pub mod pose_source;
pub mod rates;
pub mod recorder;
pub mod replay;
pub mod run;
pub mod signals;
pub mod slam_sim;
pub mod slam_task;
pub mod telemetry;
pub mod train;
pub mod ui;
pub mod worlds;
