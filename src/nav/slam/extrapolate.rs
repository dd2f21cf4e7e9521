//! The navigation pose between SLAM updates: SLAM's `map_from_base` at a frame's stamp, carried
//! forward to now by the wheel odometry's motion since that stamp.
//!
//! SLAM answers for a frame some milliseconds after the frame was taken (and skips frames when it
//! falls behind), while the control loop decides on every frame at once. Like Cartographer's
//! pose extrapolator and ROS's `map -> odom -> base_link` chain, [`PoseExtrapolator`] keeps a
//! short history of `odom_from_base` and answers
//! `map_from_base(now) = map_from_base(t) ∘ odom_from_base(t)⁻¹ ∘ odom_from_base(now)`,
//! interpolating the odometry at `t`. The odometry used here need not be SLAM's own integrator:
//! only its motion between `t` and now enters, so a constant offset between the two cancels.
//!
//! Entry points: [`PoseExtrapolator::push_odom`] for every odometry pose, [`PoseExtrapolator::correct`]
//! for every SLAM answer, [`PoseExtrapolator::map_from_base`] for the pose to act on.

use std::collections::VecDeque;

use crate::nav::geom::{wrap_angle, Pose2};

/// How much odometry history is kept, seconds (SLAM answers older than this are taken as they
/// are, without the motion since).
pub const HISTORY_S: f64 = 5.0;

/// A short history of stamped poses, oldest first with strictly increasing stamps, and the
/// pose at any stamp by linear interpolation (yaw the short way). Used here for the odometry
/// behind the extrapolation and by [`super::odometry::WheelOdometry::pose_at`].
#[derive(Debug, Clone)]
pub struct PoseHistory {
    poses: VecDeque<(f64, Pose2)>,
    keep_s: f64,
}

impl PoseHistory {
    /// Keeps poses up to `keep_s` older than the newest.
    pub fn new(keep_s: f64) -> Self {
        Self {
            poses: VecDeque::new(),
            keep_s,
        }
    }

    /// Appends a pose. Out-of-order or non-finite samples are ignored (the producers reject
    /// them upstream; this only keeps the history sorted).
    pub fn push(&mut self, stamp_s: f64, pose: Pose2) {
        let finite = stamp_s.is_finite() && pose.x_m.is_finite() && pose.y_m.is_finite() && pose.yaw_rad.is_finite();
        if !finite || self.poses.back().is_some_and(|(t, _)| *t >= stamp_s) {
            return;
        }
        self.poses.push_back((stamp_s, pose));
        while self.poses.front().is_some_and(|(t, _)| stamp_s - *t > self.keep_s) {
            self.poses.pop_front();
        }
    }

    /// How many poses are kept.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The newest pose.
    pub fn newest(&self) -> Option<Pose2> {
        self.poses.back().map(|(_, p)| *p)
    }

    /// The pose at `stamp_s`, linearly interpolated; clamped to the oldest or newest sample
    /// outside the history; `None` when empty.
    pub fn at(&self, stamp_s: f64) -> Option<Pose2> {
        let (first, last) = (self.poses.front()?, self.poses.back()?);
        if stamp_s <= first.0 {
            return Some(first.1);
        }
        if stamp_s >= last.0 {
            return Some(last.1);
        }
        // First sample at or after the stamp; the history is sorted.
        let i = self.poses.partition_point(|(t, _)| *t < stamp_s);
        let (t1, p1) = self.poses[i];
        let (t0, p0) = self.poses[i - 1];
        let k = (stamp_s - t0) / (t1 - t0);
        Some(Pose2::new(
            p0.x_m + k * (p1.x_m - p0.x_m),
            p0.y_m + k * (p1.y_m - p0.y_m),
            wrap_angle(p0.yaw_rad + k * wrap_angle(p1.yaw_rad - p0.yaw_rad)),
        ))
    }
}

/// See the module doc.
#[derive(Debug, Clone)]
pub struct PoseExtrapolator {
    /// `odom_from_base` over the last [`HISTORY_S`].
    odom: PoseHistory,
    /// The newest SLAM answer as `map_from_odom`, and its stamp.
    map_from_odom: Pose2,
    corrected_s: Option<f64>,
}

impl PoseExtrapolator {
    /// Starts with `map_from_odom` = `initial` (the pose SLAM starts from, with odometry at
    /// its origin).
    pub fn new(initial: Pose2) -> Self {
        Self {
            odom: PoseHistory::new(HISTORY_S),
            map_from_odom: initial,
            corrected_s: None,
        }
    }

    /// An odometry pose. Out-of-order or non-finite samples are ignored (the odometry rejects
    /// them upstream; this only keeps the history sorted).
    pub fn push_odom(&mut self, stamp_s: f64, odom_from_base: Pose2) {
        self.odom.push(stamp_s, odom_from_base);
    }

    /// The odometry pose at `stamp_s`, linearly interpolated; clamped to the oldest or newest
    /// sample outside the history; `None` with no odometry yet.
    pub fn odom_at(&self, stamp_s: f64) -> Option<Pose2> {
        self.odom.at(stamp_s)
    }

    /// SLAM's `map_from_base` at `stamp_s`. An answer older than the last one taken is ignored.
    pub fn correct(&mut self, stamp_s: f64, map_from_base: Pose2) {
        if self.corrected_s.is_some_and(|t| stamp_s < t) {
            return;
        }
        let odom_from_base = self.odom_at(stamp_s).unwrap_or(Pose2::IDENTITY);
        self.map_from_odom = map_from_base.compose(&odom_from_base.inverse());
        self.corrected_s = Some(stamp_s);
    }

    /// Where the robot is now: the newest SLAM answer moved on by the odometry since.
    pub fn map_from_base(&self) -> Pose2 {
        let odom_now = self.odom.newest().unwrap_or(Pose2::IDENTITY);
        self.map_from_odom.compose(&odom_now)
    }

    /// The stamp of the newest SLAM answer taken.
    pub fn corrected_s(&self) -> Option<f64> {
        self.corrected_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Pose2, b: Pose2) -> bool {
        (a.x_m - b.x_m).abs() < 1e-9 && (a.y_m - b.y_m).abs() < 1e-9 && wrap_angle(a.yaw_rad - b.yaw_rad).abs() < 1e-9
    }

    #[test]
    fn without_corrections_the_pose_is_the_initial_pose_moved_by_odometry() {
        let start = Pose2::new(2.0, 1.0, std::f64::consts::FRAC_PI_2);
        let mut e = PoseExtrapolator::new(start);
        assert!(close(e.map_from_base(), start));
        e.push_odom(0.0, Pose2::IDENTITY);
        e.push_odom(1.0, Pose2::new(1.0, 0.0, 0.0));
        // One meter forward along the start heading (+y in the map).
        assert!(close(
            e.map_from_base(),
            Pose2::new(2.0, 2.0, std::f64::consts::FRAC_PI_2)
        ));
    }

    #[test]
    fn a_late_answer_is_carried_forward_by_the_motion_since_its_stamp() {
        let mut e = PoseExtrapolator::new(Pose2::IDENTITY);
        for i in 0..=10 {
            let t = i as f64 * 0.1;
            e.push_odom(t, Pose2::new(t, 0.0, 0.0));
        }
        // SLAM says that at t = 0.5 the robot was 0.1 m left of where odometry put it.
        e.correct(0.5, Pose2::new(0.5, 0.1, 0.0));
        assert!(close(e.map_from_base(), Pose2::new(1.0, 0.1, 0.0)));
        // Between samples the odometry is interpolated.
        e.correct(0.55, Pose2::new(0.55, 0.2, 0.0));
        assert!(close(e.map_from_base(), Pose2::new(1.0, 0.2, 0.0)));
        // An older answer than the one taken is ignored.
        e.correct(0.3, Pose2::new(9.0, 9.0, 0.0));
        assert!(close(e.map_from_base(), Pose2::new(1.0, 0.2, 0.0)));
        assert_eq!(e.corrected_s(), Some(0.55));
    }

    #[test]
    fn a_rotated_correction_rotates_the_motion_since() {
        let mut e = PoseExtrapolator::new(Pose2::IDENTITY);
        e.push_odom(0.0, Pose2::IDENTITY);
        e.push_odom(1.0, Pose2::new(1.0, 0.0, 0.0));
        // At t = 0 SLAM had the robot facing +y: the meter driven since goes along +y.
        e.correct(0.0, Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        assert!(close(
            e.map_from_base(),
            Pose2::new(0.0, 1.0, std::f64::consts::FRAC_PI_2)
        ));
    }

    #[test]
    fn yaw_interpolates_the_short_way_across_pi() {
        let mut e = PoseExtrapolator::new(Pose2::IDENTITY);
        e.push_odom(0.0, Pose2::new(0.0, 0.0, 3.0));
        e.push_odom(1.0, Pose2::new(0.0, 0.0, -3.0));
        let mid = e.odom_at(0.5).unwrap();
        assert!(wrap_angle(mid.yaw_rad - std::f64::consts::PI).abs() < 1e-9, "{mid:?}");
    }

    #[test]
    fn out_of_order_and_non_finite_odometry_is_ignored_and_history_is_bounded() {
        let mut e = PoseExtrapolator::new(Pose2::IDENTITY);
        e.push_odom(1.0, Pose2::new(1.0, 0.0, 0.0));
        e.push_odom(0.5, Pose2::new(5.0, 0.0, 0.0));
        e.push_odom(2.0, Pose2::new(f64::NAN, 0.0, 0.0));
        assert!(close(e.map_from_base(), Pose2::new(1.0, 0.0, 0.0)));
        for i in 0..1000 {
            e.push_odom(2.0 + i as f64 * 0.02, Pose2::IDENTITY);
        }
        assert!(e.odom.len() <= (HISTORY_S / 0.02) as usize + 2, "{}", e.odom.len());
    }
}
