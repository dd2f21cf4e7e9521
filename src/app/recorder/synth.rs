//! A synthetic session for tests, the Python cross-check and the benchmark: the simulated body
//! ([`crate::hw::sim::robot::RobotBody`]) drives an arc while every recorder input is produced
//! the way the control loop will produce it (telemetry, lanes, commands, odometry, depth, wheel
//! ticks, IMU, a growing map, a path, a virtual scan, operator actions, bookmarks, log lines).

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{Recorder, RecorderError};
use crate::app::telemetry::{Command, Commander, LaneStop, LaneView, LogLevel, LogLine, TaskRate, Telemetry};
use crate::config::{CameraConfig, RobotConfig};
use crate::hw::sim::robot::{BatteryConfig, RobotBody, RobotNoiseConfig};
use crate::hw::{DepthFrame, ImuSample, VelocityCommand, WheelTicks};
use crate::nav::depth::DepthImage;
use crate::nav::geom::Pose2;
use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};

/// A small depth frame (`width x height`) of a wall `wall_m` ahead with an invalid border row.
pub fn depth_frame(stamp_s: f64, width: usize, height: usize, wall_m: f32) -> DepthFrame {
    let cam = CameraConfig {
        width_px: width,
        height_px: height,
        ..CameraConfig::default()
    };
    let mut data = vec![wall_m; width * height];
    for d in data.iter_mut().take(width) {
        *d = 0.0;
    }
    let image = DepthImage::from_vec(width, height, data).unwrap_or_else(|_| DepthImage::new_invalid(width, height));
    DepthFrame {
        stamp_s,
        image,
        intrinsics: cam.intrinsics(),
        mount: cam.mount(),
    }
}

/// Five lanes ahead with ranges that vary over time.
pub fn lanes(stamp_s: f64) -> Vec<LaneView> {
    (0..5)
        .map(|i| LaneView {
            range_m: 1.0 + 0.5 * i as f64 + 0.1 * (stamp_s + i as f64).sin(),
            lateral_m: 0.2 * (i as f64 - 2.0),
            stop: if i == 2 { LaneStop::Obstacle } else { LaneStop::Free },
            column_px: 100.0 + 150.0 * i as f64,
            row_px: 300.0,
        })
        .collect()
}

/// A finished synthetic recording in `dir` ([`drive`] for `seconds` at 20 Hz with 32x24 depth,
/// no fsync): its path and the poses recorded. The fixture of the replay and demonstration tests.
pub fn recording(dir: &std::path::Path, seconds: f64) -> Result<(std::path::PathBuf, Vec<Pose2>), RecorderError> {
    let params = super::RecorderParams {
        fsync: false,
        ..super::RecorderParams::default()
    };
    let mut rec = Recorder::create(dir, &super::SessionMeta::default(), &params)?;
    let poses = drive(&mut rec, seconds, 20.0, (32, 24))?;
    let path = rec.path().to_path_buf();
    rec.finish()?;
    Ok((path, poses))
}

/// Drives `seconds` of session at `rate_hz` control steps and returns the estimated poses
/// recorded (one per telemetry). Depth frames arrive every step (the recorder throttles them),
/// the map changes every half second, the path every two seconds; there is a bookmark at 1 s.
pub fn drive(
    rec: &mut Recorder,
    seconds: f64,
    rate_hz: f64,
    depth_px: (usize, usize),
) -> Result<Vec<Pose2>, RecorderError> {
    let robot = RobotConfig::default();
    let noise = RobotNoiseConfig::ideal();
    let battery = BatteryConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut body = RobotBody::new(Pose2::new(0.5, 0.5, 0.0), &battery);
    let cmd = VelocityCommand::new(0.2, 0.3);
    let dt = 1.0 / rate_hz;
    let steps = (seconds * rate_hz).round() as usize;
    let mut grid = OccupancyGrid::new(MapLimits::new(40, 30, 0.05, 0.0, 0.0), CellState::Unknown);
    let mut map = Arc::new(grid.clone());
    let mut map_revision = 0u64;
    let mut path = Arc::new(vec![Pose2::new(0.5, 0.5, 0.0), Pose2::new(1.5, 1.0, 0.5)]);
    let goal = Pose2::new(1.5, 1.0, 0.5);
    let mut poses = Vec::with_capacity(steps);
    let mut tele = Telemetry::empty("sim");
    tele.goal = Some(goal);
    tele.rates = vec![TaskRate {
        name: "control".into(),
        target_hz: rate_hz,
        achieved_hz: rate_hz,
        staleness_s: 0.0,
        history_hz: vec![rate_hz],
    }];
    rec.write_operator(0.0, &Command::SetGoal(goal))?;
    rec.write_log(&LogLine {
        stamp_s: 0.0,
        level: LogLevel::Info,
        text: "session start".into(),
    })?;
    for k in 0..steps {
        let t = (k + 1) as f64 * dt;
        body.set_command(cmd, &robot);
        body.step(dt, &robot, &noise, &battery, &mut rng);
        let pose = body.pose;
        let ticks = body.encoder_ticks();
        rec.write_wheels(&WheelTicks {
            stamp_s: t,
            left_ticks: ticks[0],
            right_ticks: ticks[1],
        })?;
        rec.write_imu(&ImuSample {
            stamp_s: t,
            gyro_radps: [0.0, 0.0, cmd.angular_radps],
            accel_mps2: [0.0, 0.0, 9.81],
        })?;
        // Odometry drifts from the estimate by a slowly growing offset, so map -> odom is not
        // the identity.
        let odom = Pose2::new(pose.x_m - 0.01 * t, pose.y_m, pose.yaw_rad);
        rec.write_odometry(t, odom)?;
        rec.write_depth(&depth_frame(t, depth_px.0, depth_px.1, 2.0 + 0.1 * (t as f32).sin()))?;
        if k % ((0.5 * rate_hz) as usize).max(1) == 0 {
            if let Some(c) = grid.limits().cell_of(pose.position()) {
                grid.set(c, CellState::Free);
            }
            grid.set(Cell::new(k % 40, 29), CellState::Occupied);
            map_revision += 1;
            map = Arc::new(grid.clone());
        }
        if k % ((2.0 * rate_hz) as usize).max(1) == 0 {
            let mut p = (*path).clone();
            p.insert(0, pose);
            path = Arc::new(p);
        }
        tele.stamp_s = t;
        tele.pose = pose;
        tele.true_pose = Some(pose);
        tele.velocity = body.velocity(&robot);
        tele.command = cmd;
        tele.commander = if t < seconds / 2.0 {
            Commander::Teleop
        } else {
            Commander::MorpRb
        };
        tele.battery_v = Some(body.battery_voltage_v(&battery));
        tele.path = path.clone();
        tele.map = Some(map.clone());
        tele.map_revision = map_revision;
        tele.lanes = lanes(t);
        tele.distance_remaining_m = Some(pose.distance_to(&goal));
        rec.write_telemetry(&tele)?;
        let ranges: Vec<f64> = tele.lanes.iter().map(|l| l.range_m).collect();
        rec.write_scan(t, -0.4, 0.4, &ranges)?;
        if (t - 1.0).abs() < dt / 2.0 {
            rec.write_operator(t, &Command::Bookmark("doorway".into()))?;
        }
        poses.push(pose);
    }
    Ok(poses)
}
