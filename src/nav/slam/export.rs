//! Byte encodings of what mapping produces (pure: the files are written by `app::cmd_slam`).
//!
//! - The 2D map is saved in ROS map_server format by the shared encoder,
//!   [`crate::nav::grid_io::encode_pgm`] / [`crate::nav::grid_io::encode_map_server_yaml`]
//!   (through `app::maps::save_map_server`); there is no SLAM-specific copy.
//! - [`encode_ply`]: the 3D voxel cloud as ASCII PLY (x, y, z float vertices).
//! - [`encode_trajectory`]: one `timestamp x y theta` line per scan (TUM-like, planar).
//! - [`SavedSession`]: the pose graph with every keyframe's scan and cloud, as JSON, so a later
//!   run can resume mapping ([`super::system::SlamSystem::resume`]).

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::pose_graph::PoseGraph;
use super::scan::Scan;
use crate::nav::geom::Pose2;

/// ASCII PLY with one float vertex per point.
pub fn encode_ply(points: &[[f64; 3]]) -> String {
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment dpoom slam voxel cloud, map frame, meters\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    );
    for p in points {
        let _ = writeln!(s, "{:.4} {:.4} {:.4}", p[0], p[1], p[2]);
    }
    s
}

/// `timestamp x y theta` per line.
pub fn encode_trajectory(poses: &[(f64, Pose2)]) -> String {
    let mut s = String::with_capacity(poses.len() * 48);
    for (t, p) in poses {
        let _ = writeln!(s, "{t:.6} {:.6} {:.6} {:.6}", p.x_m, p.y_m, p.yaw_rad);
    }
    s
}

/// One keyframe as saved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedKeyframe {
    pub stamp_s: f64,
    pub scan: Scan,
    /// The keyframe's 3D cloud in `base_link`, meters.
    pub cloud: Vec<[f32; 3]>,
}

/// A resumable mapping session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedSession {
    /// Format version, [`SavedSession::VERSION`].
    pub version: u32,
    pub graph: PoseGraph,
    pub keyframes: Vec<SavedKeyframe>,
}

impl SavedSession {
    pub const VERSION: u32 = 1;

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses and checks a saved session; `origin` names the source in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Self, SessionError> {
        let s: SavedSession = serde_json::from_str(text).map_err(|e| SessionError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        if s.version != Self::VERSION {
            return Err(SessionError::Version {
                origin: origin.to_string(),
                found: s.version,
                expected: Self::VERSION,
            });
        }
        if s.graph.poses.len() != s.keyframes.len() || s.graph.fixed.len() != s.graph.poses.len() {
            return Err(SessionError::Inconsistent {
                origin: origin.to_string(),
                detail: format!(
                    "{} poses, {} fixed flags, {} keyframes",
                    s.graph.poses.len(),
                    s.graph.fixed.len(),
                    s.keyframes.len()
                ),
            });
        }
        if let Some((k, e)) = s
            .graph
            .edges
            .iter()
            .enumerate()
            .find(|(_, e)| e.from >= s.keyframes.len() || e.to >= s.keyframes.len())
        {
            return Err(SessionError::Inconsistent {
                origin: origin.to_string(),
                detail: format!("edge {k} joins nodes {} and {} of {}", e.from, e.to, s.keyframes.len()),
            });
        }
        Ok(s)
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SessionError {
    #[error("session {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("session {origin}: format version {found}, this build reads {expected}")]
    Version { origin: String, found: u32, expected: u32 },
    #[error("session {origin} is inconsistent: {detail}")]
    Inconsistent { origin: String, detail: String },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ply_and_trajectory_and_session_round_trip() {
        let ply = encode_ply(&[[1.0, 2.0, 3.0]]);
        assert!(ply.contains("element vertex 1") && ply.ends_with("1.0000 2.0000 3.0000\n"));
        assert_eq!(
            encode_trajectory(&[(1.5, Pose2::new(1.0, 2.0, 0.5))]),
            "1.500000 1.000000 2.000000 0.500000\n"
        );
        let mut graph = PoseGraph::new();
        graph.add_node(Pose2::IDENTITY);
        let s = SavedSession {
            version: SavedSession::VERSION,
            graph,
            keyframes: vec![SavedKeyframe {
                stamp_s: 0.0,
                scan: Scan::default(),
                cloud: vec![[0.0, 1.0, 2.0]],
            }],
        };
        assert_eq!(SavedSession::from_json(&s.to_json(), "x").unwrap(), s);
        let e = SavedSession::from_json(
            "{\"version\": 9, \"graph\": {\"poses\":[],\"fixed\":[],\"edges\":[]}, \"keyframes\": []}",
            "f.json",
        )
        .unwrap_err();
        assert!(e.to_string().contains("version 9"), "{e}");
    }
}
