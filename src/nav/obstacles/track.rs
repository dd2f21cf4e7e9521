//! Multi-target tracking of clusters in the world frame: one constant-velocity Kalman filter
//! per track.
//!
//! State `[x, y, vx, vy]` (world frame), motion model `x' = x + v dt` with white-noise
//! acceleration of standard deviation `accel_std_mps2` (the usual discrete
//! `Q = q [dt⁴/4, dt³/2; dt³/2, dt²]` per axis), measurement the cluster centroid with
//! `measurement_std_m` noise on each axis.
//!
//! Association is greedy global nearest neighbour: every (track, cluster) pair whose predicted
//! distance is inside `gate_m` is sorted by distance and taken in that order, each track and
//! cluster at most once. With a handful of well-separated people this gives the same answer as
//! the Hungarian assignment at a fraction of the code; it can differ when two people cross within
//! a gate of each other (then either may swap tracks, and so may the Hungarian solution).
//!
//! Birth: every unmatched cluster small enough to be an agent (radius at most
//! `max_track_radius_m`) starts a tentative track, reported once matched `confirm_hits` times.
//! Death: after `max_misses` consecutive frames in which the predicted track was inside the
//! view cone and matched nothing, or `max_coast_s` without a match wherever it is (outside the
//! view a track only coasts: the camera cannot say it is gone).

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector4};

use crate::nav::geom::{Point2, Pose2, Vector2};

use super::{Cluster, Obstacle, ObstacleParams, ViewCone};

/// One tracked object.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub id: u64,
    /// `[x, y, vx, vy]` in the world frame.
    pub state: Vector4<f64>,
    pub covariance: Matrix4<f64>,
    /// The last matched cluster's radius, meters.
    pub radius_m: f64,
    pub hits: u32,
    pub misses_in_view: u32,
    pub last_update_s: f64,
}

impl Track {
    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.state[0], self.state[1])
    }
    pub fn velocity(&self) -> Vector2<f64> {
        Vector2::new(self.state[2], self.state[3])
    }
}

/// The set of tracks and the filter settings.
#[derive(Debug, Clone)]
pub struct Tracker {
    params: ObstacleParams,
    tracks: Vec<Track>,
    next_id: u64,
    last_stamp_s: Option<f64>,
}

impl Tracker {
    pub fn new(params: ObstacleParams) -> Self {
        Self {
            params,
            tracks: Vec::new(),
            next_id: 0,
            last_stamp_s: None,
        }
    }

    pub fn params(&self) -> &ObstacleParams {
        &self.params
    }

    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Predicts every track to `stamp_s`, associates this frame's clusters (in `base_link`,
    /// taken with the robot at `world_from_base`), updates, and applies birth and death. A stamp
    /// older than the last one is treated as simultaneous (no prediction backwards).
    pub fn update(&mut self, stamp_s: f64, world_from_base: Pose2, clusters: &[Cluster], cone: &ViewCone) {
        let dt = self.last_stamp_s.map(|t| (stamp_s - t).max(0.0)).unwrap_or(0.0);
        self.last_stamp_s = Some(self.last_stamp_s.map_or(stamp_s, |t| t.max(stamp_s)));
        let p = &self.params;
        let f = Matrix4::new(
            1.0, 0.0, dt, 0.0, //
            0.0, 1.0, 0.0, dt, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        let q = {
            let s2 = p.accel_std_mps2 * p.accel_std_mps2;
            let (a, b, c) = (dt.powi(4) / 4.0 * s2, dt.powi(3) / 2.0 * s2, dt * dt * s2);
            Matrix4::new(
                a, 0.0, b, 0.0, //
                0.0, a, 0.0, b, //
                b, 0.0, c, 0.0, //
                0.0, b, 0.0, c,
            )
        };
        for t in &mut self.tracks {
            t.state = f * t.state;
            t.covariance = f * t.covariance * f.transpose() + q;
        }

        // Only agent-sized clusters are tracked; the rest are walls (see the module docs).
        let measurements: Vec<(usize, Point2<f64>)> = clusters
            .iter()
            .enumerate()
            .filter(|(_, c)| c.radius_m <= p.max_track_radius_m)
            .map(|(i, c)| (i, world_from_base.transform_point(c.centroid)))
            .collect();
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (mi, (_, z)) in measurements.iter().enumerate() {
                let d = (t.position() - z).norm();
                if d <= p.gate_m {
                    pairs.push((d, ti, mi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_taken = vec![false; self.tracks.len()];
        let mut meas_taken = vec![false; measurements.len()];
        let h = Matrix2x4::new(
            1.0, 0.0, 0.0, 0.0, //
            0.0, 1.0, 0.0, 0.0,
        );
        let r = Matrix2::identity() * (p.measurement_std_m * p.measurement_std_m);
        for (_, ti, mi) in pairs {
            if track_taken[ti] || meas_taken[mi] {
                continue;
            }
            track_taken[ti] = true;
            meas_taken[mi] = true;
            let (ci, z) = measurements[mi];
            let t = &mut self.tracks[ti];
            let innovation = Vector2::new(z.x - t.state[0], z.y - t.state[1]);
            let s = h * t.covariance * h.transpose() + r;
            // S is R plus a covariance: positive definite, so the inverse exists; a degenerate
            // case (non-finite input) leaves the track predicted only.
            if let Some(s_inv) = s.try_inverse() {
                let k: Matrix4x2<f64> = t.covariance * h.transpose() * s_inv;
                t.state += k * innovation;
                t.covariance = (Matrix4::identity() - k * h) * t.covariance;
            }
            t.radius_m = clusters[ci].radius_m;
            t.hits += 1;
            t.misses_in_view = 0;
            t.last_update_s = stamp_s;
        }

        // Death.
        let robot_from_world = world_from_base.inverse();
        for (ti, t) in self.tracks.iter_mut().enumerate() {
            if !track_taken[ti] && cone.sees(robot_from_world.transform_point(t.position()), 0.0) {
                t.misses_in_view += 1;
            }
        }
        self.tracks
            .retain(|t| t.misses_in_view < p.max_misses && stamp_s - t.last_update_s <= p.max_coast_s);

        // Birth.
        let (sm, sv) = (p.measurement_std_m, p.initial_velocity_std_mps);
        for (mi, (ci, z)) in measurements.iter().enumerate() {
            if meas_taken[mi] {
                continue;
            }
            self.tracks.push(Track {
                id: self.next_id,
                state: Vector4::new(z.x, z.y, 0.0, 0.0),
                covariance: Matrix4::from_diagonal(&Vector4::new(sm * sm, sm * sm, sv * sv, sv * sv)),
                radius_m: clusters[*ci].radius_m,
                hits: 1,
                misses_in_view: 0,
                last_update_s: stamp_s,
            });
            self.next_id += 1;
        }
    }

    /// Confirmed tracks inside the view cone, as obstacles (speed capped at `max_speed_mps`).
    pub fn obstacles_in_view(&self, world_from_base: Pose2, cone: &ViewCone, out: &mut Vec<Obstacle>) {
        let robot_from_world = world_from_base.inverse();
        for t in &self.tracks {
            if t.hits < self.params.confirm_hits {
                continue;
            }
            if !cone.sees(robot_from_world.transform_point(t.position()), t.radius_m) {
                continue;
            }
            let mut v = t.velocity();
            let speed = v.norm();
            if speed > self.params.max_speed_mps {
                v *= self.params.max_speed_mps / speed;
            }
            out.push(Obstacle {
                position: t.position(),
                velocity: v,
                radius_m: t.radius_m,
                track_id: Some(t.id),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cluster(x: f64, y: f64) -> Cluster {
        Cluster {
            centroid: Point2::new(x, y),
            radius_m: 0.3,
            columns: vec![Point2::new(x, y)],
            points: 100,
        }
    }

    fn cone() -> ViewCone {
        ViewCone {
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            half_fov_rad: 0.75,
            max_range_m: 6.0,
        }
    }

    /// A target moving at (0.3, -0.4) m/s measured at 10 Hz: the filter's velocity converges.
    #[test]
    fn constant_velocity_target_velocity_converges() {
        let mut tr = Tracker::new(ObstacleParams::default());
        let mut out = Vec::new();
        for k in 0..30 {
            let t = k as f64 * 0.1;
            tr.update(t, Pose2::IDENTITY, &[cluster(2.0 + 0.3 * t, 1.0 - 0.4 * t)], &cone());
        }
        tr.obstacles_in_view(Pose2::IDENTITY, &cone(), &mut out);
        assert_eq!(out.len(), 1);
        assert!(
            (out[0].velocity - Vector2::new(0.3, -0.4)).norm() < 0.03,
            "{:?}",
            out[0].velocity
        );
        assert!((out[0].position - Point2::new(2.87, -0.16)).norm() < 0.03);
    }

    /// Noisy measurements (deterministic +-5 cm pattern) still give the velocity within 0.1.
    #[test]
    fn noisy_target_velocity_within_tolerance() {
        let mut tr = Tracker::new(ObstacleParams::default());
        for k in 0..50 {
            let t = k as f64 / 15.0;
            let n = [0.05, -0.05, 0.03, -0.02, 0.0][k % 5];
            tr.update(t, Pose2::IDENTITY, &[cluster(3.0 + n, -1.0 + 0.5 * t - n)], &cone());
        }
        let v = tr.tracks()[0].velocity();
        assert!((v - Vector2::new(0.0, 0.5)).norm() < 0.1, "{v:?}");
    }

    #[test]
    fn birth_needs_confirmation_and_death_follows_misses_in_view() {
        let p = ObstacleParams::default();
        let mut tr = Tracker::new(p.clone());
        let mut out = Vec::new();
        tr.update(0.0, Pose2::IDENTITY, &[cluster(2.0, 0.0)], &cone());
        tr.obstacles_in_view(Pose2::IDENTITY, &cone(), &mut out);
        assert!(out.is_empty(), "one hit is tentative");
        tr.update(0.1, Pose2::IDENTITY, &[cluster(2.0, 0.0)], &cone());
        tr.obstacles_in_view(Pose2::IDENTITY, &cone(), &mut out);
        assert_eq!(out.len(), 1);
        for k in 0..p.max_misses {
            assert_eq!(tr.tracks().len(), 1, "alive after {k} misses");
            tr.update(0.2 + 0.1 * k as f64, Pose2::IDENTITY, &[], &cone());
        }
        assert!(tr.tracks().is_empty());
    }

    #[test]
    fn out_of_view_tracks_coast_then_die_by_time() {
        let p = ObstacleParams::default();
        let mut tr = Tracker::new(p.clone());
        tr.update(0.0, Pose2::IDENTITY, &[cluster(2.0, 0.0)], &cone());
        tr.update(0.1, Pose2::IDENTITY, &[cluster(2.0, 0.0)], &cone());
        // The robot turns away: the track is behind it now.
        let turned = Pose2::new(0.0, 0.0, std::f64::consts::PI);
        for k in 0..5 {
            tr.update(0.2 + 0.1 * k as f64, turned, &[], &cone());
        }
        assert_eq!(tr.tracks().len(), 1, "coasting outside the view");
        let mut out = Vec::new();
        tr.obstacles_in_view(turned, &cone(), &mut out);
        assert!(out.is_empty(), "not reported outside the view");
        tr.update(0.1 + p.max_coast_s + 0.05, turned, &[], &cone());
        assert!(tr.tracks().is_empty());
    }

    #[test]
    fn two_targets_keep_their_tracks_and_far_detections_start_new_ones() {
        let mut tr = Tracker::new(ObstacleParams::default());
        for k in 0..10 {
            let t = k as f64 * 0.1;
            tr.update(
                t,
                Pose2::IDENTITY,
                &[cluster(2.0, -1.0 + 0.5 * t), cluster(2.0, 1.5 - 0.5 * t)],
                &cone(),
            );
        }
        let ids: Vec<u64> = tr.tracks().iter().map(|t| t.id).collect();
        assert_eq!(ids, vec![0, 1], "no track swaps or restarts");
        assert!(tr.tracks()[0].velocity().y > 0.4 && tr.tracks()[1].velocity().y < -0.4);
        // A detection 2 m from every track is outside the gate: a new track.
        tr.update(1.0, Pose2::IDENTITY, &[cluster(4.5, 0.0)], &cone());
        assert!(tr.tracks().iter().any(|t| t.id == 2 && t.hits == 1));
    }

    #[test]
    fn large_clusters_are_not_tracked() {
        let mut tr = Tracker::new(ObstacleParams::default());
        let mut wall = cluster(2.0, 0.0);
        wall.radius_m = 1.5;
        tr.update(0.0, Pose2::IDENTITY, &[wall], &cone());
        assert!(tr.tracks().is_empty());
    }
}
