//! Algorithms: pure functions of plain data. No tokio, no terminal, no serial port, no clock.
//!
//! Entry points by topic: [`geom`] (poses, angles), [`depth`] (depth images and camera
//! geometry), [`grid`] (occupancy grids and their world/cell conversion), [`orca`] (the RVO2
//! port), [`slam`] (odometry, scan matching, pose graph).

pub mod astar;
pub mod depth;
pub mod distance;
pub mod follower;
pub mod geom;
pub mod grid;
pub mod grid_io;
pub mod landmarks;
pub mod localize;
pub mod morp;
pub mod obstacles;
pub mod orca;
pub mod planner;
pub mod policy;
pub mod queue;
pub mod raster;
pub mod slam;
