//! MORP-RB: the paper's rule-based lane-change policy on MORP dead-ends.
//!
//! [`classify`] is the lane logic (a pure function, one [`RbAction`] per case) and [`MorpRb`]
//! turns the action into a velocity command and implements [`LocalPolicy`].
//!
//! The rules follow the original `LaneHandling` (ORIGINAL_CODE.md section 3.1): with `c` the
//! centre lane, look at the lane pairs `(c - n, c + n)` for `n = 1, 2, ...`:
//! - centre blocked: the first `n` with exactly one side blocked turns away from it (rotation in
//!   place); both blocked means look further out; nothing free at all means boxed in.
//! - centre free: the first `n` with one side blocked curves away from it; both sides blocked is a
//!   corridor if the robot fits between them (straight ahead); no blocked lane at all means
//!   goal seeking.
//!
//! A lane is blocked when it is not `Free` and its dead-end is nearer than `blocked_range_m`.
//!
//! Quirks of the original that are fixed here:
//! - Goal seeking uses the true heading error `atan2(y, x)` of the goal in the robot frame
//!   (wrapped), not the original's formula that saturates to bang-bang line keeping.
//! - Centre blocked with free lanes on both sides ended in GO BACK; here the robot rotates
//!   towards the side of the goal.
//! - Both neighbours blocked with the centre free turned right whenever `n <= 2` (the corridor
//!   rule needed `n > 2`); here the corridor test is the robot's width plus a margin a side
//!   against the narrowest gap the lanes allow (the span of the free lanes: an obstacle may
//!   reach in to just beyond them), and a gap too narrow is treated like a blocked centre. With
//!   DPoom's 7 lanes 0.09 m apart that gap is at most 0.36 m, so the robot never squeezes
//!   between two obstacles its outer lanes see; the benchmark's paper-static suite had it
//!   clip a box corner doing so through a 0.37 m diagonal gap.
//! - GO BACK reversed blind at full speed (there is no rear sensor); boxed in, the robot
//!   rotates in place instead, keeping its previous turn direction so it does not dither.
//! - The `--csv` flag flipped the meaning of "blocked" (free heights instead of rows); lanes here
//!   are metric dead-ends, so there is nothing to flip.
//! - The paper's "slow down near obstacles" has no code counterpart in the original RB: here the
//!   forward speed scales down with the nearest dead-end among the lanes the robot's body covers.
//!
//!
//! Beyond the paper (each found failing in the benchmark's paper-static suite):
//! - Goal seeking never curves less than the arc through the goal (see `MorpRb::seek`): the
//!   original gain alone orbits a goal nearer than its 1.3 m turning circle.
//! - An in-place rotation keeps its direction until the robot drives on: a rotation that
//!   brings a second obstacle into view no longer flips back towards the first, which had the
//!   robot dither between two cubes until it touched one.
//! - A short-term obstacle memory ([`super::memory`], `memory_*` parameters): the lanes see
//!   only a strip as wide as the robot from about 0.3 m ahead, so an obstacle the robot turned
//!   away from, or crept up to, was forgotten. Remembered dead-ends keep a lane blocked while
//!   they are in the blind zone, and a forward command whose next `memory_arc_m` would touch a
//!   remembered point beside the robot is bent (half the turn, straight, the other way) or,
//!   if no arc is clear, becomes an in-place rotation ([`RbAction::Remembered`]).
//!   `memory_s = 0` gives the paper's memoryless policy.
//!
//! Units: the original's easyGo degree/radian mix-ups are not reproduced; speeds are m/s and
//! rad/s (0.26 m/s cruise, 25 deg/s turns, 0.2 rad/s goal-seeking gain as in the original).

use serde::{Deserialize, Serialize};

use super::{limit_command, LocalPolicy, PolicyInput};
use crate::config::{check_range, ConfigError, RobotConfig};
use crate::hw::VelocityCommand;
use crate::nav::geom::wrap_angle;
use crate::nav::morp::{LaneResult, LaneStop};
use crate::nav::policy::memory::{lane_half_width, Footprint, LaneView, ObstacleMemory};

/// MORP-RB tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RbParams {
    /// Forward speed with a clear path, m/s (clamped to the robot's limit).
    pub cruise_mps: f64,
    /// Turn rate for lane changes and in-place rotation, rad/s (original: 25 deg/s).
    pub turn_radps: f64,
    /// Turn rate at a 90-degree goal heading error while goal seeking, rad/s (original 0.2).
    pub seek_max_radps: f64,
    /// A lane whose dead-end is nearer than this is blocked, meters.
    pub blocked_range_m: f64,
    /// Below this nearest dead-end ahead the robot slows down, meters.
    pub slow_down_range_m: f64,
    /// Fraction of cruise speed kept at `blocked_range_m` while still moving forward.
    pub min_speed_fraction: f64,
    /// Fraction of cruise speed while curving away from a side obstacle.
    pub curve_speed_fraction: f64,
    /// Distance at which the goal counts as reached, meters.
    pub goal_tolerance_m: f64,
    /// Clearance the corridor rule demands on each side of the robot, meters, beyond its width,
    /// against the narrowest gap the blocked lanes allow (see [`classify`]).
    pub corridor_margin_m: f64,
    /// How long the obstacle memory keeps a dead-end the lanes no longer see, seconds
    /// (0 = no memory: the lane logic sees only the current frame, as in the paper).
    pub memory_s: f64,
    /// The nearest floor the lanes can see, meters ahead of the axle: remembered points nearer
    /// than this are in the camera's blind zone, and a free lane does not clear them. DPoom's
    /// D435i at 0.126 m with 58 degrees vertical field of view first sees the floor at about
    /// 0.3 m.
    pub memory_blind_m: f64,
    /// Dead-ends farther than this are not remembered, and remembered points farther than this
    /// are forgotten, meters.
    pub memory_range_m: f64,
    /// How far ahead a forward command's arc is checked against remembered points, meters.
    pub memory_arc_m: f64,
    /// Clearance the arc check demands around the footprint, meters.
    pub memory_margin_m: f64,
}

impl Default for RbParams {
    fn default() -> Self {
        Self {
            cruise_mps: 0.26,
            turn_radps: 25f64.to_radians(),
            seek_max_radps: 0.2,
            blocked_range_m: 0.8,
            slow_down_range_m: 1.5,
            min_speed_fraction: 0.3,
            curve_speed_fraction: 0.5,
            goal_tolerance_m: 0.3,
            corridor_margin_m: 0.03,
            memory_s: 5.0,
            memory_blind_m: 0.4,
            memory_range_m: 1.5,
            memory_arc_m: 0.5,
            memory_margin_m: 0.03,
        }
    }
}

impl RbParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("rb.cruise_mps", self.cruise_mps, 0.0, 5.0)?;
        check_range("rb.turn_radps", self.turn_radps, 0.01, 20.0)?;
        check_range("rb.seek_max_radps", self.seek_max_radps, 0.0, 20.0)?;
        check_range("rb.blocked_range_m", self.blocked_range_m, 0.05, 20.0)?;
        check_range(
            "rb.slow_down_range_m",
            self.slow_down_range_m,
            self.blocked_range_m,
            50.0,
        )?;
        check_range("rb.min_speed_fraction", self.min_speed_fraction, 0.0, 1.0)?;
        check_range("rb.curve_speed_fraction", self.curve_speed_fraction, 0.0, 1.0)?;
        check_range("rb.goal_tolerance_m", self.goal_tolerance_m, 0.01, 10.0)?;
        check_range("rb.corridor_margin_m", self.corridor_margin_m, 0.0, 1.0)?;
        check_range("rb.memory_s", self.memory_s, 0.0, 60.0)?;
        check_range("rb.memory_blind_m", self.memory_blind_m, 0.0, 5.0)?;
        check_range("rb.memory_range_m", self.memory_range_m, 0.1, 20.0)?;
        check_range("rb.memory_arc_m", self.memory_arc_m, 0.0, 5.0)?;
        check_range("rb.memory_margin_m", self.memory_margin_m, 0.0, 1.0)?;
        Ok(())
    }
}

/// A turn direction (REP-103: left is positive angular velocity).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// What the lane logic decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RbAction {
    /// No blocked lane: steer to the goal (original 0, NO OBS).
    SeekGoal,
    /// Centre free between blocked lanes the robot fits between (original 1, GO STRAIGHT).
    Corridor,
    /// Centre free, an obstacle to one side: curve away (original 2/3 with the centre free).
    Curve(Side),
    /// Centre blocked: rotate in place (original 2/3 with the centre blocked).
    Rotate(Side),
    /// Every lane blocked: rotate in place (original 4, GO BACK).
    BoxedIn,
    /// The lanes are clear, but every forward arc would run into a remembered obstacle beside
    /// the robot: rotate in place, the way the wanted command turned.
    Remembered(Side),
    /// Centre free but between obstacles on both sides with too narrow a gap to pass: rotate
    /// in place, away from the nearer one unless already rotating.
    NarrowGap(Side),
    /// Within the goal tolerance.
    GoalReached,
    /// No lanes: stop.
    NoLanes,
}

fn blocked(lane: &LaneResult, p: &RbParams) -> bool {
    lane.dead_end.reason != LaneStop::Free && lane.dead_end.range_m < p.blocked_range_m
}

/// The side an angle or turn rate points to, left positive (`Left` for 0: a goal straight
/// ahead or behind-left).
fn side_of(angular_radps: f64) -> Side {
    if angular_radps >= 0.0 {
        Side::Left
    } else {
        Side::Right
    }
}

/// The lane logic: lanes leftmost first, goal bearing in the robot frame (rad, left positive),
/// the robot's width for the corridor test.
pub fn classify(lanes: &[LaneResult], p: &RbParams, goal_bearing_rad: f64, robot_width_m: f64) -> RbAction {
    if lanes.is_empty() {
        return RbAction::NoLanes;
    }
    let c = lanes.len() / 2;
    let n_max = c.min(lanes.len() - 1 - c);
    let spacing = if lanes.len() > 1 {
        (lanes[0].offset_m - lanes[1].offset_m).abs()
    } else {
        0.0
    };
    let mut centre_blocked = blocked(&lanes[c], p);
    for n in 1..=n_max {
        let (left, right) = (blocked(&lanes[c - n], p), blocked(&lanes[c + n], p));
        match (left, right) {
            (true, true) => {
                if centre_blocked {
                    continue;
                }
                // The obstacles may reach in as far as the innermost free lanes' neighbours, so
                // the gap is only sure to be as wide as the span of the free lanes.
                let gap_m = (lanes[c - n].offset_m - lanes[c + n].offset_m).abs() - 2.0 * spacing;
                if gap_m >= robot_width_m + 2.0 * p.corridor_margin_m {
                    return RbAction::Corridor;
                }
                // Too narrow to pass: as if the centre were blocked; look further out.
                centre_blocked = true;
            }
            (true, false) if centre_blocked => return RbAction::Rotate(Side::Right),
            (false, true) if centre_blocked => return RbAction::Rotate(Side::Left),
            (true, false) | (false, true) => {
                // One side blocked here: curving away is only safe if the gap to a block
                // farther out on the other side lets the robot through; alternating curves
                // between two obstacles would otherwise steer it straight into the gap.
                let left_blocked = left;
                let near = if left_blocked { c - n } else { c + n };
                let other_side = (n + 1..=n_max).find(|&m| {
                    let k = if left_blocked { c + m } else { c - m };
                    blocked(&lanes[k], p)
                });
                let away = if left_blocked { Side::Right } else { Side::Left };
                if let Some(m) = other_side {
                    let far = if left_blocked { c + m } else { c - m };
                    let gap_m = (lanes[near].offset_m - lanes[far].offset_m).abs() - 2.0 * spacing;
                    if gap_m < robot_width_m + 2.0 * p.corridor_margin_m {
                        return RbAction::NarrowGap(away);
                    }
                }
                return RbAction::Curve(away);
            }
            (false, false) => {
                if centre_blocked {
                    return RbAction::Rotate(side_of(goal_bearing_rad));
                }
            }
        }
    }
    if centre_blocked {
        RbAction::BoxedIn
    } else {
        RbAction::SeekGoal
    }
}

/// The MORP-RB policy.
#[derive(Debug, Clone)]
pub struct MorpRb {
    params: RbParams,
    robot: RobotConfig,
    last_rotation: Option<Side>,
    last_action: Option<RbAction>,
    memory: ObstacleMemory,
    /// The lanes with remembered obstacles folded in (reused buffer).
    seen: Vec<LaneResult>,
}

impl MorpRb {
    pub fn new(params: RbParams, robot: RobotConfig) -> Result<Self, ConfigError> {
        params.validate()?;
        robot.validate()?;
        Ok(Self {
            params,
            robot,
            last_rotation: None,
            last_action: None,
            memory: ObstacleMemory::default(),
            seen: Vec::new(),
        })
    }

    /// The action behind the last command (for the console and logs).
    pub fn last_action(&self) -> Option<RbAction> {
        self.last_action
    }

    /// Forward speed for the nearest dead-end among the lanes the body covers.
    fn speed_for(&self, lanes: &[LaneResult]) -> f64 {
        let p = &self.params;
        let half_width = self.robot.footprint_width_m / 2.0;
        let nearest = lanes
            .iter()
            .filter(|l| l.offset_m.abs() <= half_width)
            .map(|l| {
                if l.dead_end.reason == LaneStop::Free {
                    f64::INFINITY
                } else {
                    l.dead_end.range_m
                }
            })
            .fold(f64::INFINITY, f64::min);
        let cruise = p.cruise_mps.min(self.robot.max_linear_mps);
        let span = p.slow_down_range_m - p.blocked_range_m;
        let frac = if span <= 0.0 {
            if nearest >= p.slow_down_range_m {
                1.0
            } else {
                p.min_speed_fraction
            }
        } else {
            ((nearest - p.blocked_range_m) / span).clamp(0.0, 1.0)
        };
        cruise * (p.min_speed_fraction + (1.0 - p.min_speed_fraction) * frac)
    }
}

impl MorpRb {
    /// Updates the obstacle memory with this decision's motion and lanes, and writes into
    /// `seen` the lanes as the lane logic should see them: a lane whose strip holds a
    /// remembered point nearer than its own dead-end ends there (the obstacle is in the blind
    /// zone just ahead, or the lane sees past it through a gap in the frame).
    fn remember(&mut self, input: &PolicyInput, seen: &mut Vec<LaneResult>) {
        let p = &self.params;
        seen.clear();
        seen.extend_from_slice(input.lanes);
        if p.memory_s <= 0.0 {
            self.memory.clear();
            return;
        }
        self.memory.track(input, p.memory_s, p.memory_range_m, p.memory_blind_m);
        let half = lane_half_width(input.lanes);
        for lane in seen.iter_mut() {
            if let Some(r) = self.memory.lane_stop(lane, half) {
                lane.dead_end.range_m = r;
                lane.dead_end.lateral_m = lane.offset_m;
                lane.dead_end.reason = LaneStop::ObstacleRising;
            }
        }
    }

    /// `wanted` if it does not move forward or its arc is clear of remembered obstacles;
    /// otherwise the same speed on the first clear arc of half the turn, straight, then the
    /// opposite turns; `None` when no forward arc is clear.
    fn clear_of_memory(&self, wanted: VelocityCommand, view: &LaneView) -> Option<VelocityCommand> {
        let p = &self.params;
        let v = wanted.linear_mps;
        if p.memory_s <= 0.0 || v <= 1e-6 || self.memory.points().is_empty() {
            return Some(wanted);
        }
        let fp = Footprint {
            length_m: self.robot.footprint_length_m,
            width_m: self.robot.footprint_width_m,
            offset_x_m: self.robot.footprint_offset_x_m,
        };
        let w = wanted.angular_radps;
        [w, 0.5 * w, 0.0, -0.5 * w, -w, p.turn_radps, -p.turn_radps]
            .into_iter()
            .find(|&w| {
                self.memory
                    .arc_is_clear(&fp, view, p.memory_margin_m, w / v, p.memory_arc_m, 0.1)
            })
            .map(|w| VelocityCommand::new(v, w))
    }

    /// Goal seeking: the original's gentle proportional turn (`seek_max_radps` at a 90-degree
    /// heading error), but never less curvature than the arc through the goal (pure pursuit,
    /// `2 sin(bearing) / distance`, a goal behind counting as 90 degrees). The gentle gain alone
    /// has a turning circle of `v / w` (1.3 m at 0.26 m/s): a goal nearer than that on the side
    /// stays outside it forever, and the robot orbits it until the timeout (paper-static world
    /// 8 did exactly this). Where that arc needs more than `turn_radps`, the robot slows down
    /// to fly it instead of turning harder.
    fn seek(&self, lanes: &[LaneResult], distance_m: f64, bearing_rad: f64) -> VelocityCommand {
        let p = &self.params;
        let v = self.speed_for(lanes);
        let gentle_radps = p.seek_max_radps * (bearing_rad / std::f64::consts::FRAC_PI_2).clamp(-1.0, 1.0);
        let curvature_per_m = 2.0 * bearing_rad.abs().min(std::f64::consts::FRAC_PI_2).sin() / distance_m.max(1e-6);
        let arc_radps = (v * curvature_per_m).copysign(bearing_rad);
        if arc_radps.abs() <= gentle_radps.abs() {
            return VelocityCommand::new(v, gentle_radps);
        }
        if arc_radps.abs() <= p.turn_radps {
            return VelocityCommand::new(v, arc_radps);
        }
        VelocityCommand::new(p.turn_radps / curvature_per_m, p.turn_radps.copysign(bearing_rad))
    }
}

impl LocalPolicy for MorpRb {
    fn name(&self) -> &'static str {
        "morp-rb"
    }

    fn decide(&mut self, input: &PolicyInput) -> VelocityCommand {
        let mut seen = std::mem::take(&mut self.seen);
        self.remember(input, &mut seen);
        let p = &self.params;
        let lanes = &seen[..];
        let g = input.goal_in_robot;
        let bearing = wrap_angle(g.y.atan2(g.x));
        let mut action = if g.x.hypot(g.y) <= p.goal_tolerance_m || !(g.x.is_finite() && g.y.is_finite()) {
            RbAction::GoalReached
        } else {
            classify(lanes, p, bearing, self.robot.footprint_width_m)
        };
        // Every in-place rotation keeps the direction of the one before it, whatever asked
        // for it, until the robot drives on: a rotation that brings another obstacle into
        // view must not flip back towards the first.
        let committed = |preferred: Side| self.last_rotation.unwrap_or(preferred);
        let spin = |side: Side| VelocityCommand::new(0.0, side.sign() * p.turn_radps);
        let wanted = match action {
            RbAction::GoalReached | RbAction::NoLanes => VelocityCommand::STOP,
            RbAction::SeekGoal => self.seek(lanes, g.x.hypot(g.y), bearing),
            RbAction::Corridor => VelocityCommand::new(self.speed_for(lanes), 0.0),
            RbAction::Curve(side) => {
                let v = self.speed_for(lanes).min(p.cruise_mps * p.curve_speed_fraction);
                VelocityCommand::new(v, side.sign() * p.turn_radps)
            }
            RbAction::Rotate(side) | RbAction::NarrowGap(side) | RbAction::Remembered(side) => spin(committed(side)),
            RbAction::BoxedIn => spin(committed(side_of(bearing))),
        };
        let view = LaneView::of(input.lanes, p.memory_blind_m);
        let wanted = self.clear_of_memory(wanted, &view).unwrap_or_else(|| {
            let side = committed(side_of(wanted.angular_radps));
            action = RbAction::Remembered(side);
            spin(side)
        });
        self.seen = seen;
        self.last_rotation =
            (wanted.linear_mps == 0.0 && wanted.angular_radps != 0.0).then(|| side_of(wanted.angular_radps));
        self.last_action = Some(action);
        limit_command(wanted, input.last_command, input.dt_s, &self.robot)
    }

    fn reset(&mut self) {
        self.last_rotation = None;
        self.last_action = None;
        self.memory.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::geom::Point2;
    use crate::nav::morp::DeadEnd;
    use crate::nav::policy::memory::{Footprint, LaneView, ObstacleMemory};

    /// 7 lanes at 0.09 m spacing; `blocked[k]` puts an obstacle 0.5 m ahead in lane k.
    fn lanes(blocked: [bool; 7]) -> Vec<LaneResult> {
        (0..7)
            .map(|k| LaneResult {
                offset_m: (3.0 - k as f64) * 0.09,
                dead_end: if blocked[k] {
                    DeadEnd {
                        range_m: 0.5,
                        lateral_m: (3.0 - k as f64) * 0.09,
                        row: Some(300),
                        reason: LaneStop::ObstacleRising,
                        ground_samples: 5,
                    }
                } else {
                    DeadEnd {
                        range_m: 3.0,
                        lateral_m: (3.0 - k as f64) * 0.09,
                        row: Some(250),
                        reason: LaneStop::Free,
                        ground_samples: 50,
                    }
                },
            })
            .collect()
    }

    const F: bool = false;
    const T: bool = true;
    const W: f64 = 0.335;

    fn cls(b: [bool; 7], bearing: f64) -> RbAction {
        classify(&lanes(b), &RbParams::default(), bearing, W)
    }

    #[test]
    fn every_branch_of_the_lane_logic() {
        assert_eq!(cls([F; 7], 0.0), RbAction::SeekGoal);
        // Centre free, obstacle at left neighbour -> curve right, and the mirror.
        assert_eq!(cls([F, F, T, F, F, F, F], 0.0), RbAction::Curve(Side::Right));
        assert_eq!(cls([F, F, F, F, T, F, F], 0.0), RbAction::Curve(Side::Left));
        // Farther out: first blocked pair decides.
        assert_eq!(cls([T, F, F, F, F, F, F], 0.0), RbAction::Curve(Side::Right));
        // Blocked on the right at n = 2 and on the left at n = 3: at most 0.27 m between them,
        // no way through; rotate away from the nearer (right) obstacle.
        assert_eq!(cls([T, F, F, F, F, T, F], 0.0), RbAction::NarrowGap(Side::Left));
        assert_eq!(cls([F, T, F, F, F, F, T], 0.0), RbAction::NarrowGap(Side::Right));
        // Walls at the outer lanes 0.09 m apart: the gap may be as narrow as 0.36 m, under the
        // 0.335 m robot plus 3 cm a side, so not a corridor; nothing else is free: boxed in.
        assert_eq!(cls([T, F, F, F, F, F, T], 0.0), RbAction::BoxedIn);
        // Lanes 0.15 m apart: at least 0.6 m between the outer walls, a corridor.
        let mut wide = lanes([T, F, F, F, F, F, T]);
        for (k, l) in wide.iter_mut().enumerate() {
            l.offset_m = (3.0 - k as f64) * 0.15;
        }
        assert_eq!(classify(&wide, &RbParams::default(), 0.0, W), RbAction::Corridor);
        let strict = RbParams {
            corridor_margin_m: 0.2,
            ..RbParams::default()
        };
        assert_eq!(classify(&wide, &strict, 0.0, W), RbAction::BoxedIn);
        // Centre blocked: rotate away from the blocked side.
        assert_eq!(cls([F, F, T, T, F, F, F], 0.0), RbAction::Rotate(Side::Right));
        assert_eq!(cls([F, F, F, T, T, F, F], 0.0), RbAction::Rotate(Side::Left));
        // Centre and both neighbours blocked: look further out.
        assert_eq!(cls([T, F, T, T, T, T, F], 0.0), RbAction::Rotate(Side::Left));
        assert_eq!(cls([T, T, T, T, T, T, T], 0.0), RbAction::BoxedIn);
        assert_eq!(classify(&[], &RbParams::default(), 0.0, W), RbAction::NoLanes);
    }

    #[test]
    fn fixed_quirks_of_the_original() {
        // Centre alone blocked: the original went back; here turn towards the goal.
        assert_eq!(cls([F, F, F, T, F, F, F], 0.5), RbAction::Rotate(Side::Left));
        assert_eq!(cls([F, F, F, T, F, F, F], -0.5), RbAction::Rotate(Side::Right));
        // Both neighbours blocked, centre free, gap 0.09 m: the original turned right into the
        // obstacle; too narrow here, so it is a blocked centre with free lanes beyond.
        assert_eq!(cls([F, F, T, F, T, F, F], -0.3), RbAction::Rotate(Side::Right));
        assert_eq!(cls([T, T, T, F, T, F, T], 0.3), RbAction::Rotate(Side::Right));
        // A far obstacle (beyond blocked_range_m) does not count as blocked.
        let mut l = lanes([F; 7]);
        l[3].dead_end = DeadEnd {
            range_m: 1.2,
            lateral_m: 0.0,
            row: Some(260),
            reason: LaneStop::ObstacleRising,
            ground_samples: 9,
        };
        assert_eq!(classify(&l, &RbParams::default(), 0.0, W), RbAction::SeekGoal);
    }

    fn decide(rb: &mut MorpRb, l: &[LaneResult], goal: (f64, f64)) -> VelocityCommand {
        let input = PolicyInput {
            lanes: l,
            goal_in_robot: Point2::new(goal.0, goal.1),
            velocity_now: VelocityCommand::STOP,
            last_command: VelocityCommand::STOP,
            dt_s: 10.0, // no acceleration limit in these tests
        };
        rb.decide(&input)
    }

    fn rb() -> MorpRb {
        MorpRb::new(RbParams::default(), RobotConfig::default()).unwrap()
    }

    #[test]
    fn goal_seeking_uses_the_wrapped_heading_error() {
        let mut p = rb();
        let free = lanes([F; 7]);
        let c = decide(&mut p, &free, (3.0, 0.0));
        assert!(
            (c.linear_mps - 0.26).abs() < 1e-12 && c.angular_radps.abs() < 1e-12,
            "{c:?}"
        );
        // 45 degrees left and far -> half the gentle gain, turning left.
        let c = decide(&mut p, &free, (20.0, 20.0));
        assert!((c.angular_radps - 0.1).abs() < 1e-9, "{c:?}");
        // 45 degrees left and near: the arc through the goal, 2 sin(45 deg) / 2.83 m = 0.5 /m.
        let c = decide(&mut p, &free, (2.0, 2.0));
        assert!((c.angular_radps - 0.26 * 0.5).abs() < 1e-9, "{c:?}");
        // Beside the robot, 0.5 m away: that arc needs 4 /m, more than the turn rate allows at
        // cruise, so the robot slows down to fly it.
        let c = decide(&mut p, &free, (0.0, -0.5));
        let turn = 25f64.to_radians();
        assert!((c.angular_radps + turn).abs() < 1e-9, "{c:?}");
        assert!((c.linear_mps - turn / 4.0).abs() < 1e-9, "{c:?}");
        // Directly behind, slightly right: saturates to the right, never flips sign by wrap.
        let c = decide(&mut p, &free, (-3.0, -0.01));
        assert!((c.angular_radps + 0.2).abs() < 1e-9, "{c:?}");
        let c = decide(&mut p, &free, (0.1, 0.1));
        assert_eq!(c, VelocityCommand::STOP);
        assert_eq!(p.last_action(), Some(RbAction::GoalReached));
    }

    /// Drives a unicycle with the policy's commands on free lanes until it is within the goal
    /// tolerance; returns the time it took, or `None` after `limit_s`.
    fn time_to_reach(goal_in_start: (f64, f64), limit_s: f64) -> Option<f64> {
        let mut p = rb();
        let free = lanes([F; 7]);
        let (mut x, mut y, mut yaw, mut last) = (0.0f64, 0.0f64, 0.0f64, VelocityCommand::STOP);
        let dt = 1.0 / 30.0;
        let mut t = 0.0;
        while t < limit_s {
            let (dx, dy) = (goal_in_start.0 - x, goal_in_start.1 - y);
            let goal = Point2::new(yaw.cos() * dx + yaw.sin() * dy, -yaw.sin() * dx + yaw.cos() * dy);
            let input = PolicyInput {
                lanes: &free,
                goal_in_robot: goal,
                velocity_now: last,
                last_command: last,
                dt_s: dt,
            };
            let c = p.decide(&input);
            if p.last_action() == Some(RbAction::GoalReached) {
                return Some(t);
            }
            x += c.linear_mps * yaw.cos() * dt;
            y += c.linear_mps * yaw.sin() * dt;
            yaw += c.angular_radps * dt;
            last = c;
            t += dt;
        }
        None
    }

    #[test]
    fn goal_seeking_reaches_a_goal_beside_the_robot_instead_of_orbiting_it() {
        // With the gentle gain alone (0.2 rad/s at 90 degrees, a 1.3 m turning circle at cruise)
        // these goals are orbited until the timeout.
        for goal in [(0.0, 0.8), (0.3, -0.7), (-0.5, 0.6), (1.0, 1.0)] {
            let t = time_to_reach(goal, 60.0);
            assert!(t.is_some_and(|t| t < 15.0), "goal {goal:?}: {t:?}");
        }
        // A goal far ahead is still reached on the gentle gain.
        assert!(time_to_reach((8.0, 2.0), 60.0).is_some());
    }

    #[test]
    fn rotation_is_in_place_and_curves_move_forward_slowly() {
        let mut p = rb();
        let c = decide(&mut p, &lanes([F, F, T, T, F, F, F]), (3.0, 0.0));
        assert_eq!(c.linear_mps, 0.0);
        assert!((c.angular_radps + 25f64.to_radians()).abs() < 1e-12, "{c:?}");
        let c = decide(&mut p, &lanes([F, F, T, F, F, F, F]), (3.0, 0.0));
        assert!(c.linear_mps > 0.0 && c.linear_mps <= 0.13 + 1e-12, "{c:?}");
        assert!(c.angular_radps < 0.0);
    }

    #[test]
    fn boxed_in_keeps_turning_the_same_way_until_reset() {
        let mut p = rb();
        decide(&mut p, &lanes([F, F, T, T, F, F, F]), (3.0, 0.0)); // rotating right
        let c = decide(&mut p, &lanes([T; 7]), (3.0, 1.0)); // goal is left, but keep turning right
        assert!(c.angular_radps < 0.0 && c.linear_mps == 0.0, "{c:?}");
        p.reset();
        let c = decide(&mut p, &lanes([T; 7]), (3.0, 1.0));
        assert!(c.angular_radps > 0.0, "{c:?}");
        assert_eq!(p.name(), "morp-rb");
    }

    /// One decision with the robot moving at `v` (m/s, rad/s) for `dt` since the last one.
    fn step(rb: &mut MorpRb, l: &[LaneResult], goal: (f64, f64), v: (f64, f64), dt: f64) -> VelocityCommand {
        let now = VelocityCommand::new(v.0, v.1);
        rb.decide(&PolicyInput {
            lanes: l,
            goal_in_robot: Point2::new(goal.0, goal.1),
            velocity_now: now,
            last_command: now,
            dt_s: dt,
        })
    }

    fn no_memory() -> MorpRb {
        let p = RbParams {
            memory_s: 0.0,
            ..RbParams::default()
        };
        MorpRb::new(p, RobotConfig::default()).unwrap()
    }

    /// The centre three lanes blocked at `range_m`.
    fn wall_ahead(range_m: f64) -> Vec<LaneResult> {
        let mut l = lanes([F; 7]);
        for lane in &mut l[2..5] {
            lane.dead_end.range_m = range_m;
            lane.dead_end.reason = LaneStop::ObstacleRising;
        }
        l
    }

    #[test]
    fn an_obstacle_in_the_blind_zone_stays_blocked() {
        // An obstacle 0.5 m ahead; the robot creeps 0.2 m closer and it drops below the lanes'
        // first visible floor (0.4 m): the frame now reads free.
        for (mut p, remembers) in [(rb(), true), (no_memory(), false)] {
            step(&mut p, &wall_ahead(0.5), (3.0, 0.0), (0.0, 0.0), 1.0 / 30.0);
            let c = step(&mut p, &lanes([F; 7]), (3.0, 0.0), (0.1, 0.0), 2.0);
            if remembers {
                assert_eq!(c.linear_mps, 0.0, "{c:?}");
                assert!(
                    matches!(p.last_action(), Some(RbAction::Rotate(_))),
                    "{:?}",
                    p.last_action()
                );
            } else {
                assert!(c.linear_mps > 0.0 && p.last_action() == Some(RbAction::SeekGoal));
            }
        }
        // The same free frame with the obstacle still 0.3 m away but seen through (the lane sees
        // floor to 3 m where the point was 0.45 m ahead): a person who left is forgotten.
        let mut p = rb();
        step(&mut p, &wall_ahead(0.6), (3.0, 0.0), (0.0, 0.0), 1.0 / 30.0);
        let c = step(&mut p, &lanes([F; 7]), (3.0, 0.0), (0.15, 0.0), 1.0 / 30.0);
        assert!(
            c.linear_mps > 0.0 && p.last_action() == Some(RbAction::SeekGoal),
            "{c:?}"
        );
    }

    #[test]
    fn goal_seeking_does_not_turn_back_into_an_obstacle_it_turned_away_from() {
        // A wall across all lanes 0.45 m ahead, the goal ahead-left beyond it. The robot rotates
        // right in place by 45 degrees; the frame now reads free (the wall's left part is
        // beside the robot, out of the lanes), and the goal is 83 degrees left, 1.3 m away.
        let turn = -45f64.to_radians();
        let goal = (1.0f64, 0.8f64);
        let goal_after = (
            turn.cos() * goal.0 + turn.sin() * goal.1,
            -turn.sin() * goal.0 + turn.cos() * goal.1,
        );
        let mut wall = lanes([T; 7]);
        for l in &mut wall {
            l.dead_end.range_m = 0.45;
        }
        let free = lanes([F; 7]);
        // What is known of the wall after the turn: the points beside the robot.
        let mut known = ObstacleMemory::default();
        known.observe(&wall, 0.4, 1.5);
        known.advance(0.0, turn, 1.0, 5.0, 5.0);
        known.observe(&free, 0.4, 1.5);
        assert!(!known.points().is_empty());
        let fp = Footprint {
            length_m: 0.33,
            width_m: 0.335,
            offset_x_m: 0.0,
        };
        let everything = LaneView::of(&[], 0.4);
        for (mut p, remembers) in [(rb(), true), (no_memory(), false)] {
            step(&mut p, &wall, goal, (0.0, 0.0), 1.0 / 30.0);
            let c = step(&mut p, &free, goal_after, (0.0, turn), 1.0);
            let clear = c.linear_mps <= 0.0
                || known.arc_is_clear(&fp, &everything, 0.0, c.angular_radps / c.linear_mps, 0.5, 0.05);
            assert_eq!(clear, remembers, "{c:?} {:?}", p.last_action());
            if !remembers {
                assert!(c.angular_radps > 0.0, "turns left towards the goal: {c:?}");
            }
        }
    }

    #[test]
    fn an_in_place_rotation_keeps_its_direction_until_the_robot_moves_on() {
        let mut p = rb();
        // Centre and left blocked: rotate right.
        let c = decide(&mut p, &lanes([F, F, T, T, F, F, F]), (3.0, 0.0));
        assert!(c.angular_radps < 0.0 && c.linear_mps == 0.0);
        // Now centre and right blocked (the rotation brought another obstacle into view): the
        // lane logic alone would turn back left, between the two, for ever.
        let c = decide(&mut p, &lanes([F, F, F, T, T, F, F]), (3.0, 0.0));
        assert!(c.angular_radps < 0.0 && c.linear_mps == 0.0, "{c:?}");
        // Once it moves on, the next rotation picks its side afresh.
        decide(&mut p, &lanes([F; 7]), (3.0, 0.0));
        let c = decide(&mut p, &lanes([F, F, F, T, T, F, F]), (3.0, 0.0));
        assert!(c.angular_radps > 0.0, "{c:?}");
    }

    #[test]
    fn slows_down_as_the_nearest_dead_end_ahead_comes_close() {
        let mut p = rb();
        let mut speeds = Vec::new();
        for r in [3.0, 1.5, 1.2, 1.0, 0.85] {
            let mut l = lanes([F; 7]);
            l[3].dead_end = DeadEnd {
                range_m: r,
                lateral_m: 0.0,
                row: Some(260),
                reason: LaneStop::ObstacleRising,
                ground_samples: 9,
            };
            speeds.push(decide(&mut p, &l, (3.0, 0.0)).linear_mps);
        }
        assert!(
            (speeds[0] - 0.26).abs() < 1e-12 && (speeds[1] - 0.26).abs() < 1e-12,
            "{speeds:?}"
        );
        assert!(speeds.windows(2).all(|w| w[1] < w[0] + 1e-12), "{speeds:?}");
        assert!(speeds[4] >= 0.26 * 0.3 - 1e-12 && speeds[4] < 0.1, "{speeds:?}");
        // An obstacle in an outer lane (outside the body) does not slow the robot.
        let mut l = lanes([F; 7]);
        l[0].dead_end.range_m = 1.0;
        l[0].dead_end.reason = LaneStop::ObstacleRising;
        assert!((decide(&mut p, &l, (3.0, 0.0)).linear_mps - 0.26).abs() < 1e-12);
    }

    #[test]
    fn commands_respect_robot_limits_and_acceleration() {
        let robot = RobotConfig {
            max_linear_mps: 0.2,
            ..RobotConfig::default()
        };
        let mut p = MorpRb::new(
            RbParams {
                cruise_mps: 0.5,
                ..RbParams::default()
            },
            robot.clone(),
        )
        .unwrap();
        let free = lanes([F; 7]);
        let input = PolicyInput {
            lanes: &free,
            goal_in_robot: Point2::new(3.0, 0.0),
            velocity_now: VelocityCommand::STOP,
            last_command: VelocityCommand::STOP,
            dt_s: 0.05,
        };
        let c = p.decide(&input);
        assert!(
            (c.linear_mps - robot.max_linear_accel_mps2 * 0.05).abs() < 1e-12,
            "{c:?}"
        );
        let c = p.decide(&PolicyInput { dt_s: 1.0, ..input });
        assert!((c.linear_mps - 0.2).abs() < 1e-12, "{c:?}");
        assert!(MorpRb::new(
            RbParams {
                blocked_range_m: 2.0,
                ..RbParams::default()
            },
            RobotConfig::default()
        )
        .is_err());
    }
}
