//! The obstacle memory as MORP-IL's `native-memory` layout reads it.
//!
//! [`MemoryInput`] keeps an [`ObstacleMemory`] exactly as MORP-RB keeps its own (advanced by
//! the measured velocity, then folded with the newest lanes, [`crate::nav::policy::memory`])
//! and turns it into the per-step inputs of [`super::layout::InputLayout::NativeMemory`]:
//! - per lane the nearer of its own dead-end and the nearest remembered point in its strip (a
//!   free lane with a remembered point counts as ending there), as MORP-RB's lane logic sees
//!   the lanes;
//! - per side sector ([`MemorySpec::sector_edges_rad`]) the distance from the axle to the
//!   nearest remembered point the lanes do not cover (outside their strip, or behind the axle),
//!   `range_m` when the sector is empty.
//!
//! The rollouts that label DAgger data run one too, so demonstrations record what a
//! native-memory student would have seen.

use super::layout::MemorySpec;
use crate::nav::morp::LaneResult;
use crate::nav::policy::memory::{lane_half_width, LaneView, ObstacleMemory};
use crate::nav::policy::PolicyInput;

/// The memory and its last encoded values.
#[derive(Debug, Clone, Default)]
pub struct MemoryInput {
    memory: ObstacleMemory,
    /// The lanes' dead-ends with memory folded in, meters, leftmost first.
    pub seen_m: Vec<f64>,
    /// Side sectors, meters: left from ahead outwards, then right from ahead outwards.
    pub sectors_m: Vec<f64>,
}

impl MemoryInput {
    pub fn clear(&mut self) {
        self.memory.clear();
    }

    pub fn memory(&self) -> &ObstacleMemory {
        &self.memory
    }

    /// Moves the memory by this decision's motion, folds in its lanes and encodes both blocks.
    pub fn update(&mut self, spec: &MemorySpec, input: &PolicyInput) {
        self.memory.track(input, spec.memory_s, spec.range_m, spec.blind_m);
        self.encode(spec, input.lanes);
    }

    /// Encodes the current memory against `lanes` (without moving or updating it).
    pub fn encode(&mut self, spec: &MemorySpec, lanes: &[LaneResult]) {
        let half = lane_half_width(lanes);
        self.seen_m.clear();
        self.seen_m.extend(
            lanes
                .iter()
                .map(|lane| self.memory.lane_stop(lane, half).unwrap_or(lane.dead_end.range_m)),
        );
        let k = spec.sectors_per_side();
        self.sectors_m.clear();
        self.sectors_m.resize(2 * k, spec.range_m);
        let view = LaneView::of(lanes, 0.0);
        for p in self.memory.points() {
            // The lanes' strip ahead of the axle is the lanes' block (blind zone included).
            if p.x_m > 0.0 && p.y_m.abs() < view.half_span_m {
                continue;
            }
            let bearing = p.y_m.abs().atan2(p.x_m);
            let Some(s) = spec
                .sector_edges_rad
                .windows(2)
                .position(|w| bearing >= w[0] && bearing < w[1])
            else {
                continue;
            };
            let idx = if p.y_m >= 0.0 { s } else { k + s };
            let d = p.x_m.hypot(p.y_m).min(spec.range_m);
            if d < self.sectors_m[idx] {
                self.sectors_m[idx] = d;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::VelocityCommand;
    use crate::nav::geom::Point2;
    use crate::nav::morp::{DeadEnd, LaneStop};

    /// 7 lanes 0.09 m apart, free to 3 m except `blocked` (lane index, range).
    fn lanes(blocked: &[(usize, f64)]) -> Vec<LaneResult> {
        (0..7)
            .map(|k| {
                let off = (3.0 - k as f64) * 0.09;
                let (range_m, reason) = match blocked.iter().find(|b| b.0 == k) {
                    Some(&(_, r)) => (r, LaneStop::ObstacleRising),
                    None => (3.0, LaneStop::Free),
                };
                LaneResult {
                    offset_m: off,
                    dead_end: DeadEnd {
                        range_m,
                        lateral_m: off,
                        row: Some(300),
                        reason,
                        ground_samples: 5,
                    },
                }
            })
            .collect()
    }

    fn input<'a>(l: &'a [LaneResult], v: f64, w: f64, dt_s: f64) -> PolicyInput<'a> {
        PolicyInput {
            lanes: l,
            goal_in_robot: Point2::new(3.0, 0.0),
            velocity_now: VelocityCommand::new(v, w),
            last_command: VelocityCommand::new(v, w),
            dt_s,
        }
    }

    #[test]
    fn an_obstacle_turned_away_from_moves_into_a_side_sector() {
        let spec = MemorySpec::default();
        let mut m = MemoryInput::default();
        // An obstacle 0.6 m ahead in the leftmost lane (+0.27 m).
        let l = lanes(&[(0, 0.6)]);
        m.update(&spec, &input(&l, 0.0, 0.0, 0.0));
        assert_eq!(m.seen_m[0], 0.6);
        assert!(
            m.sectors_m.iter().all(|&s| s == 1.5),
            "in the lanes' strip: {:?}",
            m.sectors_m
        );
        // Turn right in place by 60 degrees: the point is now left of the strip, ahead-left.
        let free = lanes(&[]);
        m.update(&spec, &input(&free, 0.0, -std::f64::consts::FRAC_PI_3, 1.0));
        assert_eq!(m.seen_m, vec![3.0; 7], "the lanes see it no more");
        let d = 0.6f64.hypot(0.27);
        // Bearing atan2(0.27, 0.6) + 60 degrees = 1.47 rad: the third left sector (1.0-1.6).
        assert!((m.sectors_m[2] - d).abs() < 1e-9, "{:?}", m.sectors_m);
        assert!(m.sectors_m.iter().enumerate().all(|(i, &s)| i == 2 || s == 1.5));
        // Mirrored: turning left puts it in the right-hand sectors.
        let mut m = MemoryInput::default();
        m.update(&spec, &input(&lanes(&[(6, 0.6)]), 0.0, 0.0, 0.0));
        m.update(&spec, &input(&free, 0.0, std::f64::consts::FRAC_PI_3, 1.0));
        assert!((m.sectors_m[4 + 2] - d).abs() < 1e-9, "{:?}", m.sectors_m);
    }

    #[test]
    fn a_lane_stays_blocked_while_its_obstacle_is_in_the_blind_zone() {
        let spec = MemorySpec::default();
        let mut m = MemoryInput::default();
        m.update(&spec, &input(&lanes(&[(3, 0.6)]), 0.0, 0.0, 0.0));
        // Drive 0.3 m: the point is 0.3 m ahead, nearer than the first visible floor; the
        // lane now reads free to 3 m, but memory keeps it at 0.3 m.
        m.update(&spec, &input(&lanes(&[]), 0.3, 0.0, 1.0));
        assert!((m.seen_m[3] - 0.3).abs() < 1e-9, "{:?}", m.seen_m);
        assert_eq!(m.seen_m[2], 3.0);
        m.clear();
        m.encode(&spec, &lanes(&[]));
        assert_eq!(m.seen_m[3], 3.0);
    }
}
