//! MORP ground segmentation: per virtual lane, how far ahead the floor is traversable.
//!
//! The DPoom paper's MORP splits the area ahead into virtual lanes and scans each lane's pixels
//! in the *raw* depth image from near (bottom rows) to far; the first pixel that is not
//! traversable floor is the lane's dead-end. This module is the native implementation with exact
//! camera geometry; [`compat`] reproduces the original Gazebo code bit for bit.
//!
//! Entry points:
//! - [`MorpScanner`]: built once per camera model and [`MorpParams`]; [`MorpScanner::scan`]
//!   fills a caller-owned [`MorpOutput`] (no allocation per frame once the buffer has grown).
//!   [`morp_scan`] is the one-shot convenience.
//! - [`DenseScanner`] / [`morp_dense`]: the same test over every image column, for the console's
//!   depth view and for free-space marking in SLAM.
//!
//! # Lanes
//! Lane k is a straight line on the floor at lateral offset `y_k = (c - k) * lane_spacing_m`
//! (`c = (n - 1) / 2`, index 0 = leftmost, REP-103 y left). Its pixel path is the projection of
//! that floor line: for every image row below the horizon we intersect the row's ray with the
//! floor (z = 0 in `base_link`) and take the nearest pixel column whose floor point lies at
//! `y_k`. For a camera without roll the forward and vertical components of a pixel's ray do not
//! depend on its column, so this is exact for any mount height and pitch. Each sampled pixel is
//! deprojected with its own ray (the geometry of [`CameraMount::deproject`]) into
//! `(r, y, z)` = (forward range, lateral, height above the floor).
//!
//! # The ground test
//! The paper scores a sample by a weighted sum of its gradient `dz/dr` to the lane's start pixel
//! `s` and to the previous ground sample `a`, against a threshold:
//! `S = w_s |g(s, i)| + w_a |g(a, i)|`, ground iff `S <= tau` (the original code uses two bands
//! around empirical gradient offsets of about -0.13 instead; those offsets absorb its missing
//! camera geometry, so here the expected floor gradient is exactly 0). The weights are
//! normalised to sum 1, and the threshold is expressed as the robot's step limit:
//! `tau = max_step_mm / 1000 / gradient_baseline_m`. A planar ramp has `g(s, i) = g(a, i)`, so
//! it passes iff it rises at most one step height per baseline.
//!
//! Gradients over tiny range differences are noise, so the previous-ground reference `a` trails
//! the scan by at least `gradient_baseline_m` (it is advanced in hops of one baseline, the role
//! the original's 20-row sampling played) and the gradient score is only evaluated once the
//! sample is a baseline past `a`. Every sample, also those closer than a baseline, must pass the
//! step test `|z_i - z_a| <= max_step`: because `a` never sits on the face of an obstacle (faces
//! do not advance in range), a vertical face is caught exactly when it rises `max_step` above
//! the floor in front of it — an operator's "2 cm sills are fine, 4 cm are not" is this test.
//!
//! # Robustness
//! Invalid pixels (0, non-finite, or nearer than `min_depth_m`, the sensor's minimum range) are
//! skipped; a run of them spanning more than `max_invalid_gap_m` of expected floor ends the lane
//! (`InvalidOrTooClose`). A dead-end needs `confirm_samples` consecutive non-ground samples (the
//! original's hurdle counter), so single outliers do not stop a lane. A non-ground sample nearer
//! (by more than half a baseline) than floor the lane has already verified cannot stand on the
//! lane's floor line: it is an object beside the lane that hides the lane's floor from there on,
//! and the lane ends `Occluded` at its last ground sample. This fifth reason is not in the paper; it keeps a box from dead-ending the
//! lanes it does not cover.
//!
//! # Departures from the original code (compat mode reproduces all of them)
//! - No top-view warp: lanes are sampled on the raw image along their projected floor lines.
//! - Exact intrinsics, mount height and pitch replace the 58-degree linear angle model, the
//!   2nd-order "lens distortion" correction and the column shift of -15 %.
//! - Every row is sampled (not every 20th), with the trailing reference described above.
//! - The start pixel is the first valid sample and must itself be floor (`|z| <= max_step`);
//!   the original evaluates the start against itself (0/0 = NaN, one free hurdle).
//! - Output is metric range and lateral offset instead of a warped pixel row.

pub mod compat;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::{check_count, check_range, ConfigError};
use crate::nav::depth::{CameraMount, DepthError, DepthImage, Intrinsics};

/// Tunable parameters of the native MORP scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MorpParams {
    /// Number of virtual lanes (odd keeps one lane on the centre line).
    pub lanes: usize,
    /// Lateral spacing of neighbouring lanes on the floor, meters. The default spreads 7 lanes
    /// over the DPoom's 0.335 m width plus about 0.1 m of margin each side
    /// (see [`MorpParams::spacing_for_width`]).
    pub lane_spacing_m: f64,
    /// Highest step the robot can climb, millimetres. Also sets the gradient threshold.
    pub max_step_mm: f64,
    /// Horizontal baseline over which gradients are measured, meters.
    pub gradient_baseline_m: f64,
    /// Weight of the gradient to the lane's start pixel (paper's `w_s`).
    pub weight_start: f64,
    /// Weight of the gradient to the previous ground sample (paper's `w_a`).
    pub weight_previous: f64,
    /// Ground farther than this is not examined; a lane that reaches it is free, meters.
    pub max_range_m: f64,
    /// Depths below this are unmeasurable (sensor minimum range), meters.
    pub min_depth_m: f64,
    /// Longest run of invalid pixels, in expected floor range, a lane may bridge, meters.
    pub max_invalid_gap_m: f64,
    /// Consecutive non-ground samples needed to declare a dead-end.
    pub confirm_samples: usize,
}

impl Default for MorpParams {
    fn default() -> Self {
        Self {
            lanes: 7,
            lane_spacing_m: 0.09,
            max_step_mm: 20.0,
            gradient_baseline_m: 0.15,
            weight_start: 0.3,
            weight_previous: 0.7,
            max_range_m: 3.0,
            min_depth_m: 0.1,
            max_invalid_gap_m: 0.3,
            confirm_samples: 3,
        }
    }
}

impl MorpParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_count("morp.lanes", self.lanes, 1, 64)?;
        check_range("morp.lane_spacing_m", self.lane_spacing_m, 0.005, 2.0)?;
        check_range("morp.max_step_mm", self.max_step_mm, 0.5, 500.0)?;
        check_range("morp.gradient_baseline_m", self.gradient_baseline_m, 0.01, 2.0)?;
        check_range("morp.weight_start", self.weight_start, 0.0, 1.0e3)?;
        check_range("morp.weight_previous", self.weight_previous, 0.0, 1.0e3)?;
        if self.weight_start + self.weight_previous <= 0.0 {
            return Err(ConfigError::Invalid {
                key: "morp.weight_previous".into(),
                value: self.weight_previous.to_string(),
                rule: format!("weights must not both be 0 (morp.weight_start = {})", self.weight_start),
            });
        }
        check_range("morp.max_range_m", self.max_range_m, 0.3, 30.0)?;
        check_range("morp.min_depth_m", self.min_depth_m, 0.0, 5.0)?;
        check_range("morp.max_invalid_gap_m", self.max_invalid_gap_m, 0.005, 10.0)?;
        check_count("morp.confirm_samples", self.confirm_samples, 1, 32)?;
        Ok(())
    }

    /// Lane spacing that spreads `lanes` lanes over `robot_width_m + 2 * margin_m`.
    pub fn spacing_for_width(robot_width_m: f64, margin_m: f64, lanes: usize) -> f64 {
        (robot_width_m + 2.0 * margin_m) / (lanes.max(2) - 1) as f64
    }

    /// Lateral offset of lane `k` (0 = leftmost), meters, left positive.
    pub fn lane_offset_m(&self, k: usize) -> f64 {
        ((self.lanes as f64 - 1.0) / 2.0 - k as f64) * self.lane_spacing_m
    }

    /// The weighted-gradient threshold `tau` implied by the step limit (dimensionless slope).
    pub fn gradient_threshold(&self) -> f64 {
        self.max_step_mm / 1000.0 / self.gradient_baseline_m
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum MorpError {
    #[error("MORP parameters: {0}")]
    Params(String),
    #[error("camera intrinsics: {0}")]
    Intrinsics(#[from] DepthError),
    #[error("depth image is {got_w}x{got_h} but the intrinsics are for {want_w}x{want_h}")]
    ImageSize {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("camera mount height_m = {0} must be a positive number (the floor is z = 0)")]
    MountHeight(f64),
    #[error("camera mount pitch_down_rad = {0} sees no floor within max_range_m = {1}")]
    NoFloorInView(f64, f64),
}

impl From<ConfigError> for MorpError {
    fn from(e: ConfigError) -> Self {
        MorpError::Params(e.to_string())
    }
}

/// Why a lane's scan stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LaneStop {
    /// Something rises above the floor by more than the step limit (or too steeply).
    ObstacleRising,
    /// The surface falls away by more than the step limit: a step down, a hole, a drop-off.
    StepDownOrHole,
    /// No measurement over too long a stretch, or everything too close to measure.
    InvalidOrTooClose,
    /// An object beside the lane hides the lane's floor beyond the dead-end.
    Occluded,
    /// Ground all the way to `max_range_m`.
    Free,
}

/// Where a lane (or a dense column) stops being traversable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeadEnd {
    /// Forward range in `base_link`, meters. For `ObstacleRising` the first obstacle pixel;
    /// otherwise the farthest ground sample (the lane's first visible floor range if none).
    pub range_m: f64,
    /// Lateral position of that point in `base_link`, meters, left positive.
    pub lateral_m: f64,
    /// Image row of that sample; `None` if the lane had no sample at all.
    pub row: Option<u32>,
    pub reason: LaneStop,
    /// Samples accepted as ground before the dead-end.
    pub ground_samples: u32,
}

/// One virtual lane's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaneResult {
    /// The lane's nominal lateral offset on the floor, meters, left positive.
    pub offset_m: f64,
    #[serde(flatten)]
    pub dead_end: DeadEnd,
}

/// The lanes of one frame, index 0 = leftmost.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MorpOutput {
    pub lanes: Vec<LaneResult>,
}

impl MorpOutput {
    /// The nearest dead-end range over all lanes, meters (`None` without lanes).
    pub fn nearest_range_m(&self) -> Option<f64> {
        self.lanes
            .iter()
            .map(|l| l.dead_end.range_m)
            .min_by(|a, b| a.total_cmp(b))
    }
}

/// A sample on a lane's pixel path: pixel, ray components and the floor range it should see.
#[derive(Debug, Clone, Copy)]
struct Sample {
    index: u32,
    row: u32,
    dx: f64,
    dy: f64,
    dz: f64,
    expected_r: f64,
}

/// Per-row ray data shared by every column (no roll: forward and vertical ray components and
/// the floor hit range depend on the row only).
#[derive(Debug, Clone, Copy)]
struct RowRay {
    row: u32,
    dx: f64,
    dz: f64,
    /// z-depth at which this row's rays reach the floor.
    floor_depth: f64,
    expected_r: f64,
}

/// Constants of the ground test, derived once from the parameters.
#[derive(Debug, Clone, Copy)]
struct Test {
    max_step_m: f64,
    tau: f64,
    w_start: f64,
    w_prev: f64,
    baseline_m: f64,
    max_range_m: f64,
    min_depth_m: f64,
    max_gap_m: f64,
    confirm: u32,
    occlusion_margin_m: f64,
}

impl Test {
    fn new(p: &MorpParams) -> Self {
        let wsum = p.weight_start + p.weight_previous;
        Self {
            max_step_m: p.max_step_mm / 1000.0,
            tau: p.gradient_threshold(),
            w_start: p.weight_start / wsum,
            w_prev: p.weight_previous / wsum,
            baseline_m: p.gradient_baseline_m,
            max_range_m: p.max_range_m,
            min_depth_m: p.min_depth_m,
            max_gap_m: p.max_invalid_gap_m,
            confirm: p.confirm_samples as u32,
            occlusion_margin_m: p.gradient_baseline_m / 2.0,
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Pt {
    r: f64,
    y: f64,
    z: f64,
    row: u32,
}

/// The scan state of one lane or column: fed samples from near to far.
#[derive(Debug, Clone, Copy)]
struct LaneState {
    /// Lateral line the lane follows; `None` for dense columns (no occlusion test).
    lane_y: Option<f64>,
    start: Option<Pt>,
    reference: Pt,
    candidate: Option<Pt>,
    last_ground: Option<Pt>,
    first_seen: Option<(f64, u32)>,
    last_valid_expected_r: f64,
    hurdles: u32,
    first_hurdle: (Pt, LaneStop),
    ground: u32,
    done: Option<DeadEnd>,
}

impl LaneState {
    fn new(lane_y: Option<f64>) -> Self {
        Self {
            lane_y,
            start: None,
            reference: Pt::default(),
            candidate: None,
            last_ground: None,
            first_seen: None,
            last_valid_expected_r: 0.0,
            hurdles: 0,
            first_hurdle: (Pt::default(), LaneStop::Free),
            ground: 0,
            done: None,
        }
    }

    /// The farthest verified ground, or the lane's first visible floor if there is none.
    fn ground_end(&self, reason: LaneStop) -> DeadEnd {
        match self.last_ground {
            Some(g) => DeadEnd {
                range_m: g.r,
                lateral_m: g.y,
                row: Some(g.row),
                reason,
                ground_samples: self.ground,
            },
            None => {
                let (r, row) = self.first_seen.map_or((0.0, None), |(r, row)| (r, Some(row)));
                DeadEnd {
                    range_m: r,
                    lateral_m: self.lane_y.unwrap_or(0.0),
                    row,
                    reason,
                    ground_samples: 0,
                }
            }
        }
    }

    #[inline]
    fn see(&mut self, expected_r: f64, row: u32) {
        if self.first_seen.is_none() {
            self.first_seen = Some((expected_r, row));
            self.last_valid_expected_r = expected_r;
        }
    }

    #[inline]
    fn push_invalid(&mut self, t: &Test, expected_r: f64, row: u32) {
        self.see(expected_r, row);
        if expected_r - self.last_valid_expected_r > t.max_gap_m {
            self.done = Some(self.ground_end(LaneStop::InvalidOrTooClose));
        }
    }

    #[inline]
    fn push_valid(&mut self, t: &Test, p: Pt, expected_r: f64) {
        self.see(expected_r, p.row);
        self.last_valid_expected_r = expected_r;
        let verdict = self.classify(t, p);
        // Beyond max_range only a fall-away matters: past a drop-off edge the rays go on to the
        // lower level far away, "past where the floor should be".
        if p.r > t.max_range_m && verdict != Some(LaneStop::StepDownOrHole) {
            self.done = Some(self.ground_end(LaneStop::Free));
            return;
        }
        match verdict {
            None => self.accept(t, p),
            Some(reason) => {
                if self.hurdles == 0 {
                    self.first_hurdle = (p, reason);
                }
                self.hurdles += 1;
                if self.hurdles >= t.confirm {
                    let (hp, hr) = self.first_hurdle;
                    self.done = Some(match hr {
                        LaneStop::ObstacleRising => DeadEnd {
                            range_m: hp.r,
                            lateral_m: hp.y,
                            row: Some(hp.row),
                            reason: hr,
                            ground_samples: self.ground,
                        },
                        other => self.ground_end(other),
                    });
                }
            }
        }
    }

    /// `None` if `p` is ground, else why not.
    #[inline]
    fn classify(&self, t: &Test, p: Pt) -> Option<LaneStop> {
        let reason = self.surface_test(t, p)?;
        // Not traversable, yet nearer than floor this lane has already verified: the object is
        // not on the lane's floor line but beside it, hiding the lane's floor from here on.
        match self.last_ground {
            Some(g) if p.r < g.r - t.occlusion_margin_m => Some(LaneStop::Occluded),
            _ => Some(reason),
        }
    }

    /// The step and gradient tests on the sample's height profile.
    #[inline]
    fn surface_test(&self, t: &Test, p: Pt) -> Option<LaneStop> {
        let Some(s) = self.start else {
            // The start pixel must be floor by the mount geometry itself.
            return if p.z > t.max_step_m {
                Some(LaneStop::ObstacleRising)
            } else if p.z < -t.max_step_m {
                Some(LaneStop::StepDownOrHole)
            } else {
                None
            };
        };
        let a = self.reference;
        let dz = p.z - a.z;
        if dz > t.max_step_m {
            return Some(LaneStop::ObstacleRising);
        }
        if dz < -t.max_step_m {
            return Some(LaneStop::StepDownOrHole);
        }
        let dr_a = p.r - a.r;
        if dr_a < t.baseline_m {
            return None;
        }
        let g_a = dz / dr_a;
        let dr_s = p.r - s.r;
        let g_s = if dr_s >= t.baseline_m { (p.z - s.z) / dr_s } else { g_a };
        let score = t.w_prev * g_a.abs() + t.w_start * g_s.abs();
        if score <= t.tau {
            None
        } else if t.w_prev * g_a + t.w_start * g_s > 0.0 {
            Some(LaneStop::ObstacleRising)
        } else {
            Some(LaneStop::StepDownOrHole)
        }
    }

    #[inline]
    fn accept(&mut self, t: &Test, p: Pt) {
        self.hurdles = 0;
        self.ground += 1;
        self.last_ground = Some(p);
        if self.start.is_none() {
            self.start = Some(p);
            self.reference = p;
            return;
        }
        // The reference hops forward one baseline at a time and so trails the scan by one to
        // two baselines; samples on an obstacle face never move it (their range stands still).
        match self.candidate {
            None => self.candidate = Some(p),
            Some(c) if p.r - c.r >= t.baseline_m => {
                self.reference = c;
                self.candidate = Some(p);
            }
            Some(_) => {}
        }
    }

    fn finish(&mut self) -> DeadEnd {
        match self.done {
            Some(d) => d,
            None => {
                // Rows ran out before max_range (camera pitched down, or the horizon): the lane
                // is free as far as it can be seen; an unconfirmed hurdle is not a dead-end.
                let d = if self.first_seen.is_none() {
                    self.ground_end(LaneStop::InvalidOrTooClose)
                } else {
                    self.ground_end(LaneStop::Free)
                };
                self.done = Some(d);
                d
            }
        }
    }
}

fn check_inputs(intr: &Intrinsics, mount: &CameraMount, params: &MorpParams) -> Result<(), MorpError> {
    params.validate()?;
    intr.validate()?;
    if !(mount.height_m.is_finite() && mount.height_m > 0.0) {
        return Err(MorpError::MountHeight(mount.height_m));
    }
    Ok(())
}

/// Rows from the bottom of the image up to the horizon or 1.5 x `max_range_m` of floor (the
/// extra half lets an obstacle standing just inside the range show enough face pixels).
fn row_rays(intr: &Intrinsics, mount: &CameraMount, params: &MorpParams) -> Result<Vec<RowRay>, MorpError> {
    let mut rows = Vec::with_capacity(intr.height);
    for v in (0..intr.height).rev() {
        let d = mount.ray_in_base(intr, intr.cx, v as f64);
        if d[2] >= -1e-9 {
            break;
        }
        let floor_depth = -mount.height_m / d[2];
        let expected_r = mount.forward_m + floor_depth * d[0];
        if expected_r > 1.5 * params.max_range_m {
            break;
        }
        rows.push(RowRay {
            row: v as u32,
            dx: d[0],
            dz: d[2],
            floor_depth,
            expected_r,
        });
    }
    if rows.is_empty() {
        return Err(MorpError::NoFloorInView(mount.pitch_down_rad, params.max_range_m));
    }
    Ok(rows)
}

#[inline]
fn read_depth(data: &[f32], index: usize, min_depth_m: f64) -> Option<f64> {
    let d = data[index] as f64;
    if d.is_finite() && d > 0.0 && d >= min_depth_m {
        Some(d)
    } else {
        None
    }
}

/// The native MORP lane scanner for one camera model and parameter set.
#[derive(Debug, Clone)]
pub struct MorpScanner {
    intr: Intrinsics,
    mount: CameraMount,
    test: Test,
    offsets_m: Vec<f64>,
    /// Lane k's samples are `samples[starts[k]..starts[k + 1]]`, near to far.
    samples: Vec<Sample>,
    starts: Vec<usize>,
}

impl MorpScanner {
    pub fn new(intr: &Intrinsics, mount: &CameraMount, params: &MorpParams) -> Result<Self, MorpError> {
        check_inputs(intr, mount, params)?;
        let rows = row_rays(intr, mount, params)?;
        let mut samples = Vec::new();
        let mut starts = vec![0];
        let mut offsets_m = Vec::with_capacity(params.lanes);
        for k in 0..params.lanes {
            let y_k = params.lane_offset_m(k);
            offsets_m.push(y_k);
            for rr in &rows {
                // The floor point of row v at lateral y_k: lateral = lateral_m - a * depth.
                let u = intr.cx + intr.fx * (mount.lateral_m - y_k) / rr.floor_depth;
                let ui = u.round();
                if !(ui >= 0.0 && ui < intr.width as f64) {
                    continue;
                }
                let ray = mount.ray_in_base(intr, ui, rr.row as f64);
                samples.push(Sample {
                    index: (rr.row as usize * intr.width + ui as usize) as u32,
                    row: rr.row,
                    dx: ray[0],
                    dy: ray[1],
                    dz: ray[2],
                    expected_r: rr.expected_r,
                });
            }
            starts.push(samples.len());
        }
        Ok(Self {
            intr: *intr,
            mount: *mount,
            test: Test::new(params),
            offsets_m,
            samples,
            starts,
        })
    }

    /// Every depth pixel [`Self::scan`] may read (row-major indices `v * width + u`), lane by
    /// lane from near to far. Fixed for a camera and parameter set, so a renderer can produce
    /// just these (see `hw::sim::render::DepthRenderer::render_sparse`).
    pub fn pixel_indices(&self) -> impl Iterator<Item = u32> + '_ {
        self.samples.iter().map(|s| s.index)
    }

    /// Scans one frame into `out` (its lanes are replaced; capacity is reused).
    pub fn scan(&self, depth: &DepthImage, out: &mut MorpOutput) -> Result<(), MorpError> {
        check_size(depth, &self.intr)?;
        let data = depth.data_m();
        let o = self.mount.origin_in_base();
        out.lanes.clear();
        for (k, &offset_m) in self.offsets_m.iter().enumerate() {
            let mut st = LaneState::new(Some(offset_m));
            for s in &self.samples[self.starts[k]..self.starts[k + 1]] {
                match read_depth(data, s.index as usize, self.test.min_depth_m) {
                    Some(d) => {
                        let p = Pt {
                            r: o[0] + s.dx * d,
                            y: o[1] + s.dy * d,
                            z: o[2] + s.dz * d,
                            row: s.row,
                        };
                        st.push_valid(&self.test, p, s.expected_r);
                    }
                    None => st.push_invalid(&self.test, s.expected_r, s.row),
                }
                if st.done.is_some() {
                    break;
                }
            }
            out.lanes.push(LaneResult {
                offset_m,
                dead_end: st.finish(),
            });
        }
        Ok(())
    }
}

fn check_size(depth: &DepthImage, intr: &Intrinsics) -> Result<(), MorpError> {
    if depth.width() != intr.width || depth.height() != intr.height {
        return Err(MorpError::ImageSize {
            got_w: depth.width(),
            got_h: depth.height(),
            want_w: intr.width,
            want_h: intr.height,
        });
    }
    Ok(())
}

/// One-shot lane scan (builds a [`MorpScanner`]; keep the scanner to scan a stream).
pub fn morp_scan(
    depth: &DepthImage,
    intr: &Intrinsics,
    mount: &CameraMount,
    params: &MorpParams,
) -> Result<MorpOutput, MorpError> {
    let scanner = MorpScanner::new(intr, mount, params)?;
    let mut out = MorpOutput {
        lanes: Vec::with_capacity(params.lanes),
    };
    scanner.scan(depth, &mut out)?;
    Ok(out)
}

/// MORP over every image column (each column is a fan line on the floor, deprojected exactly).
/// `lanes`, `lane_spacing_m` and the occlusion test do not apply.
#[derive(Debug, Clone)]
pub struct DenseScanner {
    intr: Intrinsics,
    mount: CameraMount,
    test: Test,
    rows: Vec<RowRay>,
    /// Lateral ray component per column.
    col_dy: Vec<f64>,
}

impl DenseScanner {
    pub fn new(intr: &Intrinsics, mount: &CameraMount, params: &MorpParams) -> Result<Self, MorpError> {
        check_inputs(intr, mount, params)?;
        let rows = row_rays(intr, mount, params)?;
        let col_dy = (0..intr.width).map(|u| -(u as f64 - intr.cx) / intr.fx).collect();
        Ok(Self {
            intr: *intr,
            mount: *mount,
            test: Test::new(params),
            rows,
            col_dy,
        })
    }

    /// Scans one frame; `out[u]` is column u's dead-end (`out` is resized to the width).
    pub fn scan(&self, depth: &DepthImage, out: &mut Vec<DeadEnd>) -> Result<(), MorpError> {
        check_size(depth, &self.intr)?;
        let data = depth.data_m();
        let w = self.intr.width;
        let o = self.mount.origin_in_base();
        let t = self.test;
        out.clear();
        out.reserve(w);
        // Column by column, near to far, so each column's state lives in registers and a column
        // stops reading the moment its dead-end is found. The strided reads are cheap: one
        // column's rows (a few hundred cache lines) stay in L1 and serve the next 15 columns.
        for u in 0..w {
            let dy = self.col_dy[u];
            let mut st = LaneState::new(None);
            for rr in &self.rows {
                let d = data[rr.row as usize * w + u] as f64;
                if d.is_finite() && d > 0.0 && d >= t.min_depth_m {
                    let p = Pt {
                        r: o[0] + rr.dx * d,
                        y: o[1] + dy * d,
                        z: o[2] + rr.dz * d,
                        row: rr.row,
                    };
                    st.push_valid(&t, p, rr.expected_r);
                } else {
                    st.push_invalid(&t, rr.expected_r, rr.row);
                }
                if st.done.is_some() {
                    break;
                }
            }
            out.push(st.finish());
        }
        Ok(())
    }
}

/// One-shot dense scan into `out` (builds a [`DenseScanner`]).
pub fn morp_dense(
    depth: &DepthImage,
    intr: &Intrinsics,
    mount: &CameraMount,
    params: &MorpParams,
    out: &mut Vec<DeadEnd>,
) -> Result<(), MorpError> {
    DenseScanner::new(intr, mount, params)?.scan(depth, out)
}

#[cfg(test)]
pub(crate) mod testscene;

#[cfg(test)]
mod tests;
