//! Wheel-and-gyro odometry: a smooth `odom_from_base` pose.
//!
//! [`WheelOdometry`] takes cumulative encoder ticks ([`WheelTicks`]) and gyro samples
//! ([`ImuSample`], z rate in `base_link`). Each wheel interval gives a travelled distance from
//! the mean wheel arc and a yaw increment from two sources: the wheels' differential
//! (`(d_r - d_l) / separation`) and the integrated gyro over the same interval. They are blended
//! with a complementary weight that lets the gyro carry yaw (wheel yaw is wrong whenever a wheel
//! slips or the contact points move; the gyro only drifts slowly); when the two disagree by more
//! than `slip_threshold_rad`, the wheels' yaw is dropped for that interval. While both wheels
//! stand still, the gyro's mean rate is its bias and is tracked with a first-order filter, and
//! the yaw is held (zero-velocity update). Position integrates along the mid-interval heading.
//!
//! Depth frames and wheel samples are not synchronous (30 Hz against 50 Hz on DPoom, and a real
//! camera's frames arrive late), so [`WheelOdometry::pose_at`] gives the pose at a frame's own
//! stamp: interpolated in a short history of wheel poses, or carried past the newest one by the
//! gyro's yaw since and the last wheel speed. Taking the newest wheel pose instead puts a frame
//! up to one wheel period off: 0.03 rad at DPoom's 1.4 rad/s in-place turn, which bent the
//! submaps of every turn.
//!
//! Time comes in with the samples; nothing here reads a clock.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::extrapolate::PoseHistory;
use crate::config::{check_positive, check_range, ConfigError, RobotConfig};
use crate::hw::{ImuSample, WheelTicks};
use crate::nav::geom::{wrap_angle, Pose2};

#[derive(Debug, Error, PartialEq)]
pub enum OdometryError {
    #[error("wheel sample at {stamp_s} s is not after the previous one at {previous_s} s")]
    NonMonotonic { stamp_s: f64, previous_s: f64 },
    #[error("wheel sample at {stamp_s} s jumps {ticks} ticks, more than {limit} possible in {dt_s} s")]
    TickJump {
        stamp_s: f64,
        ticks: i64,
        limit: i64,
        dt_s: f64,
    },
}

/// The drive's geometry (from [`RobotConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    pub ticks_per_rev: f64,
    pub wheel_diameter_m: f64,
    pub wheel_separation_m: f64,
}

impl WheelGeometry {
    pub fn from_robot(robot: &RobotConfig) -> Self {
        Self {
            ticks_per_rev: robot.ticks_per_rev,
            wheel_diameter_m: robot.wheel_diameter_m,
            wheel_separation_m: robot.wheel_separation_m,
        }
    }

    fn meters_per_tick(&self) -> f64 {
        std::f64::consts::PI * self.wheel_diameter_m / self.ticks_per_rev
    }
}

/// Fusion tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryParams {
    /// Share of the yaw increment taken from the gyro when it covered the interval, 0..1.
    pub gyro_yaw_weight: f64,
    /// Wheel and gyro yaw increments differing by more than this mean a slip: wheels' yaw
    /// is ignored for that interval, radians.
    pub slip_threshold_rad: f64,
    /// Wheel speed below which the robot counts as standing still, m/s.
    pub still_speed_mps: f64,
    /// Time constant of the gyro-bias filter while standing still, seconds.
    pub bias_time_constant_s: f64,
    /// Gyro samples further apart than this are not integrated across, seconds.
    pub max_imu_gap_s: f64,
    /// Wheel speeds above this are treated as encoder glitches, m/s.
    pub max_wheel_speed_mps: f64,
}

impl Default for OdometryParams {
    fn default() -> Self {
        Self {
            gyro_yaw_weight: 0.98,
            slip_threshold_rad: 0.05,
            still_speed_mps: 1e-3,
            bias_time_constant_s: 5.0,
            max_imu_gap_s: 0.1,
            max_wheel_speed_mps: 3.0,
        }
    }
}

impl OdometryParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("slam.odometry.gyro_yaw_weight", self.gyro_yaw_weight, 0.0, 1.0)?;
        check_positive("slam.odometry.slip_threshold_rad", self.slip_threshold_rad)?;
        check_range("slam.odometry.still_speed_mps", self.still_speed_mps, 0.0, 0.5)?;
        check_positive("slam.odometry.bias_time_constant_s", self.bias_time_constant_s)?;
        check_positive("slam.odometry.max_imu_gap_s", self.max_imu_gap_s)?;
        check_positive("slam.odometry.max_wheel_speed_mps", self.max_wheel_speed_mps)?;
        Ok(())
    }
}

/// The odometry integrator. See the module doc.
#[derive(Debug, Clone)]
pub struct WheelOdometry {
    geom: WheelGeometry,
    params: OdometryParams,
    last_ticks: Option<WheelTicks>,
    last_imu: Option<ImuSample>,
    /// Bias-corrected gyro yaw integrated since the last wheel sample, and for how long.
    gyro_yaw_rad: f64,
    gyro_time_s: f64,
    gyro_bias_radps: f64,
    pose: Pose2,
    stamp_s: f64,
    /// Forward speed over the last wheel interval, m/s (carries [`Self::pose_at`] forward).
    last_speed_mps: f64,
    /// Yaw rate over the last wheel interval, rad/s (used when no gyro sample came since).
    last_yaw_rate_radps: f64,
    /// Recent wheel poses, for [`Self::pose_at`].
    history: PoseHistory,
}

/// Wheel poses kept for [`WheelOdometry::pose_at`], seconds (a camera frame is never this late).
const HISTORY_S: f64 = 1.0;
/// [`WheelOdometry::pose_at`] extrapolates at most this far past the newest wheel sample,
/// seconds; beyond it the motion is held (a stalled wheel stream is not guessed through).
const MAX_EXTRAPOLATION_S: f64 = 0.1;

impl WheelOdometry {
    pub fn new(geom: WheelGeometry, params: OdometryParams) -> Self {
        Self {
            geom,
            params,
            last_ticks: None,
            last_imu: None,
            gyro_yaw_rad: 0.0,
            gyro_time_s: 0.0,
            gyro_bias_radps: 0.0,
            pose: Pose2::IDENTITY,
            stamp_s: f64::NAN,
            last_speed_mps: 0.0,
            last_yaw_rate_radps: 0.0,
            history: PoseHistory::new(HISTORY_S),
        }
    }

    /// `odom_from_base` at `stamp_s`: interpolated between the wheel poses around it, or, past
    /// the newest wheel sample, carried on by the gyro's bias-corrected yaw rate since that
    /// sample (the wheels' last rate without one) and the last forward speed, for at most
    /// [`MAX_EXTRAPOLATION_S`]. Before the kept history it is the oldest kept pose; before any
    /// wheel sample, or for a non-finite stamp, the current pose.
    pub fn pose_at(&self, stamp_s: f64) -> Pose2 {
        if !stamp_s.is_finite() || !self.stamp_s.is_finite() {
            return self.pose;
        }
        if stamp_s >= self.stamp_s {
            let dt = (stamp_s - self.stamp_s).min(MAX_EXTRAPOLATION_S);
            let rate = if self.gyro_time_s > 0.0 {
                self.gyro_yaw_rad / self.gyro_time_s
            } else {
                self.last_yaw_rate_radps
            };
            return arc_step(self.pose, self.last_speed_mps * dt, rate * dt);
        }
        self.history.at(stamp_s).unwrap_or(self.pose)
    }

    fn remember(&mut self) {
        self.history.push(self.stamp_s, self.pose);
    }

    /// `odom_from_base` at [`stamp_s`](Self::stamp_s).
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Time of the last wheel sample (NaN before the first).
    pub fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    pub fn gyro_bias_radps(&self) -> f64 {
        self.gyro_bias_radps
    }

    /// Whether a gyro sample has come in (without one, yaw is the wheels' alone).
    pub fn has_gyro(&self) -> bool {
        self.last_imu.is_some()
    }

    /// Sets the bias subtracted from every later gyro sample (an outside estimate, such as the
    /// pose graph's). Non-finite values are ignored.
    pub fn set_gyro_bias_radps(&mut self, bias_radps: f64) {
        if bias_radps.is_finite() {
            self.gyro_bias_radps = bias_radps;
        }
    }

    /// Integrates one gyro sample (trapezoid rule between consecutive samples).
    pub fn push_imu(&mut self, s: &ImuSample) {
        if let Some(prev) = self.last_imu {
            let dt = s.stamp_s - prev.stamp_s;
            if dt > 0.0 && dt <= self.params.max_imu_gap_s && s.gyro_radps[2].is_finite() {
                let rate = 0.5 * (prev.gyro_radps[2] + s.gyro_radps[2]) - self.gyro_bias_radps;
                self.gyro_yaw_rad += rate * dt;
                self.gyro_time_s += dt;
            }
            if dt <= 0.0 {
                return; // out of order: keep the newer sample as reference
            }
        }
        self.last_imu = Some(*s);
    }

    /// Integrates one wheel sample; returns the new `odom_from_base`.
    pub fn push_wheels(&mut self, t: &WheelTicks) -> Result<Pose2, OdometryError> {
        let Some(prev) = self.last_ticks else {
            self.last_ticks = Some(*t);
            self.stamp_s = t.stamp_s;
            self.gyro_yaw_rad = 0.0;
            self.gyro_time_s = 0.0;
            self.remember();
            return Ok(self.pose);
        };
        let dt = t.stamp_s - prev.stamp_s;
        if dt <= 0.0 || !dt.is_finite() {
            return Err(OdometryError::NonMonotonic {
                stamp_s: t.stamp_s,
                previous_s: prev.stamp_s,
            });
        }
        let mpt = self.geom.meters_per_tick();
        let limit = (self.params.max_wheel_speed_mps * dt / mpt).ceil() as i64 + 1;
        let (dl_t, dr_t) = (t.left_ticks - prev.left_ticks, t.right_ticks - prev.right_ticks);
        for ticks in [dl_t, dr_t] {
            if ticks.abs() > limit {
                // Drop the glitch but re-anchor so the next interval is sane.
                self.last_ticks = Some(*t);
                self.stamp_s = t.stamp_s;
                self.gyro_yaw_rad = 0.0;
                self.gyro_time_s = 0.0;
                self.remember();
                return Err(OdometryError::TickJump {
                    stamp_s: t.stamp_s,
                    ticks,
                    limit,
                    dt_s: dt,
                });
            }
        }
        let (dl, dr) = (dl_t as f64 * mpt, dr_t as f64 * mpt);
        let ds = 0.5 * (dl + dr);
        let dyaw_wheels = (dr - dl) / self.geom.wheel_separation_m;
        let gyro_covered = self.gyro_time_s >= 0.5 * dt;
        let still = dl.abs() / dt < self.params.still_speed_mps && dr.abs() / dt < self.params.still_speed_mps;
        let dyaw = if still {
            if gyro_covered {
                // The gyro's residual rate while standing still is bias.
                let residual = self.gyro_yaw_rad / self.gyro_time_s;
                let k = (self.gyro_time_s / self.params.bias_time_constant_s).min(1.0);
                self.gyro_bias_radps += k * residual;
            }
            0.0
        } else if gyro_covered {
            // Scale the gyro's yaw to the wheel interval (samples need not align with it).
            let gyro = self.gyro_yaw_rad * (dt / self.gyro_time_s).min(2.0);
            if (gyro - dyaw_wheels).abs() > self.params.slip_threshold_rad {
                gyro
            } else {
                let w = self.params.gyro_yaw_weight;
                w * gyro + (1.0 - w) * dyaw_wheels
            }
        } else {
            dyaw_wheels
        };
        self.pose = arc_step(self.pose, ds, dyaw);
        self.last_ticks = Some(*t);
        self.stamp_s = t.stamp_s;
        self.gyro_yaw_rad = 0.0;
        self.gyro_time_s = 0.0;
        self.last_speed_mps = ds / dt;
        self.last_yaw_rate_radps = dyaw / dt;
        self.remember();
        Ok(self.pose)
    }
}

/// `pose` moved `ds_m` along its mid-interval heading while turning `dyaw_rad`.
fn arc_step(pose: Pose2, ds_m: f64, dyaw_rad: f64) -> Pose2 {
    let mid = pose.yaw_rad + 0.5 * dyaw_rad;
    Pose2::new(
        pose.x_m + ds_m * mid.cos(),
        pose.y_m + ds_m * mid.sin(),
        wrap_angle(pose.yaw_rad + dyaw_rad),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom() -> WheelGeometry {
        WheelGeometry::from_robot(&RobotConfig::default())
    }

    fn ticks(stamp_s: f64, l: f64, r: f64) -> WheelTicks {
        let g = geom();
        let tpm = 1.0 / g.meters_per_tick();
        WheelTicks {
            stamp_s,
            left_ticks: (l * tpm).round() as i64,
            right_ticks: (r * tpm).round() as i64,
        }
    }

    fn imu(stamp_s: f64, wz: f64) -> ImuSample {
        ImuSample {
            stamp_s,
            gyro_radps: [0.0, 0.0, wz],
            accel_mps2: [0.0, 0.0, 9.81],
        }
    }

    #[test]
    fn straight_drive_and_pure_rotation_from_ticks() {
        let mut o = WheelOdometry::new(geom(), OdometryParams::default());
        o.push_wheels(&ticks(0.0, 0.0, 0.0)).unwrap();
        for k in 1..=10 {
            o.push_wheels(&ticks(k as f64 * 0.1, 0.1 * k as f64, 0.1 * k as f64))
                .unwrap();
        }
        let p = o.pose();
        assert!(
            (p.x_m - 1.0).abs() < 1e-3 && p.y_m.abs() < 1e-9 && p.yaw_rad.abs() < 1e-9,
            "{p:?}"
        );
        // spin in place by a quarter turn (each wheel's arc is yaw * separation / 2), wheels only
        let arc = std::f64::consts::FRAC_PI_2 * geom().wheel_separation_m / 2.0;
        o.push_wheels(&ticks(2.0, 1.0 - arc, 1.0 + arc)).unwrap();
        let q = o.pose();
        assert!((q.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 2e-3, "{q:?}");
        assert!((q.x_m - 1.0).abs() < 1e-3);
        assert!(o.push_wheels(&ticks(2.0, 1.0, 1.0)).is_err());
    }

    #[test]
    fn gyro_carries_yaw_when_a_wheel_slips() {
        let mut o = WheelOdometry::new(geom(), OdometryParams::default());
        o.push_wheels(&ticks(0.0, 0.0, 0.0)).unwrap();
        // Robot goes straight (gyro reads 0) but the right wheel spins 5 cm extra (slip).
        for k in 0..=100 {
            o.push_imu(&imu(k as f64 * 0.01, 0.0));
        }
        o.push_wheels(&ticks(1.0, 0.2, 0.25)).unwrap();
        assert!(o.pose().yaw_rad.abs() < 1e-9, "{:?}", o.pose());
        // A real turn that both see: the result follows the gyro.
        for k in 101..=200 {
            o.push_imu(&imu(k as f64 * 0.01, 0.3));
        }
        o.push_wheels(&ticks(2.0, 0.4 - 0.0431, 0.45 + 0.0431)).unwrap();
        assert!((o.pose().yaw_rad - 0.3).abs() < 0.01, "{:?}", o.pose());
    }

    #[test]
    fn pose_at_a_frame_stamp_between_and_after_wheel_samples() {
        // Spinning in place at 1.5 rad/s: wheels at 50 Hz, gyro at 200 Hz.
        let rate = 1.5;
        let arc = |t: f64| rate * t * geom().wheel_separation_m / 2.0;
        let mut o = WheelOdometry::new(geom(), OdometryParams::default());
        let mut t_imu = 0.0;
        for k in 0..=10 {
            let t = k as f64 * 0.02;
            while t_imu <= t + 1e-9 {
                o.push_imu(&imu(t_imu, rate));
                t_imu += 0.005;
            }
            o.push_wheels(&ticks(t, -arc(t), arc(t))).unwrap();
        }
        // The gyro runs 15 ms past the last wheel sample (0.2 s): a frame at 0.214 s.
        while t_imu <= 0.215 {
            o.push_imu(&imu(t_imu, rate));
            t_imu += 0.005;
        }
        let newest = o.pose();
        assert!((newest.yaw_rad - 0.3).abs() < 2e-3, "{newest:?}");
        let ahead = o.pose_at(0.214);
        assert!((ahead.yaw_rad - rate * 0.214).abs() < 2e-3, "{ahead:?}");
        // Between two wheel samples: interpolated.
        let between = o.pose_at(0.13);
        assert!((between.yaw_rad - rate * 0.13).abs() < 2e-3, "{between:?}");
        // On a wheel stamp: that sample's pose.
        assert_eq!(o.pose_at(0.2), newest);
        // Far past the newest sample the motion is held at the extrapolation limit.
        let far = o.pose_at(5.0);
        assert!(
            (far.yaw_rad - (0.3 + rate * MAX_EXTRAPOLATION_S)).abs() < 2e-3,
            "{far:?}"
        );
        // Older than the history: the oldest kept pose; garbage stamps: the newest.
        assert_eq!(o.pose_at(-3.0).yaw_rad, 0.0);
        assert_eq!(o.pose_at(f64::NAN), newest);
    }

    #[test]
    fn driving_forward_the_pose_at_a_later_stamp_carries_the_wheel_speed() {
        let mut o = WheelOdometry::new(geom(), OdometryParams::default());
        for k in 0..=5 {
            let t = k as f64 * 0.02;
            o.push_wheels(&ticks(t, 0.25 * t, 0.25 * t)).unwrap();
        }
        let p = o.pose_at(0.11);
        assert!((p.x_m - 0.25 * 0.11).abs() < 1e-3 && p.y_m.abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn gyro_bias_is_learned_while_standing_still() {
        let mut o = WheelOdometry::new(
            geom(),
            OdometryParams {
                bias_time_constant_s: 1.0,
                ..Default::default()
            },
        );
        o.push_wheels(&ticks(0.0, 0.0, 0.0)).unwrap();
        let mut t = 0.0;
        for step in 1..=50 {
            for _ in 0..10 {
                t += 0.01;
                o.push_imu(&imu(t, 0.02));
            }
            o.push_wheels(&ticks(step as f64 * 0.1, 0.0, 0.0)).unwrap();
        }
        assert!((o.gyro_bias_radps() - 0.02).abs() < 1e-3, "{}", o.gyro_bias_radps());
        assert_eq!(o.pose().yaw_rad, 0.0);
    }
}
