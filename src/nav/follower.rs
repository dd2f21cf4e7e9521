//! Path following: a pure-pursuit waypoint tracker that turns a planned path into velocity
//! commands within the robot's limits, hands control to the local policy (MORP-RB or MORP-IL)
//! when MORP reports an obstacle ahead, and says when to replan.
//!
//! Entry point: [`follow`], a pure step function called once per control tick with the
//! [`FollowerState`] it owns, the robot pose, the path, a [`FollowerInput`] and
//! [`FollowerParams`]. It returns a [`FollowerOutput`]: the command and a [`FollowerStatus`].
//! The caller acts on the status: `Following`/`Arrived` → send `cmd`; `LocalPolicy` → send the
//! local policy's command instead (and [`FollowerState::note_command`] it, so acceleration
//! limits continue from the real velocity); `Strayed`/`Blocked` → replan from the current pose
//! and [`FollowerState::reset`]. [`hand_over`] is the pure local-policy decision.
//!
//! Departures from the original DAP tracker (ORIGINAL_CODE.md §5): it steered with a
//! proportional heading controller toward the next waypoint, switching waypoints within
//! 0.5 m, at a constant speed. Pure pursuit tracks a look-ahead point on the continuous path
//! (0.5 m, the same reach), slows for curvature and for the goal, turns in place when the
//! path is behind the robot, and limits accelerations. The original's mode switch gave MORP
//! control whenever it reported "YES OBSTACLE"; here a distance threshold with hysteresis
//! avoids chattering between the two controllers.

use serde::{Deserialize, Serialize};

use super::geom::{wrap_angle, Point2, Pose2};
use super::planner::PlanningMap;
use crate::config::{check_range, ConfigError};
use crate::hw::VelocityCommand;

/// Follower tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FollowerParams {
    /// Pure-pursuit look-ahead distance along the path, meters.
    pub lookahead_m: f64,
    /// Arrived when the robot is this close to the final waypoint, meters.
    pub goal_tolerance_m: f64,
    /// Distance over which the speed ramps down towards the goal, meters.
    pub goal_slowdown_m: f64,
    /// Smallest forward speed while approaching the goal, m/s.
    pub min_linear_mps: f64,
    pub max_linear_mps: f64,
    pub max_angular_radps: f64,
    pub max_linear_accel_mps2: f64,
    pub max_angular_accel_radps2: f64,
    /// Turn in place when the look-ahead point is more than this off the heading, radians.
    pub rotate_in_place_rad: f64,
    /// Proportional gain of the in-place turn, 1/s.
    pub rotate_gain_per_s: f64,
    /// Strayed (replan) when farther than this from the path, meters.
    pub stray_distance_m: f64,
    /// Hand control to the local policy when MORP sees an obstacle closer than this, meters.
    pub handover_distance_m: f64,
    /// Take control back when MORP's obstacle is farther than this (or gone), meters.
    pub release_distance_m: f64,
    /// How far ahead along the path the map is checked for blockage, meters.
    pub blocked_horizon_m: f64,
}

impl Default for FollowerParams {
    fn default() -> Self {
        Self {
            lookahead_m: 0.5,
            goal_tolerance_m: 0.15,
            goal_slowdown_m: 0.6,
            min_linear_mps: 0.05,
            max_linear_mps: 0.26,
            max_angular_radps: 1.82,
            max_linear_accel_mps2: 1.0,
            max_angular_accel_radps2: 4.0,
            rotate_in_place_rad: 1.0,
            rotate_gain_per_s: 2.0,
            stray_distance_m: 0.6,
            handover_distance_m: 0.8,
            release_distance_m: 1.2,
            blocked_horizon_m: 2.0,
        }
    }
}

impl FollowerParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("follower.lookahead_m", self.lookahead_m, 0.05, 5.0)?;
        check_range("follower.goal_tolerance_m", self.goal_tolerance_m, 0.01, 2.0)?;
        check_range("follower.goal_slowdown_m", self.goal_slowdown_m, 0.0, 10.0)?;
        check_range("follower.max_linear_mps", self.max_linear_mps, 0.01, 5.0)?;
        check_range("follower.min_linear_mps", self.min_linear_mps, 0.0, self.max_linear_mps)?;
        check_range("follower.max_angular_radps", self.max_angular_radps, 0.01, 20.0)?;
        check_range("follower.max_linear_accel_mps2", self.max_linear_accel_mps2, 0.01, 50.0)?;
        check_range(
            "follower.max_angular_accel_radps2",
            self.max_angular_accel_radps2,
            0.01,
            200.0,
        )?;
        check_range(
            "follower.rotate_in_place_rad",
            self.rotate_in_place_rad,
            0.1,
            std::f64::consts::PI,
        )?;
        check_range("follower.rotate_gain_per_s", self.rotate_gain_per_s, 0.1, 50.0)?;
        check_range("follower.stray_distance_m", self.stray_distance_m, 0.05, 10.0)?;
        check_range("follower.handover_distance_m", self.handover_distance_m, 0.0, 10.0)?;
        check_range(
            "follower.release_distance_m",
            self.release_distance_m,
            self.handover_distance_m,
            20.0,
        )?;
        check_range("follower.blocked_horizon_m", self.blocked_horizon_m, 0.0, 50.0)?;
        Ok(())
    }
}

/// What MORP reports this tick: the distance to the nearest obstacle in the robot's lane, if
/// any (from its dead-end rows or the local policy's own view).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MorpReport {
    pub obstacle_ahead_m: Option<f64>,
}

/// Everything besides the pose and path that one tick needs.
#[derive(Debug, Clone, Copy)]
pub struct FollowerInput<'a> {
    /// Time since the previous tick, seconds (for the acceleration limits).
    pub dt_s: f64,
    pub morp: MorpReport,
    /// The current map, to detect a path blocked by newly mapped obstacles. `None` skips it.
    pub map: Option<&'a PlanningMap>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FollowerStatus {
    Following,
    Arrived,
    /// Farther than `stray_distance_m` from the path: replan.
    Strayed {
        cross_track_m: f64,
    },
    /// The path within the horizon crosses an unsafe cell of the current map: replan.
    Blocked {
        at: Point2<f64>,
    },
    /// The local policy drives (MORP sees an obstacle this close).
    LocalPolicy {
        obstacle_ahead_m: f64,
    },
    /// The path is empty.
    NoPath,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerOutput {
    pub cmd: VelocityCommand,
    pub status: FollowerStatus,
    /// The pure-pursuit target: for display, and for the local policy to steer to while it
    /// has control (`LocalPolicy`).
    pub target: Option<Point2<f64>>,
    /// Distance from the robot to the path, meters.
    pub cross_track_m: f64,
}

/// The follower's memory between ticks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FollowerState {
    /// Index of the path segment the robot was last projected onto (progress never goes back,
    /// so a path that passes near itself is not short-cut).
    pub segment: usize,
    /// The last command sent to the wheels.
    pub last_cmd: VelocityCommand,
    /// Whether the local policy has control.
    pub local: bool,
}

impl FollowerState {
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts over on a new path, keeping the current velocity for the acceleration limits.
    pub fn reset(&mut self) {
        self.segment = 0;
    }

    /// Records a command sent by someone else (the local policy).
    pub fn note_command(&mut self, cmd: VelocityCommand) {
        self.last_cmd = cmd;
    }
}

/// The hand-over decision with hysteresis: `true` when the local policy should drive.
pub fn hand_over(currently_local: bool, morp: &MorpReport, params: &FollowerParams) -> bool {
    match morp.obstacle_ahead_m {
        None => false,
        Some(d) if currently_local => d <= params.release_distance_m,
        Some(d) => d <= params.handover_distance_m,
    }
}

fn project(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> (f64, Point2<f64>) {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (t, a + ab * t)
}

fn step_toward(from: f64, to: f64, max_step: f64) -> f64 {
    from + (to - from).clamp(-max_step, max_step)
}

/// One control tick. See the module doc for what to do with each status.
pub fn follow(
    state: &mut FollowerState,
    pose: &Pose2,
    path: &[Point2<f64>],
    input: &FollowerInput,
    params: &FollowerParams,
) -> FollowerOutput {
    let here = pose.position();
    let limit = |state: &mut FollowerState, want: VelocityCommand| -> VelocityCommand {
        let dt = if input.dt_s.is_finite() {
            input.dt_s.max(0.0)
        } else {
            0.0
        };
        let v = step_toward(
            state.last_cmd.linear_mps,
            want.linear_mps,
            params.max_linear_accel_mps2 * dt,
        );
        let w = step_toward(
            state.last_cmd.angular_radps,
            want.angular_radps,
            params.max_angular_accel_radps2 * dt,
        );
        let cmd = VelocityCommand::new(
            v.clamp(-params.max_linear_mps, params.max_linear_mps),
            w.clamp(-params.max_angular_radps, params.max_angular_radps),
        );
        state.last_cmd = cmd;
        cmd
    };
    if path.is_empty() {
        let cmd = limit(state, VelocityCommand::STOP);
        return FollowerOutput {
            cmd,
            status: FollowerStatus::NoPath,
            target: None,
            cross_track_m: f64::INFINITY,
        };
    }

    // Progress: the closest point on the path within a window ahead of the last segment.
    let last = path.len().saturating_sub(2);
    state.segment = state.segment.min(last);
    let window_m = 2.0 * params.lookahead_m + params.stray_distance_m + 1.0;
    let (mut best_seg, mut best_pt, mut best_d) = (state.segment, path[state.segment], f64::INFINITY);
    let mut walked = 0.0;
    for k in state.segment..=last {
        let (a, b) = (path[k], path[(k + 1).min(path.len() - 1)]);
        let (_, q) = project(here, a, b);
        let d = (here - q).norm();
        if d < best_d {
            (best_seg, best_pt, best_d) = (k, q, d);
        }
        // Path length ahead of the robot's projection onto its current segment: measured from
        // the segment's start instead, a segment longer than the window would hide every later
        // one, progress would stall at its end and the pursuit point would fall behind.
        walked += if k == state.segment {
            (b - q).norm()
        } else {
            (b - a).norm()
        };
        if walked > window_m {
            break;
        }
    }
    state.segment = best_seg;
    let cross_track_m = best_d;
    let goal = path[path.len() - 1];
    let to_goal = (goal - here).norm();

    if to_goal <= params.goal_tolerance_m {
        state.local = false;
        let cmd = limit(state, VelocityCommand::STOP);
        return FollowerOutput {
            cmd,
            status: FollowerStatus::Arrived,
            target: Some(goal),
            cross_track_m,
        };
    }

    // The pure-pursuit point: where the follower steers, and where the local policy steers
    // while it has control, so that it keeps to the path's side of an obstacle and around the
    // path's corners instead of heading straight for the final goal through a wall.
    let target = walk(path, best_seg, best_pt, params.lookahead_m)
        .last()
        .copied()
        .unwrap_or(goal);

    // Local policy hand-over.
    state.local = hand_over(state.local, &input.morp, params);
    if state.local {
        let d = input.morp.obstacle_ahead_m.unwrap_or(f64::INFINITY);
        return FollowerOutput {
            cmd: state.last_cmd,
            status: FollowerStatus::LocalPolicy { obstacle_ahead_m: d },
            target: Some(target),
            cross_track_m,
        };
    }

    if cross_track_m > params.stray_distance_m {
        let cmd = limit(state, VelocityCommand::STOP);
        return FollowerOutput {
            cmd,
            status: FollowerStatus::Strayed { cross_track_m },
            target: None,
            cross_track_m,
        };
    }

    // Blockage: the path ahead (up to the horizon) must stay in safe cells of the current map.
    if let Some(map) = input.map {
        let ahead = walk(path, best_seg, best_pt, params.blocked_horizon_m);
        for w in ahead.windows(2) {
            if let Some(at) = first_unsafe(map, w[0], w[1], here) {
                let cmd = limit(state, VelocityCommand::STOP);
                return FollowerOutput {
                    cmd,
                    status: FollowerStatus::Blocked { at },
                    target: None,
                    cross_track_m,
                };
            }
        }
    }
    // Pure pursuit towards the target, in the robot frame.
    let local = pose.inverse().transform_point(target);
    let l2 = local.coords.norm_squared().max(1e-12);
    let alpha = wrap_angle(local.y.atan2(local.x));
    let want = if alpha.abs() > params.rotate_in_place_rad {
        VelocityCommand::new(
            0.0,
            (params.rotate_gain_per_s * alpha).clamp(-params.max_angular_radps, params.max_angular_radps),
        )
    } else {
        let kappa = 2.0 * local.y / l2;
        let ramp = if params.goal_slowdown_m > 0.0 {
            (to_goal / params.goal_slowdown_m).min(1.0)
        } else {
            1.0
        };
        let mut v = (params.max_linear_mps * ramp).max(params.min_linear_mps.min(params.max_linear_mps));
        if (kappa * v).abs() > params.max_angular_radps {
            v = params.max_angular_radps / kappa.abs();
        }
        VelocityCommand::new(v, kappa * v)
    };
    let cmd = limit(state, want);
    FollowerOutput {
        cmd,
        status: FollowerStatus::Following,
        target: Some(target),
        cross_track_m,
    }
}

/// The path from `from` (a point on segment `seg`) onwards, cut `length_m` along it.
fn walk(path: &[Point2<f64>], seg: usize, from: Point2<f64>, length_m: f64) -> Vec<Point2<f64>> {
    let mut out = vec![from];
    let mut left = length_m;
    let mut a = from;
    for &b in &path[seg + 1..] {
        let d = (b - a).norm();
        if d >= left {
            out.push(a + (b - a) * (left / d.max(1e-12)));
            return out;
        }
        left -= d;
        out.push(b);
        a = b;
    }
    out
}

/// The first unsafe point along `a → b`, sampled every half cell, ignoring points within the
/// robot's inflation radius of `robot` (the robot may itself stand in the inflated zone).
fn first_unsafe(map: &PlanningMap, a: Point2<f64>, b: Point2<f64>, robot: Point2<f64>) -> Option<Point2<f64>> {
    let res = map.grid().resolution_m();
    let n = ((b - a).norm() / (0.5 * res)).ceil().max(1.0) as usize;
    let skip = map.params().inflation_radius_m + res;
    (0..=n)
        .map(|i| a + (b - a) * (i as f64 / n as f64))
        .filter(|p| (*p - robot).norm() > skip)
        .find(|p| map.grid().limits().cell_of(*p).is_none_or(|c| !map.is_safe(c)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};
    use crate::nav::planner::PlannerParams;

    struct Run {
        pose: Pose2,
        ticks: usize,
        status: FollowerStatus,
        max_cross_track_m: f64,
        max_dv: f64,
        max_dw: f64,
        max_v: f64,
        max_w: f64,
    }

    /// Integrates a unicycle at 20 Hz until a terminal status or `max_ticks`.
    fn drive(
        mut pose: Pose2,
        path: &[Point2<f64>],
        params: &FollowerParams,
        map: Option<&PlanningMap>,
        max_ticks: usize,
    ) -> Run {
        let dt = 0.05;
        let mut st = FollowerState::new();
        let mut run = Run {
            pose,
            ticks: 0,
            status: FollowerStatus::Following,
            max_cross_track_m: 0.0,
            max_dv: 0.0,
            max_dw: 0.0,
            max_v: 0.0,
            max_w: 0.0,
        };
        let mut prev = VelocityCommand::STOP;
        for t in 0..max_ticks {
            let out = follow(
                &mut st,
                &pose,
                path,
                &FollowerInput {
                    dt_s: dt,
                    morp: MorpReport::default(),
                    map,
                },
                params,
            );
            run.status = out.status;
            run.ticks = t;
            run.max_cross_track_m = run.max_cross_track_m.max(out.cross_track_m);
            run.max_dv = run.max_dv.max((out.cmd.linear_mps - prev.linear_mps).abs() / dt);
            run.max_dw = run.max_dw.max((out.cmd.angular_radps - prev.angular_radps).abs() / dt);
            run.max_v = run.max_v.max(out.cmd.linear_mps.abs());
            run.max_w = run.max_w.max(out.cmd.angular_radps.abs());
            prev = out.cmd;
            if out.status != FollowerStatus::Following {
                break;
            }
            let (v, w) = (out.cmd.linear_mps, out.cmd.angular_radps);
            pose = Pose2::new(
                pose.x_m + v * pose.yaw_rad.cos() * dt,
                pose.y_m + v * pose.yaw_rad.sin() * dt,
                wrap_angle(pose.yaw_rad + w * dt),
            );
        }
        run.pose = pose;
        run
    }

    fn pts(v: &[(f64, f64)]) -> Vec<Point2<f64>> {
        v.iter().map(|(x, y)| Point2::new(*x, *y)).collect()
    }

    #[test]
    fn defaults_validate() {
        FollowerParams::default().validate().unwrap();
        let e = FollowerParams {
            release_distance_m: 0.1,
            ..Default::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("follower.release_distance_m"), "{e}");
    }

    #[test]
    fn straight_line_arrives_within_limits() {
        let p = FollowerParams::default();
        let r = drive(
            Pose2::new(0.0, 0.0, 0.0),
            &pts(&[(0.0, 0.0), (3.0, 0.0)]),
            &p,
            None,
            2000,
        );
        assert_eq!(r.status, FollowerStatus::Arrived);
        assert!((r.pose.x_m - 3.0).abs() <= p.goal_tolerance_m + 1e-9 && r.pose.y_m.abs() < 1e-6);
        // 3 m at 0.26 m/s is 11.5 s; allow the ramps.
        assert!(r.ticks < 20 * 16, "{} ticks", r.ticks);
        assert!(r.max_v <= p.max_linear_mps + 1e-12 && r.max_w <= p.max_angular_radps + 1e-12);
        assert!(r.max_dv <= p.max_linear_accel_mps2 + 1e-9 && r.max_dw <= p.max_angular_accel_radps2 + 1e-9);
    }

    #[test]
    fn turns_corners_and_stays_on_the_path() {
        let p = FollowerParams::default();
        let path = pts(&[(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]);
        let r = drive(Pose2::new(0.0, 0.0, 0.0), &path, &p, None, 4000);
        assert_eq!(r.status, FollowerStatus::Arrived);
        assert!(r.max_cross_track_m < 0.2, "cross-track {}", r.max_cross_track_m);
        assert!(r.max_dw <= p.max_angular_accel_radps2 + 1e-9);
    }

    #[test]
    fn segments_longer_than_the_search_window_still_progress() {
        // The first leg (4 m) is longer than the progress window (2.6 m with the defaults).
        let p = FollowerParams::default();
        let path = pts(&[(0.0, 0.0), (4.0, 0.0), (4.0, 3.0)]);
        let r = drive(Pose2::new(0.0, 0.0, 0.0), &path, &p, None, 6000);
        assert_eq!(r.status, FollowerStatus::Arrived);
        assert!(r.max_cross_track_m < 0.2, "cross-track {}", r.max_cross_track_m);
    }

    #[test]
    fn path_behind_turns_in_place_first() {
        let p = FollowerParams::default();
        let mut st = FollowerState::new();
        let path = pts(&[(0.0, 0.0), (-2.0, 0.0)]);
        let out = follow(
            &mut st,
            &Pose2::new(0.0, 0.0, 0.0),
            &path,
            &FollowerInput {
                dt_s: 0.05,
                morp: MorpReport::default(),
                map: None,
            },
            &p,
        );
        assert_eq!(out.cmd.linear_mps, 0.0);
        assert!(out.cmd.angular_radps.abs() > 0.0);
        let r = drive(Pose2::new(0.0, 0.0, 0.0), &path, &p, None, 2000);
        assert_eq!(r.status, FollowerStatus::Arrived);
    }

    #[test]
    fn far_from_the_path_is_strayed() {
        let r = drive(
            Pose2::new(0.0, 1.0, 0.0),
            &pts(&[(0.0, 0.0), (3.0, 0.0)]),
            &FollowerParams::default(),
            None,
            10,
        );
        assert!(matches!(r.status, FollowerStatus::Strayed { cross_track_m } if (cross_track_m - 1.0).abs() < 1e-9));
    }

    #[test]
    fn hand_over_has_hysteresis() {
        let p = FollowerParams::default();
        let m = |d: Option<f64>| MorpReport { obstacle_ahead_m: d };
        assert!(!hand_over(false, &m(None), &p));
        assert!(!hand_over(false, &m(Some(1.0)), &p));
        assert!(hand_over(false, &m(Some(0.5)), &p));
        assert!(hand_over(true, &m(Some(1.0)), &p));
        assert!(!hand_over(true, &m(Some(1.5)), &p));
        assert!(!hand_over(true, &m(None), &p));

        let mut st = FollowerState::new();
        let path = pts(&[(0.0, 0.0), (3.0, 0.0)]);
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let tick = |st: &mut FollowerState, d: Option<f64>| {
            follow(
                st,
                &pose,
                &path,
                &FollowerInput {
                    dt_s: 0.05,
                    morp: m(d),
                    map: None,
                },
                &p,
            )
            .status
        };
        assert_eq!(
            tick(&mut st, Some(0.5)),
            FollowerStatus::LocalPolicy { obstacle_ahead_m: 0.5 }
        );
        assert_eq!(
            tick(&mut st, Some(1.0)),
            FollowerStatus::LocalPolicy { obstacle_ahead_m: 1.0 }
        );
        assert_eq!(tick(&mut st, None), FollowerStatus::Following);
    }

    #[test]
    fn local_policy_is_given_the_pursuit_point_around_the_corner() {
        let p = FollowerParams::default();
        let mut st = FollowerState::new();
        let path = pts(&[(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)]);
        let out = follow(
            &mut st,
            &Pose2::new(1.8, 0.0, 0.0),
            &path,
            &FollowerInput {
                dt_s: 0.05,
                morp: MorpReport {
                    obstacle_ahead_m: Some(0.3),
                },
                map: None,
            },
            &p,
        );
        assert!(matches!(out.status, FollowerStatus::LocalPolicy { .. }), "{out:?}");
        // 0.2 m to the corner, then the rest of the 0.5 m look-ahead up the next leg.
        let t = out.target.unwrap();
        assert!((t - Point2::new(2.0, 0.3)).norm() < 1e-9, "{t:?}");
    }

    #[test]
    fn obstacle_on_the_path_in_the_map_is_blocked() {
        let mut g = OccupancyGrid::new(MapLimits::new(80, 40, 0.05, 0.0, 0.0), CellState::Free);
        let map_free = PlanningMap::new(g.clone(), &PlannerParams::default());
        for r in 15..25 {
            g.set(Cell::new(40, r), CellState::Occupied);
        }
        let map = PlanningMap::new(g, &PlannerParams::default());
        let path = pts(&[(0.5, 1.0), (3.5, 1.0)]);
        let p = FollowerParams::default();
        let r = drive(Pose2::new(0.5, 1.0, 0.0), &path, &p, Some(&map_free), 3000);
        assert_eq!(r.status, FollowerStatus::Arrived);
        let r = drive(Pose2::new(0.5, 1.0, 0.0), &path, &p, Some(&map), 3000);
        match r.status {
            FollowerStatus::Blocked { at } => {
                // Reported within the horizon, before reaching the wall's inflated zone.
                assert!(
                    at.x < 2.0 && at.x > 1.5 && r.pose.x_m < at.x,
                    "at {at:?}, robot {:?}",
                    r.pose
                );
            }
            s => panic!("expected Blocked, got {s:?}"),
        }
    }
}
