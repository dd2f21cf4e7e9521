//! Pure conversions from dpoom's types to the JSON messages of the recording's schemas.
//!
//! No I/O here: each function takes plain data and returns a serde value that serializes to one
//! message of [`super::schema`]. Times are robot/sim clock seconds turned into nanoseconds.

use base64::Engine as _;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::app::telemetry::{Blocker, Command, Commander, LaneStop, LaneView, LocalPolicyKind, LogLevel, SlamMode};
use crate::hw::VelocityCommand;
use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::geom::Pose2;
use crate::nav::grid::{CellState, OccupancyGrid};

/// Frame names (REP-105 plus the camera).
pub const MAP_FRAME: &str = "map";
pub const ODOM_FRAME: &str = "odom";
pub const BASE_FRAME: &str = "base_link";
pub const CAMERA_FRAME: &str = "camera_link";
pub const OPTICAL_FRAME: &str = "camera_optical";

/// A stamp in seconds that is not a valid message time.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("stamp {stamp_s} s is not a valid recording time (must be finite, >= 0 and < 2^64 ns)")]
pub struct BadStamp {
    pub stamp_s: f64,
}

/// Seconds to MCAP log time in nanoseconds.
pub fn stamp_to_ns(stamp_s: f64) -> Result<u64, BadStamp> {
    let ns = (stamp_s * 1e9).round();
    if stamp_s.is_finite() && (0.0..1.8e19).contains(&ns) {
        Ok(ns as u64)
    } else {
        Err(BadStamp { stamp_s })
    }
}

/// Foxglove `time`: `{sec, nsec}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: u64,
    pub nsec: u32,
}

impl Time {
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
    pub fn to_ns(self) -> u64 {
        self.sec * 1_000_000_000 + self.nsec as u64
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quaternion {
    pub const IDENTITY: Quaternion = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    pub fn from_yaw(yaw_rad: f64) -> Self {
        let (s, c) = (yaw_rad / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }

    /// A rotation about +y; positive pitch turns +x towards -z (looks down).
    pub fn from_pitch(pitch_rad: f64) -> Self {
        let (s, c) = (pitch_rad / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: s,
            z: 0.0,
            w: c,
        }
    }

    /// The heading of the rotated x axis in the x-y plane.
    pub fn yaw_rad(&self) -> f64 {
        (2.0 * (self.w * self.z + self.x * self.y)).atan2(1.0 - 2.0 * (self.y * self.y + self.z * self.z))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

impl Pose {
    pub fn from_pose2(p: &Pose2) -> Self {
        Self {
            position: Vector3 {
                x: p.x_m,
                y: p.y_m,
                z: 0.0,
            },
            orientation: Quaternion::from_yaw(p.yaw_rad),
        }
    }
    pub fn to_pose2(&self) -> Pose2 {
        Pose2::new(self.position.x, self.position.y, self.orientation.yaw_rad())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTransform {
    pub timestamp: Time,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

impl FrameTransform {
    pub fn planar(t: Time, parent: &str, child: &str, parent_from_child: &Pose2) -> Self {
        let p = Pose::from_pose2(parent_from_child);
        Self {
            timestamp: t,
            parent_frame_id: parent.into(),
            child_frame_id: child.into(),
            translation: p.position,
            rotation: p.orientation,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTransforms {
    pub transforms: Vec<FrameTransform>,
}

/// The camera's two frames below `base_link`: the mount (x forward, pitched down) and the optical
/// frame (x right, y down, z forward) that the depth image lives in.
pub fn camera_transforms(t: Time, mount: &CameraMount) -> [FrameTransform; 2] {
    // link_from_optical: optical z -> link x, optical x -> link -y, optical y -> link -z (the
    // REP-103 optical convention, rpy = (-90, 0, -90) degrees).
    [
        FrameTransform {
            timestamp: t,
            parent_frame_id: BASE_FRAME.into(),
            child_frame_id: CAMERA_FRAME.into(),
            translation: Vector3 {
                x: mount.forward_m,
                y: mount.lateral_m,
                z: mount.height_m,
            },
            rotation: Quaternion::from_pitch(mount.pitch_down_rad),
        },
        FrameTransform {
            timestamp: t,
            parent_frame_id: CAMERA_FRAME.into(),
            child_frame_id: OPTICAL_FRAME.into(),
            translation: Vector3 { x: 0.0, y: 0.0, z: 0.0 },
            rotation: Quaternion {
                x: -0.5,
                y: 0.5,
                z: -0.5,
                w: 0.5,
            },
        },
    ]
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseInFrame {
    pub timestamp: Time,
    pub frame_id: String,
    pub pose: Pose,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PosesInFrame {
    pub timestamp: Time,
    pub frame_id: String,
    pub poses: Vec<Pose>,
}

/// Grid cell values in the ROS occupancy convention, which Foxglove's "map" colour mode expects.
pub fn occupancy_value(state: CellState) -> i8 {
    match state {
        CellState::Free => 0,
        CellState::Occupied => 100,
        CellState::Unknown => -1,
    }
}

/// `foxglove.Grid` of one INT8 field `occupancy` (0 free, 100 occupied, -1 unknown). Row 0 is the
/// lowest y, as in [`OccupancyGrid`] and in Foxglove's grid.
pub fn grid_message(t: Time, grid: &OccupancyGrid) -> Value {
    let lim = grid.limits();
    let bytes: Vec<u8> = grid.cells().iter().map(|c| occupancy_value(*c) as u8).collect();
    json!({
        "timestamp": t,
        "frame_id": MAP_FRAME,
        "pose": Pose::from_pose2(&Pose2::new(lim.origin_x_m, lim.origin_y_m, 0.0)),
        "column_count": lim.width,
        "cell_size": {"x": lim.resolution_m, "y": lim.resolution_m},
        "row_stride": lim.width,
        "cell_stride": 1,
        // foxglove.NumericType INT8 = 2
        "fields": [{"name": "occupancy", "offset": 0, "type": 2}],
        "data": base64::engine::general_purpose::STANDARD.encode(&bytes),
    })
}

/// `foxglove.LaserScan` in `base_link` at its origin. Non-finite ranges ("no return") are written
/// as 0 because JSON has no infinity; Foxglove then draws them at the scan origin.
pub fn scan_message(t: Time, start_angle_rad: f64, end_angle_rad: f64, ranges_m: &[f64]) -> Value {
    let ranges: Vec<f64> = ranges_m.iter().map(|r| if r.is_finite() { *r } else { 0.0 }).collect();
    json!({
        "timestamp": t,
        "frame_id": BASE_FRAME,
        "pose": Pose::from_pose2(&Pose2::IDENTITY),
        "start_angle": start_angle_rad,
        "end_angle": end_angle_rad,
        "ranges": ranges,
        "intensities": [],
    })
}

/// How depth frames are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthEncoding {
    /// `16UC1`: unsigned millimetres, 0 invalid (the D435's native unit at its default scale).
    #[serde(rename = "16UC1")]
    Mm16,
    /// `32FC1`: float metres, 0 invalid.
    #[serde(rename = "32FC1")]
    F32,
}

impl DepthEncoding {
    pub fn name(self) -> &'static str {
        match self {
            DepthEncoding::Mm16 => "16UC1",
            DepthEncoding::F32 => "32FC1",
        }
    }
    fn bytes_per_pixel(self) -> usize {
        match self {
            DepthEncoding::Mm16 => 2,
            DepthEncoding::F32 => 4,
        }
    }
}

/// A depth image downsampled by an integer factor: each output pixel is the source pixel at the
/// centre of its `factor x factor` block (a plain subsample, so every stored value was measured;
/// averaging would invent depths at object edges). Returns the packed little-endian bytes, the
/// output width and height.
pub fn downsample_depth(image: &DepthImage, factor: usize, encoding: DepthEncoding) -> (Vec<u8>, usize, usize) {
    let f = factor.max(1);
    let (w, h) = (image.width() / f, image.height() / f);
    let mut out = Vec::with_capacity(w * h * encoding.bytes_per_pixel());
    let data = image.data_m();
    let off = f / 2;
    for v in 0..h {
        let row = &data[(v * f + off) * image.width()..];
        for u in 0..w {
            let d = row[u * f + off];
            let valid = d > 0.0 && d.is_finite();
            match encoding {
                DepthEncoding::Mm16 => {
                    let mm = if valid {
                        (d as f64 * 1000.0).round().min(u16::MAX as f64) as u16
                    } else {
                        0
                    };
                    out.extend_from_slice(&mm.to_le_bytes());
                }
                DepthEncoding::F32 => out.extend_from_slice(&(if valid { d } else { 0.0 }).to_le_bytes()),
            }
        }
    }
    (out, w, h)
}

/// `foxglove.RawImage` of a downsampled depth frame in the optical frame.
pub fn depth_message(t: Time, image: &DepthImage, factor: usize, encoding: DepthEncoding) -> Value {
    let (bytes, w, h) = downsample_depth(image, factor, encoding);
    json!({
        "timestamp": t,
        "frame_id": OPTICAL_FRAME,
        "width": w,
        "height": h,
        "encoding": encoding.name(),
        "step": w * encoding.bytes_per_pixel(),
        "data": base64::engine::general_purpose::STANDARD.encode(&bytes),
    })
}

/// `foxglove.CameraCalibration` of the downsampled image (no distortion: the D435 depth stream is
/// rectified).
pub fn calibration_message(t: Time, intr: &Intrinsics, factor: usize) -> Value {
    let f = factor.max(1);
    let (w, h) = (intr.width / f, intr.height / f);
    // The subsample keeps pixel (u*f + f/2) as output pixel u: x_out = (x_in - f/2) / f.
    let off = (f / 2) as f64;
    let (fx, fy) = (intr.fx / f as f64, intr.fy / f as f64);
    let (cx, cy) = ((intr.cx - off) / f as f64, (intr.cy - off) / f as f64);
    json!({
        "timestamp": t,
        "frame_id": OPTICAL_FRAME,
        "width": w,
        "height": h,
        "distortion_model": "plumb_bob",
        "D": [0.0, 0.0, 0.0, 0.0, 0.0],
        "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    })
}

/// foxglove.LogLevel numbers.
pub fn log_level(level: LogLevel) -> u8 {
    match level {
        LogLevel::Debug => 1,
        LogLevel::Info => 2,
        LogLevel::Warn => 3,
        LogLevel::Error => 4,
    }
}

pub fn commander_name(c: Commander) -> &'static str {
    match c {
        Commander::Idle => "idle",
        Commander::Teleop => "teleop",
        Commander::PathFollower => "path_follower",
        Commander::MorpRb => "morp_rb",
        Commander::MorpIl => "morp_il",
    }
}

pub fn policy_name(p: LocalPolicyKind) -> &'static str {
    match p {
        LocalPolicyKind::Rb => "rb",
        LocalPolicyKind::Il => "il",
    }
}

pub fn slam_mode_name(m: SlamMode) -> &'static str {
    match m {
        SlamMode::Mapping => "mapping",
        SlamMode::Localization => "localization",
    }
}

pub fn lane_stop_name(s: LaneStop) -> &'static str {
    match s {
        LaneStop::Obstacle => "obstacle",
        LaneStop::Drop => "drop",
        LaneStop::Invalid => "invalid",
        LaneStop::Free => "free",
    }
}

/// The inverse of [`commander_name`].
pub fn parse_commander(s: &str) -> Option<Commander> {
    [
        Commander::Idle,
        Commander::Teleop,
        Commander::PathFollower,
        Commander::MorpRb,
        Commander::MorpIl,
    ]
    .into_iter()
    .find(|c| commander_name(*c) == s)
}

/// The inverse of [`policy_name`].
pub fn parse_policy(s: &str) -> Option<LocalPolicyKind> {
    [LocalPolicyKind::Rb, LocalPolicyKind::Il]
        .into_iter()
        .find(|p| policy_name(*p) == s)
}

/// The inverse of [`slam_mode_name`].
pub fn parse_slam_mode(s: &str) -> Option<SlamMode> {
    [SlamMode::Mapping, SlamMode::Localization]
        .into_iter()
        .find(|m| slam_mode_name(*m) == s)
}

/// The inverse of [`lane_stop_name`].
pub fn parse_lane_stop(s: &str) -> Option<LaneStop> {
    [LaneStop::Obstacle, LaneStop::Drop, LaneStop::Invalid, LaneStop::Free]
        .into_iter()
        .find(|l| lane_stop_name(*l) == s)
}

/// The inverse of [`blocker_value`]'s `kind` and `detail`.
pub fn parse_blocker(kind: &str, detail: &str) -> Option<Blocker> {
    Some(match kind {
        "none" => Blocker::None,
        "no_goal" => Blocker::NoGoal,
        "estop" => Blocker::EStop,
        "goal_reached" => Blocker::GoalReached,
        "localization_lost" => Blocker::LocalizationLost,
        "blocked" => Blocker::Blocked,
        "no_path" => Blocker::NoPath(detail.to_string()),
        "battery_low" => Blocker::BatteryLow,
        "fault" => Blocker::Fault(detail.to_string()),
        _ => return None,
    })
}

/// The inverse of [`occupancy_value`] (any other value reads as unknown).
pub fn parse_occupancy(v: i8) -> CellState {
    match v {
        0 => CellState::Free,
        100 => CellState::Occupied,
        _ => CellState::Unknown,
    }
}

pub fn blocker_value(b: &Blocker) -> Value {
    let (kind, detail) = match b {
        Blocker::None => ("none", ""),
        Blocker::NoGoal => ("no_goal", ""),
        Blocker::EStop => ("estop", ""),
        Blocker::GoalReached => ("goal_reached", ""),
        Blocker::LocalizationLost => ("localization_lost", ""),
        Blocker::Blocked => ("blocked", ""),
        Blocker::NoPath(why) => ("no_path", why.as_str()),
        Blocker::BatteryLow => ("battery_low", ""),
        Blocker::Fault(why) => ("fault", why.as_str()),
    };
    json!({"kind": kind, "detail": detail, "text": b.describe()})
}

pub fn pose2_value(p: &Pose2) -> Value {
    json!({"x_m": p.x_m, "y_m": p.y_m, "yaw_rad": p.yaw_rad})
}

pub fn velocity_value(v: &VelocityCommand) -> Value {
    json!({"linear_mps": v.linear_mps, "angular_radps": v.angular_radps})
}

/// The goal as the robot sees it: `base_from_goal` plus its distance and bearing. This is the
/// "state relative to the goal" an imitation-learning policy is trained on.
pub fn goal_in_base_value(map_from_base: &Pose2, goal: &Pose2) -> Value {
    let g = map_from_base.between(goal);
    json!({
        "x_m": g.x_m,
        "y_m": g.y_m,
        "yaw_rad": g.yaw_rad,
        "distance_m": g.x_m.hypot(g.y_m),
        "bearing_rad": g.y_m.atan2(g.x_m),
    })
}

/// Angular resolution of [`lanes_scan`], radians (0.5 degrees).
pub const LANE_SCAN_STEP_RAD: f64 = std::f64::consts::PI / 360.0;

/// MORP's lane dead-ends as a planar scan in `base_link` (what the recording shows as
/// `/scan`): beams every [`LANE_SCAN_STEP_RAD`] across `fov_rad` centred on +x, each holding
/// the nearest dead-end (`hypot(range, lateral)`) whose bearing falls in it, 0 ("no return")
/// elsewhere. A lane's point is drawn at its beam's bearing, so it is off by at most half a
/// step (1.3 cm at 3 m); a `foxglove.LaserScan` has only equally spaced beams, and lanes are
/// equally spaced sideways, not in bearing. Returns `(start_angle_rad, end_angle_rad, ranges)`.
pub fn lanes_scan(lanes: &[LaneView], fov_rad: f64) -> (f64, f64, Vec<f64>) {
    let half = (fov_rad.abs() / 2.0).min(std::f64::consts::PI);
    let beams = ((2.0 * half / LANE_SCAN_STEP_RAD).round() as usize).max(1);
    let start = -(beams as f64) * LANE_SCAN_STEP_RAD / 2.0;
    let mut ranges = vec![0.0f64; beams];
    for l in lanes {
        let r = l.range_m.hypot(l.lateral_m);
        if !(r.is_finite() && r > 0.0) {
            continue;
        }
        let k = ((l.lateral_m.atan2(l.range_m) - start) / LANE_SCAN_STEP_RAD).floor();
        if k >= 0.0 && (k as usize) < beams {
            let slot = &mut ranges[k as usize];
            if *slot == 0.0 || r < *slot {
                *slot = r;
            }
        }
    }
    // end_angle is the last beam's bearing (Foxglove spaces beams (end - start) / (n - 1)).
    let end = start + (beams.saturating_sub(1)) as f64 * LANE_SCAN_STEP_RAD;
    // Beam k covers [start + k step, start + (k+1) step): shift to the centres.
    let c = LANE_SCAN_STEP_RAD / 2.0;
    (start + c, end + c, ranges)
}

pub fn lanes_value(t: Time, lanes: &[LaneView]) -> Value {
    let lanes: Vec<Value> = lanes
        .iter()
        .map(|l| {
            json!({
                "range_m": finite_or_zero(l.range_m),
                "lateral_m": finite_or_zero(l.lateral_m),
                "stop": lane_stop_name(l.stop),
                "column_px": finite_or_zero(l.column_px),
                "row_px": finite_or_zero(l.row_px),
            })
        })
        .collect();
    json!({"timestamp": t, "lanes": lanes})
}

/// JSON has no NaN or infinity: such values would be written as `null` and break the schema.
pub fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// An operator command as `{action, args}`; `args` is the command's own serde form.
pub fn operator_value(t: Time, cmd: &Command) -> Value {
    let action = match cmd {
        Command::EStop(_) => "estop",
        Command::Teleop(_) => "teleop",
        Command::SetGoal(_) => "set_goal",
        Command::CancelGoal => "cancel_goal",
        Command::SetLocalPolicy(_) => "set_local_policy",
        Command::SetSlamMode(_) => "set_slam_mode",
        Command::SetInitialPose(_) => "set_initial_pose",
        Command::SetMaxStepMm(_) => "set_max_step_mm",
        Command::SetRecording(_) => "set_recording",
        Command::Bookmark(_) => "bookmark",
        Command::Quit => "quit",
    };
    let args = serde_json::to_value(cmd).unwrap_or(Value::Null);
    json!({"timestamp": t, "action": action, "args": args})
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::grid::MapLimits;

    #[test]
    fn names_parse_back_to_what_they_name() {
        for c in [
            Commander::Idle,
            Commander::Teleop,
            Commander::PathFollower,
            Commander::MorpRb,
            Commander::MorpIl,
        ] {
            assert_eq!(parse_commander(commander_name(c)), Some(c));
        }
        for p in [LocalPolicyKind::Rb, LocalPolicyKind::Il] {
            assert_eq!(parse_policy(policy_name(p)), Some(p));
        }
        for m in [SlamMode::Mapping, SlamMode::Localization] {
            assert_eq!(parse_slam_mode(slam_mode_name(m)), Some(m));
        }
        for l in [LaneStop::Obstacle, LaneStop::Drop, LaneStop::Invalid, LaneStop::Free] {
            assert_eq!(parse_lane_stop(lane_stop_name(l)), Some(l));
        }
        for b in [
            Blocker::None,
            Blocker::NoGoal,
            Blocker::EStop,
            Blocker::GoalReached,
            Blocker::LocalizationLost,
            Blocker::Blocked,
            Blocker::NoPath("wall".into()),
            Blocker::BatteryLow,
            Blocker::Fault("motor".into()),
        ] {
            let v = blocker_value(&b);
            let parsed = parse_blocker(v["kind"].as_str().unwrap(), v["detail"].as_str().unwrap());
            assert_eq!(parsed, Some(b));
        }
        for c in [CellState::Free, CellState::Occupied, CellState::Unknown] {
            assert_eq!(parse_occupancy(occupancy_value(c)), c);
        }
        assert_eq!(parse_commander("nobody"), None);
        assert_eq!(parse_blocker("weird", ""), None);
    }

    #[test]
    fn lane_scan_puts_each_lane_in_its_bearing_beam() {
        let lane = |range_m: f64, lateral_m: f64| LaneView {
            range_m,
            lateral_m,
            stop: LaneStop::Obstacle,
            column_px: 0.0,
            row_px: 0.0,
        };
        // 1 m ahead, and 1 m ahead 1 m to the left (45 degrees), plus a nearer one in the same
        // beam as the first and one outside the field of view.
        let lanes = [lane(1.0, 0.0), lane(1.0, 1.0), lane(0.5, 0.001), lane(-1.0, 0.0)];
        let (start, end, ranges) = lanes_scan(&lanes, 100f64.to_radians());
        assert_eq!(ranges.len(), 200);
        let step = (end - start) / (ranges.len() - 1) as f64;
        assert!((step - LANE_SCAN_STEP_RAD).abs() < 1e-12);
        let hits: Vec<(f64, f64)> = ranges
            .iter()
            .enumerate()
            .filter(|(_, r)| **r > 0.0)
            .map(|(k, r)| (start + k as f64 * step, *r))
            .collect();
        assert_eq!(hits.len(), 2, "{hits:?}");
        assert!(
            hits[0].0.abs() <= step / 2.0 && (hits[0].1 - 0.5).abs() < 1e-5,
            "{hits:?}"
        );
        // 45 degrees lies on a beam edge: either neighbour is right.
        assert!((hits[1].0 - std::f64::consts::FRAC_PI_4).abs() <= step / 2.0 + 1e-9);
        assert!((hits[1].1 - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn stamps_round_to_nanoseconds_and_reject_bad_values() {
        assert_eq!(stamp_to_ns(1.5).unwrap(), 1_500_000_000);
        assert_eq!(stamp_to_ns(0.0).unwrap(), 0);
        assert!(stamp_to_ns(-0.1).is_err());
        assert!(stamp_to_ns(f64::NAN).is_err());
        assert!(stamp_to_ns(f64::INFINITY).is_err());
        let t = Time::from_ns(12_345_678_901);
        assert_eq!((t.sec, t.nsec), (12, 345_678_901));
        assert_eq!(t.to_ns(), 12_345_678_901);
    }

    #[test]
    fn yaw_survives_the_quaternion() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 2.0, std::f64::consts::PI] {
            let q = Quaternion::from_yaw(yaw);
            assert!((crate::nav::geom::wrap_angle(q.yaw_rad() - yaw)).abs() < 1e-12, "{yaw}");
        }
    }

    #[test]
    fn optical_frame_rotation_maps_optical_axes_onto_the_link() {
        // Rotate optical z (forward) and y (down) by the camera_link -> camera_optical quaternion.
        let [_, optical] = camera_transforms(
            Time::from_ns(0),
            &CameraMount {
                height_m: 0.1,
                forward_m: 0.0,
                lateral_m: 0.0,
                pitch_down_rad: 0.0,
            },
        );
        let q = optical.rotation;
        let rot = |v: [f64; 3]| -> [f64; 3] {
            // v' = q v q*, expanded
            let (x, y, z, w) = (q.x, q.y, q.z, q.w);
            let t = [
                2.0 * (y * v[2] - z * v[1]),
                2.0 * (z * v[0] - x * v[2]),
                2.0 * (x * v[1] - y * v[0]),
            ];
            [
                v[0] + w * t[0] + (y * t[2] - z * t[1]),
                v[1] + w * t[1] + (z * t[0] - x * t[2]),
                v[2] + w * t[2] + (x * t[1] - y * t[0]),
            ]
        };
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-12);
        assert!(close(rot([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0]), "optical z is link x");
        assert!(close(rot([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]), "optical x is link -y");
        assert!(close(rot([0.0, 1.0, 0.0]), [0.0, 0.0, -1.0]), "optical y is link -z");
    }

    #[test]
    fn grid_bytes_follow_the_ros_convention_row_zero_lowest() {
        let lim = MapLimits::new(2, 2, 0.5, -1.0, 2.0);
        let g = OccupancyGrid::from_cells(
            lim,
            vec![
                CellState::Free,
                CellState::Occupied,
                CellState::Unknown,
                CellState::Free,
            ],
        )
        .unwrap();
        let m = grid_message(Time::from_ns(0), &g);
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(m["data"].as_str().unwrap())
            .unwrap();
        assert_eq!(bytes, vec![0, 100, 0xff, 0]);
        assert_eq!(m["column_count"], 2);
        assert_eq!(m["pose"]["position"]["x"], -1.0);
        assert_eq!(m["cell_size"]["y"], 0.5);
    }

    #[test]
    fn depth_subsample_keeps_block_centres_in_both_encodings() {
        // 4x2 image, factor 2: centres are (1,1) and (3,1).
        let img = DepthImage::from_vec(4, 2, vec![9.0, 9.0, 9.0, 9.0, 9.0, 1.2345, 9.0, f32::NAN]).unwrap();
        let (b, w, h) = downsample_depth(&img, 2, DepthEncoding::Mm16);
        assert_eq!((w, h), (2, 1));
        assert_eq!(b, [1235u16.to_le_bytes(), 0u16.to_le_bytes()].concat());
        let (b, _, _) = downsample_depth(&img, 2, DepthEncoding::F32);
        assert_eq!(b, [1.2345f32.to_le_bytes(), 0f32.to_le_bytes()].concat());
        let m = depth_message(Time::from_ns(0), &img, 2, DepthEncoding::F32);
        assert_eq!(m["step"], 8);
    }

    #[test]
    fn calibration_principal_point_follows_the_subsample() {
        let intr = Intrinsics {
            width: 8,
            height: 4,
            fx: 4.0,
            fy: 4.0,
            cx: 3.5,
            cy: 1.5,
        };
        let m = calibration_message(Time::from_ns(0), &intr, 2);
        // source pixel 3.5 is output (3.5 - 1) / 2 = 1.25
        assert_eq!(m["K"][2], 1.25);
        assert_eq!(m["K"][0], 2.0);
        assert_eq!(m["width"], 4);
    }

    #[test]
    fn goal_relative_state_is_in_the_robot_frame() {
        let robot = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
        let goal = Pose2::new(1.0, 3.0, 0.0);
        let v = goal_in_base_value(&robot, &goal);
        assert!((v["x_m"].as_f64().unwrap() - 2.0).abs() < 1e-12);
        assert!(v["y_m"].as_f64().unwrap().abs() < 1e-12);
        assert!((v["distance_m"].as_f64().unwrap() - 2.0).abs() < 1e-12);
    }
}
