//! What a MORP-IL network sees: the input layout, the per-step encoding and the history window.
//!
//! One decision step is `x_t = [s_t, o_t, a_t]` (the paper's notation): the state relative to the
//! goal, the lanes' dead-ends and the command in effect. The network reads the last `H` steps,
//! oldest first, grouped as the original `make_history_data` groups them:
//! `[o (H x lanes, row-major by time), a (H x 2, (v, omega) interleaved), s0 (H), s1 (H), s2 (H)]`.
//!
//! Two encodings exist ([`InputLayout`]):
//! - [`InputLayout::OriginalGazebo`]: the original network's inputs, exactly (ORIGINAL_CODE.md 4.2):
//!   dead-ends in the original's warped-pixel "free height" units divided by 360, commands in m/s
//!   and rad/s, and the state `(goal_x - x, goal_y - y, yaw)` in the *world* frame. This only
//!   makes sense where the world is laid out as the original Gazebo experiment (goal along +y).
//! - [`InputLayout::Native`]: ours. Dead-ends as forward ranges in meters (clipped to
//!   `max_range_m`), state `(min(d, max_goal_m), sin(bearing), cos(bearing))` of the goal or
//!   waypoint in `base_link`, so the policy does not depend on where the world's axes point.
//!
//! Models carry their layout and a per-input affine normalisation (`(x - mean) / std`, identity
//! for the imported original) in their metadata, see [`super::model`].

use serde::{Deserialize, Serialize};

use crate::hw::VelocityCommand;
use crate::nav::geom::{Point2, Pose2};
use crate::nav::morp::LaneResult;

/// How the per-step inputs are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputLayout {
    /// The original Gazebo network's inputs (pixel dead-ends / 360, world-frame goal and yaw).
    OriginalGazebo,
    /// dpoom's own: dead-end ranges in meters, goal distance and bearing in `base_link`.
    Native,
}

impl InputLayout {
    pub fn as_str(self) -> &'static str {
        match self {
            InputLayout::OriginalGazebo => "original-gazebo",
            InputLayout::Native => "native",
        }
    }
}

/// The complete description of a network's input vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayoutSpec {
    pub layout: InputLayout,
    /// History length H (steps, oldest first).
    pub history: usize,
    /// Lanes per step, leftmost first.
    pub lanes: usize,
    /// Native: dead-end ranges are clipped to this, meters.
    pub max_range_m: f64,
    /// Native: the goal distance is clipped to this, meters.
    pub max_goal_m: f64,
}

/// Values in the state block per step (goal and heading terms).
pub const STATE_LEN: usize = 3;
/// Values in the command block per step (v, omega).
pub const COMMAND_LEN: usize = 2;

impl LayoutSpec {
    /// The original network's layout for `history` steps of 7 lanes.
    pub fn original(history: usize) -> Self {
        Self {
            layout: InputLayout::OriginalGazebo,
            history,
            lanes: 7,
            max_range_m: 0.0,
            max_goal_m: 0.0,
        }
    }

    pub fn native(history: usize, lanes: usize) -> Self {
        Self {
            layout: InputLayout::Native,
            history,
            lanes,
            max_range_m: 4.0,
            max_goal_m: 5.0,
        }
    }

    /// Values per step.
    pub fn step_len(&self) -> usize {
        self.lanes + COMMAND_LEN + STATE_LEN
    }

    /// Length of the network input.
    pub fn input_len(&self) -> usize {
        self.history * self.step_len()
    }

    /// Encodes one native step from MORP lanes, the goal in `base_link` and the command in effect.
    pub fn native_step(&self, lanes: &[LaneResult], goal_in_robot: Point2<f64>, cmd: VelocityCommand) -> Step {
        self.native_step_ranges(lanes.iter().map(|l| l.dead_end.range_m), goal_in_robot, cmd)
    }

    /// [`LayoutSpec::native_step`] from the lanes' dead-end ranges (meters, leftmost first).
    pub fn native_step_ranges(
        &self,
        ranges_m: impl Iterator<Item = f64>,
        goal_in_robot: Point2<f64>,
        cmd: VelocityCommand,
    ) -> Step {
        let max_r = self.max_range_m;
        let dead_ends = ranges_m
            .map(|r| (if r.is_finite() { r.clamp(0.0, max_r) } else { 0.0 }) as f32)
            .collect();
        let d = goal_in_robot.coords.norm();
        let bearing = goal_in_robot.y.atan2(goal_in_robot.x);
        let d = if d.is_finite() { d.min(self.max_goal_m) } else { 0.0 };
        Step {
            dead_ends,
            command: [finite32(cmd.linear_mps), finite32(cmd.angular_radps)],
            state: [d as f32, finite32(bearing.sin()), finite32(bearing.cos())],
        }
    }

    /// Encodes one original-layout step: `free_height_px` are the 7 Gazebo-MORP values
    /// (`480 - row`), `pose` and `goal` in the world frame.
    pub fn original_step(&self, free_height_px: &[u32], pose: Pose2, goal: Point2<f64>, cmd: VelocityCommand) -> Step {
        Step {
            dead_ends: free_height_px.iter().map(|&p| p as f32).collect(),
            command: [finite32(cmd.linear_mps), finite32(cmd.angular_radps)],
            state: [
                finite32(goal.x - pose.x_m),
                finite32(goal.y - pose.y_m),
                finite32(pose.yaw_rad),
            ],
        }
    }

    /// Writes the network input for `window` (oldest first, exactly `history` steps) into `out`,
    /// in the original grouping. Dead-ends of the original layout are divided by 360 here.
    pub fn encode(&self, window: &[&Step], out: &mut Vec<f32>) -> Result<(), LayoutError> {
        if window.len() != self.history {
            return Err(LayoutError::History {
                expected: self.history,
                got: window.len(),
            });
        }
        out.clear();
        let scale = match self.layout {
            InputLayout::OriginalGazebo => 1.0 / 360.0,
            InputLayout::Native => 1.0,
        };
        for s in window {
            if s.dead_ends.len() != self.lanes {
                return Err(LayoutError::Lanes {
                    expected: self.lanes,
                    got: s.dead_ends.len(),
                });
            }
            out.extend(s.dead_ends.iter().map(|d| d * scale));
        }
        for s in window {
            out.extend_from_slice(&s.command);
        }
        for k in 0..STATE_LEN {
            out.extend(window.iter().map(|s| s.state[k]));
        }
        Ok(())
    }
}

fn finite32(v: f64) -> f32 {
    if v.is_finite() {
        v as f32
    } else {
        0.0
    }
}

/// One encoded decision step (before grouping and normalisation).
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub dead_ends: Vec<f32>,
    pub command: [f32; COMMAND_LEN],
    pub state: [f32; STATE_LEN],
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    #[error("the network reads {expected} history steps, got {got}")]
    History { expected: usize, got: usize },
    #[error("the network reads {expected} lanes per step, MORP gave {got}")]
    Lanes { expected: usize, got: usize },
}

/// The last `H` steps. Empty until the first push; the first step of a run (or after the
/// policy is switched on mid-run) fills the whole window, as the original test script did, so
/// the first decision already has a full input.
#[derive(Debug, Clone, Default)]
pub struct History {
    steps: std::collections::VecDeque<Step>,
}

impl History {
    pub fn clear(&mut self) {
        self.steps.clear();
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Appends `step`, warm-starting an empty history with `h` copies of it.
    pub fn push(&mut self, step: Step, h: usize) {
        if self.steps.is_empty() {
            for _ in 1..h {
                self.steps.push_back(step.clone());
            }
        }
        self.steps.push_back(step);
        while self.steps.len() > h {
            self.steps.pop_front();
        }
    }

    /// The window, oldest first.
    pub fn window(&self) -> Vec<&Step> {
        self.steps.iter().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::morp::{DeadEnd, LaneStop};

    fn step(k: f32) -> Step {
        Step {
            dead_ends: vec![k; 7],
            command: [k + 0.1, k + 0.2],
            state: [k + 0.3, k + 0.4, k + 0.5],
        }
    }

    #[test]
    fn encode_groups_as_the_original() {
        let spec = LayoutSpec::original(2);
        let (a, b) = (step(360.0), step(720.0));
        let mut x = Vec::new();
        spec.encode(&[&a, &b], &mut x).unwrap();
        assert_eq!(x.len(), 24);
        assert_eq!(&x[..7], &[1.0; 7]);
        assert_eq!(&x[7..14], &[2.0; 7]);
        assert_eq!(&x[14..18], &[360.1, 360.2, 720.1, 720.2]);
        assert_eq!(&x[18..20], &[360.3, 720.3]);
        assert_eq!(&x[20..22], &[360.4, 720.4]);
        assert_eq!(&x[22..24], &[360.5, 720.5]);
    }

    #[test]
    fn encode_rejects_wrong_shapes() {
        let spec = LayoutSpec::original(2);
        let a = step(1.0);
        let mut x = Vec::new();
        assert_eq!(
            spec.encode(&[&a], &mut x),
            Err(LayoutError::History { expected: 2, got: 1 })
        );
        let mut short = step(1.0);
        short.dead_ends.pop();
        assert_eq!(
            spec.encode(&[&a, &short], &mut x),
            Err(LayoutError::Lanes { expected: 7, got: 6 })
        );
    }

    #[test]
    fn history_warm_starts_and_slides() {
        let mut h = History::default();
        h.push(step(1.0), 3);
        assert_eq!(h.window().len(), 3);
        assert!(h.window().iter().all(|s| s.dead_ends[0] == 1.0));
        h.push(step(2.0), 3);
        h.push(step(3.0), 3);
        h.push(step(4.0), 3);
        let w: Vec<f32> = h.window().iter().map(|s| s.dead_ends[0]).collect();
        assert_eq!(w, vec![2.0, 3.0, 4.0]);
    }

    #[test]
    fn native_step_is_rotation_free_and_clipped() {
        let spec = LayoutSpec::native(4, 2);
        let lane = |r: f64| LaneResult {
            offset_m: 0.0,
            dead_end: DeadEnd {
                range_m: r,
                lateral_m: 0.0,
                row: None,
                reason: LaneStop::Free,
                ground_samples: 0,
            },
        };
        let s = spec.native_step(
            &[lane(9.0), lane(f64::NAN)],
            Point2::new(0.0, 10.0),
            VelocityCommand::new(0.1, f64::INFINITY),
        );
        assert_eq!(s.dead_ends, vec![4.0, 0.0]);
        assert_eq!(s.command, [0.1, 0.0]);
        assert!((s.state[0] - 5.0).abs() < 1e-6);
        assert!((s.state[1] - 1.0).abs() < 1e-6 && s.state[2].abs() < 1e-6);
    }
}
