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
//! - [`InputLayout::NativeMemory`]: native plus what MORP-RB's obstacle memory
//!   ([`crate::nav::policy::memory`]) knows. Each lane's dead-end is the nearer of the lane's own
//!   and the nearest remembered point in its strip (so a lane stays blocked while its obstacle is
//!   in the blind zone just ahead), and a block of side sectors ([`MemorySpec`]) gives the
//!   nearest remembered point outside the lanes' strip per bearing sector, left then right, so
//!   the policy can see what it has turned away from. The native layout cannot: its failures
//!   on paper-static were turns back into a box or cylinder that had left the lanes' strip.
//!   The grouping becomes `[o (H x lanes), m (H x sectors), a (H x 2), s0, s1, s2]`.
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
    /// Native with the obstacle memory folded into the lanes and side sectors added.
    NativeMemory,
}

impl InputLayout {
    pub fn as_str(self) -> &'static str {
        match self {
            InputLayout::OriginalGazebo => "original-gazebo",
            InputLayout::Native => "native",
            InputLayout::NativeMemory => "native-memory",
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
    /// Native-memory: the obstacle memory behind the inputs (absent for the other layouts, and
    /// in files written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub memory: Option<MemorySpec>,
}

/// The obstacle memory a `native-memory` model reads, as its metadata records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MemorySpec {
    /// How long a dead-end the lanes no longer see is kept, seconds (MORP-RB's `memory_s`).
    pub memory_s: f64,
    /// The nearest floor the lanes see, meters ahead of the axle (`memory_blind_m`).
    pub blind_m: f64,
    /// Dead-ends farther than this are not remembered, meters; also the value of an empty
    /// sector (`memory_range_m`).
    pub range_m: f64,
    /// Bearing edges of the side sectors on one side, radians from straight ahead, increasing
    /// (mirrored to the right): `k + 1` edges give `k` sectors a side.
    pub sector_edges_rad: Vec<f64>,
}

impl Default for MemorySpec {
    /// MORP-RB's memory parameters; four sectors a side from straight ahead to 140 degrees
    /// (behind that the robot never drives, and a rotation in place does not sweep there).
    fn default() -> Self {
        Self {
            memory_s: 5.0,
            blind_m: 0.4,
            range_m: 1.5,
            sector_edges_rad: vec![0.0, 0.5, 1.0, 1.6, 2.45],
        }
    }
}

impl MemorySpec {
    /// Sectors per side.
    pub fn sectors_per_side(&self) -> usize {
        self.sector_edges_rad.len().saturating_sub(1)
    }

    /// Whether the values make sense (finite, positive, edges increasing within [0, pi]).
    pub fn check(&self) -> Result<(), String> {
        let ok = self.memory_s.is_finite()
            && self.memory_s > 0.0
            && self.blind_m.is_finite()
            && self.blind_m >= 0.0
            && self.range_m.is_finite()
            && self.range_m > 0.0;
        if !ok {
            return Err(format!(
                "memory_s {}, blind_m {}, range_m {} must be finite and positive",
                self.memory_s, self.blind_m, self.range_m
            ));
        }
        let e = &self.sector_edges_rad;
        let increasing = e.windows(2).all(|w| w[0] < w[1]);
        if e.len() < 2 || !increasing || e.iter().any(|x| !(0.0..=std::f64::consts::PI).contains(x)) {
            return Err(format!(
                "sector_edges_rad {e:?} must hold at least two increasing angles in [0, pi]"
            ));
        }
        Ok(())
    }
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
            memory: None,
        }
    }

    pub fn native(history: usize, lanes: usize) -> Self {
        Self {
            layout: InputLayout::Native,
            history,
            lanes,
            max_range_m: 4.0,
            max_goal_m: 5.0,
            memory: None,
        }
    }

    /// The native layout with the obstacle memory `memory` (see the module docs).
    pub fn native_memory(history: usize, lanes: usize, memory: MemorySpec) -> Self {
        Self {
            layout: InputLayout::NativeMemory,
            memory: Some(memory),
            ..Self::native(history, lanes)
        }
    }

    /// Side-sector values per step (0 unless native-memory).
    pub fn sectors(&self) -> usize {
        match (&self.layout, &self.memory) {
            (InputLayout::NativeMemory, Some(m)) => 2 * m.sectors_per_side(),
            _ => 0,
        }
    }

    /// Whether the layout's fields fit together (a native-memory layout needs its memory).
    pub fn check(&self) -> Result<(), String> {
        match (&self.layout, &self.memory) {
            (InputLayout::NativeMemory, Some(m)) => m.check(),
            (InputLayout::NativeMemory, None) => Err("the native-memory layout needs its `memory` spec".into()),
            (_, Some(_)) => Err(format!("the {} layout has no memory spec", self.layout.as_str())),
            (_, None) => Ok(()),
        }
    }

    /// Values per step.
    pub fn step_len(&self) -> usize {
        self.lanes + self.sectors() + COMMAND_LEN + STATE_LEN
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
            sectors: Vec::new(),
            command: [finite32(cmd.linear_mps), finite32(cmd.angular_radps)],
            state: [d as f32, finite32(bearing.sin()), finite32(bearing.cos())],
        }
    }

    /// A native-memory step: `seen_m` the lanes' dead-ends with the memory folded in (meters,
    /// leftmost first), `sectors_m` the side sectors' nearest remembered points (meters, left
    /// sectors from ahead outwards, then right).
    pub fn native_memory_step(
        &self,
        seen_m: impl Iterator<Item = f64>,
        sectors_m: impl Iterator<Item = f64>,
        goal_in_robot: Point2<f64>,
        cmd: VelocityCommand,
    ) -> Step {
        let mut s = self.native_step_ranges(seen_m, goal_in_robot, cmd);
        let cap = self.memory.as_ref().map_or(self.max_range_m, |m| m.range_m);
        s.sectors = sectors_m
            .map(|r| (if r.is_finite() { r.clamp(0.0, cap) } else { cap }) as f32)
            .collect();
        s
    }

    /// Encodes one original-layout step: `free_height_px` are the 7 Gazebo-MORP values
    /// (`480 - row`), `pose` and `goal` in the world frame.
    pub fn original_step(&self, free_height_px: &[u32], pose: Pose2, goal: Point2<f64>, cmd: VelocityCommand) -> Step {
        Step {
            dead_ends: free_height_px.iter().map(|&p| p as f32).collect(),
            sectors: Vec::new(),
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
            InputLayout::Native | InputLayout::NativeMemory => 1.0,
        };
        let sectors = self.sectors();
        for s in window {
            if s.dead_ends.len() != self.lanes {
                return Err(LayoutError::Lanes {
                    expected: self.lanes,
                    got: s.dead_ends.len(),
                });
            }
            if s.sectors.len() != sectors {
                return Err(LayoutError::Sectors {
                    expected: sectors,
                    got: s.sectors.len(),
                });
            }
            out.extend(s.dead_ends.iter().map(|d| d * scale));
        }
        for s in window {
            out.extend_from_slice(&s.sectors);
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
    /// Native-memory only: the side sectors (empty otherwise).
    pub sectors: Vec<f32>,
    pub command: [f32; COMMAND_LEN],
    pub state: [f32; STATE_LEN],
}

impl Step {
    /// The same step of a native layout in a world mirrored left to right: lanes in reverse
    /// order, the left and right side sectors swapped, the turn rate and the goal bearing's
    /// sine negated. (The original layout's state is in the world frame and has no mirror
    /// image; its files refuse to mirror as a whole.)
    pub fn mirrored(&self) -> Step {
        let k = self.sectors.len() / 2;
        let (left, right) = self.sectors.split_at(k);
        Step {
            dead_ends: self.dead_ends.iter().rev().copied().collect(),
            sectors: right.iter().chain(left).copied().collect(),
            command: [self.command[0], -self.command[1]],
            state: [self.state[0], -self.state[1], self.state[2]],
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    #[error("the network reads {expected} history steps, got {got}")]
    History { expected: usize, got: usize },
    #[error("the network reads {expected} lanes per step, MORP gave {got}")]
    Lanes { expected: usize, got: usize },
    #[error("the network reads {expected} memory sectors per step, got {got}")]
    Sectors { expected: usize, got: usize },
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
            sectors: Vec::new(),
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
    fn native_memory_groups_sectors_after_the_lanes_and_checks_its_spec() {
        let mem = MemorySpec {
            sector_edges_rad: vec![0.0, 1.0, 2.0],
            ..MemorySpec::default()
        };
        let spec = LayoutSpec::native_memory(2, 3, mem.clone());
        assert_eq!(spec.sectors(), 4);
        assert_eq!(spec.step_len(), 3 + 4 + 5);
        assert_eq!(spec.input_len(), 24);
        let cmd = VelocityCommand::new(0.1, 0.2);
        let a = spec.native_memory_step(
            [1.0, 2.0, 9.0].into_iter(),
            [0.5, 3.0, f64::NAN, 1.0].into_iter(),
            Point2::new(1.0, 0.0),
            cmd,
        );
        // Sectors are capped at the memory's range; a non-finite one reads as empty.
        assert_eq!(a.sectors, vec![0.5, 1.5, 1.5, 1.0]);
        assert_eq!(a.dead_ends, vec![1.0, 2.0, 4.0]);
        let mut b = a.clone();
        b.sectors = vec![0.1, 0.2, 0.3, 0.4];
        let mut x = Vec::new();
        spec.encode(&[&a, &b], &mut x).unwrap();
        assert_eq!(x.len(), 24);
        assert_eq!(&x[..6], &[1.0, 2.0, 4.0, 1.0, 2.0, 4.0]);
        assert_eq!(&x[6..14], &[0.5, 1.5, 1.5, 1.0, 0.1, 0.2, 0.3, 0.4]);
        assert_eq!(&x[14..18], &[0.1, 0.2, 0.1, 0.2]);
        // A step without sectors does not fit a native-memory model, nor one with them a native.
        let plain =
            LayoutSpec::native(2, 3).native_step_ranges([1.0, 2.0, 3.0].into_iter(), Point2::new(1.0, 0.0), cmd);
        assert_eq!(
            spec.encode(&[&plain, &plain], &mut x),
            Err(LayoutError::Sectors { expected: 4, got: 0 })
        );
        assert!(LayoutSpec::native(2, 3).encode(&[&a, &b], &mut x).is_err());
        // The spec must hold together.
        assert!(spec.check().is_ok());
        let no_memory = LayoutSpec {
            memory: None,
            ..spec.clone()
        };
        assert!(no_memory.check().is_err());
        let stray = LayoutSpec {
            memory: Some(mem.clone()),
            ..LayoutSpec::native(2, 3)
        };
        assert!(stray.check().is_err());
        let bad_edges = LayoutSpec::native_memory(
            2,
            3,
            MemorySpec {
                sector_edges_rad: vec![1.0, 0.5],
                ..mem
            },
        );
        assert!(bad_edges.check().is_err());
        // Metadata written before the memory existed still parses (no `memory` key).
        let old = r#"{"layout":"native","history":4,"lanes":7,"max_range_m":4.0,"max_goal_m":5.0}"#;
        let parsed: LayoutSpec = serde_json::from_str(old).unwrap();
        assert_eq!(parsed, LayoutSpec::native(4, 7));
        let json = serde_json::to_string(&spec).unwrap();
        assert!(
            json.contains("\"native-memory\"") && json.contains("sector_edges_rad"),
            "{json}"
        );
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
