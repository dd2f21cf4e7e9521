//! The recording's topics and the JSON schemas of their messages.
//!
//! Every channel is `json`-encoded with a `jsonschema` schema. Where Foxglove has a well-known
//! schema (`foxglove.FrameTransforms`, `foxglove.PoseInFrame`, `foxglove.PosesInFrame`,
//! `foxglove.Grid`, `foxglove.LaserScan`, `foxglove.RawImage`, `foxglove.CameraCalibration`,
//! `foxglove.Log`) the channel uses it under its exact name, so Foxglove renders the file with no
//! set-up. The schemas here are written from Foxglove's documented fields; they add `required`
//! lists (Foxglove's own omit them) so that an independent validator can check that every message
//! carries every field the recorder promises. dpoom's own messages get `dpoom.*` schemas.
//!
//! Entry points: [`Topic`] (name, schema name, [`Topic::ALL`]), [`schema_json`] and
//! [`schema_text`] (the exact schema bytes every consumer of a channel declares).

use serde_json::{json, Value};

/// The JSON schema encoding name from the MCAP well-known registry.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The JSON message encoding name from the MCAP well-known registry.
pub const MESSAGE_ENCODING: &str = "json";
/// Name of the MCAP metadata record that holds [`super::SessionMeta`].
pub const SESSION_METADATA_NAME: &str = "dpoom.session";

/// One recorded channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `map -> odom -> base_link -> camera_link -> camera_optical`.
    Tf,
    /// The estimated `map_from_base`.
    Pose,
    /// The wheel-odometry `odom_from_base`.
    Odom,
    /// Ground truth `map_from_base` (simulator only).
    TruePose,
    /// The navigation goal in `map` (on change).
    Goal,
    /// The occupancy grid (on change, rate-limited).
    Map,
    /// The global path in `map` (on change).
    Path,
    /// MORP's virtual scan as a planar laser scan in `base_link`.
    Scan,
    /// Throttled, downsampled depth frames.
    Depth,
    /// The pinhole model of the recorded depth frames.
    DepthCalibration,
    Log,
    /// Navigation state at full rate: pose, goal relative to the robot, command, modes.
    State,
    /// MORP lane dead-ends at full rate.
    Lanes,
    /// Velocity commands with who produced them.
    Command,
    Battery,
    TaskRates,
    /// Mode changes (commander, local policy, SLAM mode, e-stop, localization, blocker).
    Mode,
    /// Operator actions from the console.
    Operator,
    Bookmark,
    Wheels,
    Imu,
}

impl Topic {
    pub const ALL: [Topic; 21] = [
        Topic::Tf,
        Topic::Pose,
        Topic::Odom,
        Topic::TruePose,
        Topic::Goal,
        Topic::Map,
        Topic::Path,
        Topic::Scan,
        Topic::Depth,
        Topic::DepthCalibration,
        Topic::Log,
        Topic::State,
        Topic::Lanes,
        Topic::Command,
        Topic::Battery,
        Topic::TaskRates,
        Topic::Mode,
        Topic::Operator,
        Topic::Bookmark,
        Topic::Wheels,
        Topic::Imu,
    ];

    /// Position in [`Topic::ALL`] (for per-topic tables).
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Topic::Tf => "/tf",
            Topic::Pose => "/pose",
            Topic::Odom => "/odom",
            Topic::TruePose => "/true_pose",
            Topic::Goal => "/goal",
            Topic::Map => "/map",
            Topic::Path => "/path",
            Topic::Scan => "/scan",
            Topic::Depth => "/camera/depth",
            Topic::DepthCalibration => "/camera/calibration",
            Topic::Log => "/log",
            Topic::State => "/dpoom/state",
            Topic::Lanes => "/dpoom/lanes",
            Topic::Command => "/dpoom/cmd_vel",
            Topic::Battery => "/dpoom/battery",
            Topic::TaskRates => "/dpoom/task_rates",
            Topic::Mode => "/dpoom/mode",
            Topic::Operator => "/dpoom/operator",
            Topic::Bookmark => "/dpoom/bookmark",
            Topic::Wheels => "/dpoom/wheels",
            Topic::Imu => "/dpoom/imu",
        }
    }

    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::Tf => "foxglove.FrameTransforms",
            Topic::Pose | Topic::Odom | Topic::TruePose | Topic::Goal => "foxglove.PoseInFrame",
            Topic::Map => "foxglove.Grid",
            Topic::Path => "foxglove.PosesInFrame",
            Topic::Scan => "foxglove.LaserScan",
            Topic::Depth => "foxglove.RawImage",
            Topic::DepthCalibration => "foxglove.CameraCalibration",
            Topic::Log => "foxglove.Log",
            Topic::State => "dpoom.NavState",
            Topic::Lanes => "dpoom.Lanes",
            Topic::Command => "dpoom.VelocityCommand",
            Topic::Battery => "dpoom.Battery",
            Topic::TaskRates => "dpoom.TaskRates",
            Topic::Mode => "dpoom.ModeChange",
            Topic::Operator => "dpoom.OperatorAction",
            Topic::Bookmark => "dpoom.Bookmark",
            Topic::Wheels => "dpoom.WheelTicks",
            Topic::Imu => "dpoom.Imu",
        }
    }

    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// The schema of `topic`'s channel as it is declared: compact JSON, identical for the MCAP file
/// and the live stream.
pub fn schema_text(topic: Topic) -> String {
    schema_json(topic.schema_name()).unwrap_or(Value::Null).to_string()
}

fn time() -> Value {
    json!({
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
        },
        "required": ["sec", "nsec"]
    })
}

fn numbers(names: &[&str]) -> Value {
    let props: serde_json::Map<String, Value> = names
        .iter()
        .map(|n| (n.to_string(), json!({"type": "number"})))
        .collect();
    json!({"type": "object", "properties": props, "required": names})
}

fn vector3() -> Value {
    let mut v = numbers(&["x", "y", "z"]);
    v["title"] = json!("foxglove.Vector3");
    v
}

fn quaternion() -> Value {
    let mut v = numbers(&["x", "y", "z", "w"]);
    v["title"] = json!("foxglove.Quaternion");
    v
}

fn pose() -> Value {
    json!({
        "title": "foxglove.Pose",
        "type": "object",
        "properties": {"position": vector3(), "orientation": quaternion()},
        "required": ["position", "orientation"]
    })
}

fn frame_transform() -> Value {
    json!({
        "title": "foxglove.FrameTransform",
        "type": "object",
        "properties": {
            "timestamp": time(),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": vector3(),
            "rotation": quaternion()
        },
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]
    })
}

fn base64_bytes() -> Value {
    json!({"type": "string", "contentEncoding": "base64"})
}

fn pose2() -> Value {
    numbers(&["x_m", "y_m", "yaw_rad"])
}

fn velocity() -> Value {
    numbers(&["linear_mps", "angular_radps"])
}

fn nullable(v: Value) -> Value {
    json!({"oneOf": [{"type": "null"}, v]})
}

fn commander() -> Value {
    json!({"type": "string", "enum": ["idle", "teleop", "path_follower", "morp_rb", "morp_il"]})
}

fn blocker() -> Value {
    json!({
        "type": "object",
        "properties": {
            "kind": {"type": "string", "enum": [
                "none", "no_goal", "estop", "goal_reached", "localization_lost", "blocked",
                "no_path", "battery_low", "fault"
            ]},
            "detail": {"type": "string"},
            "text": {"type": "string"}
        },
        "required": ["kind", "detail", "text"]
    })
}

fn object(title: &str, description: &str, properties: Value) -> Value {
    let required: Vec<String> = properties
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required
    })
}

/// The JSON schema of a schema name from [`Topic::schema_name`], or `None` for an unknown name.
pub fn schema_json(schema_name: &str) -> Option<Value> {
    let s = match schema_name {
        "foxglove.FrameTransforms" => object(
            "foxglove.FrameTransforms",
            "An array of FrameTransform messages",
            json!({"transforms": {"type": "array", "items": frame_transform()}}),
        ),
        "foxglove.PoseInFrame" => object(
            "foxglove.PoseInFrame",
            "A timestamped pose for an object or reference frame in 3D space",
            json!({"timestamp": time(), "frame_id": {"type": "string"}, "pose": pose()}),
        ),
        "foxglove.PosesInFrame" => object(
            "foxglove.PosesInFrame",
            "An array of timestamped poses for an object or reference frame in 3D space",
            json!({"timestamp": time(), "frame_id": {"type": "string"}, "poses": {"type": "array", "items": pose()}}),
        ),
        "foxglove.Grid" => object(
            "foxglove.Grid",
            "A 2D grid of data",
            json!({
                "timestamp": time(),
                "frame_id": {"type": "string"},
                "pose": pose(),
                "column_count": {"type": "integer", "minimum": 0},
                "cell_size": {
                    "title": "foxglove.Vector2", "type": "object",
                    "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
                    "required": ["x", "y"]
                },
                "row_stride": {"type": "integer", "minimum": 0},
                "cell_stride": {"type": "integer", "minimum": 0},
                "fields": {"type": "array", "items": {
                    "title": "foxglove.PackedElementField", "type": "object",
                    "properties": {
                        "name": {"type": "string"},
                        "offset": {"type": "integer", "minimum": 0},
                        "type": {"title": "foxglove.NumericType", "type": "integer", "minimum": 0, "maximum": 8}
                    },
                    "required": ["name", "offset", "type"]
                }},
                "data": base64_bytes()
            }),
        ),
        "foxglove.LaserScan" => object(
            "foxglove.LaserScan",
            "A single scan from a planar laser range-finder",
            json!({
                "timestamp": time(),
                "frame_id": {"type": "string"},
                "pose": pose(),
                "start_angle": {"type": "number"},
                "end_angle": {"type": "number"},
                "ranges": {"type": "array", "items": {"type": "number"}},
                "intensities": {"type": "array", "items": {"type": "number"}}
            }),
        ),
        "foxglove.RawImage" => object(
            "foxglove.RawImage",
            "A raw image",
            json!({
                "timestamp": time(),
                "frame_id": {"type": "string"},
                "width": {"type": "integer", "minimum": 0},
                "height": {"type": "integer", "minimum": 0},
                "encoding": {"type": "string"},
                "step": {"type": "integer", "minimum": 0},
                "data": base64_bytes()
            }),
        ),
        "foxglove.CameraCalibration" => object(
            "foxglove.CameraCalibration",
            "Camera calibration parameters",
            json!({
                "timestamp": time(),
                "frame_id": {"type": "string"},
                "width": {"type": "integer", "minimum": 0},
                "height": {"type": "integer", "minimum": 0},
                "distortion_model": {"type": "string"},
                "D": {"type": "array", "items": {"type": "number"}},
                "K": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
                "R": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
                "P": {"type": "array", "items": {"type": "number"}, "minItems": 12, "maxItems": 12}
            }),
        ),
        "foxglove.Log" => object(
            "foxglove.Log",
            "A log message",
            json!({
                "timestamp": time(),
                "level": {"title": "foxglove.LogLevel", "type": "integer", "minimum": 0, "maximum": 5},
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer", "minimum": 0}
            }),
        ),
        "dpoom.NavState" => object(
            "dpoom.NavState",
            "The navigation state after one control decision; with dpoom.Lanes at the same log \
             time it is one imitation-learning sample",
            json!({
                "timestamp": time(),
                "stamp_s": {"type": "number"},
                "pose": pose2(),
                "true_pose": nullable(pose2()),
                "velocity": velocity(),
                "command": velocity(),
                "commander": commander(),
                "local_policy": {"type": "string", "enum": ["rb", "il"]},
                "estop": {"type": "boolean"},
                "slam_mode": {"type": "string", "enum": ["mapping", "localization"]},
                "localized": {"type": "boolean"},
                "blocker": blocker(),
                "goal": nullable(pose2()),
                "goal_in_base": nullable(numbers(&["x_m", "y_m", "yaw_rad", "distance_m", "bearing_rad"])),
                "distance_remaining_m": nullable(json!({"type": "number"})),
                "eta_s": nullable(json!({"type": "number"})),
                "replans": {"type": "integer", "minimum": 0},
                "max_step_mm": {"type": "number"},
                "map_revision": {"type": "integer", "minimum": 0}
            }),
        ),
        "dpoom.Lanes" => object(
            "dpoom.Lanes",
            "MORP's lane dead-ends in base_link, left to right as MORP scans them",
            json!({
                "timestamp": time(),
                "lanes": {"type": "array", "items": {
                    "type": "object",
                    "properties": {
                        "range_m": {"type": "number"},
                        "lateral_m": {"type": "number"},
                        "stop": {"type": "string", "enum": ["obstacle", "drop", "invalid", "free"]},
                        "column_px": {"type": "number"},
                        "row_px": {"type": "number"}
                    },
                    "required": ["range_m", "lateral_m", "stop", "column_px", "row_px"]
                }}
            }),
        ),
        "dpoom.VelocityCommand" => object(
            "dpoom.VelocityCommand",
            "A body velocity command in base_link and who produced it",
            json!({
                "timestamp": time(),
                "linear_mps": {"type": "number"},
                "angular_radps": {"type": "number"},
                "commander": commander()
            }),
        ),
        "dpoom.Battery" => object(
            "dpoom.Battery",
            "Battery voltage and the console's thresholds",
            json!({
                "timestamp": time(),
                "voltage_v": {"type": "number"},
                "warn_v": {"type": "number"},
                "full_v": {"type": "number"},
                "empty_v": {"type": "number"}
            }),
        ),
        "dpoom.TaskRates" => object(
            "dpoom.TaskRates",
            "Achieved rates of the robot-side tasks",
            json!({
                "timestamp": time(),
                "tasks": {"type": "array", "items": {
                    "type": "object",
                    "properties": {
                        "name": {"type": "string"},
                        "target_hz": {"type": "number"},
                        "achieved_hz": {"type": "number"},
                        "staleness_s": {"type": "number"}
                    },
                    "required": ["name", "target_hz", "achieved_hz", "staleness_s"]
                }}
            }),
        ),
        "dpoom.ModeChange" => object(
            "dpoom.ModeChange",
            "The modes after a change, and which of them changed",
            json!({
                "timestamp": time(),
                "commander": commander(),
                "local_policy": {"type": "string", "enum": ["rb", "il"]},
                "slam_mode": {"type": "string", "enum": ["mapping", "localization"]},
                "estop": {"type": "boolean"},
                "localized": {"type": "boolean"},
                "blocker": blocker(),
                "changed": {"type": "array", "items": {"type": "string"}}
            }),
        ),
        "dpoom.OperatorAction" => object(
            "dpoom.OperatorAction",
            "An operator intent sent from the console",
            json!({
                "timestamp": time(),
                "action": {"type": "string"},
                "args": {}
            }),
        ),
        "dpoom.Bookmark" => object(
            "dpoom.Bookmark",
            "A moment the operator marked",
            json!({"timestamp": time(), "text": {"type": "string"}}),
        ),
        "dpoom.WheelTicks" => object(
            "dpoom.WheelTicks",
            "Cumulative wheel encoder counts (multi-turn, never wrapped)",
            json!({
                "timestamp": time(),
                "left_ticks": {"type": "integer"},
                "right_ticks": {"type": "integer"}
            }),
        ),
        "dpoom.Imu" => object(
            "dpoom.Imu",
            "One IMU sample in base_link",
            json!({
                "timestamp": time(),
                "gyro_radps": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                "accel_mps2": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
            }),
        ),
        _ => return None,
    };
    let mut s = s;
    s["$schema"] = json!("http://json-schema.org/draft-07/schema#");
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_a_schema_and_a_unique_name() {
        let mut names = std::collections::HashSet::new();
        for (i, t) in Topic::ALL.iter().enumerate() {
            assert_eq!(t.index(), i, "{t:?} out of order in Topic::ALL");
            assert!(names.insert(t.name()), "duplicate topic {}", t.name());
            let s = schema_json(t.schema_name()).unwrap_or_else(|| panic!("no schema for {}", t.schema_name()));
            assert_eq!(s["title"], t.schema_name());
            assert_eq!(Topic::from_name(t.name()), Some(*t));
        }
        assert!(schema_json("foxglove.Nope").is_none());
    }

    #[test]
    fn required_lists_name_only_declared_properties() {
        for t in Topic::ALL {
            let s = schema_json(t.schema_name()).expect("schema");
            let props = s["properties"].as_object().expect("properties");
            for r in s["required"].as_array().expect("required") {
                assert!(
                    props.contains_key(r.as_str().expect("string")),
                    "{}: {r}",
                    t.schema_name()
                );
            }
        }
    }
}
