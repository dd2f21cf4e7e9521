//! The navigation pose of the control loops (the console's control task and the headless
//! robot run): SLAM's newest answer carried forward to each frame by wheel+gyro odometry.

use std::sync::Arc;

use crate::app::backend::SensorMsg;
use crate::app::rates::RateMeter;
use crate::app::slam_task::SlamSnapshot;
use crate::config::Config;
use crate::nav::geom::Pose2;
use crate::nav::planner::PlanningMap;
use crate::nav::slam::extrapolate::PoseExtrapolator;
use crate::nav::slam::odometry::{WheelGeometry, WheelOdometry};

/// The navigation pose: SLAM's answers carried forward by wheel+gyro odometry, and the map
/// SLAM publishes with the planning map built from it.
pub struct PoseSource {
    odom: WheelOdometry,
    extrapolator: PoseExtrapolator,
    /// The newest SLAM answer taken.
    pub slam: Arc<SlamSnapshot>,
    map_version: u64,
    /// How often SLAM answers (its frames' stamps).
    pub slam_rate: RateMeter,
}

impl PoseSource {
    pub fn new(cfg: &Config, initial: Pose2, first: Arc<SlamSnapshot>) -> Self {
        Self {
            odom: WheelOdometry::new(WheelGeometry::from_robot(&cfg.robot), cfg.slam.odometry.clone()),
            extrapolator: PoseExtrapolator::new(initial),
            slam: first,
            map_version: 0,
            slam_rate: RateMeter::new("SLAM", cfg.camera.rate_hz),
        }
    }

    /// Takes one odometry or IMU sample; returns the odometry pose a wheel sample moved to.
    pub fn on_sensor(&mut self, msg: &SensorMsg) -> Option<Pose2> {
        match msg {
            SensorMsg::Imu(s) => {
                self.odom.push_imu(s);
                None
            }
            SensorMsg::Wheels(w) => {
                // A rejected sample is skipped here as in SLAM (which logs it).
                let p = self.odom.push_wheels(w).ok()?;
                self.extrapolator.push_odom(w.stamp_s, p);
                Some(p)
            }
        }
    }

    /// Takes SLAM's newest answer; returns the new planning map when the map changed.
    pub fn on_slam(&mut self, snap: Arc<SlamSnapshot>) -> Option<Arc<PlanningMap>> {
        if snap.frames != self.slam.frames {
            if let Some(t) = snap.stamp_s {
                self.slam_rate.tick(t);
            }
        }
        match snap.stamp_s {
            Some(t) => self.extrapolator.correct(t, snap.map_from_base),
            // Before any frame (start, an operator's pose): the pose as given, from now on.
            None => {
                let now = self.extrapolator.odom_at(f64::INFINITY).unwrap_or(Pose2::IDENTITY);
                self.extrapolator = PoseExtrapolator::new(snap.map_from_base.compose(&now.inverse()));
            }
        }
        let replanned = (snap.map_version != self.map_version)
            .then(|| snap.planning.clone())
            .flatten();
        self.map_version = snap.map_version;
        self.slam = snap;
        replanned
    }

    pub fn pose(&self) -> Pose2 {
        self.extrapolator.map_from_base()
    }
}
