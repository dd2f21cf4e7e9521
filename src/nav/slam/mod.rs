//! 2D SLAM for a robot that sees through one RGB-D camera (issue 5, mapping mode).
//!
//! Pure: sensor data in with timestamps, estimates out; no threads, clocks or files here.
//!
//! Pipeline and entry points:
//! - [`odometry`]: wheel encoders + gyro fused into `odom_from_base` ([`WheelOdometry`]).
//! - [`scan`]: the depth front end: a virtual 2D scan per depth frame ([`VirtualScanner`]) and
//!   the [`Scan`] type every matcher consumes; [`voxel`] keeps the 3D cloud.
//! - [`prob_grid`]: the log-odds mapping grid ([`LogOddsGrid`]) and the matching view
//!   ([`MatchGrid`], reusable for localization against a saved map).
//! - [`matcher`]: correlative search + least-squares refinement on the bicubic grid, and the
//!   branch-and-bound multi-resolution search for wide windows.
//! - [`pose_graph`]: SE(2) pose graph, Levenberg-Marquardt on faer's sparse Cholesky, robust
//!   kernel and outlier rejection.
//! - [`loop_closure`]: the background loop-closure search ([`LoopCloser::search`] on an owned
//!   [`LoopJob`]).
//! - [`system`]: [`SlamSystem`], the whole loop (`push_wheels` / `push_imu` /
//!   `push_depth_frame` or `push_scan`).
//! - [`carmen`], [`g2o`]: readers for the offline front doors (CARMEN logs, g2o graphs);
//!   [`export`]: map_server PGM/YAML, PLY, trajectory and resumable-session encodings.

pub mod carmen;
pub mod export;
pub mod extrapolate;
pub mod g2o;
pub mod loop_closure;
pub mod matcher;
pub mod mode;
pub mod odometry;
pub mod pose_graph;
pub mod prob_grid;
pub mod scan;
pub mod system;
pub mod voxel;

use thiserror::Error;

pub use loop_closure::{Closure, LoopCloser, LoopClosureParams, LoopJob};
pub use matcher::{MatchResult, MatcherParams};
pub use odometry::{OdometryParams, WheelGeometry, WheelOdometry};
pub use pose_graph::{Edge, EdgeKind, OptimizeReport, OptimizerParams, PoseGraph};
pub use prob_grid::{GridParams, LogOddsGrid, MatchGrid};
pub use scan::{Scan, VirtualScanParams, VirtualScanner};
pub use system::{ClosureVerdict, FrameOutcome, SlamParams, SlamSystem};
pub use voxel::VoxelMap;

/// A malformed line of a text input; `line` is 1-based, 0 for the file as a whole.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    pub line: usize,
    pub message: String,
}

impl ParseError {
    pub fn new(line: usize, message: String) -> Self {
        Self { line, message }
    }
}

impl std::fmt::Display for ParseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.message)
        } else {
            write!(f, "line {}: {}", self.line, self.message)
        }
    }
}

impl std::error::Error for ParseError {}

/// Any SLAM failure.
#[derive(Debug, Error)]
pub enum SlamError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("odometry: {0}")]
    Odometry(#[from] odometry::OdometryError),
    #[error("pose graph: {0}")]
    PoseGraph(#[from] pose_graph::PoseGraphError),
    #[error("closure between node {node} and anchor {anchor} but the graph has {nodes} nodes")]
    BadClosure { node: usize, anchor: usize, nodes: usize },
    #[error(transparent)]
    Session(#[from] export::SessionError),
}
