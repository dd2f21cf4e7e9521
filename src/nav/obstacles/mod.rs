//! Depth obstacle detection and tracking: the point-cloud pipeline the paper's baselines (ORCA,
//! CADRL, SARL) were fed with, the "Depth." column of its Table II.
//!
//! One depth frame goes through:
//! 1. deprojection of every valid pixel into `base_link` ([`CameraMount::deproject`] geometry),
//! 2. a voxel-grid filter (voxel size [`ObstacleParams::voxel_size_m`], 0.3 m as the original
//!    `pc2obs`; only points with `min_height_m < z < max_height_m`, 0.1-0.6 m as the original,
//!    and within `max_range_m` of the robot; a voxel needs `min_points_per_voxel` points),
//! 3. Euclidean clustering of the occupied voxels (connected voxels, see [`detect`]),
//! 4. tracking in the world frame with one constant-velocity Kalman filter per track, greedy
//!    nearest-neighbour association inside a gate, birth after `confirm_hits` hits and death
//!    after `max_misses` missed frames in view or `max_coast_s` unseen ([`track`]),
//! 5. obstacles as (position, velocity, radius) in the world frame, only those inside the
//!    camera's field of view and range, as the paper fed its baselines.
//!
//! Entry points: [`ObstaclePipeline::process`] for the whole chain on one frame;
//! [`detect::VoxelDetector`] and [`track::Tracker`] for the stages alone.
//!
//! Departures from the original (`pc2obs` in `gazebo_orca.py`, ORIGINAL_CODE.md §8): the
//! original fed every voxel's representative point to ORCA as a static obstacle, with no
//! clustering and no velocities. The issue asks for clusters tracked with velocities (the
//! baselines' best chance: ORCA and the RL policies reason about moving agents). Clusters too
//! large to be an agent (walls, long furniture, wider than `max_track_radius_m`) are not tracked:
//! their voxel columns are passed on as static obstacles, which is what the original did with
//! everything.

pub mod detect;
pub mod track;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::{check_count, check_positive, check_range, ConfigError};
use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::geom::{Point2, Pose2, Vector2};

pub use detect::{Cluster, VoxelDetector};
pub use track::Tracker;

#[derive(Debug, Error, PartialEq)]
pub enum ObstacleError {
    #[error("depth image is {got_w}x{got_h} but the detector was built for {want_w}x{want_h}")]
    ImageSize {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("bad camera model: {0}")]
    Camera(#[from] crate::nav::depth::DepthError),
    #[error("the voxel grid of {cells} cells (range {range_m} m / voxel {voxel_m} m) is too large")]
    GridTooLarge { cells: usize, range_m: f64, voxel_m: f64 },
    #[error("frame stamp {stamp_s} s is not finite")]
    BadStamp { stamp_s: f64 },
}

/// Detection and tracking settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObstacleParams {
    /// Voxel edge length, meters (the original `pc2obs`: 0.3 m).
    pub voxel_size_m: f64,
    /// Points at or below this height above the floor are dropped, meters (original: 0.1).
    pub min_height_m: f64,
    /// Points at or above this height are dropped, meters (original: 0.6).
    pub max_height_m: f64,
    /// Points farther than this from the robot (in the plane) are dropped and obstacles beyond
    /// it are not reported, meters.
    pub max_range_m: f64,
    /// A voxel counts as occupied with at least this many points (speckle rejection).
    pub min_points_per_voxel: u32,
    /// Clusters with a larger radius are walls or furniture: their voxel columns become static
    /// obstacles instead of one tracked disc, meters.
    pub max_track_radius_m: f64,
    /// Association gate: a detection farther than this from a track's predicted position
    /// cannot update it, meters.
    pub gate_m: f64,
    /// Measurement noise (standard deviation of a cluster centre), meters.
    pub measurement_std_m: f64,
    /// Process noise: standard deviation of the unmodelled acceleration, m/s².
    pub accel_std_mps2: f64,
    /// Standard deviation of a new track's velocity, m/s.
    pub initial_velocity_std_mps: f64,
    /// A track is reported once it has been matched this many times (birth rule).
    pub confirm_hits: u32,
    /// A track dies after this many consecutive frames in which it was in view and unmatched.
    pub max_misses: u32,
    /// A track dies when unmatched for this long, in view or not, seconds.
    pub max_coast_s: f64,
    /// Reported speeds are capped at this, m/s (a two-frame velocity of a fresh track can be
    /// wild).
    pub max_speed_mps: f64,
}

impl Default for ObstacleParams {
    fn default() -> Self {
        Self {
            voxel_size_m: 0.3,
            min_height_m: 0.1,
            max_height_m: 0.6,
            max_range_m: 6.0,
            min_points_per_voxel: 5,
            max_track_radius_m: 0.8,
            gate_m: 0.8,
            measurement_std_m: 0.1,
            accel_std_mps2: 1.0,
            initial_velocity_std_mps: 1.0,
            confirm_hits: 2,
            max_misses: 3,
            max_coast_s: 1.0,
            max_speed_mps: 2.0,
        }
    }
}

impl ObstacleParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("obstacles.voxel_size_m", self.voxel_size_m, 0.02, 2.0)?;
        check_range("obstacles.min_height_m", self.min_height_m, -1.0, 3.0)?;
        check_range("obstacles.max_height_m", self.max_height_m, -1.0, 3.0)?;
        if self.max_height_m <= self.min_height_m {
            return Err(ConfigError::Invalid {
                key: "obstacles.max_height_m".into(),
                value: self.max_height_m.to_string(),
                rule: format!("must exceed obstacles.min_height_m = {}", self.min_height_m),
            });
        }
        check_range("obstacles.max_range_m", self.max_range_m, 0.5, 30.0)?;
        check_count(
            "obstacles.min_points_per_voxel",
            self.min_points_per_voxel as usize,
            1,
            1_000_000,
        )?;
        check_positive("obstacles.max_track_radius_m", self.max_track_radius_m)?;
        check_positive("obstacles.gate_m", self.gate_m)?;
        check_positive("obstacles.measurement_std_m", self.measurement_std_m)?;
        check_positive("obstacles.accel_std_mps2", self.accel_std_mps2)?;
        check_positive("obstacles.initial_velocity_std_mps", self.initial_velocity_std_mps)?;
        check_count("obstacles.confirm_hits", self.confirm_hits as usize, 1, 1000)?;
        check_count("obstacles.max_misses", self.max_misses as usize, 1, 1000)?;
        check_positive("obstacles.max_coast_s", self.max_coast_s)?;
        check_positive("obstacles.max_speed_mps", self.max_speed_mps)?;
        Ok(())
    }
}

/// One obstacle as the baselines see it, in the world (odom) frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    pub position: Point2<f64>,
    pub velocity: Vector2<f64>,
    pub radius_m: f64,
    /// The track it comes from; `None` for a static voxel column of a large cluster.
    pub track_id: Option<u64>,
}

/// The camera's horizontal field of view and range as seen from the robot, for "only inside
/// the camera FOV and range".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCone {
    /// The camera centre in `base_link`, meters.
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    /// Half the horizontal field of view, radians.
    pub half_fov_rad: f64,
    pub max_range_m: f64,
}

impl ViewCone {
    pub fn new(intr: &Intrinsics, mount: &CameraMount, max_range_m: f64) -> Self {
        Self {
            origin_x_m: mount.forward_m,
            origin_y_m: mount.lateral_m,
            half_fov_rad: intr.hfov_rad() / 2.0,
            max_range_m,
        }
    }

    /// Whether a disc at `p` (in `base_link`) of radius `radius_m` is at least partly inside
    /// the cone: its centre within range and its edge within the field of view.
    pub fn sees(&self, p: Point2<f64>, radius_m: f64) -> bool {
        let (dx, dy) = (p.x - self.origin_x_m, p.y - self.origin_y_m);
        let d = dx.hypot(dy);
        if d > self.max_range_m {
            return false;
        }
        if d <= radius_m {
            return true;
        }
        let bearing = dy.atan2(dx).abs();
        bearing - (radius_m / d).asin() <= self.half_fov_rad
    }
}

/// The whole chain: voxel detection, tracking, and the obstacles in view.
#[derive(Debug, Clone)]
pub struct ObstaclePipeline {
    detector: VoxelDetector,
    tracker: Tracker,
    cone: ViewCone,
    clusters: Vec<Cluster>,
    obstacles: Vec<Obstacle>,
}

impl ObstaclePipeline {
    pub fn new(intr: &Intrinsics, mount: &CameraMount, params: &ObstacleParams) -> Result<Self, ObstacleError> {
        Ok(Self {
            detector: VoxelDetector::new(intr, mount, params)?,
            tracker: Tracker::new(params.clone()),
            cone: ViewCone::new(intr, mount, params.max_range_m),
            clusters: Vec::new(),
            obstacles: Vec::new(),
        })
    }

    /// Processes one frame taken at `stamp_s` with the robot at `world_from_base`; returns the
    /// obstacles in view, in the world frame.
    pub fn process(
        &mut self,
        image: &DepthImage,
        stamp_s: f64,
        world_from_base: Pose2,
    ) -> Result<&[Obstacle], ObstacleError> {
        if !stamp_s.is_finite() {
            return Err(ObstacleError::BadStamp { stamp_s });
        }
        self.detector.detect(image, &mut self.clusters)?;
        self.tracker
            .update(stamp_s, world_from_base, &self.clusters, &self.cone);
        self.obstacles.clear();
        self.tracker
            .obstacles_in_view(world_from_base, &self.cone, &mut self.obstacles);
        // Large clusters: their columns as static obstacles, straight from this frame.
        let column_radius = self.detector.voxel_size_m() * std::f64::consts::FRAC_1_SQRT_2;
        for c in self
            .clusters
            .iter()
            .filter(|c| c.radius_m > self.tracker.params().max_track_radius_m)
        {
            for p in &c.columns {
                self.obstacles.push(Obstacle {
                    position: world_from_base.transform_point(*p),
                    velocity: Vector2::zeros(),
                    radius_m: column_radius,
                    track_id: None,
                });
            }
        }
        Ok(&self.obstacles)
    }

    /// The clusters of the last frame, in `base_link`.
    pub fn clusters(&self) -> &[Cluster] {
        &self.clusters
    }

    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    pub fn view_cone(&self) -> &ViewCone {
        &self.cone
    }
}

#[cfg(test)]
pub(crate) mod testutil {
    use super::*;

    /// The DPoom default camera (MORP's test scenes use the same one).
    pub use crate::nav::morp::testscene::dpoom_camera as camera;

    /// A depth frame of the floor and vertical cylinders `(x, y, radius, height)` in
    /// `base_link`, ray-cast exactly.
    pub fn render_cylinders(intr: &Intrinsics, mount: &CameraMount, cyls: &[(f64, f64, f64, f64)]) -> DepthImage {
        let mut img = DepthImage::new_invalid(intr.width, intr.height);
        let o = mount.origin_in_base();
        for v in 0..intr.height {
            for u in 0..intr.width {
                let d = mount.ray_in_base(intr, u as f64, v as f64);
                // t is the z-depth multiplier: the ray has forward component 1 at zero pitch.
                let mut t = if d[2] < 0.0 { -o[2] / d[2] } else { f64::INFINITY };
                for &(cx, cy, r, h) in cyls {
                    let (px, py) = (o[0] - cx, o[1] - cy);
                    let a = d[0] * d[0] + d[1] * d[1];
                    let b = 2.0 * (px * d[0] + py * d[1]);
                    let c = px * px + py * py - r * r;
                    let disc = b * b - 4.0 * a * c;
                    if disc >= 0.0 {
                        let tc = (-b - disc.sqrt()) / (2.0 * a);
                        let z = o[2] + d[2] * tc;
                        if tc > 0.0 && tc < t && (0.0..=h).contains(&z) {
                            t = tc;
                        }
                    }
                }
                if t.is_finite() && t < 10.0 {
                    img.set_m(u, v, t as f32);
                }
            }
        }
        img
    }
}

#[cfg(test)]
mod tests {
    use super::testutil::*;
    use super::*;

    #[test]
    fn params_validate() {
        assert!(ObstacleParams::default().validate().is_ok());
        let bad = ObstacleParams {
            max_height_m: 0.05,
            ..ObstacleParams::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("obstacles.max_height_m"));
        let bad = ObstacleParams {
            voxel_size_m: f64::NAN,
            ..ObstacleParams::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn view_cone_knows_what_the_camera_sees() {
        let (intr, mount) = camera();
        let cone = ViewCone::new(&intr, &mount, 6.0);
        assert!(cone.sees(Point2::new(3.0, 0.0), 0.2));
        assert!(!cone.sees(Point2::new(-2.0, 0.0), 0.2), "behind");
        assert!(!cone.sees(Point2::new(7.0, 0.0), 0.2), "beyond range");
        // 60 degrees off axis is outside the 42.6 degree half-FOV, unless the disc pokes in.
        let p = Point2::new(0.076 + 2.0 * 60f64.to_radians().cos(), 2.0 * 60f64.to_radians().sin());
        assert!(!cone.sees(p, 0.2));
        assert!(cone.sees(p, 0.9));
    }

    /// A person walking across the view at 0.5 m/s while the robot stands: one confirmed track
    /// with that velocity, in the world frame of a robot that is itself rotated and shifted.
    #[test]
    fn pipeline_tracks_a_walking_person_in_the_world_frame() {
        let (intr, mount) = camera();
        let small = intr.scaled(212, 120);
        let mut pipe = ObstaclePipeline::new(&small, &mount, &ObstacleParams::default()).unwrap();
        let world_from_base = Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        let mut last = Vec::new();
        for k in 0..10 {
            let t = k as f64 * 0.1;
            let y = -0.5 + 0.5 * t; // moving left in base_link
            let img = render_cylinders(&small, &mount, &[(3.0, y, 0.25, 1.7)]);
            last = pipe.process(&img, t, world_from_base).unwrap().to_vec();
        }
        assert_eq!(last.len(), 1, "{last:?}");
        let o = last[0];
        assert!(o.track_id.is_some());
        // base +y is world -x for a robot facing world +y
        assert!((o.velocity.x + 0.5).abs() < 0.1, "{:?}", o.velocity);
        assert!(o.velocity.y.abs() < 0.1, "{:?}", o.velocity);
        // The visible surface is what the camera sees: the centre estimate lies on the near
        // side of the true centre, within the radius.
        let true_world = world_from_base.transform_point(Point2::new(3.0, 0.0));
        assert!(
            (o.position - true_world).norm() < 0.3,
            "{:?} vs {true_world:?}",
            o.position
        );
        assert!(o.radius_m >= 0.2 && o.radius_m < 0.6, "{}", o.radius_m);
    }

    #[test]
    fn a_wall_becomes_static_columns_not_a_track() {
        let (intr, mount) = camera();
        let small = intr.scaled(212, 120);
        let mut pipe = ObstaclePipeline::new(&small, &mount, &ObstacleParams::default()).unwrap();
        // A row of touching cylinders 2.5 m ahead is a 3 m wide wall.
        let wall: Vec<(f64, f64, f64, f64)> = (0..15).map(|i| (2.5, -1.4 + 0.2 * i as f64, 0.1, 1.0)).collect();
        let img = render_cylinders(&small, &mount, &wall);
        let obs = pipe.process(&img, 0.0, Pose2::IDENTITY).unwrap().to_vec();
        assert!(obs.len() >= 5, "{}", obs.len());
        assert!(obs
            .iter()
            .all(|o| o.track_id.is_none() && o.velocity == Vector2::zeros()));
        assert!(obs.iter().all(|o| (o.position.x - 2.5).abs() < 0.4), "{obs:?}");
        assert!(pipe.process(&img, f64::NAN, Pose2::IDENTITY).is_err());
    }
}
