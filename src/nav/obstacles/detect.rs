//! Depth frame -> voxel grid -> clusters, in `base_link`.
//!
//! [`VoxelDetector::detect`] deprojects every valid pixel (z-depth along the optical axis, as
//! [`CameraMount::deproject`]), keeps the points inside the height band and the range, bins them
//! into a voxel grid aligned with `base_link` (voxel barycentres, as a PCL voxel grid; the
//! original kept the point closest to each barycentre, which differs by less than a voxel),
//! and clusters the occupied voxels. Clustering is Euclidean with a tolerance of one voxel:
//! connected components of the occupied voxel columns in the plane (8-connectivity). Projecting
//! the height band onto the floor first is on purpose: for a ground robot a table top above a
//! chair seat is one obstacle, and the band is under two voxels tall anyway.
//!
//! The grid is dense and allocated once (a square of `2 * max_range_m` per side), so a frame
//! costs one pass over the pixels plus work proportional to the occupied voxels.

use std::collections::VecDeque;

use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::geom::Point2;

use super::{ObstacleError, ObstacleParams};

/// One cluster of occupied voxels, in `base_link`.
#[derive(Debug, Clone, PartialEq)]
pub struct Cluster {
    /// Mean of the member columns' barycentres, meters.
    pub centroid: Point2<f64>,
    /// Distance from the centroid to the farthest member column's barycentre plus half a
    /// voxel, meters.
    pub radius_m: f64,
    /// Each occupied voxel column's barycentre (mean of its voxels' barycentres).
    pub columns: Vec<Point2<f64>>,
    /// Points that fell into the member voxels.
    pub points: u32,
}

#[derive(Debug, Clone, Copy, Default)]
struct VoxelAcc {
    count: u32,
    sum_x: f64,
    sum_y: f64,
}

/// The voxel filter and clusterer for one camera.
#[derive(Debug, Clone)]
pub struct VoxelDetector {
    width: usize,
    height: usize,
    /// Per column: the optical x/z ratio (right of the axis).
    col_a: Vec<f64>,
    /// Per row: the forward and up components of the ray per metre of z-depth.
    row_fwd: Vec<f64>,
    row_up: Vec<f64>,
    origin: [f64; 3],
    voxel_m: f64,
    inv_voxel: f64,
    min_z: f64,
    max_z: f64,
    max_range_sq: f64,
    min_points: u32,
    /// Voxels per side in x and y (the grid spans `[-half, half)` voxels around the robot).
    side: usize,
    half: i64,
    layers: usize,
    voxels: Vec<VoxelAcc>,
    touched: Vec<u32>,
    /// Per column: (sum of voxel barycentres, voxel count, cluster label).
    columns: Vec<(f64, f64, u32, u32)>,
    occupied_columns: Vec<u32>,
    queue: VecDeque<u32>,
}

const UNLABELLED: u32 = u32::MAX;

impl VoxelDetector {
    pub fn new(intr: &Intrinsics, mount: &CameraMount, params: &ObstacleParams) -> Result<Self, ObstacleError> {
        intr.validate()?;
        let voxel_m = params.voxel_size_m;
        let half = (params.max_range_m / voxel_m).ceil() as i64 + 1;
        let side = 2 * half as usize;
        let layers = ((params.max_height_m - params.min_height_m) / voxel_m).ceil().max(1.0) as usize;
        let cells = side * side * layers;
        if cells > 50_000_000 {
            return Err(ObstacleError::GridTooLarge {
                cells,
                range_m: params.max_range_m,
                voxel_m,
            });
        }
        let (s, c) = mount.pitch_down_rad.sin_cos();
        // optical (a, b, 1) -> base (c - s b, -a, -s - c b), as CameraMount::optical_to_base_dir
        let col_a = (0..intr.width).map(|u| (u as f64 - intr.cx) / intr.fx).collect();
        let rows: Vec<f64> = (0..intr.height).map(|v| (v as f64 - intr.cy) / intr.fy).collect();
        Ok(Self {
            width: intr.width,
            height: intr.height,
            col_a,
            row_fwd: rows.iter().map(|b| c - s * b).collect(),
            row_up: rows.iter().map(|b| -s - c * b).collect(),
            origin: mount.origin_in_base(),
            voxel_m,
            inv_voxel: 1.0 / voxel_m,
            min_z: params.min_height_m,
            max_z: params.max_height_m,
            max_range_sq: params.max_range_m * params.max_range_m,
            min_points: params.min_points_per_voxel,
            side,
            half,
            layers,
            voxels: vec![VoxelAcc::default(); cells],
            touched: Vec::new(),
            columns: vec![(0.0, 0.0, 0, UNLABELLED); side * side],
            occupied_columns: Vec::new(),
            queue: VecDeque::new(),
        })
    }

    pub fn voxel_size_m(&self) -> f64 {
        self.voxel_m
    }

    /// Detects the clusters of one frame into `out` (cleared first), in `base_link`. Invalid
    /// pixels (zero, negative, NaN, infinite) are skipped.
    pub fn detect(&mut self, image: &DepthImage, out: &mut Vec<Cluster>) -> Result<(), ObstacleError> {
        if image.width() != self.width || image.height() != self.height {
            return Err(ObstacleError::ImageSize {
                got_w: image.width(),
                got_h: image.height(),
                want_w: self.width,
                want_h: self.height,
            });
        }
        out.clear();
        self.bin_points(image);
        self.build_columns();
        self.label_clusters(out);
        self.clear();
        Ok(())
    }

    fn bin_points(&mut self, image: &DepthImage) {
        let [ox, oy, oz] = self.origin;
        let side = self.side as i64;
        let data = image.data_m();
        for v in 0..self.height {
            let (fwd, up) = (self.row_fwd[v], self.row_up[v]);
            let row = &data[v * self.width..(v + 1) * self.width];
            for (u, &d) in row.iter().enumerate() {
                // NaN fails this comparison too.
                if !(d > 0.0 && d.is_finite()) {
                    continue;
                }
                let d = d as f64;
                let z = oz + up * d;
                if z <= self.min_z || z >= self.max_z {
                    continue;
                }
                let x = ox + fwd * d;
                let y = oy - self.col_a[u] * d;
                if x * x + y * y > self.max_range_sq {
                    continue;
                }
                let ix = (x * self.inv_voxel).floor() as i64 + self.half;
                let iy = (y * self.inv_voxel).floor() as i64 + self.half;
                let iz = ((z - self.min_z) * self.inv_voxel) as usize;
                if ix < 0 || iy < 0 || ix >= side || iy >= side || iz >= self.layers {
                    continue;
                }
                let idx = (iz * self.side + iy as usize) * self.side + ix as usize;
                let acc = &mut self.voxels[idx];
                if acc.count == 0 {
                    self.touched.push(idx as u32);
                }
                acc.count += 1;
                acc.sum_x += x;
                acc.sum_y += y;
            }
        }
    }

    fn build_columns(&mut self) {
        let plane = self.side * self.side;
        for &idx in &self.touched {
            let acc = self.voxels[idx as usize];
            if acc.count < self.min_points {
                continue;
            }
            let col = idx as usize % plane;
            let c = &mut self.columns[col];
            if c.2 == 0 {
                self.occupied_columns.push(col as u32);
            }
            c.0 += acc.sum_x / acc.count as f64;
            c.1 += acc.sum_y / acc.count as f64;
            c.2 += 1;
        }
        // Deterministic cluster order whatever the pixel order: by column index.
        self.occupied_columns.sort_unstable();
    }

    fn label_clusters(&mut self, out: &mut Vec<Cluster>) {
        let side = self.side as i64;
        for k in 0..self.occupied_columns.len() {
            let seed = self.occupied_columns[k] as usize;
            if self.columns[seed].3 != UNLABELLED {
                continue;
            }
            let label = out.len() as u32;
            self.columns[seed].3 = label;
            self.queue.clear();
            self.queue.push_back(seed as u32);
            let mut members = Vec::new();
            while let Some(col) = self.queue.pop_front() {
                let col = col as usize;
                let (sx, sy, n, _) = self.columns[col];
                members.push(Point2::new(sx / n as f64, sy / n as f64));
                let (cx, cy) = ((col % self.side) as i64, (col / self.side) as i64);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (cx + dx, cy + dy);
                        if (dx == 0 && dy == 0) || nx < 0 || ny < 0 || nx >= side || ny >= side {
                            continue;
                        }
                        let nb = (ny * side + nx) as usize;
                        let c = &mut self.columns[nb];
                        if c.2 > 0 && c.3 == UNLABELLED {
                            c.3 = label;
                            self.queue.push_back(nb as u32);
                        }
                    }
                }
            }
            let n = members.len() as f64;
            let centroid = Point2::new(
                members.iter().map(|p| p.x).sum::<f64>() / n,
                members.iter().map(|p| p.y).sum::<f64>() / n,
            );
            let reach = members.iter().map(|p| (p - centroid).norm()).fold(0.0, f64::max);
            out.push(Cluster {
                centroid,
                radius_m: reach + 0.5 * self.voxel_m,
                columns: members,
                points: 0,
            });
        }
        // Point counts per cluster, from the voxels.
        let plane = self.side * self.side;
        for &idx in &self.touched {
            let acc = self.voxels[idx as usize];
            if acc.count >= self.min_points {
                let label = self.columns[idx as usize % plane].3;
                if let Some(c) = out.get_mut(label as usize) {
                    c.points += acc.count;
                }
            }
        }
    }

    /// Resets only what this frame touched.
    fn clear(&mut self) {
        let plane = self.side * self.side;
        for &idx in &self.touched {
            self.voxels[idx as usize] = VoxelAcc::default();
            self.columns[idx as usize % plane] = (0.0, 0.0, 0, UNLABELLED);
        }
        self.touched.clear();
        self.occupied_columns.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::*;
    use super::*;

    fn detector(intr: &Intrinsics, mount: &CameraMount) -> VoxelDetector {
        VoxelDetector::new(intr, mount, &ObstacleParams::default()).unwrap()
    }

    #[test]
    fn one_box_face_is_one_cluster_at_its_place() {
        let (intr, mount) = camera();
        // A 0.6 m wide flat face 2 m ahead, centred at y = 0.45 (a box seen square on).
        let mut img = DepthImage::new_invalid(intr.width, intr.height);
        for v in 0..intr.height {
            for u in 0..intr.width {
                let d = mount.ray_in_base(&intr, u as f64, v as f64);
                let t = (2.0 - mount.forward_m) / d[0];
                let (y, z) = (d[1] * t, mount.height_m + d[2] * t);
                if (0.15..=0.75).contains(&y) && (0.0..=1.0).contains(&z) {
                    img.set_m(u, v, t as f32);
                } else if d[2] < 0.0 {
                    img.set_m(u, v, (-mount.height_m / d[2]) as f32); // the floor
                }
            }
        }
        let mut det = detector(&intr, &mount);
        let mut out = Vec::new();
        det.detect(&img, &mut out).unwrap();
        assert_eq!(out.len(), 1, "{out:?}");
        let c = &out[0];
        assert!((c.centroid.x - 2.0).abs() < 0.05, "{:?}", c.centroid);
        assert!((c.centroid.y - 0.45).abs() < 0.1, "{:?}", c.centroid);
        assert!(c.radius_m >= 0.3 && c.radius_m < 0.6, "{}", c.radius_m);
        assert!(c.points > 1000);
        // The same frame again gives the same answer: the grid was cleared.
        let mut again = Vec::new();
        det.detect(&img, &mut again).unwrap();
        assert_eq!(out, again);
    }

    #[test]
    fn empty_and_invalid_frames_give_no_clusters() {
        let (intr, mount) = camera();
        let small = intr.scaled(106, 60);
        let mut det = detector(&small, &mount);
        let mut out = vec![];
        det.detect(&DepthImage::new_invalid(106, 60), &mut out).unwrap();
        assert!(out.is_empty());
        // NaN, infinities and negatives everywhere.
        let junk: Vec<f32> = (0..106 * 60)
            .map(|i| [f32::NAN, f32::INFINITY, -1.0, f32::NEG_INFINITY][i % 4])
            .collect();
        det.detect(&DepthImage::from_vec(106, 60, junk).unwrap(), &mut out)
            .unwrap();
        assert!(out.is_empty());
        // Only floor (below the band) and far points (beyond range) are not obstacles either.
        let floor = render_cylinders(&small, &mount, &[]);
        det.detect(&floor, &mut out).unwrap();
        assert!(out.is_empty(), "{out:?}");
        let far = render_cylinders(&small, &mount, &[(8.0, 0.0, 0.5, 1.0)]);
        det.detect(&far, &mut out).unwrap();
        assert!(out.is_empty(), "{out:?}");
        assert!(matches!(
            det.detect(&DepthImage::new_invalid(10, 10), &mut out),
            Err(ObstacleError::ImageSize { .. })
        ));
    }

    #[test]
    fn nan_holes_in_an_object_do_not_move_it() {
        let (intr, mount) = camera();
        let small = intr.scaled(212, 120);
        let clean = render_cylinders(&small, &mount, &[(3.0, -0.5, 0.3, 1.7)]);
        let mut holed = clean.clone();
        for (i, d) in holed.data_m_mut().iter_mut().enumerate() {
            if i % 3 == 0 {
                *d = f32::NAN;
            } else if i % 3 == 1 {
                *d = 0.0;
            }
        }
        let mut det = detector(&small, &mount);
        let (mut a, mut b) = (vec![], vec![]);
        det.detect(&clean, &mut a).unwrap();
        det.detect(&holed, &mut b).unwrap();
        assert_eq!(a.len(), 1);
        assert_eq!(b.len(), 1);
        assert!((a[0].centroid - b[0].centroid).norm() < 0.05);
        assert!(b[0].points < a[0].points);
    }

    #[test]
    fn separate_objects_are_separate_clusters_and_touching_ones_merge() {
        let (intr, mount) = camera();
        let small = intr.scaled(424, 240);
        let mut det = detector(&small, &mount);
        let mut out = vec![];
        let two = render_cylinders(&small, &mount, &[(3.0, -1.0, 0.25, 1.7), (3.0, 1.0, 0.25, 1.7)]);
        det.detect(&two, &mut out).unwrap();
        assert_eq!(out.len(), 2, "{out:?}");
        let mut ys: Vec<f64> = out.iter().map(|c| c.centroid.y).collect();
        ys.sort_by(f64::total_cmp);
        assert!((ys[0] + 1.0).abs() < 0.15 && (ys[1] - 1.0).abs() < 0.15, "{ys:?}");
        let touching = render_cylinders(&small, &mount, &[(3.0, -0.25, 0.25, 1.7), (3.0, 0.25, 0.25, 1.7)]);
        det.detect(&touching, &mut out).unwrap();
        assert_eq!(out.len(), 1, "{out:?}");
    }

    #[test]
    fn a_pitched_camera_puts_points_where_deproject_does() {
        let (intr, mut mount) = camera();
        mount.pitch_down_rad = 0.3;
        mount.height_m = 0.5;
        let small = intr.scaled(106, 60);
        // A constant depth: every point is where CameraMount::deproject says.
        let img = DepthImage::from_vec(106, 60, vec![1.5; 106 * 60]).unwrap();
        let params = ObstacleParams {
            min_points_per_voxel: 1,
            max_track_radius_m: 100.0,
            ..ObstacleParams::default()
        };
        let mut det = VoxelDetector::new(&small, &mount, &params).unwrap();
        let mut out = vec![];
        det.detect(&img, &mut out).unwrap();
        let mut in_band = 0;
        for v in 0..60 {
            for u in 0..106 {
                let p = mount.deproject(&small, u as f64, v as f64, 1.5);
                if p[2] > 0.1 && p[2] < 0.6 {
                    in_band += 1;
                }
            }
        }
        assert!(in_band > 0);
        assert_eq!(out.iter().map(|c| c.points).sum::<u32>(), in_band);
    }
}
