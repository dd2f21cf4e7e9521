//! The whole-command and cross-check tests, one module per front door, built as one test binary:
//! each separate file under `tests/` would link its own copy of the crate, which costs CI minutes
//! for nothing.

mod baselines_cli;
mod config_fixtures;
mod console_pty;
mod dynamixel_pty;
mod il_cli;
mod mcap_python;
mod morp_cli;
mod orca_reference;
mod plan_cli;
mod pty;
mod realsense_bag;
mod replay_cli;
mod run_cli;
mod sim_follow;
mod slam_cli;
mod ui_layout;
mod value_rl_cli;
