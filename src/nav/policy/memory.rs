//! A short-term memory of obstacles beside and just ahead of the robot, for lane policies.
//!
//! MORP sees only what its lanes cover: a strip as wide as the robot, from the first visible
//! floor (about 0.3 m ahead of DPoom's axle: the camera cannot see nearer) to the dead-ends. An
//! obstacle the robot has turned away from leaves that strip and is forgotten, so goal seeking
//! turns straight back into it; a corner the robot creeps up to vanishes into the blind zone
//! just ahead of the bumper. Both were collisions in the benchmark's paper-static suite.
//!
//! [`ObstacleMemory`] keeps the lanes' recent dead-ends as points in `base_link` and carries
//! them with the robot's own motion (dead reckoning from the measured velocity, the policy's
//! only motion input; the drift of a few seconds of odometry is millimetres). Entry points:
//! - [`ObstacleMemory::advance`]: move the points by the robot's motion over `dt`, age them,
//!   forget the old and the far.
//! - [`ObstacleMemory::observe`]: what the lanes see now overrides memory: points on floor a
//!   lane currently sees as free are dropped (a person who walked away), and every dead-end
//!   where something rises or the floor falls away is remembered.
//! - [`ObstacleMemory::nearest_in_lane`]: the nearest remembered point ahead in a lane's strip,
//!   so a lane stays blocked while its obstacle is in the blind zone.
//! - [`ObstacleMemory::arc_is_clear`]: whether driving an arc for a short distance keeps the
//!   footprint off every remembered point.
//!
//! Pure: plain data in and out, no clock (time comes in as `dt_s`).

use crate::nav::morp::{LaneResult, LaneStop};
use crate::nav::policy::PolicyInput;

/// One remembered obstacle point in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Remembered {
    pub x_m: f64,
    pub y_m: f64,
    /// Time since it was last observed, seconds.
    pub age_s: f64,
}

/// The robot's footprint as the memory checks it: a rectangle in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub length_m: f64,
    pub width_m: f64,
    /// Centre of the rectangle ahead of the axle, meters.
    pub offset_x_m: f64,
}

/// Points closer together than this are one point (the newer replaces the older), meters.
const MERGE_M: f64 = 0.04;
/// Upper bound on remembered points; the oldest go first. 7 lanes at 30 Hz over a few seconds
/// merge to far fewer; the bound keeps a decision's cost fixed whatever happens.
const MAX_POINTS: usize = 160;
/// A free lane only clears memory this far short of its dead-end, meters, so the dead-end just
/// observed is not cleared by its own lane's noise.
const CLEAR_SHORT_M: f64 = 0.05;

/// The memory itself. Empty after [`ObstacleMemory::clear`].
#[derive(Debug, Clone, Default)]
pub struct ObstacleMemory {
    points: Vec<Remembered>,
}

impl ObstacleMemory {
    pub fn points(&self) -> &[Remembered] {
        &self.points
    }

    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// Moves every point by the robot's motion at `v_mps`, `w_radps` over `dt_s` (an exact
    /// unicycle arc), ages them, and forgets points older than `max_age_s` or farther than
    /// `max_range_m` from the axle. Non-finite or negative inputs move nothing.
    pub fn advance(&mut self, v_mps: f64, w_radps: f64, dt_s: f64, max_age_s: f64, max_range_m: f64) {
        let ok = |x: f64| x.is_finite();
        let dt = if ok(dt_s) && dt_s > 0.0 { dt_s } else { 0.0 };
        let (v, w) = if ok(v_mps) && ok(w_radps) {
            (v_mps, w_radps)
        } else {
            (0.0, 0.0)
        };
        let dth = w * dt;
        // The robot's displacement in the old frame.
        let (tx, ty) = if dth.abs() < 1e-9 {
            (v * dt, 0.0)
        } else {
            let r = v / w;
            (r * dth.sin(), r * (1.0 - dth.cos()))
        };
        let (s, c) = dth.sin_cos();
        let max_r2 = max_range_m * max_range_m;
        self.points.retain_mut(|p| {
            let (dx, dy) = (p.x_m - tx, p.y_m - ty);
            p.x_m = c * dx + s * dy;
            p.y_m = -s * dx + c * dy;
            p.age_s += dt;
            p.age_s <= max_age_s && p.x_m * p.x_m + p.y_m * p.y_m <= max_r2
        });
    }

    /// Folds in one frame's lanes (leftmost first): points on floor a lane now sees (from
    /// `near_visible_m` ahead up to short of its dead-end) are forgotten, and each dead-end
    /// nearer than `max_range_m` where something rises or the floor falls away is remembered.
    pub fn observe(&mut self, lanes: &[LaneResult], near_visible_m: f64, max_range_m: f64) {
        let half = lane_half_width(lanes);
        self.points.retain(|p| {
            !lanes.iter().any(|l| {
                (p.y_m - l.offset_m).abs() <= half
                    && p.x_m >= near_visible_m
                    && p.x_m < l.dead_end.range_m - CLEAR_SHORT_M
            })
        });
        for l in lanes {
            let d = &l.dead_end;
            let solid = matches!(d.reason, LaneStop::ObstacleRising | LaneStop::StepDownOrHole);
            if !(solid && d.range_m.is_finite() && d.lateral_m.is_finite()) || d.range_m > max_range_m {
                continue;
            }
            self.points
                .retain(|p| (p.x_m - d.range_m).hypot(p.y_m - d.lateral_m) >= MERGE_M);
            self.points.push(Remembered {
                x_m: d.range_m,
                y_m: d.lateral_m,
                age_s: 0.0,
            });
        }
        if self.points.len() > MAX_POINTS {
            // Oldest first out; ages are non-negative finite numbers.
            self.points.sort_by(|a, b| a.age_s.total_cmp(&b.age_s));
            self.points.truncate(MAX_POINTS);
        }
    }

    /// The nearest remembered point ahead of the axle inside `lane`'s strip, as a range in
    /// meters; `None` when the strip is empty.
    pub fn nearest_in_lane(&self, lane: &LaneResult, half_width_m: f64) -> Option<f64> {
        self.points
            .iter()
            .filter(|p| p.x_m > 0.0 && (p.y_m - lane.offset_m).abs() <= half_width_m)
            .map(|p| p.x_m)
            .min_by(f64::total_cmp)
    }

    /// One decision's update: [`advance`](Self::advance) by the measured velocity over
    /// `input.dt_s`, then [`observe`](Self::observe) the new lanes.
    pub fn track(&mut self, input: &PolicyInput, max_age_s: f64, max_range_m: f64, blind_m: f64) {
        let v = input.velocity_now;
        self.advance(v.linear_mps, v.angular_radps, input.dt_s, max_age_s, max_range_m);
        self.observe(input.lanes, blind_m, max_range_m);
    }

    /// Where `lane` ends with memory folded in, when memory changes it: the nearest remembered
    /// point in its strip, if the lane is free or the point is nearer than its dead-end (the
    /// obstacle is in the blind zone just ahead, or the lane sees past it through a gap).
    pub fn lane_stop(&self, lane: &LaneResult, half_width_m: f64) -> Option<f64> {
        self.nearest_in_lane(lane, half_width_m)
            .filter(|&r| lane.dead_end.reason == LaneStop::Free || r < lane.dead_end.range_m)
    }

    /// Whether the footprint, grown by `margin_m` a side, stays off every remembered point
    /// outside the lanes' `view` (the lane logic answers for what the lanes see) while the robot
    /// drives `distance_m` along the arc of curvature `curvature_per_m` (left
    /// positive), checked at poses at most `step_m` apart. Points the footprint already
    /// touches at the start are ignored: they cannot be steered away from by this arc choice.
    pub fn arc_is_clear(
        &self,
        fp: &Footprint,
        view: &LaneView,
        margin_m: f64,
        curvature_per_m: f64,
        distance_m: f64,
        step_m: f64,
    ) -> bool {
        let (hl, hw) = (fp.length_m / 2.0 + margin_m, fp.width_m / 2.0 + margin_m);
        let inside = |x: f64, y: f64| (x - fp.offset_x_m).abs() <= hl && y.abs() <= hw;
        let reach2 = {
            let r = distance_m + fp.offset_x_m.abs() + hl.hypot(hw);
            r * r
        };
        let steps = (distance_m / step_m.max(1e-3)).ceil().max(1.0) as usize;
        let poses: Vec<(f64, f64, f64, f64)> = (1..=steps)
            .map(|i| {
                let s = distance_m * i as f64 / steps as f64;
                let th = curvature_per_m * s;
                let (x, y) = if th.abs() < 1e-9 {
                    (s, 0.0)
                } else {
                    (th.sin() / curvature_per_m, (1.0 - th.cos()) / curvature_per_m)
                };
                let (sn, cs) = th.sin_cos();
                (x, y, sn, cs)
            })
            .collect();
        self.points
            .iter()
            .filter(|p| p.x_m * p.x_m + p.y_m * p.y_m <= reach2 && !inside(p.x_m, p.y_m) && !view.sees(p))
            .all(|p| {
                poses.iter().all(|&(x, y, sn, cs)| {
                    let (dx, dy) = (p.x_m - x, p.y_m - y);
                    !inside(cs * dx + sn * dy, -sn * dx + cs * dy)
                })
            })
    }
}

/// What the lanes see of the floor: the strip they span, from the first visible floor on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneView {
    /// Half the width of the strip the lanes span, meters (0 = no lanes: the lanes see nothing).
    pub half_span_m: f64,
    /// The first visible floor, meters ahead of the axle.
    pub near_m: f64,
}

impl LaneView {
    /// The view of `lanes` (leftmost first) with the first visible floor at `near_m`.
    pub fn of(lanes: &[LaneResult], near_m: f64) -> Self {
        let half_span_m = lanes
            .iter()
            .map(|l| l.offset_m.abs())
            .reduce(f64::max)
            .map_or(0.0, |o| o + lane_half_width(lanes));
        Self { half_span_m, near_m }
    }

    fn sees(&self, p: &Remembered) -> bool {
        p.x_m >= self.near_m && p.y_m.abs() < self.half_span_m
    }
}

/// Half the width of one lane's strip: half the spacing between neighbouring lanes (5 cm for
/// a single lane).
pub fn lane_half_width(lanes: &[LaneResult]) -> f64 {
    if lanes.len() > 1 {
        (lanes[0].offset_m - lanes[1].offset_m).abs() / 2.0
    } else {
        0.05
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::morp::DeadEnd;

    fn lane(offset_m: f64, range_m: f64, reason: LaneStop) -> LaneResult {
        LaneResult {
            offset_m,
            dead_end: DeadEnd {
                range_m,
                lateral_m: offset_m,
                row: Some(300),
                reason,
                ground_samples: 5,
            },
        }
    }

    /// 7 lanes 0.09 m apart, all free to 3 m except `blocked` (lane index, range).
    fn lanes(blocked: &[(usize, f64)]) -> Vec<LaneResult> {
        (0..7)
            .map(|k| {
                let off = (3.0 - k as f64) * 0.09;
                match blocked.iter().find(|b| b.0 == k) {
                    Some(&(_, r)) => lane(off, r, LaneStop::ObstacleRising),
                    None => lane(off, 3.0, LaneStop::Free),
                }
            })
            .collect()
    }

    const FP: Footprint = Footprint {
        length_m: 0.33,
        width_m: 0.335,
        offset_x_m: 0.0,
    };

    #[test]
    fn points_move_with_the_robot_exactly() {
        let mut m = ObstacleMemory::default();
        m.observe(&lanes(&[(3, 1.0)]), 0.4, 1.5);
        assert_eq!(m.points().len(), 1);
        // Drive 0.5 m straight: the point is 0.5 m ahead.
        m.advance(0.25, 0.0, 2.0, 10.0, 5.0);
        let p = m.points()[0];
        assert!((p.x_m - 0.5).abs() < 1e-12 && p.y_m.abs() < 1e-12, "{p:?}");
        // Turn 90 degrees left in place: the point is on the right.
        m.advance(0.0, std::f64::consts::FRAC_PI_2, 1.0, 10.0, 5.0);
        let p = m.points()[0];
        assert!(p.x_m.abs() < 1e-12 && (p.y_m + 0.5).abs() < 1e-12, "{p:?}");
        // A quarter circle of radius 1 m to the left, from (0, 0) facing +x, ends at (1, 1)
        // facing +y; a point at (1, 2) in the start frame is then 1 m straight ahead.
        let mut m = ObstacleMemory::default();
        m.points.push(Remembered {
            x_m: 1.0,
            y_m: 2.0,
            age_s: 0.0,
        });
        m.advance(std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2, 1.0, 10.0, 5.0);
        let p = m.points()[0];
        assert!((p.x_m - 1.0).abs() < 1e-12 && p.y_m.abs() < 1e-12, "{p:?}");
        assert_eq!(p.age_s, 1.0);
    }

    #[test]
    fn old_far_and_contradicted_points_are_forgotten() {
        let mut m = ObstacleMemory::default();
        m.observe(&lanes(&[(0, 1.0), (6, 1.2)]), 0.4, 1.5);
        assert_eq!(m.points().len(), 2);
        m.advance(0.0, 0.0, 3.0, 5.0, 5.0);
        assert_eq!(m.points().len(), 2);
        m.advance(0.0, 0.0, 2.5, 5.0, 5.0);
        assert!(m.points().is_empty(), "older than 5 s");
        m.observe(&lanes(&[(0, 1.0)]), 0.4, 1.5);
        m.advance(-0.5, 0.0, 2.0, 5.0, 1.5);
        assert!(m.points().is_empty(), "2 m away, beyond 1.5 m");
        // Seen now as free floor: gone. In the blind zone (nearer than the first visible floor)
        // or beyond the lane's new dead-end: kept.
        m.observe(&lanes(&[(3, 1.0), (0, 0.9)]), 0.4, 1.5);
        m.advance(0.7, 0.0, 1.0, 5.0, 5.0); // both are now 0.3 / 0.2 m ahead, blind
        m.observe(&lanes(&[]), 0.4, 1.5);
        assert_eq!(m.points().len(), 2);
        let mut m2 = ObstacleMemory::default();
        m2.observe(&lanes(&[(3, 1.0)]), 0.4, 1.5);
        m2.observe(&lanes(&[(3, 0.8)]), 0.4, 1.5);
        assert_eq!(m2.points().len(), 2, "behind the new dead-end, not seen as floor");
        m2.observe(&lanes(&[]), 0.4, 1.5);
        assert!(m2.points().is_empty(), "the lane sees floor to 3 m");
        // Only rising obstacles and drops are remembered, not invalid stretches or far ones.
        let mut l = lanes(&[]);
        l[2].dead_end.reason = LaneStop::InvalidOrTooClose;
        l[2].dead_end.range_m = 0.6;
        l[4].dead_end.reason = LaneStop::StepDownOrHole;
        l[4].dead_end.range_m = 0.7;
        l[5].dead_end.reason = LaneStop::ObstacleRising;
        l[5].dead_end.range_m = 2.0;
        m2.observe(&l, 0.4, 1.5);
        assert_eq!(m2.points().len(), 1);
        assert_eq!(m2.points()[0].x_m, 0.7);
    }

    #[test]
    fn repeated_sightings_merge_and_the_memory_stays_bounded() {
        let mut m = ObstacleMemory::default();
        for _ in 0..100 {
            m.observe(&lanes(&[(1, 1.0), (2, 1.0), (3, 1.0)]), 0.4, 1.5);
        }
        assert_eq!(m.points().len(), 3);
        m.points = (0..300)
            .map(|i| Remembered {
                x_m: -1.0,
                y_m: i as f64 * 0.01,
                age_s: (i % 100) as f64 + i as f64 * 1e-3,
            })
            .collect();
        m.observe(&[], 0.4, 1.5);
        assert_eq!(m.points().len(), MAX_POINTS);
        let oldest_kept = m.points().iter().map(|p| p.age_s).fold(0.0, f64::max);
        assert!(oldest_kept < 54.0, "the oldest went first: {oldest_kept}");
        m.clear();
        assert!(m.points().is_empty());
        // Garbage motion moves nothing.
        m.observe(&lanes(&[(3, 1.0)]), 0.4, 1.5);
        m.advance(f64::NAN, 1.0, f64::INFINITY, 5.0, 5.0);
        assert_eq!(m.points()[0].x_m, 1.0);
    }

    #[test]
    fn lane_strips_and_arcs_against_remembered_points() {
        let mut m = ObstacleMemory::default();
        for (x_m, y_m) in [(0.3, 0.02), (0.6, 0.0), (0.2, 0.1), (-0.1, 0.0)] {
            m.points.push(Remembered { x_m, y_m, age_s: 0.0 });
        }
        let l = lanes(&[]);
        let half = lane_half_width(&l);
        assert!((half - 0.045).abs() < 1e-12);
        assert_eq!(m.nearest_in_lane(&l[3], half), Some(0.3), "nearest ahead, not behind");
        assert_eq!(m.nearest_in_lane(&l[2], half), Some(0.2)); // lane at +0.09: 0.045..0.135
        assert_eq!(m.nearest_in_lane(&l[4], half), None);
        let blind = LaneView {
            half_span_m: 0.0,
            near_m: 0.0,
        };
        // A point 0.3 m to the left and 0.35 m ahead: straight ahead passes it, a hard left
        // turn runs into it, a right turn is clear.
        m.points = vec![Remembered {
            x_m: 0.35,
            y_m: 0.3,
            age_s: 0.0,
        }];
        assert!(m.arc_is_clear(&FP, &blind, 0.03, 0.0, 0.5, 0.1));
        assert!(!m.arc_is_clear(&FP, &blind, 0.03, 2.0, 0.5, 0.1));
        assert!(m.arc_is_clear(&FP, &blind, 0.03, -2.0, 0.5, 0.1));
        // Straight ahead, beyond the distance checked: clear; within it: not.
        m.points = vec![Remembered {
            x_m: 0.8,
            y_m: 0.0,
            age_s: 0.0,
        }];
        assert!(m.arc_is_clear(&FP, &blind, 0.03, 0.0, 0.4, 0.1));
        assert!(!m.arc_is_clear(&FP, &blind, 0.03, 0.0, 0.7, 0.1));
        // Unless the lanes see it: then it is the lane logic's concern.
        let view = LaneView::of(&l, 0.4);
        assert!((view.half_span_m - 0.315).abs() < 1e-12, "{view:?}");
        assert!(m.arc_is_clear(&FP, &view, 0.03, 0.0, 0.7, 0.1));
        assert!(!m.arc_is_clear(&FP, &LaneView { near_m: 0.9, ..view }, 0.03, 0.0, 0.7, 0.1));
        assert_eq!(LaneView::of(&[], 0.4).half_span_m, 0.0);
        // A point already inside the footprint is not this arc's concern.
        m.points = vec![Remembered {
            x_m: 0.1,
            y_m: 0.1,
            age_s: 0.0,
        }];
        assert!(m.arc_is_clear(&FP, &blind, 0.03, 2.0, 0.5, 0.1));
    }
}
