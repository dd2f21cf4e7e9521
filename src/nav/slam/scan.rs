//! 2D scans and the depth front end that makes a virtual one from each depth frame.
//!
//! [`Scan`] is what the back end consumes: the sensor origin, the hit points (obstacle surfaces)
//! and the miss points (ends of beams that saw free space), all in `base_link`. A laser gives one
//! through [`Scan::from_ranges`]; a depth camera through [`VirtualScanner::scan`].
//!
//! The virtual scan follows RTAB-Map's projected map: every valid pixel is deprojected with the
//! camera's intrinsics and mount pose ([`CameraMount::deproject`]); points whose height lies in
//! `[min_obstacle_height_m, max_obstacle_height_m]` (above a wheel's climbable step, below the
//! robot's top) are obstacles the robot would hit; points within `floor_tolerance_m` of the
//! floor plane are floor, which is dropped as an obstacle but kept as free-space evidence (the
//! farthest floor point per beam becomes a miss). Obstacle points are binned by bearing into
//! `num_beams` beams across the camera's horizontal field of view; each beam's hit is the
//! centroid of its returns on the nearest surface (within a few sigmas of the depth noise behind
//! the nearest return), a point on that surface at the returns' own bearings (a beam's centre
//! would bias oblique walls; the nearest return alone lies short by the noise, see
//! `range_sigma_at_1m_m`).
//! Overhangs above the robot are ignored, as the robot drives under them.
//!
//! The bearing and horizontal range scale of each pixel's ray do not depend on depth, so they
//! are tabulated once per camera model: the per-pixel work is a few multiply-adds.
//!
//! Departure from RTAB-Map: the floor is the plane z = 0 of `base_link` given by the mount
//! calibration, not a per-frame RANSAC plane; a pitch error of the mount shows as a slanted
//! floor, which the tolerance band absorbs up to `floor_tolerance_m / max_range_m` rad.

use serde::{Deserialize, Serialize};

use crate::config::{check_count, check_range, ConfigError};
use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::geom::{Point2, Pose2};

/// A planar scan in `base_link`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scan {
    /// Where the beams start (the sensor's centre projected on the plane), meters.
    #[serde(with = "point_serde")]
    pub origin_m: Point2<f64>,
    /// Beam ends on an obstacle, meters.
    #[serde(with = "points_serde")]
    pub hits: Vec<Point2<f64>>,
    /// Beam ends in free space (no return before them), meters.
    #[serde(with = "points_serde")]
    pub misses: Vec<Point2<f64>>,
}

/// Points as `[x, y]` pairs (nalgebra's serde feature is not enabled in this crate).
mod point_serde {
    use super::Point2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(p: &Point2<f64>, s: S) -> Result<S::Ok, S::Error> {
        [p.x, p.y].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Point2<f64>, D::Error> {
        let [x, y] = <[f64; 2]>::deserialize(d)?;
        Ok(Point2::new(x, y))
    }
}

mod points_serde {
    use super::Point2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(ps: &[Point2<f64>], s: S) -> Result<S::Ok, S::Error> {
        ps.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Point2<f64>>, D::Error> {
        Ok(Vec::<[f64; 2]>::deserialize(d)?
            .into_iter()
            .map(|[x, y]| Point2::new(x, y))
            .collect())
    }
}

impl Scan {
    /// From polar ranges of a sensor at `base_from_sensor`: beam `i` points at
    /// `angle_min_rad + i * angle_step_rad` in the sensor frame. Ranges that are not finite or
    /// below `min_range_m` are dropped; ranges at or beyond `max_range_m` become misses at
    /// `max_range_m` (free space as far as the sensor trusts itself).
    pub fn from_ranges(
        base_from_sensor: &Pose2,
        angle_min_rad: f64,
        angle_step_rad: f64,
        ranges_m: &[f64],
        min_range_m: f64,
        max_range_m: f64,
    ) -> Scan {
        let mut scan = Scan {
            origin_m: base_from_sensor.position(),
            hits: Vec::with_capacity(ranges_m.len()),
            misses: Vec::new(),
        };
        for (i, &r) in ranges_m.iter().enumerate() {
            if !r.is_finite() || r < min_range_m {
                continue;
            }
            let a = angle_min_rad + i as f64 * angle_step_rad;
            let rr = r.min(max_range_m);
            let p = base_from_sensor.transform_point(Point2::new(rr * a.cos(), rr * a.sin()));
            if r >= max_range_m {
                scan.misses.push(p);
            } else {
                scan.hits.push(p);
            }
        }
        scan
    }

    /// Every point mapped through `to_from_base`.
    pub fn transformed(&self, to_from_base: &Pose2) -> Scan {
        Scan {
            origin_m: to_from_base.transform_point(self.origin_m),
            hits: self.hits.iter().map(|p| to_from_base.transform_point(*p)).collect(),
            misses: self.misses.iter().map(|p| to_from_base.transform_point(*p)).collect(),
        }
    }

    /// The hits thinned so that no two lie closer than `min_spacing_m` (in scan order); the
    /// matcher needs evenly spread points, not the dense clusters of near walls.
    pub fn thinned_hits(&self, min_spacing_m: f64) -> Vec<Point2<f64>> {
        let mut out: Vec<Point2<f64>> = Vec::with_capacity(self.hits.len());
        let d2 = min_spacing_m * min_spacing_m;
        for p in &self.hits {
            if out.last().is_none_or(|q| (p - q).norm_squared() >= d2) {
                out.push(*p);
            }
        }
        out
    }
}

/// The depth front end's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualScanParams {
    /// Beams across the camera's horizontal field of view (171 = 0.5 deg on a D435).
    pub num_beams: usize,
    /// Points lower than this above the floor are not obstacles, meters (above the highest
    /// step the wheels climb).
    pub min_obstacle_height_m: f64,
    /// Points higher than this are not obstacles, meters (the robot's top plus a margin).
    pub max_obstacle_height_m: f64,
    /// Points within this of the floor plane are floor, meters.
    pub floor_tolerance_m: f64,
    /// Returns nearer than this are dropped, meters (the D435 minimum range).
    pub min_range_m: f64,
    /// Returns farther than this are dropped, meters (D435 depth noise grows with range squared:
    /// about 2 % at 4 m).
    pub max_range_m: f64,
    /// Use every n-th pixel in each direction.
    pub pixel_stride: usize,
    /// The 3D cloud keeps points up to this height, meters.
    pub cloud_max_height_m: f64,
    /// Pixel stride for the 3D cloud (taken at keyframes only).
    pub cloud_pixel_stride: usize,
    /// Depth noise the front end expects, standard deviation at 1 m, meters; it grows with the
    /// range squared (D435 at 848x480: about 0.0035). A beam's hit is the mean of its returns
    /// within `surface_window_sigmas` of this noise behind its nearest return, not the nearest
    /// return itself: the minimum of the hundred-odd noisy pixels of a beam lies about 2.5
    /// sigma short of the surface (7 cm at 3 m), which biased localization 8-10 cm forward.
    /// 0 = the nearest return (RTAB-Map's behaviour).
    pub range_sigma_at_1m_m: f64,
    /// Width of that window behind the nearest return, in sigmas of the depth noise at its
    /// range (at least 1 cm). 6 sigmas take in a surface's whole spread around its true range.
    pub surface_window_sigmas: f64,
}

impl Default for VirtualScanParams {
    fn default() -> Self {
        Self {
            num_beams: 171,
            min_obstacle_height_m: 0.05,
            max_obstacle_height_m: 0.45,
            floor_tolerance_m: 0.03,
            min_range_m: 0.2,
            max_range_m: 4.0,
            pixel_stride: 2,
            cloud_max_height_m: 2.5,
            cloud_pixel_stride: 4,
            range_sigma_at_1m_m: 0.0035,
            surface_window_sigmas: 6.0,
        }
    }
}

impl VirtualScanParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_count("slam.scan.num_beams", self.num_beams, 8, 4096)?;
        check_range("slam.scan.min_obstacle_height_m", self.min_obstacle_height_m, 0.0, 2.0)?;
        check_range("slam.scan.max_obstacle_height_m", self.max_obstacle_height_m, 0.01, 3.0)?;
        if self.max_obstacle_height_m <= self.min_obstacle_height_m {
            return Err(ConfigError::Invalid {
                key: "slam.scan.max_obstacle_height_m".into(),
                value: self.max_obstacle_height_m.to_string(),
                rule: format!(
                    "must exceed slam.scan.min_obstacle_height_m = {}",
                    self.min_obstacle_height_m
                ),
            });
        }
        check_range("slam.scan.floor_tolerance_m", self.floor_tolerance_m, 0.0, 0.5)?;
        check_range("slam.scan.min_range_m", self.min_range_m, 0.0, 5.0)?;
        check_range("slam.scan.max_range_m", self.max_range_m, 0.5, 50.0)?;
        if self.max_range_m <= self.min_range_m {
            return Err(ConfigError::Invalid {
                key: "slam.scan.max_range_m".into(),
                value: self.max_range_m.to_string(),
                rule: format!("must exceed slam.scan.min_range_m = {}", self.min_range_m),
            });
        }
        check_count("slam.scan.pixel_stride", self.pixel_stride, 1, 64)?;
        check_range("slam.scan.cloud_max_height_m", self.cloud_max_height_m, 0.01, 20.0)?;
        check_count("slam.scan.cloud_pixel_stride", self.cloud_pixel_stride, 1, 64)?;
        check_range("slam.scan.range_sigma_at_1m_m", self.range_sigma_at_1m_m, 0.0, 0.1)?;
        check_range("slam.scan.surface_window_sigmas", self.surface_window_sigmas, 0.0, 20.0)?;
        Ok(())
    }
}

/// One tabulated pixel: its index, its beam, and its ray's horizontal length and height rate.
#[derive(Debug, Clone, Copy)]
struct PixelRay {
    index: u32,
    beam: u16,
    /// Horizontal distance from the camera per meter of z-depth.
    planar_per_m: f32,
    /// Height change per meter of z-depth.
    dz_per_m: f32,
    /// The ray's horizontal bearing in `base_link`, as (cos, sin).
    dir: [f32; 2],
}

/// Turns depth frames into virtual scans; caches the per-pixel table of the last camera model.
#[derive(Debug, Clone)]
pub struct VirtualScanner {
    params: VirtualScanParams,
    cached_for: Option<(Intrinsics, CameraMount, usize)>,
    table: Vec<PixelRay>,
    half_fov_rad: f64,
    // per-beam scratch
    nearest_m: Vec<f32>,
    /// Bearing (cos, sin) of the pixel that gave `nearest_m`.
    nearest_dir: Vec<[f32; 2]>,
    floor_far_m: Vec<f32>,
    /// Farthest range still on a beam's nearest surface (see `range_sigma_at_1m_m`).
    window_m: Vec<f32>,
    /// Sum of the planar points and their count on each beam's nearest surface.
    surface_sum: Vec<[f32; 2]>,
    surface_count: Vec<u32>,
}

impl VirtualScanner {
    pub fn new(params: VirtualScanParams) -> Self {
        let n = params.num_beams;
        Self {
            params,
            cached_for: None,
            table: Vec::new(),
            half_fov_rad: 0.0,
            nearest_m: vec![f32::INFINITY; n],
            nearest_dir: vec![[1.0, 0.0]; n],
            floor_far_m: vec![0.0; n],
            window_m: vec![0.0; n],
            surface_sum: vec![[0.0; 2]; n],
            surface_count: vec![0; n],
        }
    }

    pub fn params(&self) -> &VirtualScanParams {
        &self.params
    }

    fn build_table(&mut self, intr: &Intrinsics, mount: &CameraMount, stride: usize) {
        if self.cached_for == Some((*intr, *mount, stride)) {
            return;
        }
        // The widest bearing any pixel can have: the image corners' rays.
        let mut half = 0.0f64;
        for &(u, v) in &[(0.0, 0.0), (0.0, intr.height as f64 - 1.0)] {
            let d = mount.ray_in_base(intr, u, v);
            half = half.max(d[1].atan2(d[0]).abs());
        }
        let d = mount.ray_in_base(intr, intr.width as f64 - 1.0, intr.cy);
        half = half.max(d[1].atan2(d[0]).abs());
        self.half_fov_rad = half.max(1e-3);
        let n = self.params.num_beams;
        let beam_width = 2.0 * self.half_fov_rad / n as f64;
        self.table.clear();
        for v in (0..intr.height).step_by(stride) {
            for u in (0..intr.width).step_by(stride) {
                let d = mount.ray_in_base(intr, u as f64, v as f64);
                let bearing = d[1].atan2(d[0]);
                let beam = (((bearing + self.half_fov_rad) / beam_width).floor() as isize).clamp(0, n as isize - 1);
                self.table.push(PixelRay {
                    index: (v * intr.width + u) as u32,
                    beam: beam as u16,
                    planar_per_m: d[0].hypot(d[1]) as f32,
                    dz_per_m: d[2] as f32,
                    dir: [bearing.cos() as f32, bearing.sin() as f32],
                });
            }
        }
        self.cached_for = Some((*intr, *mount, stride));
    }

    /// The virtual scan of one frame. Frames whose size differs from the intrinsics give an
    /// empty scan (the caller's camera model is wrong; nothing here can be trusted).
    pub fn scan(&mut self, image: &DepthImage, intr: &Intrinsics, mount: &CameraMount) -> Scan {
        let origin = Point2::new(mount.forward_m, mount.lateral_m);
        if image.width() != intr.width || image.height() != intr.height {
            return Scan {
                origin_m: origin,
                hits: Vec::new(),
                misses: Vec::new(),
            };
        }
        self.build_table(intr, mount, self.params.pixel_stride);
        let p = &self.params;
        let (zmin, zmax, floor_tol) = (
            p.min_obstacle_height_m as f32,
            p.max_obstacle_height_m as f32,
            p.floor_tolerance_m as f32,
        );
        let (rmin, rmax) = (p.min_range_m as f32, p.max_range_m as f32);
        let cam_z = mount.height_m as f32;
        self.nearest_m.iter_mut().for_each(|r| *r = f32::INFINITY);
        self.floor_far_m.iter_mut().for_each(|r| *r = 0.0);
        let data = image.data_m();
        for ray in &self.table {
            let d = data[ray.index as usize];
            if !(d > 0.0 && d.is_finite()) {
                continue;
            }
            let range = d * ray.planar_per_m;
            if range < rmin || range > rmax {
                continue;
            }
            let z = cam_z + d * ray.dz_per_m;
            let b = ray.beam as usize;
            if z.abs() <= floor_tol {
                if range > self.floor_far_m[b] {
                    self.floor_far_m[b] = range;
                }
            } else if z >= zmin && z <= zmax && range < self.nearest_m[b] {
                self.nearest_m[b] = range;
                self.nearest_dir[b] = ray.dir;
            }
        }
        let n = p.num_beams;
        let surface = p.range_sigma_at_1m_m > 0.0;
        if surface {
            // Second pass: the returns on each beam's nearest surface.
            let (sigma1, k) = (p.range_sigma_at_1m_m as f32, p.surface_window_sigmas as f32);
            for b in 0..n {
                let r = self.nearest_m[b];
                self.window_m[b] = r + (k * sigma1 * r * r).max(0.01);
                self.surface_sum[b] = [0.0; 2];
                self.surface_count[b] = 0;
            }
            for ray in &self.table {
                let d = data[ray.index as usize];
                if !(d > 0.0 && d.is_finite()) {
                    continue;
                }
                let b = ray.beam as usize;
                let range = d * ray.planar_per_m;
                if range > self.window_m[b] || range < rmin {
                    continue;
                }
                let z = cam_z + d * ray.dz_per_m;
                if z.abs() > floor_tol && z >= zmin && z <= zmax {
                    let sum = &mut self.surface_sum[b];
                    sum[0] += ray.dir[0] * range;
                    sum[1] += ray.dir[1] * range;
                    self.surface_count[b] += 1;
                }
            }
        }
        let beam_width = 2.0 * self.half_fov_rad / n as f64;
        let mut scan = Scan {
            origin_m: origin,
            hits: Vec::with_capacity(n),
            misses: Vec::new(),
        };
        for b in 0..n {
            let a = -self.half_fov_rad + (b as f64 + 0.5) * beam_width;
            let (s, c) = a.sin_cos();
            let r = self.nearest_m[b];
            if r.is_finite() && surface && self.surface_count[b] > 0 {
                // The centroid of the surface's returns: on a wall seen obliquely it lies on the
                // wall, as the returns do.
                let [sx, sy] = self.surface_sum[b];
                let k = self.surface_count[b] as f32;
                scan.hits
                    .push(Point2::new(origin.x + (sx / k) as f64, origin.y + (sy / k) as f64));
            } else if r.is_finite() {
                // At the nearest pixel's own bearing, not the beam's centre: on a wall seen
                // obliquely the nearest return of a beam lies at its edge, and placing it at
                // the centre would pull the wall toward the camera by a view-dependent amount
                // (1-2 cm at 3 m), which different views then disagree on.
                let [dc, ds] = self.nearest_dir[b];
                scan.hits
                    .push(Point2::new(origin.x + (dc * r) as f64, origin.y + (ds * r) as f64));
            } else if self.floor_far_m[b] > 0.0 {
                let r = self.floor_far_m[b] as f64;
                scan.misses.push(Point2::new(origin.x + c * r, origin.y + s * r));
            }
        }
        scan
    }

    /// The frame's non-floor points up to `cloud_max_height_m`, in `base_link` (meters), for
    /// the 3D voxel map. A separate, coarser pass: the system asks for it at keyframes only.
    pub fn cloud(&self, image: &DepthImage, intr: &Intrinsics, mount: &CameraMount) -> Vec<[f32; 3]> {
        let p = &self.params;
        let mut out = Vec::new();
        if image.width() != intr.width || image.height() != intr.height {
            return out;
        }
        let stride = p.cloud_pixel_stride;
        for v in (0..intr.height).step_by(stride) {
            for u in (0..intr.width).step_by(stride) {
                let Some(d) = image.get_m(u, v) else { continue };
                let q = mount.deproject(intr, u as f64, v as f64, d as f64);
                let range = (q[0] - mount.forward_m).hypot(q[1] - mount.lateral_m);
                if range < p.min_range_m || range > p.max_range_m {
                    continue;
                }
                if q[2].abs() > p.floor_tolerance_m && q[2] <= p.cloud_max_height_m {
                    out.push([q[0] as f32, q[1] as f32, q[2] as f32]);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Renders the z-depth of a flat floor and a wall `wall_x_m` ahead (a plane x = wall_x_m in
    /// base_link) for a level camera.
    fn render_wall(intr: &Intrinsics, mount: &CameraMount, wall_x_m: f64) -> DepthImage {
        let mut img = DepthImage::new_invalid(intr.width, intr.height);
        for v in 0..intr.height {
            for u in 0..intr.width {
                let d = mount.ray_in_base(intr, u as f64, v as f64);
                let o = mount.origin_in_base();
                // distance along the ray (per unit z-depth) to the wall and to the floor
                let t_wall = (wall_x_m - o[0]) / d[0];
                let t_floor = if d[2] < 0.0 { -o[2] / d[2] } else { f64::INFINITY };
                let t = t_wall.min(t_floor);
                if t > 0.0 && t.is_finite() {
                    img.set_m(u, v, t as f32);
                }
            }
        }
        img
    }

    #[test]
    fn wall_ahead_becomes_hits_at_its_distance_and_floor_is_dropped() {
        let intr = Intrinsics::from_fov(212, 120, 85.2f64.to_radians(), 58f64.to_radians());
        // DPoom's D435i mount: 0.126 m up, 0.076 m ahead of the axle, level.
        let mount = crate::config::CameraConfig::default().mount();
        let img = render_wall(&intr, &mount, 2.0);
        let mut vs = VirtualScanner::new(VirtualScanParams {
            pixel_stride: 1,
            ..Default::default()
        });
        let scan = vs.scan(&img, &intr, &mount);
        assert!(scan.hits.len() > 150, "{}", scan.hits.len());
        for h in &scan.hits {
            // exact up to the f32 ray table: hits sit at their pixel's bearing
            assert!((h.x - 2.0).abs() < 1e-3, "hit at {h:?}");
        }
        // no wall: only floor, which yields misses and no hits
        let floor_only = render_wall(&intr, &mount, 1000.0);
        let scan = vs.scan(&floor_only, &intr, &mount);
        assert!(scan.hits.is_empty(), "{:?}", scan.hits.first());
        assert!(!scan.misses.is_empty());
        // a cloud at a keyframe keeps the wall and drops the floor
        let cloud = vs.cloud(&img, &intr, &mount);
        assert!(!cloud.is_empty());
        assert!(cloud.iter().all(|p| p[2] > 0.03 && (p[0] - 2.0).abs() < 0.02));
    }

    #[test]
    fn hits_on_a_noisy_wall_lie_on_the_wall_not_at_the_nearest_noise() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        // 848x480 as on DPoom, a wall 3 m ahead; D435
        // noise: sigma 0.0035 m at 1 m, growing with z².
        let intr = Intrinsics::from_fov(848, 480, 85.2f64.to_radians(), 58f64.to_radians());
        // DPoom's D435i mount: 0.126 m up, 0.076 m ahead of the axle, level.
        let mount = crate::config::CameraConfig::default().mount();
        let mut img = render_wall(&intr, &mount, 3.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let unit = Normal::new(0.0f32, 1.0).unwrap();
        for v in 0..intr.height {
            for u in 0..intr.width {
                if let Some(z) = img.get_m(u, v) {
                    img.set_m(u, v, z + 0.0035 * z * z * unit.sample(&mut rng));
                }
            }
        }
        let mean_x = |scan: &Scan| scan.hits.iter().map(|h| h.x).sum::<f64>() / scan.hits.len() as f64;
        let mut surface = VirtualScanner::new(VirtualScanParams::default());
        let scan = surface.scan(&img, &intr, &mount);
        assert!(scan.hits.len() > 150, "{}", scan.hits.len());
        let x = mean_x(&scan);
        assert!((x - 3.0).abs() < 0.01, "surface hits at {x} m, wall at 3 m");
        // The nearest return per beam (RTAB-Map's choice) lies centimetres short of the wall:
        // the minimum of a beam's noisy returns.
        let mut nearest = VirtualScanner::new(VirtualScanParams {
            range_sigma_at_1m_m: 0.0,
            ..VirtualScanParams::default()
        });
        let x = mean_x(&nearest.scan(&img, &intr, &mount));
        assert!(x < 3.0 - 0.04, "nearest returns at {x} m");
    }

    #[test]
    fn from_ranges_splits_hits_and_misses() {
        let s = Scan::from_ranges(
            &Pose2::new(0.1, 0.0, 0.0),
            -0.5,
            0.5,
            &[1.0, 100.0, f64::NAN, 0.01],
            0.05,
            30.0,
        );
        assert_eq!(s.hits.len(), 1);
        assert_eq!(s.misses.len(), 1);
        assert!((s.hits[0].x - (0.1 + 0.5f64.cos())).abs() < 1e-12);
        assert!((s.misses[0].x - 30.1).abs() < 1e-12);
    }
}
