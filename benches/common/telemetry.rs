//! The telemetry snapshot the recorder and live-stream benches record: a goal, a 200-pose path
//! and a 400 x 400 map, so the on-change channels carry their real weight.

use std::sync::Arc;

use dpoom::app::telemetry::Telemetry;
use dpoom::nav::geom::Pose2;
use dpoom::nav::grid::{CellState, MapLimits, OccupancyGrid};

pub fn telemetry() -> Telemetry {
    let mut t = Telemetry::empty("sim");
    t.goal = Some(Pose2::new(5.0, 2.0, 0.0));
    t.battery_v = Some(12.1);
    t.path = Arc::new((0..200).map(|i| Pose2::new(i as f64 * 0.05, 0.0, 0.0)).collect());
    t.map = Some(Arc::new(OccupancyGrid::new(
        MapLimits::new(400, 400, 0.05, -10.0, -10.0),
        CellState::Unknown,
    )));
    t.map_revision = 1;
    t
}
