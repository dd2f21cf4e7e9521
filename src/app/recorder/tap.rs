//! What the running stack hands the recorder, and the little state that takes: the same code
//! for the headless runner and the console's control task.
//!
//! [`StackTap`] turns the stack's outputs into [`RecordMsg`]s on a [`RecordSink`]: wheel ticks
//! and IMU samples as they arrive (and the wheel-odometry estimate integrated from them, which
//! gives the recording its `map -> odom` split), each decided depth frame when the
//! [`DepthGate`] admits it, and after each decision the telemetry snapshot (state, lanes,
//! command, transforms, path, map, modes) plus MORP's lanes as a laser scan. Everything here is
//! cheap: no serialization, no I/O, no copies of depth images (they travel as `Arc`s).

use std::sync::Arc;

use super::convert;
use super::session::{DepthGate, RecordSink, Sent};
use super::{RecordMsg, RecorderParams};
use crate::app::telemetry::{Command, LogLevel, LogLine, Telemetry};
use crate::config::Config;
use crate::hw::{DepthFrame, ImuSample, WheelTicks};
use crate::nav::geom::{Point2, Pose2};
use crate::nav::slam::odometry::{WheelGeometry, WheelOdometry};

/// Per-session recording state on the control side.
pub struct StackTap {
    params: RecorderParams,
    depth_gate: DepthGate,
    odometry: WheelOdometry,
    hfov_rad: f64,
    path: PathPoses,
    /// Messages not queued because the queue was full or the recorder had stopped.
    pub lost: u64,
}

impl StackTap {
    pub fn new(cfg: &Config, params: &RecorderParams) -> Self {
        Self {
            params: params.clone(),
            depth_gate: DepthGate::default(),
            odometry: WheelOdometry::new(WheelGeometry::from_robot(&cfg.robot), cfg.slam.odometry.clone()),
            hfov_rad: cfg.camera.hfov_deg.to_radians(),
            path: PathPoses::default(),
            lost: 0,
        }
    }

    fn send(&mut self, sink: &RecordSink, msg: RecordMsg) {
        if sink.send(msg) != Sent::Queued {
            self.lost += 1;
        }
    }

    /// The wheel-odometry estimate `odom_from_base` so far.
    pub fn odometry(&self) -> Pose2 {
        self.odometry.pose()
    }

    pub fn on_wheels(&mut self, sink: &RecordSink, w: &WheelTicks) {
        self.send(sink, RecordMsg::Wheels(*w));
        // A rejected sample (a tick glitch, a clock step) leaves the estimate where it was; the
        // raw ticks are recorded either way.
        if let Ok(odom_from_base) = self.odometry.push_wheels(w) {
            self.send(
                sink,
                RecordMsg::Odometry {
                    stamp_s: w.stamp_s,
                    odom_from_base,
                },
            );
        }
    }

    pub fn on_imu(&mut self, sink: &RecordSink, s: &ImuSample) {
        self.odometry.push_imu(s);
        self.send(sink, RecordMsg::Imu(*s));
    }

    /// A frame the control loop decided on; queued only when the recorder would keep it.
    pub fn on_frame(&mut self, sink: &RecordSink, frame: &Arc<DepthFrame>) {
        if self.depth_gate.admit(&self.params, frame.stamp_s) {
            self.send(sink, RecordMsg::Depth(frame.clone()));
        }
    }

    /// Like [`Self::on_frame`] for a borrowed frame: copies it only when admitted.
    pub fn on_frame_ref(&mut self, sink: &RecordSink, frame: &DepthFrame) {
        if self.depth_gate.admit(&self.params, frame.stamp_s) {
            self.send(sink, RecordMsg::Depth(Arc::new(frame.clone())));
        }
    }

    /// See [`PathPoses::poses`].
    pub fn path(&mut self, path: &[Point2<f64>]) -> Arc<Vec<Pose2>> {
        self.path.poses(path)
    }

    /// After a decision: the telemetry snapshot and MORP's lanes as `/scan`.
    pub fn on_decision(&mut self, sink: &RecordSink, t: Telemetry) {
        let (start, end, ranges_m) = convert::lanes_scan(&t.lanes, self.hfov_rad);
        let stamp_s = t.stamp_s;
        self.send(sink, RecordMsg::Telemetry(Box::new(t)));
        self.send(
            sink,
            RecordMsg::Scan {
                stamp_s,
                start_angle_rad: start,
                end_angle_rad: end,
                ranges_m,
            },
        );
    }

    pub fn on_operator(&mut self, sink: &RecordSink, stamp_s: f64, cmd: &Command) {
        self.send(
            sink,
            RecordMsg::Operator {
                stamp_s,
                cmd: cmd.clone(),
            },
        );
    }

    pub fn log(&mut self, sink: &RecordSink, stamp_s: f64, level: LogLevel, text: impl Into<String>) {
        let line = LogLine {
            stamp_s,
            level,
            text: text.into(),
        };
        self.send(sink, RecordMsg::Log(line));
    }
}

/// The stack's global path (points) as poses in `map`, rebuilt only when the path changed: the
/// recorder writes the path on change, and an unchanged `Arc` costs it one pointer compare.
#[derive(Debug, Clone, Default)]
pub struct PathPoses {
    src: Vec<Point2<f64>>,
    poses: Arc<Vec<Pose2>>,
}

impl PathPoses {
    /// Poses headed towards the next waypoint (the last keeps its predecessor's heading).
    pub fn poses(&mut self, path: &[Point2<f64>]) -> Arc<Vec<Pose2>> {
        if self.src.as_slice() != path {
            self.src = path.to_vec();
            let n = path.len();
            let poses = (0..n)
                .map(|i| {
                    let (a, b) = if i + 1 < n {
                        (path[i], path[i + 1])
                    } else if n >= 2 {
                        (path[n - 2], path[n - 1])
                    } else {
                        (path[i], path[i])
                    };
                    let yaw = if a == b { 0.0 } else { (b.y - a.y).atan2(b.x - a.x) };
                    Pose2::new(path[i].x, path[i].y, yaw)
                })
                .collect();
            self.poses = Arc::new(poses);
        }
        self.poses.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_path_is_rebuilt_only_on_change_and_headed_along_itself() {
        let mut tap = StackTap::new(&Config::default(), &RecorderParams::default());
        let p = vec![Point2::new(0.0, 0.0), Point2::new(0.0, 1.0), Point2::new(1.0, 1.0)];
        let a = tap.path(&p);
        let b = tap.path(&p);
        assert!(Arc::ptr_eq(&a, &b), "unchanged path must be the same Arc");
        let yaws: Vec<f64> = a.iter().map(|q| q.yaw_rad).collect();
        assert_eq!(yaws, vec![std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        let c = tap.path(&p[..2]);
        assert!(!Arc::ptr_eq(&a, &c) && c.len() == 2);
        assert!(tap.path(&[]).is_empty());
    }
}
