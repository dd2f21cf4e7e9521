//! The simulated depth camera: ray casting a [`World`] plus people into a z-depth image with a
//! RealSense D435-like error model.
//!
//! Entry point: [`DepthRenderer::render`]. A renderer is built once per camera
//! ([`DepthRenderer::new`]: intrinsics, mount, [`DepthNoise`]) and reused: it keeps its buffers,
//! its per-column ray tables and the merged wall rectangles of the last world it saw.
//!
//! How it is fast enough (an 848x480 frame is 407k rays): every primitive (wall rectangle, box,
//! cylinder, person, raised hazard) is reduced once per frame to the camera's horizontal frame
//! and culled by range and by its exact angular extent; each image column gets a near-to-far list
//! of the primitives whose extent overlaps the column's azimuth interval (with the camera pitched
//! the azimuth of a column changes slightly with the row, so the interval covers all its rows).
//! Every pixel still intersects its own exact ray; only the culling is per column. With zero
//! pitch (DPoom's mount) a column's rays all share one horizontal direction, so the 2D part of
//! every intersection is computed once per column, each primitive is visited only in the rows
//! whose ray heights can meet its vertical extent (closed form), and only the vertical clip is
//! per pixel (a column z-buffer keeps the nearest). In that level case the floor, carved
//! regions and the side faces of flat prisms are also decided per column where a margin far
//! above rounding error proves the per-pixel test's answer (ray-parameter intervals; the exact
//! test runs in the thin bands where it does not), so the level path gives the per-pixel
//! path's bits exactly, which a test checks. With pitch, a pixel walks its column's
//! near-to-far list and stops at the first candidate farther than the nearest hit so far.
//! Intersections are analytic (oriented prisms with optionally sloped top/bottom, vertical
//! cylinders, the floor plane); no geometry crate is involved. The noise pass works per row:
//! the neighbourhood effects become a mask, a vectorised loop hashes every pixel's random
//! bits, a scalar loop looks up the Gaussian samples and one branch-free vectorised loop
//! applies the rest. On x86-64 CPUs with AVX2 the noise pass runs compiled for AVX2 (chosen at
//! run time, the same image bit for bit).
//!
//! Error model ([`DepthNoise`]), after Intel's D400 depth-RMS formula
//! `rms ≈ z² · subpixel / (fx · baseline)`: Gaussian z-noise with sigma `sigma_at_1m_m · z²`;
//! 1 mm quantisation (the z16 format); invalid (0) pixels beyond `max_range_m`, closer than
//! `min_range_m`, at grazing incidence, in the stereo occlusion shadow (the band left of a near
//! object that the right imager cannot see, `fx·B·(1/z_near − 1/z_far)` pixels wide), randomly at
//! depth discontinuities (one draw against the probability of an edge or a random dropout),
//! and at random. All randomness comes from one `u64` drawn from the caller's rng per frame,
//! which keys a 32-bit integer hash of each pixel's index into that pixel's 32 random bits
//! (16 for the Gaussian, 16 for the dropout draw), so a seed gives the same images bit for
//! bit. The Gaussian comes from a table of the normal quantile function at 8192 equally likely
//! cells, scaled to unit variance (tails cut at ±3.84 sigma).
//!
//! Session 7 replaced SplitMix64 per pixel (scalar 64-bit multiplies) by that vectorisable
//! hash, the interpolated 4096-cell table by the direct one and two independent 16-bit
//! dropout draws on edges by one: the images for a seed changed, their statistics did not
//! (tests measure the error's mean and sigma against the model at several ranges, the
//! correlation of neighbours and of frames of different seeds, and the dropout rates).
//!
//! Departures from a real D435: no ceiling is modelled (rays above the walls return nothing),
//! noise is independent per pixel (the real one is spatially correlated by the stereo matcher),
//! cables render as low bars, and the camera keeps the mount's pitch on ramps (its height follows
//! the floor under the base origin).

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::world::{Cylinder, HazardKind, Rect2, WallRect, World};
use crate::config::{check_range, ConfigError};
use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::geom::{Point2, Pose2};

/// The depth error model. All values are independent of the seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthNoise {
    /// Depth noise standard deviation at 1 m, meters; it grows with z². D435 at 848x480:
    /// 0.08 px subpixel / (fx 461 px · 0.05 m baseline) ≈ 0.0035 m.
    pub sigma_at_1m_m: f64,
    /// Output quantisation step, meters (0.001 = the D435's z16 depth unit; 0 = none).
    pub quantization_m: f64,
    /// Probability that any pixel is randomly invalid.
    pub dropout_prob: f64,
    /// Probability that a pixel on a depth discontinuity is invalid.
    pub edge_dropout: f64,
    /// A pixel is on a discontinuity when the second difference of inverse depth to its
    /// neighbours exceeds this fraction of its inverse depth (exactly 0 on any plane).
    pub edge_threshold_rel: f64,
    /// Stereo baseline for the occlusion shadow, meters (D435: 0.050; 0 disables the shadow).
    pub stereo_baseline_m: f64,
    /// Surfaces seen at a larger angle between ray and normal return nothing, degrees.
    pub max_incidence_deg: f64,
    /// Closer returns are invalid, meters (D435 min-Z at 848x480 ≈ 0.2 m).
    pub min_range_m: f64,
    /// Farther returns are invalid, meters.
    pub max_range_m: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self {
            sigma_at_1m_m: 0.0035,
            quantization_m: 0.001,
            dropout_prob: 0.002,
            edge_dropout: 0.5,
            edge_threshold_rel: 0.05,
            stereo_baseline_m: 0.050,
            max_incidence_deg: 88.0,
            min_range_m: 0.2,
            max_range_m: 10.0,
        }
    }
}

impl DepthNoise {
    /// A perfect sensor within [min, max] range: no noise, no dropout, no shadow, no quantisation.
    pub fn none(min_range_m: f64, max_range_m: f64) -> Self {
        Self {
            sigma_at_1m_m: 0.0,
            quantization_m: 0.0,
            dropout_prob: 0.0,
            edge_dropout: 0.0,
            edge_threshold_rel: 0.05,
            stereo_baseline_m: 0.0,
            max_incidence_deg: 90.0,
            min_range_m,
            max_range_m,
        }
    }

    /// The D435 model for these intrinsics: sigma from the D400 RMS formula with subpixel 0.08
    /// and a 50 mm baseline, ranges from the camera configuration.
    pub fn d435(intr: &Intrinsics, min_range_m: f64, max_range_m: f64) -> Self {
        Self {
            sigma_at_1m_m: 0.08 / (intr.fx * 0.050),
            min_range_m,
            max_range_m,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("depth_noise.sigma_at_1m_m", self.sigma_at_1m_m, 0.0, 0.5)?;
        check_range("depth_noise.quantization_m", self.quantization_m, 0.0, 0.1)?;
        check_range("depth_noise.dropout_prob", self.dropout_prob, 0.0, 1.0)?;
        check_range("depth_noise.edge_dropout", self.edge_dropout, 0.0, 1.0)?;
        check_range("depth_noise.edge_threshold_rel", self.edge_threshold_rel, 1e-6, 10.0)?;
        check_range("depth_noise.stereo_baseline_m", self.stereo_baseline_m, 0.0, 1.0)?;
        check_range("depth_noise.max_incidence_deg", self.max_incidence_deg, 1.0, 90.0)?;
        check_range("depth_noise.min_range_m", self.min_range_m, 0.0, 10.0)?;
        check_range("depth_noise.max_range_m", self.max_range_m, 0.1, 100.0)?;
        if self.max_range_m <= self.min_range_m {
            return Err(ConfigError::Invalid {
                key: "depth_noise.max_range_m".into(),
                value: self.max_range_m.to_string(),
                rule: format!("must exceed depth_noise.min_range_m = {}", self.min_range_m),
            });
        }
        Ok(())
    }
}

/// A primitive in the camera's horizontal frame (origin at the camera's floor projection, x
/// along the robot's heading, y left, z up from the world floor plane).
#[derive(Debug, Clone, Copy)]
struct Prim {
    shape: Shape,
    /// Bottom surface z = bot0 + bot_k · local_x; top surface z = top0 + top_k · local_x.
    bot0: f64,
    bot_k: f64,
    top0: f64,
    top_k: f64,
    /// Horizontal distance from the camera to the nearest point, meters.
    near_h: f64,
    /// Angular extent (centre, half width), radians; `full` when the camera is inside.
    az_c: f64,
    az_half: f64,
    full: bool,
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Rect {
        cx: f64,
        cy: f64,
        cos: f64,
        sin: f64,
        hx: f64,
        hy: f64,
    },
    Circle {
        cx: f64,
        cy: f64,
        r: f64,
    },
}

/// The horizontal part of a ray/primitive intersection for one horizontal direction.
#[derive(Debug, Clone, Copy)]
struct Hit2 {
    t_in: f64,
    t_out: f64,
    n_in: [f64; 2],
    n_out: [f64; 2],
    /// The ray's local x origin and direction (for sloped tops/bottoms).
    o_lx: f64,
    d_lx: f64,
    /// Local x axis direction in the camera frame (for sloped normals).
    ax: [f64; 2],
}

impl Shape {
    /// Intersects the ray from the origin along (dx, dy) with the shape's footprint.
    #[inline]
    fn hit2(&self, dx: f64, dy: f64) -> Option<Hit2> {
        match *self {
            Shape::Rect {
                cx,
                cy,
                cos,
                sin,
                hx,
                hy,
            } => {
                let o_lx = -(cos * cx + sin * cy);
                let o_ly = sin * cx - cos * cy;
                let d_lx = cos * dx + sin * dy;
                let d_ly = -sin * dx + cos * dy;
                let (mut t_in, mut t_out) = (f64::NEG_INFINITY, f64::INFINITY);
                let (mut n_in, mut n_out) = ([0.0; 2], [0.0; 2]);
                // x slab
                if d_lx.abs() < 1e-300 {
                    if o_lx.abs() > hx {
                        return None;
                    }
                } else {
                    let inv = 1.0 / d_lx;
                    let (t1, t2) = ((-hx - o_lx) * inv, (hx - o_lx) * inv);
                    let sgn = if d_lx > 0.0 { 1.0 } else { -1.0 };
                    let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                    t_in = lo;
                    t_out = hi;
                    n_in = [-sgn * cos, -sgn * sin];
                    n_out = [sgn * cos, sgn * sin];
                }
                // y slab
                if d_ly.abs() < 1e-300 {
                    if o_ly.abs() > hy {
                        return None;
                    }
                } else {
                    let inv = 1.0 / d_ly;
                    let (t1, t2) = ((-hy - o_ly) * inv, (hy - o_ly) * inv);
                    let sgn = if d_ly > 0.0 { 1.0 } else { -1.0 };
                    let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                    if lo > t_in {
                        t_in = lo;
                        n_in = [sgn * sin, -sgn * cos];
                    }
                    if hi < t_out {
                        t_out = hi;
                        n_out = [-sgn * sin, sgn * cos];
                    }
                }
                (t_in <= t_out && t_out > 0.0).then_some(Hit2 {
                    t_in,
                    t_out,
                    n_in,
                    n_out,
                    o_lx,
                    d_lx,
                    ax: [cos, sin],
                })
            }
            Shape::Circle { cx, cy, r } => {
                let a = dx * dx + dy * dy;
                let b = dx * cx + dy * cy; // half of -B
                let c = cx * cx + cy * cy - r * r;
                let disc = b * b - a * c;
                if disc < 0.0 || a <= 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                let (t_in, t_out) = ((b - s) / a, (b + s) / a);
                if t_out <= 0.0 {
                    return None;
                }
                let n_in = [(t_in * dx - cx) / r, (t_in * dy - cy) / r];
                let n_out = [(t_out * dx - cx) / r, (t_out * dy - cy) / r];
                Some(Hit2 {
                    t_in,
                    t_out,
                    n_in,
                    n_out,
                    o_lx: 0.0,
                    d_lx: 0.0,
                    ax: [1.0, 0.0],
                })
            }
        }
    }
}

impl Prim {
    /// The lowest and highest z the primitive reaches (exact for flat tops and bottoms, a
    /// bound for sloped ones).
    fn z_bounds(&self) -> (f64, f64) {
        let reach = match self.shape {
            Shape::Rect { hx, .. } => hx,
            Shape::Circle { .. } => 0.0,
        };
        (
            self.bot0 - self.bot_k.abs() * reach,
            self.top0 + self.top_k.abs() * reach,
        )
    }

    /// Clips the horizontal interval by the bottom and top surfaces for a ray starting at height
    /// `oz` with vertical component `dz`. Returns (t_enter, n_enter, t_exit, n_exit).
    #[inline]
    fn clip(&self, h: &Hit2, oz: f64, dz: f64) -> Option<(f64, [f64; 3], f64, [f64; 3])> {
        let mut t_in = h.t_in;
        let mut t_out = h.t_out;
        let mut n_in = [h.n_in[0], h.n_in[1], 0.0];
        let mut n_out = [h.n_out[0], h.n_out[1], 0.0];
        // bottom: (dz - k d_lx) t >= bot0 + k o_lx - oz
        let alpha = dz - self.bot_k * h.d_lx;
        let beta = self.bot0 + self.bot_k * h.o_lx - oz;
        let n_bot = [self.bot_k * h.ax[0], self.bot_k * h.ax[1], -1.0];
        if alpha > 0.0 {
            let t = beta / alpha;
            if t > t_in {
                t_in = t;
                n_in = n_bot;
            }
        } else if alpha < 0.0 {
            let t = beta / alpha;
            if t < t_out {
                t_out = t;
                n_out = n_bot;
            }
        } else if beta > 0.0 {
            return None;
        }
        // top: (dz - k d_lx) t <= top0 + k o_lx - oz
        let alpha = dz - self.top_k * h.d_lx;
        let beta = self.top0 + self.top_k * h.o_lx - oz;
        let n_top = [-self.top_k * h.ax[0], -self.top_k * h.ax[1], 1.0];
        if alpha > 0.0 {
            let t = beta / alpha;
            if t < t_out {
                t_out = t;
                n_out = n_top;
            }
        } else if alpha < 0.0 {
            let t = beta / alpha;
            if t > t_in {
                t_in = t;
                n_in = n_top;
            }
        } else if beta < 0.0 {
            return None;
        }
        (t_in <= t_out).then_some((t_in, n_in, t_out, n_out))
    }
}

/// A carved region of the floor (pit, hole, ramp down) in the camera frame: a ray that reaches
/// the floor plane inside `rect` continues and hits the region's inside at its exit.
#[derive(Debug, Clone, Copy)]
struct Carved {
    prim: Prim,
    rect: Rect2,
}

/// Per-column ray data, fixed for a camera.
#[derive(Debug, Clone, Copy)]
struct Column {
    /// Normalised image x of the column, (u - cx) / fx.
    a: f64,
    az_lo: f64,
    az_hi: f64,
}

/// Depth for holes: deep enough to be beyond any range.
const HOLE_DEPTH_M: f64 = 1.0e4;

/// Ray-casting depth renderer with reusable buffers. See the module docs.
#[derive(Debug, Clone)]
pub struct DepthRenderer {
    intr: Intrinsics,
    mount: CameraMount,
    noise: DepthNoise,
    cols: Vec<Column>,
    /// Normalised image y per row, (v - cy) / fy.
    rows_b: Vec<f64>,
    /// True when some column's horizontal direction flips sign across its rows (steep pitch):
    /// every primitive is then a candidate of every column.
    no_column_culling: bool,
    zero_pitch: bool,
    /// Farthest horizontal distance a ray can reach within max range, meters.
    max_reach_h_m: f64,
    prims: Vec<Prim>,
    carved: Vec<Carved>,
    /// Column lists of primitive indices, flattened.
    col_start: Vec<u32>,
    col_items: Vec<u32>,
    scratch: ColumnScratch,
    /// Clean depth, row-major; 0 = no return.
    clean: Vec<f32>,
    /// Inverse clean depth (0 = no return), for the discontinuity test.
    inv: Vec<f32>,
    /// One row's neighbourhood mask (scratch of the noise pass): bit 0 stereo shadow, bit 1
    /// depth discontinuity.
    row_mask: Vec<u32>,
    /// Row scratch of the noise pass: the 32 random bits per pixel.
    row_bits: Vec<u32>,
    /// Row scratch of the noise pass: the shadow's `xr` and suffix minima.
    row_f32: [Vec<f32>; 2],
    gauss: GaussTable,
    wall_cache: Option<(u64, Vec<WallRect>)>,
}

impl DepthRenderer {
    /// A renderer for one camera. Invalid intrinsics (zero size, non-positive focal length)
    /// give a renderer whose frames are all invalid rather than a panic.
    pub fn new(intr: Intrinsics, mount: CameraMount, noise: DepthNoise) -> Self {
        let ok = intr.validate().is_ok();
        let (w, h) = if ok { (intr.width, intr.height) } else { (0, 0) };
        let (s, c) = mount.pitch_down_rad.sin_cos();
        let rows_b: Vec<f64> = (0..h).map(|v| (v as f64 - intr.cy) / intr.fy).collect();
        let (b_first, b_last) = (
            rows_b.first().copied().unwrap_or(0.0),
            rows_b.last().copied().unwrap_or(0.0),
        );
        let mut no_column_culling = false;
        let mut max_reach_sq: f64 = 0.0;
        let cols: Vec<Column> = (0..w)
            .map(|u| {
                let a = (u as f64 - intr.cx) / intr.fx;
                let dx0 = c - s * b_first;
                let dx1 = c - s * b_last;
                if dx0 <= 0.0 || dx1 <= 0.0 {
                    no_column_culling = true;
                }
                let az0 = (-a).atan2(dx0);
                let az1 = (-a).atan2(dx1);
                max_reach_sq = max_reach_sq.max(dx0 * dx0 + a * a).max(dx1 * dx1 + a * a);
                Column {
                    a,
                    az_lo: az0.min(az1),
                    az_hi: az0.max(az1),
                }
            })
            .collect();
        let max_reach_h_m = noise.max_range_m * max_reach_sq.sqrt() + 1e-6;
        Self {
            intr,
            mount,
            noise,
            cols,
            rows_b,
            no_column_culling,
            zero_pitch: mount.pitch_down_rad == 0.0,
            max_reach_h_m,
            prims: Vec::new(),
            carved: Vec::new(),
            col_start: Vec::new(),
            col_items: Vec::new(),
            scratch: ColumnScratch::default(),
            clean: vec![0.0; w * h],
            inv: Vec::with_capacity(w * h),
            row_mask: Vec::with_capacity(w),
            row_bits: Vec::with_capacity(w),
            row_f32: Default::default(),
            gauss: GaussTable::new(),
            wall_cache: None,
        }
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.intr
    }

    pub fn mount(&self) -> CameraMount {
        self.mount
    }

    pub fn noise(&self) -> &DepthNoise {
        &self.noise
    }

    /// Starts a frame: draws its one `u64` seed from `rng` and gives `out` the camera's size (an
    /// invalid image when it differs). `None` when the camera has no pixels.
    fn begin_frame(&self, rng: &mut impl Rng, out: &mut DepthImage) -> Option<u64> {
        let frame_seed: u64 = rng.random();
        let (w, h) = (self.cols.len(), self.rows_b.len());
        if out.width() != w || out.height() != h {
            *out = DepthImage::new_invalid(w, h);
        }
        (w > 0 && h > 0).then_some(frame_seed)
    }

    /// Renders z-depth (along the optical axis, meters; 0 = invalid) seen from the base pose
    /// `world_from_base`. `out` is resized to the camera's resolution when it differs. Draws
    /// exactly one `u64` from `rng`.
    pub fn render(
        &mut self,
        world: &World,
        people: &[Cylinder],
        world_from_base: Pose2,
        rng: &mut impl Rng,
        out: &mut DepthImage,
    ) {
        let Some(frame_seed) = self.begin_frame(rng, out) else {
            return;
        };
        self.render_clean(world, people, world_from_base);
        self.apply_noise(frame_seed, out);
    }

    /// The camera's origin in the world and its floor-plane-relative height.
    fn camera_origin(&self, world: &World, pose: Pose2) -> (Point2<f64>, f64) {
        let cam = pose.transform_point(Point2::new(self.mount.forward_m, self.mount.lateral_m));
        let floor = world.floor_height_at(pose.x_m, pose.y_m).unwrap_or(0.0);
        (cam, floor + self.mount.height_m)
    }

    fn walls(&mut self, world: &World) -> &[WallRect] {
        let fp = wall_fingerprint(world);
        if self.wall_cache.as_ref().map(|(f, _)| *f) != Some(fp) {
            self.wall_cache = Some((fp, world.wall_rects()));
        }
        self.wall_cache.as_ref().map(|(_, r)| r.as_slice()).unwrap_or(&[])
    }

    /// Builds this frame's primitive list in the camera frame and the per-column candidates.
    fn prepare(&mut self, world: &World, people: &[Cylinder], pose: Pose2) -> f64 {
        let (cam, oz) = self.camera_origin(world, pose);
        let (s, c) = pose.yaw_rad.sin_cos();
        // world -> camera frame
        let to_cam = |x: f64, y: f64| {
            let (dx, dy) = (x - cam.x, y - cam.y);
            (c * dx + s * dy, -s * dx + c * dy)
        };
        let reach = self.max_reach_h_m;
        let mut prims = std::mem::take(&mut self.prims);
        prims.clear();
        self.carved.clear();
        // The columns' azimuth wedge: a primitive wholly outside either boundary half-plane is
        // never seen (a cheap cull before any trigonometry; the exact per-column cull follows).
        let wedge = (!self.no_column_culling).then(|| {
            let az_max = self.cols.first().map(|c| c.az_hi).unwrap_or(0.0);
            let az_min = self.cols.last().map(|c| c.az_lo).unwrap_or(0.0);
            (az_max.sin_cos(), az_min.sin_cos())
        });
        let outside_wedge = |pts: &[Point2<f64>; 4]| -> bool {
            let Some(((sl, cl), (sr, cr))) = wedge else {
                return false;
            };
            pts.iter().all(|p| cl * p.y - sl * p.x > 0.0) || pts.iter().all(|p| cr * p.y - sr * p.x < 0.0)
        };
        let rect_prim = |cx: f64, cy: f64, (sin, cos): (f64, f64), hx: f64, hy: f64, z: [f64; 4]| -> Option<Prim> {
            let (ccx, ccy) = to_cam(cx, cy);
            // bounding-circle range cull first
            if ccx.hypot(ccy) - hx.hypot(hy) > reach {
                return None;
            }
            let r = Rect2 {
                cx: ccx,
                cy: ccy,
                cos,
                sin,
                hx: hx.abs(),
                hy: hy.abs(),
            };
            let near_h = r.distance_to_point(Point2::new(0.0, 0.0));
            if near_h > reach {
                return None;
            }
            let (full, az_c, az_half) = if near_h <= 0.0 {
                (true, 0.0, 0.0)
            } else {
                let corners = r.corners();
                if outside_wedge(&corners) {
                    return None;
                }
                let az_c = ccy.atan2(ccx);
                let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                for p in corners {
                    let d = crate::nav::geom::wrap_angle(p.y.atan2(p.x) - az_c);
                    lo = lo.min(d);
                    hi = hi.max(d);
                }
                (false, az_c + (lo + hi) / 2.0, (hi - lo) / 2.0)
            };
            Some(Prim {
                shape: Shape::Rect {
                    cx: r.cx,
                    cy: r.cy,
                    cos: r.cos,
                    sin: r.sin,
                    hx: r.hx,
                    hy: r.hy,
                },
                bot0: z[0],
                bot_k: z[1],
                top0: z[2],
                top_k: z[3],
                near_h,
                az_c,
                az_half,
                full,
            })
        };
        // in the camera frame, world-axis-aligned walls are all rotated by -yaw
        let wall_rot = (-pose.yaw_rad).sin_cos();
        let wall_h = world.wall_height_m;
        self.walls(world);
        let walls: &[WallRect] = self.wall_cache.as_ref().map(|(_, r)| r.as_slice()).unwrap_or(&[]);
        for wr in walls {
            let (cx, cy) = ((wr.x_min_m + wr.x_max_m) / 2.0, (wr.y_min_m + wr.y_max_m) / 2.0);
            let (hx, hy) = ((wr.x_max_m - wr.x_min_m) / 2.0, (wr.y_max_m - wr.y_min_m) / 2.0);
            prims.extend(rect_prim(cx, cy, wall_rot, hx, hy, [0.0, 0.0, wall_h, 0.0]));
        }
        for b in &world.boxes {
            let z = [b.base_z_m, 0.0, b.top_z_m(), 0.0];
            prims.extend(rect_prim(
                b.center_x_m,
                b.center_y_m,
                (b.yaw_rad - pose.yaw_rad).sin_cos(),
                b.size_x_m / 2.0,
                b.size_y_m / 2.0,
                z,
            ));
        }
        for cyl in world.cylinders.iter().chain(people.iter()) {
            let (cx, cy) = to_cam(cyl.x_m, cyl.y_m);
            let d = cx.hypot(cy);
            let near_h = (d - cyl.radius_m).max(0.0);
            if near_h > reach || cyl.radius_m <= 0.0 {
                continue;
            }
            let full = d <= cyl.radius_m;
            let az_half = if full { 0.0 } else { (cyl.radius_m / d).asin() };
            prims.push(Prim {
                shape: Shape::Circle {
                    cx,
                    cy,
                    r: cyl.radius_m,
                },
                bot0: 0.0,
                bot_k: 0.0,
                top0: cyl.height_m,
                top_k: 0.0,
                near_h,
                az_c: cy.atan2(cx),
                az_half,
                full,
            });
        }
        for hz in &world.hazards {
            let (hx, hy) = (hz.length_m / 2.0, hz.width_m / 2.0);
            let slope = |rise: f64| {
                if hz.length_m > 0.0 {
                    rise / hz.length_m
                } else {
                    0.0
                }
            };
            let (z, carved) = match hz.kind {
                HazardKind::Sill { height_m } | HazardKind::Cable { height_m } | HazardKind::Step { height_m }
                    if height_m > 0.0 =>
                {
                    ([0.0, 0.0, height_m, 0.0], false)
                }
                HazardKind::Step { height_m } if height_m < 0.0 => ([height_m, 0.0, 0.0, 0.0], true),
                HazardKind::Ramp { rise_m } if rise_m > 0.0 => ([0.0, 0.0, rise_m / 2.0, slope(rise_m)], false),
                HazardKind::Ramp { rise_m } if rise_m < 0.0 => ([rise_m / 2.0, slope(rise_m), 0.0, 0.0], true),
                HazardKind::Hole => ([-HOLE_DEPTH_M, 0.0, 0.0, 0.0], true),
                _ => continue, // zero height: nothing to see
            };
            if let Some(p) = rect_prim(
                hz.center_x_m,
                hz.center_y_m,
                (hz.yaw_rad - pose.yaw_rad).sin_cos(),
                hx,
                hy,
                z,
            ) {
                if carved {
                    if let Shape::Rect {
                        cx,
                        cy,
                        cos,
                        sin,
                        hx,
                        hy,
                    } = p.shape
                    {
                        self.carved.push(Carved {
                            prim: p,
                            rect: Rect2 {
                                cx,
                                cy,
                                cos,
                                sin,
                                hx,
                                hy,
                            },
                        });
                    }
                } else {
                    prims.push(p);
                }
            }
        }
        prims.sort_by(|a, b| a.near_h.total_cmp(&b.near_h));
        self.prims = prims;
        self.build_columns();
        oz
    }

    /// Fills the per-column candidate lists (each sorted near to far, since `prims` is).
    fn build_columns(&mut self) {
        let w = self.cols.len();
        let mut ranges: Vec<(usize, usize)> = Vec::with_capacity(self.prims.len());
        for p in &self.prims {
            if p.full || self.no_column_culling {
                ranges.push((0, w - 1));
                continue;
            }
            let (mut u0, mut u1) = (usize::MAX, 0usize);
            for shift in [-std::f64::consts::TAU, 0.0, std::f64::consts::TAU] {
                let lo = p.az_c - p.az_half + shift;
                let hi = p.az_c + p.az_half + shift;
                // az_hi and az_lo both decrease with u: overlap iff az_hi(u) >= lo and az_lo(u) <= hi.
                let end = self.cols.partition_point(|c| c.az_hi >= lo);
                let start = self.cols.partition_point(|c| c.az_lo > hi);
                if start < end {
                    u0 = u0.min(start);
                    u1 = u1.max(end - 1);
                }
            }
            ranges.push((u0, u1));
        }
        self.col_start.clear();
        self.col_start.resize(w + 1, 0);
        for &(u0, u1) in &ranges {
            if u0 <= u1 {
                for u in u0..=u1 {
                    self.col_start[u + 1] += 1;
                }
            }
        }
        for u in 0..w {
            self.col_start[u + 1] += self.col_start[u];
        }
        self.col_items.clear();
        self.col_items.resize(self.col_start[w] as usize, 0);
        let mut fill: Vec<u32> = self.col_start[..w].to_vec();
        for (i, &(u0, u1)) in ranges.iter().enumerate() {
            if u0 <= u1 {
                for slot in &mut fill[u0..=u1] {
                    self.col_items[*slot as usize] = i as u32;
                    *slot += 1;
                }
            }
        }
    }

    /// This frame's camera-frame geometry, after [`Self::prepare`].
    fn frame_geom(&mut self, world: &World, people: &[Cylinder], pose: Pose2) -> FrameGeom {
        let oz = self.prepare(world, people, pose);
        let (s, c) = self.mount.pitch_down_rad.sin_cos();
        // floor bounds in the camera frame
        let (cam, _) = self.camera_origin(world, pose);
        let floor_rect = world.floor_bounds_m.map(|[x0, y0, x1, y1]| {
            let (dx, dy) = ((x0 + x1) / 2.0 - cam.x, (y0 + y1) / 2.0 - cam.y);
            let (sy, cy) = pose.yaw_rad.sin_cos();
            Rect2::new(
                cy * dx + sy * dy,
                -sy * dx + cy * dy,
                -pose.yaw_rad,
                (x1 - x0) / 2.0,
                (y1 - y0) / 2.0,
            )
        });
        let cos_limit = self.noise.max_incidence_deg.to_radians().cos();
        FrameGeom {
            oz,
            sin_p: s,
            cos_p: c,
            floor_rect,
            cos_limit_sq: cos_limit * cos_limit,
        }
    }

    /// The ray direction of pixel (column a = (u - cx)/fx, row b = (v - cy)/fy) in the camera's
    /// horizontal frame, scaled so that its optical-axis component is 1 (t = z-depth).
    #[inline]
    fn ray(g: &FrameGeom, a: f64, b: f64) -> [f64; 3] {
        [g.cos_p - g.sin_p * b, -a, -g.sin_p - g.cos_p * b]
    }

    /// Where the ray meets the floor (or a carved region's inside), with the surface normal.
    #[inline]
    fn floor_hit(&self, g: &FrameGeom, d: [f64; 3]) -> (f64, [f64; 3]) {
        let mut best_t = f64::INFINITY;
        let mut best_n = [0.0, 0.0, 1.0];
        if d[2] < 0.0 {
            let t0 = -g.oz / d[2];
            let p = Point2::new(t0 * d[0], t0 * d[1]);
            if g.floor_rect.is_none_or(|r| r.contains(p)) {
                best_t = t0;
                for cv in &self.carved {
                    if cv.rect.contains(p) {
                        if let Some(h2) = cv.prim.shape.hit2(d[0], d[1]) {
                            if let Some((_, _, t_exit, n_exit)) = cv.prim.clip(&h2, g.oz, d[2]) {
                                best_t = t_exit.max(t0);
                                best_n = n_exit;
                            }
                        }
                        break;
                    }
                }
            }
        }
        (best_t, best_n)
    }

    /// Walks a column's near-to-far candidate list for one ray, starting from the best hit so
    /// far; stops at the first candidate that cannot be nearer.
    #[inline]
    fn prims_hit(&self, items: &[u32], g: &FrameGeom, d: [f64; 3], best: (f64, [f64; 3])) -> (f64, [f64; 3]) {
        let (mut best_t, mut best_n) = best;
        let dh2 = d[0] * d[0] + d[1] * d[1];
        for &i in items {
            let p = &self.prims[i as usize];
            if best_t.is_finite() && p.near_h * p.near_h >= best_t * best_t * dh2 {
                break;
            }
            if let Some(h2) = p.shape.hit2(d[0], d[1]) {
                if let Some((t_in, n_in, t_out, _)) = p.clip(&h2, g.oz, d[2]) {
                    if t_in > 0.0 && t_in < best_t && t_in <= t_out {
                        best_t = t_in;
                        best_n = n_in;
                    }
                }
            }
        }
        (best_t, best_n)
    }

    /// The clean z-depth of a hit: 0 when nothing was hit or the incidence is too grazing.
    #[inline]
    fn visible_z(g: &FrameGeom, d: [f64; 3], best_t: f64, best_n: [f64; 3]) -> f32 {
        if !best_t.is_finite() {
            return 0.0;
        }
        let nd = best_n[0] * d[0] + best_n[1] * d[1] + best_n[2] * d[2];
        let nn = best_n[0] * best_n[0] + best_n[1] * best_n[1] + best_n[2] * best_n[2];
        let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        // |cos(incidence)| >= limit  <=>  nd² >= limit² · |n|² · |d|²
        if nd * nd >= g.cos_limit_sq * nn * dd {
            best_t as f32
        } else {
            0.0
        }
    }

    /// The clean z-depth of one pixel by its own ray (any pitch).
    fn cast_pixel(&self, g: &FrameGeom, u: usize, v: usize) -> f32 {
        let d = Self::ray(g, self.cols[u].a, self.rows_b[v]);
        let items = &self.col_items[self.col_start[u] as usize..self.col_start[u + 1] as usize];
        let (t, n) = self.prims_hit(items, g, d, self.floor_hit(g, d));
        Self::visible_z(g, d, t, n)
    }

    /// Ray casts the clean z-depth into `clean` (row-major); 0 = no return.
    ///
    /// One column at a time into column scratch (its nearest hit so far and that hit's z-depth,
    /// 0 when grazing), then stored into the row-major image: the column's 480 strided stores
    /// touch 480 cache lines that stay cached for the next 15 columns, which is cheaper than
    /// a column-major image and a transpose.
    fn render_clean(&mut self, world: &World, people: &[Cylinder], pose: Pose2) {
        let g = self.frame_geom(world, people, pose);
        let (w, h) = (self.cols.len(), self.rows_b.len());
        let mut sc = std::mem::take(&mut self.scratch);
        let mut clean = std::mem::take(&mut self.clean);
        clean.resize(w * h, 0.0);
        sc.begin_frame(&g, &self.rows_b);
        for u in 0..w {
            if self.zero_pitch {
                self.cast_column_level(&g, u, &mut sc);
            } else {
                self.cast_column_pitched(&g, u, &mut sc);
            }
            for (dst, &z) in clean[u..].iter_mut().step_by(w).zip(&sc.col_z) {
                *dst = z;
            }
        }
        self.scratch = sc;
        self.clean = clean;
    }

    /// One column with the camera pitched: every pixel walks the column's near-to-far list with
    /// its own ray.
    fn cast_column_pitched(&self, g: &FrameGeom, u: usize, sc: &mut ColumnScratch) {
        let a = self.cols[u].a;
        let items = &self.col_items[self.col_start[u] as usize..self.col_start[u + 1] as usize];
        for ((z, &d0), &d2) in sc.col_z.iter_mut().zip(&sc.row_d0).zip(&sc.row_d2) {
            let d = [d0, -a, d2];
            let (t, n) = self.prims_hit(items, g, d, self.floor_hit(g, d));
            *z = Self::visible_z(g, d, t, n);
        }
    }

    /// One column with zero pitch (DPoom's mount): all its rays share one horizontal direction
    /// `(1, -a)`, so the 2D part of every intersection, and which stretch of the ray lies over
    /// the floor or a carved region, is computed once per column. Each primitive is visited
    /// only in the rows whose ray heights can meet its vertical extent (closed form), and where
    /// a flat-topped primitive is clearly entered through its side the per-pixel work is a
    /// compare and a store. Results are bit-identical to the per-pixel path ([`Self::cast_pixel`]):
    /// every shortcut is taken only where a margin far above rounding error proves the exact
    /// test's answer, and the exact test runs otherwise.
    fn cast_column_level(&self, g: &FrameGeom, u: usize, sc: &mut ColumnScratch) {
        let a = self.cols[u].a;
        let items = &self.col_items[self.col_start[u] as usize..self.col_start[u + 1] as usize];
        let h = self.rows_b.len();
        let oz = g.oz;
        // zero pitch: every row's ray has x component cos(0) - sin(0)·b = 1 exactly
        let (d0, d1) = (1.0, -a);
        let ColumnScratch {
            row_d2,
            row_floor_t,
            col_t,
            col_z,
            col_dd,
            hits,
            carved,
            ..
        } = sc;
        hits.clear();
        for &i in items {
            if let Some(h2) = self.prims[i as usize].shape.hit2(d0, d1) {
                hits.push((i, h2));
            }
        }
        carved.clear();
        for cv in &self.carved {
            carved.push((RayInRect::new(&cv.rect, d0, d1), cv.prim.shape.hit2(d0, d1)));
        }
        let floor = g.floor_rect.map(|r| (r, RayInRect::new(&r, d0, d1)));
        let dd_h = d0 * d0 + d1 * d1;
        // Pass 1: the floor (and carved regions) per row, as `floor_hit` does.
        col_t.fill(f64::INFINITY);
        col_z.fill(0.0);
        for (dd, &d2) in col_dd.iter_mut().zip(row_d2.iter()) {
            *dd = dd_h + d2 * d2;
        }
        let rows = col_t
            .iter_mut()
            .zip(col_z.iter_mut())
            .zip(row_d2.iter().zip(row_floor_t.iter()).zip(col_dd.iter()));
        for ((t, z), ((&d2, &t0), &dd)) in rows {
            if d2 >= 0.0 || d2.is_nan() {
                continue;
            }
            let at = || Point2::new(t0 * d0, t0 * d1);
            if let Some((r, cls)) = &floor {
                if !cls.contains(t0, || r.contains(at())) {
                    continue;
                }
            }
            let mut carved_hit = None;
            for (ci, (cls, h2)) in carved.iter().enumerate() {
                if cls.contains(t0, || self.carved[ci].rect.contains(at())) {
                    if let Some(h2) = h2 {
                        if let Some((_, _, t_exit, n_exit)) = self.carved[ci].prim.clip(h2, oz, d2) {
                            carved_hit = Some((t_exit.max(t0), n_exit));
                        }
                    }
                    break;
                }
            }
            (*t, *z) = match carved_hit {
                Some((tc, n)) => (tc, Self::visible_z(g, [d0, d1, d2], tc, n)),
                // the floor normal (0, 0, 1): n·d = d2 and |n|² = 1 exactly, as in `visible_z`
                None if d2 * d2 >= g.cos_limit_sq * dd => (t0, t0 as f32),
                None => (t0, 0.0),
            };
        }
        // Pass 2: the primitives. Each can only be hit in the rows whose ray heights can meet
        // its vertical extent somewhere along its horizontal interval [t1, t2]: with
        // z(t) = oz - b t that is b in [(oz - top)/t, (oz - bottom)/t] for some t.
        for (i, h2) in hits.iter() {
            let p = &self.prims[*i as usize];
            let (t1, t2) = (h2.t_in.max(1e-9), h2.t_out);
            let (bot, top) = p.z_bounds();
            let b_lo = ((oz - top) / t1).min((oz - top) / t2);
            let b_hi = ((oz - bot) / t1).max((oz - bot) / t2);
            let v_lo = (self.intr.cy + self.intr.fy * b_lo).floor() - 1.0;
            let v_hi = (self.intr.cy + self.intr.fy * b_hi).ceil() + 1.0;
            if v_hi < 0.0 || v_lo > (h - 1) as f64 || v_lo.is_nan() || v_hi.is_nan() {
                continue;
            }
            let (v0, v1) = (v_lo.max(0.0) as usize, (v_hi as usize).min(h - 1));
            // The side-entry shortcut: a flat top and bottom, entered in front of the camera.
            // Then the exact clip keeps (t_in, side normal) whenever the ray's height at t_in
            // is inside (bot, top); `margin` bounds the rounding of that height (1e-12
            // relative, where the arithmetic's error is about 1e-15).
            let side = p.bot_k == 0.0 && p.top_k == 0.0 && h2.t_in > 0.0;
            let t_in = h2.t_in;
            let margin0 = 1e-12 * (1.0 + oz.abs() + bot.abs() + top.abs());
            // the side normal's incidence terms, as `visible_z` evaluates them for n = (n0, n1, 0)
            let nd = h2.n_in[0] * d0 + h2.n_in[1] * d1;
            let side_nd2 = nd * nd;
            let side_lim = g.cos_limit_sq * (h2.n_in[0] * h2.n_in[0] + h2.n_in[1] * h2.n_in[1]);
            let rows = col_t[v0..=v1]
                .iter_mut()
                .zip(col_z[v0..=v1].iter_mut())
                .zip(row_d2[v0..=v1].iter().zip(col_dd[v0..=v1].iter()));
            for ((t, z), (&dz, &dd)) in rows {
                if t_in >= *t {
                    continue;
                }
                if side {
                    let dzt = dz * t_in;
                    let z_at = oz + dzt;
                    let margin = margin0 + 1e-12 * dzt.abs();
                    if z_at > bot + margin && z_at < top - margin {
                        *t = t_in;
                        *z = if side_nd2 >= side_lim * dd { t_in as f32 } else { 0.0 };
                        continue;
                    }
                }
                if let Some((tc, n, t_out, _)) = p.clip(h2, oz, dz) {
                    if tc > 0.0 && tc < *t && tc <= t_out {
                        *t = tc;
                        *z = Self::visible_z(g, [d0, d1, dz], tc, n);
                    }
                }
            }
        }
    }

    /// Renders only the listed pixels (row-major indices `v * width + u`, e.g. the samples of
    /// [`crate::nav::morp::MorpScanner::pixel_indices`]); every other pixel of `out` is invalid.
    /// For a consumer that reads a few thousand pixels this is about a hundred times cheaper than
    /// [`Self::render`].
    ///
    /// Each listed pixel gets exactly the clean depth, the Gaussian noise, quantisation, range
    /// limits and random dropout it gets in a full frame (the random bits are a function of the
    /// frame seed and the pixel index), so it equals the full frame's value wherever the full
    /// frame kept it. What a sparse frame cannot model are the neighbourhood effects, which need
    /// the pixels around it: the stereo occlusion shadow and dropout at depth discontinuities.
    /// Indices outside the image are ignored. Only the listed pixels are written: pass an image
    /// whose other pixels are invalid (a fresh [`DepthImage::new_invalid`], or one sparse-rendered
    /// with the same list); an image of another size is replaced by an invalid one first. Draws
    /// exactly one `u64` from `rng`.
    pub fn render_sparse(
        &mut self,
        world: &World,
        people: &[Cylinder],
        world_from_base: Pose2,
        rng: &mut impl Rng,
        pixels: &[u32],
        out: &mut DepthImage,
    ) {
        let Some(frame_seed) = self.begin_frame(rng, out) else {
            return;
        };
        let (w, h) = (self.cols.len(), self.rows_b.len());
        let g = self.frame_geom(world, people, world_from_base);
        let data = out.data_m_mut();
        let px = PixelNoise::new(&self.noise);
        let key = PixelKey::new(frame_seed);
        for &i in pixels {
            let i = i as usize;
            if i >= w * h {
                continue;
            }
            let z = self.cast_pixel(&g, i % w, i / w);
            data[i] = if z > 0.0 {
                px.apply(z, key.bits(i as u32), &self.gauss)
            } else {
                0.0
            };
        }
    }

    /// Turns `clean` into the measured image: shadow, edges, noise, quantisation, range, dropout.
    ///
    /// Per row: the neighbourhood effects first, as a per-pixel mask (the occlusion shadow is a
    /// running minimum from the right; the discontinuity test reads the rows above and below),
    /// then the pixels' random bits, their Gaussian samples and one pass that applies the
    /// per-pixel model. Every random choice of a pixel comes from one counter-based hash of
    /// (frame seed, pixel index) ([`PixelKey::bits`]), so the result does not depend on the order
    /// pixels are visited in, and the hash of a whole row vectorises.
    ///
    /// On an x86-64 CPU with AVX2 the same code runs compiled for AVX2 (chosen at run time):
    /// twice the vector width and native 32-bit multiplies for the hash. The image is the same
    /// bit for bit either way: every step is an exactly rounded IEEE operation or integer
    /// arithmetic, and Rust never fuses a multiply and an add on its own.
    fn apply_noise(&mut self, frame_seed: u64, out: &mut DepthImage) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above; that is the only requirement
            // of a `#[target_feature(enable = "avx2")]` function.
            unsafe { self.apply_noise_avx2(frame_seed, out) };
            return;
        }
        self.apply_noise_body(frame_seed, out);
    }

    /// [`Self::apply_noise`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn apply_noise_avx2(&mut self, frame_seed: u64, out: &mut DepthImage) {
        self.apply_noise_body(frame_seed, out);
    }

    /// The noise pass; inlined into each instruction-set variant of [`Self::apply_noise`]
    /// together with everything it calls.
    #[inline(always)]
    fn apply_noise_body(&mut self, frame_seed: u64, out: &mut DepthImage) {
        let n = &self.noise;
        let (w, h) = (self.cols.len(), self.rows_b.len());
        let clean = &self.clean;
        let data = out.data_m_mut();
        let shadow = n.stereo_baseline_m > 0.0;
        let edges = n.edge_dropout > 0.0;
        // inverse depth once per pixel (vectorised): the shadow needs it once, the
        // discontinuity test four times
        if shadow || edges {
            self.inv.clear();
            self.inv
                .extend(clean.iter().map(|&z| if z > 0.0 { 1.0 / z } else { 0.0 }));
        } else {
            // Not read, but the row slices below need it sized.
            self.inv.resize(w * h, 0.0);
        }
        let inv = &self.inv;
        let fb = (self.intr.fx * n.stereo_baseline_m) as f32;
        let thr = n.edge_threshold_rel as f32;
        // A pixel on a discontinuity is dropped by the edge test or the random dropout, two
        // independent events: one draw against the probability of either gives the same law
        // with half the random bits.
        let edge_thr = prob_threshold(1.0 - (1.0 - n.edge_dropout) * (1.0 - n.dropout_prob));
        let px = PixelNoise::new(n);
        let gauss = &self.gauss;
        // Without noise and random dropout no pixel reads its random bits (edge dropout is
        // off too, or `edge_thr` would be read), so they need not be drawn.
        let random = px.sigma > 0.0 || px.drop_thr > 0 || edges;
        let key = PixelKey::new(frame_seed);
        let mask = &mut self.row_mask;
        mask.clear();
        mask.resize(w, 0);
        let [xr, suffix] = &mut self.row_f32;
        let bits_row = &mut self.row_bits;
        bits_row.clear();
        bits_row.resize(w, 0);
        for v in 0..h {
            let row = v * w;
            let (zrow, irow) = (&clean[row..row + w], &inv[row..row + w]);
            mask.fill(0);
            if shadow {
                shadow_mask(zrow, irow, fb, xr, suffix, mask);
            }
            if edges {
                // Discontinuities: the second difference of inverse depth to both neighbours
                // along the row or the column, where those neighbours exist and have returns,
                // in one pass. The first and last rows compare with themselves instead of rows
                // that do not exist: three equal values have a second difference of exactly 0,
                // never a discontinuity, and the loop stays branch-free.
                let (up, down) = if v > 0 && v + 1 < h {
                    (&inv[row - w..row], &inv[row + w..row + 2 * w])
                } else {
                    (irow, irow)
                };
                let mask = &mut mask[..w];
                let vertical = |u: usize| inverse_depth_jump(up[u], down[u], irow[u], thr);
                for u in 1..w.saturating_sub(1) {
                    let e = inverse_depth_jump(irow[u - 1], irow[u + 1], irow[u], thr) | vertical(u);
                    mask[u] |= u32::from(e) << 1;
                }
                mask[0] |= u32::from(vertical(0)) << 1;
                mask[w - 1] |= u32::from(vertical(w - 1)) << 1;
            }
            let out = &mut data[row..row + w];
            if random {
                // `row` < w·h, which the pixel hash's u32 counter covers (see `PixelKey`)
                key.row_bits(row as u32, bits_row);
            } else {
                bits_row.fill(0);
            }
            px.finish_row(zrow, mask, bits_row, edge_thr, gauss, out);
        }
    }
}

/// Sets bit 0 of `mask` for the pixels of one row in the stereo occlusion shadow: the right
/// imager (baseline `fb / fx` to the +x side) cannot see a point if a nearer point to its right
/// maps onto the same right-image column, `xr = u - fx·B/z`. A running minimum of `xr` from the
/// right; pixels without a return do not take part.
///
/// The running minimum is a serial chain of dependent `min`s. The row is cut into four
/// quarters scanned in the same loop (four independent chains that overlap in the pipeline);
/// each quarter then takes the minimum of the quarters to its right into account. The result
/// equals the plain right-to-left scan: `min` is exact and order-free, and no NaN can occur
/// (`xr` is finite or +inf). `xr` and `suffix` are scratch.
#[inline(always)]
fn shadow_mask(zrow: &[f32], irow: &[f32], fb: f32, xr: &mut Vec<f32>, suffix: &mut Vec<f32>, mask: &mut [u32]) {
    let w = zrow.len();
    let quarter = w.div_ceil(4);
    // pixels past the row's end never take part
    xr.clear();
    xr.resize(4 * quarter, f32::INFINITY);
    // Zipped with a bounded i32 range this loop vectorises (with a usize counter or an
    // unbounded range it does not: no vector conversion from 64-bit integers in SSE2); `u` as
    // i32 gives the same f32 as the usize for any row shorter than 2^24 pixels.
    let cols = 0..i32::try_from(w).unwrap_or(i32::MAX);
    for ((x, (&z, &i)), u) in xr.iter_mut().zip(zrow.iter().zip(irow)).zip(cols) {
        let x_right = u as f32 - fb * i;
        *x = if z > 0.0 { x_right } else { f32::INFINITY };
    }
    suffix.clear();
    suffix.resize(4 * quarter, f32::INFINITY);
    let min = |a: f32, b: f32| if a < b { a } else { b };
    let mut m = [f32::INFINITY; 4];
    // the four quarters as separate slices of equal length, walked together from the right by
    // iterators (no bounds checks in the serial chain)
    let (x01, x23) = xr.split_at(2 * quarter);
    let ((x0, x1), (x2, x3)) = (x01.split_at(quarter), x23.split_at(quarter));
    let (s01, s23) = suffix.split_at_mut(2 * quarter);
    let ((s0, s1), (s2, s3)) = (s01.split_at_mut(quarter), s23.split_at_mut(quarter));
    let xs = x0.iter().zip(x1).zip(x2.iter().zip(x3));
    let ss = s0.iter_mut().zip(s1.iter_mut()).zip(s2.iter_mut().zip(s3.iter_mut()));
    for (((s0, s1), (s2, s3)), ((&x0, &x1), (&x2, &x3))) in ss.zip(xs).rev() {
        (*s0, *s1, *s2, *s3) = (m[0], m[1], m[2], m[3]);
        m = [min(m[0], x0), min(m[1], x1), min(m[2], x2), min(m[3], x3)];
    }
    let mut carry = f32::INFINITY;
    for c in (0..4).rev() {
        let range = (c * quarter).min(w)..((c + 1) * quarter).min(w);
        for ((hid, &x), &sf) in mask[range.clone()]
            .iter_mut()
            .zip(&xr[range.clone()])
            .zip(&suffix[range])
        {
            *hid |= u32::from(min(sf, carry) < x - 0.25);
        }
        carry = min(carry, m[c]);
    }
}

/// True when the pixel with inverse depth `c` sits on a depth discontinuity between neighbours
/// `a` and `b` (both with returns): the second difference exceeds `thr` of its inverse depth.
#[inline(always)]
fn inverse_depth_jump(a: f32, b: f32, c: f32, thr: f32) -> bool {
    (a > 0.0) & (b > 0.0) & ((a - 2.0 * c + b).abs() > thr * c)
}

/// The full renderer's reusable buffers: per-row ray tables of the frame and one column's
/// z-buffer.
#[derive(Debug, Clone, Default)]
struct ColumnScratch {
    /// Per row: the ray's x and z components in the camera's horizontal frame (see
    /// [`DepthRenderer::ray`]; they do not depend on the column) and where it meets the floor
    /// plane, `-oz / d2` (infinite when it does not descend).
    row_d0: Vec<f64>,
    row_d2: Vec<f64>,
    row_floor_t: Vec<f64>,
    /// The column's nearest hit so far per row, its z-depth as output (0 = none or grazing)
    /// and the ray's squared length.
    col_t: Vec<f64>,
    col_z: Vec<f32>,
    col_dd: Vec<f64>,
    /// The column's candidates that its horizontal direction meets, with that intersection.
    hits: Vec<(u32, Hit2)>,
    /// Per carved region: where the column's floor points lie in it, and the 2D intersection.
    carved: Vec<(RayInRect, Option<Hit2>)>,
}

impl ColumnScratch {
    fn begin_frame(&mut self, g: &FrameGeom, rows_b: &[f64]) {
        let h = rows_b.len();
        self.row_d0.clear();
        self.row_d2.clear();
        self.row_floor_t.clear();
        for &b in rows_b {
            // the same expressions as `DepthRenderer::ray` and `floor_hit`, for identical bits
            let [d0, _, d2] = DepthRenderer::ray(g, 0.0, b);
            self.row_d0.push(d0);
            self.row_d2.push(d2);
            self.row_floor_t.push(if d2 < 0.0 { -g.oz / d2 } else { f64::INFINITY });
        }
        self.col_t.resize(h, f64::INFINITY);
        self.col_z.resize(h, 0.0);
        self.col_dd.resize(h, 0.0);
    }
}

/// Which points `t·(dx, dy)` of a horizontal ray lie in a rectangle, as parameter intervals:
/// surely inside for t in `[in_lo, in_hi]`, surely outside below `out_lo` or above `out_hi`
/// (intervals of the rectangle shrunk and grown by a margin far above rounding error), and
/// undecided in the thin bands between, where the caller runs the exact point test.
#[derive(Debug, Clone, Copy)]
struct RayInRect {
    in_lo: f64,
    in_hi: f64,
    out_lo: f64,
    out_hi: f64,
}

impl RayInRect {
    fn new(r: &Rect2, dx: f64, dy: f64) -> Self {
        let margin = 1e-9 * (1.0 + r.cx.abs() + r.cy.abs() + r.hx + r.hy);
        let interval = |grow: f64| {
            let (hx, hy) = (r.hx + grow, r.hy + grow);
            if hx <= 0.0 || hy <= 0.0 {
                return None;
            }
            let s = Shape::Rect {
                cx: r.cx,
                cy: r.cy,
                cos: r.cos,
                sin: r.sin,
                hx,
                hy,
            };
            s.hit2(dx, dy).map(|h| (h.t_in, h.t_out))
        };
        let (in_lo, in_hi) = interval(-margin).unwrap_or((f64::INFINITY, f64::NEG_INFINITY));
        let (out_lo, out_hi) = interval(margin).unwrap_or((f64::INFINITY, f64::NEG_INFINITY));
        Self {
            in_lo,
            in_hi,
            out_lo,
            out_hi,
        }
    }

    /// Whether the point at `t` is in the rectangle; `exact` decides the undecided bands.
    #[inline]
    fn contains(&self, t: f64, exact: impl FnOnce() -> bool) -> bool {
        if t >= self.in_lo && t <= self.in_hi {
            true
        } else if t < self.out_lo || t > self.out_hi {
            false
        } else {
            exact()
        }
    }
}

/// Per-frame camera-frame geometry shared by the full and the sparse renderer.
#[derive(Debug, Clone, Copy)]
struct FrameGeom {
    /// Camera height above the floor plane, meters.
    oz: f64,
    sin_p: f64,
    cos_p: f64,
    floor_rect: Option<Rect2>,
    cos_limit_sq: f64,
}

/// The per-pixel part of the error model (everything but the neighbourhood effects).
#[derive(Debug, Clone, Copy)]
struct PixelNoise {
    sigma: f32,
    q: f32,
    inv_q: f32,
    min_r: f32,
    max_r: f32,
    drop_thr: u64,
}

impl PixelNoise {
    fn new(n: &DepthNoise) -> Self {
        let (q, inv_q) = if n.quantization_m > 0.0 {
            (n.quantization_m as f32, (1.0 / n.quantization_m) as f32)
        } else {
            (0.0, 0.0)
        };
        Self {
            sigma: n.sigma_at_1m_m as f32,
            q,
            inv_q,
            min_r: n.min_range_m as f32,
            max_r: n.max_range_m as f32,
            drop_thr: prob_threshold(n.dropout_prob),
        }
    }

    /// [`Self::apply`] for a row, with the pixels' random bits in `bits` and their neighbourhood
    /// flags in `mask` (bit 0 shadow: always rejected; bit 1 discontinuity: rejected against
    /// `edge_thr`, the probability of an edge or a random dropout, instead of the dropout
    /// threshold). Rejected and empty pixels get 0. The Gaussian samples (table lookups, which
    /// do not vectorise) go into `out` first; the rest is one loop without data-dependent
    /// branches (a random 50% edge test and the shadow's pattern are unpredictable), which
    /// vectorises.
    #[inline(always)]
    fn finish_row(&self, zrow: &[f32], mask: &[u32], bits: &[u32], edge_thr: u64, gauss: &GaussTable, out: &mut [f32]) {
        let noisy = self.sigma > 0.0;
        if noisy {
            for (o, &b) in out.iter_mut().zip(bits) {
                *o = gauss.sample_u32(b);
            }
        }
        // thresholds of 16-bit fields, at most 65536: compared as i32, which vectorises
        let (edge_thr, drop_thr) = (edge_thr.min(1 << 16) as i32, self.drop_thr.min(1 << 16) as i32);
        let (q, inv_q) = (self.q, self.inv_q);
        // one instance per stage combination, so that no per-pixel branch on the model remains
        match (noisy, self.q > 0.0, self.max_r * inv_q < TWO_POW_21) {
            (true, true, true) => self.finish_loop::<true>(zrow, mask, bits, edge_thr, drop_thr, out, |x| {
                quantize_fast(x, inv_q, q)
            }),
            (true, true, false) => self.finish_loop::<true>(zrow, mask, bits, edge_thr, drop_thr, out, |x| {
                ((x * inv_q + 0.5) as u32) as f32 * q
            }),
            (true, false, _) => self.finish_loop::<true>(zrow, mask, bits, edge_thr, drop_thr, out, |x| x),
            (false, true, true) => self.finish_loop::<false>(zrow, mask, bits, edge_thr, drop_thr, out, |x| {
                quantize_fast(x, inv_q, q)
            }),
            (false, true, false) => self.finish_loop::<false>(zrow, mask, bits, edge_thr, drop_thr, out, |x| {
                ((x * inv_q + 0.5) as u32) as f32 * q
            }),
            (false, false, _) => self.finish_loop::<false>(zrow, mask, bits, edge_thr, drop_thr, out, |x| x),
        }
    }

    /// The branch-free part of [`Self::finish_row`]: with `NOISY`, `out` holds the Gaussian
    /// samples on entry.
    #[allow(clippy::too_many_arguments)] // one row's buffers and the frame's constants
    #[inline(always)]
    fn finish_loop<const NOISY: bool>(
        &self,
        zrow: &[f32],
        mask: &[u32],
        bits: &[u32],
        edge_thr: i32,
        drop_thr: i32,
        out: &mut [f32],
        quantize: impl Fn(f32) -> f32,
    ) {
        for ((o, &z), (&m, &b)) in out.iter_mut().zip(zrow).zip(mask.iter().zip(bits)) {
            // the same expression as `apply`, for the same bits
            let zm = if NOISY { z + self.sigma * z * z * *o } else { z };
            let zm = quantize(zm);
            let thr = if (m & 2) != 0 { edge_thr } else { drop_thr };
            let drawn = ((b & 0xFFFF) as i32) >= thr;
            let kept = ((m & 1) == 0) & drawn & (z > 0.0) & (zm >= self.min_r) & (zm <= self.max_r);
            *o = if kept { zm } else { 0.0 };
        }
    }

    /// Noise, quantisation, random dropout and range limits for clean depth `z` > 0 with the
    /// pixel's random bits `bits` (the top 16 choose the Gaussian sample, the low 16 decide
    /// the dropout).
    #[inline]
    fn apply(&self, z: f32, bits: u32, gauss: &GaussTable) -> f32 {
        let mut zm = z;
        if self.sigma > 0.0 {
            zm = z + self.sigma * z * z * gauss.sample_u32(bits);
        }
        if self.q > 0.0 {
            // zm > 0 here or it is rejected below; `as u32` saturates
            zm = ((zm * self.inv_q + 0.5) as u32) as f32 * self.q;
        }
        let drawn = ((bits & 0xFFFF) as i32) >= self.drop_thr.min(1 << 16) as i32;
        let kept = drawn & (zm >= self.min_r) & (zm <= self.max_r);
        if kept {
            zm
        } else {
            0.0
        }
    }
}

const TWO_POW_21: f32 = (1u32 << 21) as f32;

/// `((zm / q + 0.5) as u32) as f32 * q` (quantisation to steps of `q`, rounding half up),
/// exactly, for a model whose max range is below 2^21 steps, in operations that vectorise
/// (the saturating `as u32` does not): negatives and NaN give 0 as `as u32` does; values
/// above 2^22 steps are clamped there, which is still far beyond max range, so such a pixel
/// is rejected either way; below it, adding and removing 2^23 rounds to the nearest integer
/// exactly and the compare turns that into the truncation.
#[inline(always)]
fn quantize_fast(zm: f32, inv_q: f32, q: f32) -> f32 {
    const TWO_POW_22: f32 = (1u32 << 22) as f32;
    const TWO_POW_23: f32 = (1u32 << 23) as f32;
    let x = zm * inv_q + 0.5;
    let x = if x > 0.0 { x } else { 0.0 };
    let x = if x < TWO_POW_22 { x } else { TWO_POW_22 };
    let r = (x + TWO_POW_23) - TWO_POW_23;
    let t = if r > x { r - 1.0 } else { r };
    t * q
}

/// A probability as a threshold on 16 random bits (resolution 1/65536; 1.0 always fires).
fn prob_threshold(p: f64) -> u64 {
    (p.clamp(0.0, 1.0) * 65536.0).round() as u64
}

/// The SplitMix64 counter increment (the golden ratio in 64 bits).
const SPLITMIX_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64 at counter `i` of stream `seed`: 64 random bits (the frame keys of [`PixelKey`]).
#[inline]
fn pixel_hash(seed: u64, i: u64) -> u64 {
    splitmix_mix(seed.wrapping_add(i.wrapping_add(1).wrapping_mul(SPLITMIX_GAMMA)))
}

/// SplitMix64's output function.
#[inline]
fn splitmix_mix(mut x: u64) -> u64 {
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A frame's keys for the per-pixel random bits: 32 independent-looking bits per pixel index,
/// a pure function of (frame seed, index).
///
/// The hash is C. Wellons' two-round "lowbias32" integer mixer (hash-prospector constants
/// `16 21f0aaad 15 735a2d97 15`) applied to a Weyl sequence `k1 + i·⌊2^32/φ⌋`, with the second
/// key xored in between the rounds, so that frames of different seeds are neither shifted nor
/// relabelled copies of each other's noise. Unlike SplitMix64 (two 64-bit multiplies per
/// pixel, which SSE2 cannot do in vector registers) it is 32-bit arithmetic, so a row of
/// hashes vectorises. Each step is a bijection of u32, so the pixels of one frame never share
/// their bits. Counters are u32: images up to 2^32 pixels.
#[derive(Debug, Clone, Copy)]
struct PixelKey {
    k1: u32,
    k2: u32,
}

impl PixelKey {
    const WEYL: u32 = 0x9E37_79B9;

    fn new(frame_seed: u64) -> Self {
        let h = pixel_hash(frame_seed, 0);
        Self {
            k1: h as u32,
            k2: (h >> 32) as u32,
        }
    }

    /// The random bits of pixel `i`.
    #[inline(always)]
    fn bits(self, i: u32) -> u32 {
        let mut x = self.k1.wrapping_add(i.wrapping_mul(Self::WEYL));
        x ^= x >> 16;
        x = x.wrapping_mul(0x21F0_AAAD);
        x ^= self.k2;
        x ^= x >> 15;
        x = x.wrapping_mul(0x735A_2D97);
        x ^ (x >> 15)
    }

    /// The bits of pixels `first, first + 1, ...` into `out` (a vectorised loop).
    #[inline(always)]
    fn row_bits(self, first: u32, out: &mut [u32]) {
        for (b, i) in out.iter_mut().zip(first..) {
            *b = self.bits(i);
        }
    }
}

/// Standard normal samples by table lookup: the inverse normal CDF at the centres of 2^13
/// equally likely cells, scaled to exactly unit variance (the mean is exactly 0 by symmetry).
/// A sample is one cell chosen by 13 random bits, so it is a 8192-level discrete version of
/// the normal, cut at ±3.84 sigma (probability 1.2e-4, which a depth sensor's noise never
/// shows anyway); its steps near the mean are 3e-4 sigma, far below the 1 mm output
/// quantisation at any range the camera reports.
#[derive(Debug, Clone)]
struct GaussTable {
    values: Box<[f32; 1 << GaussTable::BITS]>,
}

impl GaussTable {
    const BITS: u32 = 13;

    fn new() -> Self {
        let n = 1usize << Self::BITS;
        let q: Vec<f64> = (0..n)
            .map(|j| inverse_normal_cdf((j as f64 + 0.5) / n as f64))
            .collect();
        let var = q.iter().map(|x| x * x).sum::<f64>() / n as f64;
        let scale = 1.0 / var.sqrt();
        let mut values = Box::new([0.0f32; 1 << Self::BITS]);
        for (v, x) in values.iter_mut().zip(&q) {
            *v = (x * scale) as f32;
        }
        Self { values }
    }

    /// A sample chosen by the top bits of `hsh`.
    #[inline(always)]
    fn sample(&self, hsh: u64) -> f32 {
        self.values[(hsh >> (64 - Self::BITS)) as usize]
    }

    /// A sample chosen by the top bits of a pixel's random bits ([`PixelKey::bits`]).
    #[inline(always)]
    fn sample_u32(&self, bits: u32) -> f32 {
        self.sample(u64::from(bits) << 32)
    }
}

/// The standard normal quantile function, P. J. Acklam's rational approximation (relative
/// error below 1.2e-9 over (0, 1)); enough for a noise table.
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Identifies the wall grid's content (its revision), so the merged wall
/// rectangles are recomputed exactly when the walls change.
fn wall_fingerprint(world: &World) -> u64 {
    match &world.walls {
        None => 0,
        Some(g) => g.revision(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::sim::world::{BoxObstacle, Hazard};
    use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn d435() -> Intrinsics {
        Intrinsics::from_fov(848, 480, 85.2f64.to_radians(), 58f64.to_radians())
    }

    fn small() -> Intrinsics {
        Intrinsics::from_fov(160, 120, 85.2f64.to_radians(), 58f64.to_radians())
    }

    fn mount(pitch: f64) -> CameraMount {
        CameraMount {
            height_m: 0.126,
            forward_m: 0.076,
            lateral_m: 0.0,
            pitch_down_rad: pitch,
        }
    }

    fn render(
        world: &World,
        people: &[Cylinder],
        intr: Intrinsics,
        m: CameraMount,
        noise: DepthNoise,
        pose: Pose2,
        seed: u64,
    ) -> DepthImage {
        let mut r = DepthRenderer::new(intr, m, noise);
        let mut img = DepthImage::new_invalid(1, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        r.render(world, people, pose, &mut rng, &mut img);
        img
    }

    /// The analytic floor depth at pixel row v: the ray hits z = 0 at t = h / -(d_z).
    fn floor_depth(intr: &Intrinsics, m: &CameraMount, u: usize, v: usize) -> Option<f64> {
        let d = m.ray_in_base(intr, u as f64, v as f64);
        (d[2] < 0.0).then(|| m.height_m / -d[2])
    }

    #[test]
    fn floor_matches_analytic_depth_any_pitch() {
        let intr = small();
        for pitch in [0.0, 0.2, -0.1] {
            let m = mount(pitch);
            let img = render(
                &World::empty("f"),
                &[],
                intr,
                m,
                DepthNoise::none(0.0, 100.0),
                Pose2::new(1.0, 2.0, 0.5),
                1,
            );
            let mut checked = 0;
            for v in 0..intr.height {
                for u in (0..intr.width).step_by(7) {
                    match floor_depth(&intr, &m, u, v).filter(|t| *t <= 100.0) {
                        Some(t) => {
                            let z = img.get_m(u, v).expect("floor pixel must be valid") as f64;
                            assert!((z - t).abs() <= 1e-5 * t, "pitch {pitch} ({u},{v}): {z} vs {t}");
                            checked += 1;
                        }
                        None => assert_eq!(img.get_m(u, v), None, "sky pixel ({u},{v})"),
                    }
                }
            }
            assert!(checked > 500);
        }
    }

    #[test]
    fn box_face_at_known_distance_within_noise() {
        let intr = d435();
        let m = mount(0.0);
        let mut w = World::empty("b");
        // a 2 m wide, 1 m high box whose near face is 2.0 m ahead of the camera
        let face_x = m.forward_m + 2.0;
        w.boxes.push(BoxObstacle {
            center_x_m: face_x + 0.25,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            size_x_m: 0.5,
            size_y_m: 2.0,
            height_m: 1.0,
            base_z_m: 0.0,
        });
        let clean = render(&w, &[], intr, m, DepthNoise::none(0.0, 10.0), Pose2::IDENTITY, 3);
        let noisy = render(&w, &[], intr, m, DepthNoise::d435(&intr, 0.2, 10.0), Pose2::IDENTITY, 3);
        let sigma = DepthNoise::d435(&intr, 0.2, 10.0).sigma_at_1m_m * 4.0;
        let (cx, cy) = (intr.cx.round() as usize, intr.cy.round() as usize);
        // the face is a plane at z = 2 for every pixel that sees it
        let mut sum = 0.0;
        let mut n = 0;
        // rows down to where the ray still meets the face above the floor
        for v in cy - 50..cy + 20 {
            for u in cx - 100..cx + 100 {
                let zc = clean.get_m(u, v).map(f64::from);
                assert!(zc.is_some_and(|z| (z - 2.0).abs() < 1e-6), "({u},{v}) {zc:?}");
                if let Some(z) = noisy.get_m(u, v) {
                    let e = z as f64 - 2.0;
                    assert!(e.abs() < 6.0 * sigma + 0.001, "({u},{v}) error {e}");
                    sum += e * e;
                    n += 1;
                }
            }
        }
        let rms = (sum / n as f64).sqrt();
        assert!(rms > 0.5 * sigma && rms < 1.5 * sigma, "rms {rms} vs sigma {sigma}");
        assert!(n > 13_500, "too many dropouts: {n}");
        // the top edge of the face: pixels above the box top see beyond it
        let top_row = |u: usize| {
            (0..intr.height)
                .find(|&v| clean.get_m(u, v).is_some_and(|z| (z - 2.0).abs() < 1e-4))
                .unwrap()
        };
        // z = 1.0 top at depth 2: row where (cy - v)/fy * 2 = 1 - 0.126
        let expect_v = intr.cy - (1.0 - m.height_m) / 2.0 * intr.fy;
        assert!(
            (top_row(cx) as f64 - expect_v).abs() <= 1.0,
            "top row {} vs {expect_v}",
            top_row(cx)
        );
    }

    #[test]
    fn hazards_render_at_their_heights() {
        let intr = small();
        let m = mount(0.3);
        let mut w = World::empty("h");
        // a platform 0.1 m high, starting 1 m ahead of the camera
        let x0 = m.forward_m + 1.0;
        w.hazards.push(Hazard {
            kind: HazardKind::Step { height_m: 0.1 },
            center_x_m: x0 + 1.0,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            length_m: 2.0,
            width_m: 4.0,
        });
        let img = render(&w, &[], intr, m, DepthNoise::none(0.0, 100.0), Pose2::IDENTITY, 1);
        // every valid pixel deprojects onto the floor outside the platform, the platform's top
        // (z = 0.1 inside it) or its sides (on its boundary, z in [0, 0.1])
        let (mut on_top, mut on_face) = (0, 0);
        for v in 0..intr.height {
            for u in 0..intr.width {
                if let Some(z) = img.get_m(u, v) {
                    let p = m.deproject(&intr, u as f64, v as f64, z as f64);
                    let (inside, on_edge) = {
                        let dx = (p[0] - (x0 + 1.0)).abs() - 1.0;
                        let dy = p[1].abs() - 2.0;
                        (dx < -1e-6 && dy < -1e-6, dx.max(dy).abs() < 1e-6)
                    };
                    let top = (p[2] - 0.1).abs() < 1e-6 && (inside || on_edge);
                    let face = on_edge && p[2] <= 0.1 + 1e-6 && p[2] >= -1e-6;
                    let floor = p[2].abs() < 1e-6 && !inside;
                    assert!(top || face || floor, "({u},{v}) at {p:?}");
                    on_top += usize::from(top);
                    on_face += usize::from(face && !top);
                }
            }
        }
        assert!(on_top > 100 && on_face > 10, "top {on_top} face {on_face}");

        // a pit 0.3 m deep from 0.3 to 1.3 m ahead of the camera: its bottom is seen at z = -0.3
        // (or its far wall), and a hole from 1.8 to 2.1 m shows nothing but its far wall
        let cam_x = m.forward_m;
        let mut w = World::empty("p");
        w.hazards.push(Hazard {
            kind: HazardKind::Step { height_m: -0.3 },
            center_x_m: cam_x + 0.8,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            length_m: 1.0,
            width_m: 6.0,
        });
        w.hazards.push(Hazard {
            kind: HazardKind::Hole,
            center_x_m: cam_x + 1.95,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            length_m: 0.3,
            width_m: 6.0,
        });
        let img = render(&w, &[], intr, m, DepthNoise::none(0.0, 100.0), Pose2::IDENTITY, 1);
        let (mut in_pit, mut pit_wall, mut hole_wall) = (0, 0, 0);
        for v in 0..intr.height {
            for u in 0..intr.width {
                if let Some(z) = img.get_m(u, v) {
                    let p = m.deproject(&intr, u as f64, v as f64, z as f64);
                    let x = p[0] - cam_x;
                    if p[1].abs() > 2.9 {
                        continue; // beside the hazards
                    }
                    assert!(
                        !(x > 1.8 + 1e-6 && x < 2.1 - 1e-6),
                        "something seen inside the hole at {p:?}"
                    );
                    if x > 0.3 + 1e-6 && x < 1.3 - 1e-6 {
                        assert!((p[2] + 0.3).abs() < 1e-6, "pit bottom at {p:?}");
                        in_pit += 1;
                    } else if (x - 1.3).abs() < 1e-6 {
                        assert!(p[2] >= -0.3 - 1e-6 && p[2] <= 1e-6, "pit wall at {p:?}");
                        pit_wall += 1;
                    } else if (x - 2.1).abs() < 1e-6 {
                        assert!(p[2] <= 1e-6, "hole wall at {p:?}");
                        hole_wall += 1;
                    } else {
                        assert!(p[2].abs() < 1e-6, "floor at {p:?}");
                    }
                }
            }
        }
        assert!(
            pit_wall > 50 && hole_wall > 10,
            "pit wall {pit_wall} hole wall {hole_wall}"
        );
        assert!(in_pit > 50, "pit bottom pixels {in_pit}");
    }

    #[test]
    fn walls_people_and_column_culling_agree_with_brute_force() {
        // A grid room with a person: compare against a renderer with culling disabled.
        let mut g = OccupancyGrid::new(MapLimits::new(80, 60, 0.05, -1.0, -1.5), CellState::Free);
        for c in 0..80 {
            g.set(Cell::new(c, 0), CellState::Occupied);
            g.set(Cell::new(c, 59), CellState::Occupied);
        }
        for r in 0..60 {
            g.set(Cell::new(0, r), CellState::Occupied);
            g.set(Cell::new(79, r), CellState::Occupied);
        }
        let mut w = World::with_walls(g, 2.0);
        w.boxes.push(BoxObstacle {
            center_x_m: 1.5,
            center_y_m: 0.4,
            yaw_rad: 0.6,
            size_x_m: 0.4,
            size_y_m: 0.8,
            height_m: 0.7,
            base_z_m: 0.0,
        });
        w.boxes.push(BoxObstacle {
            center_x_m: 2.0,
            center_y_m: -0.6,
            yaw_rad: 0.0,
            size_x_m: 0.8,
            size_y_m: 0.8,
            height_m: 0.04,
            base_z_m: 0.7,
        });
        let people = [Cylinder {
            x_m: 1.2,
            y_m: -0.3,
            radius_m: 0.25,
            height_m: 1.7,
        }];
        for pitch in [0.0, 0.25] {
            let intr = small();
            let m = mount(pitch);
            let pose = Pose2::new(0.1, 0.05, 0.1);
            let fast = render(&w, &people, intr, m, DepthNoise::none(0.0, 10.0), pose, 1);
            let mut brute = DepthRenderer::new(intr, m, DepthNoise::none(0.0, 10.0));
            brute.no_column_culling = true;
            brute.zero_pitch = false;
            let mut img = DepthImage::new_invalid(1, 1);
            brute.render(&w, &people, pose, &mut ChaCha8Rng::seed_from_u64(1), &mut img);
            let mut diff = 0;
            for (a, b) in fast.data_m().iter().zip(img.data_m()) {
                if (a - b).abs() > 1e-5 {
                    diff += 1;
                }
            }
            assert_eq!(diff, 0, "pitch {pitch}");
            // the person is visible: some pixel at the person's distance
            assert!(fast.valid_fraction() > 0.95, "{}", fast.valid_fraction());
        }
    }

    #[test]
    fn same_seed_same_image_and_noise_model_behaves() {
        let intr = small();
        let m = mount(0.0);
        let mut w = World::empty("n");
        w.boxes.push(BoxObstacle {
            center_x_m: 1.0,
            center_y_m: 0.3,
            yaw_rad: 0.0,
            size_x_m: 0.2,
            size_y_m: 0.2,
            height_m: 1.0,
            base_z_m: 0.0,
        });
        w.boxes.push(BoxObstacle {
            center_x_m: 4.0,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            size_x_m: 0.2,
            size_y_m: 6.0,
            height_m: 3.0,
            base_z_m: 0.0,
        });
        let noise = DepthNoise::d435(&intr, 0.2, 10.0);
        let a = render(&w, &[], intr, m, noise.clone(), Pose2::IDENTITY, 42);
        let b = render(&w, &[], intr, m, noise.clone(), Pose2::IDENTITY, 42);
        let c = render(&w, &[], intr, m, noise.clone(), Pose2::IDENTITY, 43);
        assert_eq!(
            a.data_m().iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            b.data_m().iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        assert_ne!(a, c);
        // occlusion shadow: left of the near pillar (which is left of centre: +y), the wall
        // behind is invalid over ~fx·B·(1/z_near - 1/z_far) columns
        let clean = render(&w, &[], intr, m, DepthNoise::none(0.2, 10.0), Pose2::IDENTITY, 1);
        let shadow_only = DepthNoise {
            stereo_baseline_m: 0.05,
            ..DepthNoise::none(0.2, 10.0)
        };
        let s = render(&w, &[], intr, m, shadow_only, Pose2::IDENTITY, 1);
        let v = (intr.cy - 10.0) as usize;
        let pillar_left = (0..intr.width)
            .find(|&u| clean.get_m(u, v).is_some_and(|z| z < 1.5))
            .unwrap();
        let z_near = clean.get_m(pillar_left, v).unwrap() as f64;
        let z_far = clean.get_m(pillar_left - 1, v).unwrap() as f64;
        let expect = intr.fx * 0.05 * (1.0 / z_near - 1.0 / z_far);
        let band = (0..pillar_left).rev().take_while(|&u| s.get_m(u, v).is_none()).count() as f64;
        assert!((band - expect).abs() <= 1.5, "band {band} expect {expect}");
        // everything else unaffected
        assert_eq!(s.get_m(pillar_left, v), clean.get_m(pillar_left, v));
        // beyond max range and closer than min range are invalid
        let near = render(&w, &[], intr, m, DepthNoise::none(1.5, 3.0), Pose2::IDENTITY, 1);
        assert!(near.data_m().iter().all(|z| *z == 0.0 || (1.5..=3.0).contains(z)));
    }

    #[test]
    fn grazing_floor_is_invalid_beyond_incidence_limit() {
        let intr = small();
        let m = mount(0.0);
        let limit = 80.0f64;
        let noise = DepthNoise {
            max_incidence_deg: limit,
            ..DepthNoise::none(0.0, 100.0)
        };
        let img = render(&World::empty("g"), &[], intr, m, noise, Pose2::IDENTITY, 1);
        for v in 0..intr.height {
            let u = intr.width / 2;
            if floor_depth(&intr, &m, u, v).is_some() {
                // incidence angle on the floor = angle between ray and vertical
                let d = m.ray_in_base(&intr, u as f64, v as f64);
                let inc = (-d[2] / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt())
                    .acos()
                    .to_degrees();
                if inc < limit - 0.5 {
                    assert!(img.get_m(u, v).is_some(), "row {v} inc {inc}");
                } else if inc > limit + 0.5 {
                    assert!(img.get_m(u, v).is_none(), "row {v} inc {inc}");
                }
            }
        }
    }

    #[test]
    fn gauss_table_is_a_standard_normal() {
        assert!((inverse_normal_cdf(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.5)).abs() < 1e-12);
        assert!((inverse_normal_cdf(1e-4) + 3.719_016_485).abs() < 1e-7);
        let t = GaussTable::new();
        let n = 200_000u64;
        let (mut s1, mut s2, mut above2) = (0.0f64, 0.0f64, 0u64);
        for i in 0..n {
            let g = t.sample(pixel_hash(7, i)) as f64;
            s1 += g;
            s2 += g * g;
            above2 += (g.abs() > 2.0) as u64;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "var {var}");
        // P(|g| > 2) = 0.0455
        let frac = above2 as f64 / n as f64;
        assert!((frac - 0.0455).abs() < 0.003, "tail {frac}");
    }

    #[test]
    fn sparse_pixels_equal_the_full_frame() {
        let intr = small();
        let mut world = crate::hw::sim::procgen::furnished_room(3);
        world.hazards.push(Hazard {
            kind: HazardKind::Hole,
            center_x_m: 2.0,
            center_y_m: 2.5,
            yaw_rad: 0.3,
            length_m: 0.4,
            width_m: 0.6,
        });
        let people = [Cylinder {
            x_m: 2.5,
            y_m: 2.0,
            radius_m: 0.25,
            height_m: 1.7,
        }];
        let pose = Pose2::new(0.9, 2.5, 0.05);
        let pixels: Vec<u32> = (0..(intr.width * intr.height) as u32).step_by(7).collect();
        for pitch in [0.0, 0.15] {
            let per_pixel_only = DepthNoise {
                stereo_baseline_m: 0.0,
                edge_dropout: 0.0,
                ..DepthNoise::d435(&intr, 0.2, 10.0)
            };
            for (noise, exact) in [(per_pixel_only, true), (DepthNoise::d435(&intr, 0.2, 10.0), false)] {
                let mut r = DepthRenderer::new(intr, mount(pitch), noise);
                let (mut full, mut sparse) = (DepthImage::new_invalid(1, 1), DepthImage::new_invalid(1, 1));
                r.render(&world, &people, pose, &mut ChaCha8Rng::seed_from_u64(5), &mut full);
                r.render_sparse(
                    &world,
                    &people,
                    pose,
                    &mut ChaCha8Rng::seed_from_u64(5),
                    &pixels,
                    &mut sparse,
                );
                let mut kept = 0;
                for (i, (f, sp)) in full.data_m().iter().zip(sparse.data_m()).enumerate() {
                    if i % 7 != 0 {
                        assert_eq!(*sp, 0.0, "unlisted pixel {i} rendered");
                    } else if exact || *f != 0.0 {
                        assert_eq!(f.to_bits(), sp.to_bits(), "pitch {pitch} pixel {i}: {f} vs {sp}");
                        kept += (*f != 0.0) as usize;
                    }
                }
                assert!(kept > pixels.len() / 2, "only {kept} valid pixels compared");
            }
        }
    }

    /// The level (zero-pitch) column path's shortcuts (floor and carved regions by ray
    /// interval, side entry of flat prisms) give exactly the per-pixel path's bits, across
    /// poses that see low box tops from above, steps, a ramp (sloped: exact path), a hole and
    /// people, with the floor bounded.
    #[test]
    fn level_columns_equal_per_pixel_casting_bit_for_bit() {
        let intr = small();
        let mut world = crate::hw::sim::procgen::furnished_room(2);
        for (kind, x, y, yaw) in [
            (HazardKind::Hole, 2.0, 2.5, 0.3),
            (HazardKind::Step { height_m: -0.2 }, 3.0, 1.5, 0.0),
            (HazardKind::Step { height_m: 0.08 }, 1.6, 3.4, 0.9),
            (HazardKind::Ramp { rise_m: 0.1 }, 2.6, 3.2, 0.7),
            (HazardKind::Ramp { rise_m: -0.1 }, 4.2, 2.0, -0.4),
        ] {
            world.hazards.push(Hazard {
                kind,
                center_x_m: x,
                center_y_m: y,
                yaw_rad: yaw,
                length_m: 0.6,
                width_m: 0.5,
            });
        }
        world.boxes.push(BoxObstacle {
            center_x_m: 1.9,
            center_y_m: 2.0,
            yaw_rad: 0.4,
            size_x_m: 0.3,
            size_y_m: 0.5,
            height_m: 0.06,
            base_z_m: 0.0,
        });
        let people = [Cylinder {
            x_m: 2.8,
            y_m: 2.9,
            radius_m: 0.25,
            height_m: 1.7,
        }];
        let all: Vec<u32> = (0..(intr.width * intr.height) as u32).collect();
        let mut r = DepthRenderer::new(intr, mount(0.0), DepthNoise::none(0.0, 100.0));
        assert!(r.zero_pitch);
        let mut compared = 0;
        for pose in [
            Pose2::new(0.9, 2.5, 0.05),
            Pose2::new(1.4, 1.4, 0.8),
            Pose2::new(3.5, 2.5, 3.0),
            Pose2::new(2.5, 4.0, -1.7),
            Pose2::new(5.0, 1.0, 2.2),
        ] {
            let (mut full, mut per_pixel) = (DepthImage::new_invalid(1, 1), DepthImage::new_invalid(1, 1));
            r.render(&world, &people, pose, &mut ChaCha8Rng::seed_from_u64(1), &mut full);
            r.render_sparse(
                &world,
                &people,
                pose,
                &mut ChaCha8Rng::seed_from_u64(1),
                &all,
                &mut per_pixel,
            );
            for (i, (a, b)) in full.data_m().iter().zip(per_pixel.data_m()).enumerate() {
                assert_eq!(a.to_bits(), b.to_bits(), "{pose:?} pixel {i}: {a} vs {b}");
                compared += usize::from(*a > 0.0);
            }
        }
        assert!(compared > 50_000, "{compared} valid pixels");
    }

    /// Pearson correlation of paired samples.
    fn correlation(pairs: &[(f64, f64)]) -> f64 {
        let n = pairs.len() as f64;
        let (ma, mb) = (
            pairs.iter().map(|p| p.0).sum::<f64>() / n,
            pairs.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for &(a, b) in pairs {
            sab += (a - ma) * (b - mb);
            saa += (a - ma) * (a - ma);
            sbb += (b - mb) * (b - mb);
        }
        sab / (saa * sbb).sqrt()
    }

    /// The noise a frame shows is the model's: on a wall facing the camera at 1, 3 and 6 m, the
    /// depth error of every kept pixel divided by the model's sigma (`sigma_at_1m_m · z²`) has
    /// mean 0 and standard deviation 1; errors of neighbouring pixels (along the row and the
    /// column) and of the same pixel in frames of different seeds are uncorrelated; pixels are
    /// dropped at `dropout_prob`. Quantisation is off so that the Gaussian is seen directly.
    #[test]
    fn noise_statistics_match_the_model() {
        let intr = d435();
        let m = mount(0.0);
        let model = DepthNoise {
            quantization_m: 0.0,
            stereo_baseline_m: 0.0,
            ..DepthNoise::d435(&intr, 0.2, 10.0)
        };
        let sigma = model.sigma_at_1m_m;
        for wall_x in [1.0, 3.0, 6.0] {
            let mut w = World::empty("wall");
            w.boxes.push(BoxObstacle {
                center_x_m: wall_x + 0.1,
                center_y_m: 0.0,
                yaw_rad: 0.0,
                size_x_m: 0.2,
                size_y_m: 40.0,
                height_m: 20.0,
                base_z_m: 0.0,
            });
            let mut r = DepthRenderer::new(intr, m, model.clone());
            let mut clean_r = DepthRenderer::new(intr, m, DepthNoise::none(0.2, 10.0));
            let mut clean = DepthImage::new_invalid(1, 1);
            clean_r.render(&w, &[], Pose2::IDENTITY, &mut ChaCha8Rng::seed_from_u64(0), &mut clean);
            // the wall fills the rows above the horizon (below it the floor comes first)
            let rows = 0..(intr.cy as usize - 2);
            let mut standardised = |seed: u64| {
                let mut img = DepthImage::new_invalid(1, 1);
                r.render(&w, &[], Pose2::IDENTITY, &mut ChaCha8Rng::seed_from_u64(seed), &mut img);
                let mut e = vec![f64::NAN; intr.width * intr.height];
                let (mut wall, mut dropped) = (0usize, 0usize);
                for v in rows.clone() {
                    for u in 0..intr.width {
                        let i = v * intr.width + u;
                        let zc = clean.data_m()[i] as f64;
                        assert!((zc - wall_x).abs() < 0.2, "pixel {u},{v} clean {zc}: not the wall");
                        wall += 1;
                        match img.data_m()[i] as f64 {
                            0.0 => dropped += 1,
                            z => e[i] = (z - zc) / (sigma * zc * zc),
                        }
                    }
                }
                (e, wall, dropped)
            };
            let (a, wall, dropped_a) = standardised(1);
            let (b, _, dropped_b) = standardised(2);
            let kept: Vec<f64> = a.iter().chain(&b).copied().filter(|x| x.is_finite()).collect();
            let n = kept.len() as f64;
            let mean = kept.iter().sum::<f64>() / n;
            let sd = (kept.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n).sqrt();
            // about 380k samples: standard errors 0.0016 (mean) and 0.0012 (sd)
            assert!(mean.abs() < 0.01, "wall at {wall_x} m: mean error {mean} sigma");
            assert!((sd - 1.0).abs() < 0.01, "wall at {wall_x} m: error sd {sd} sigma");
            let pairs = |di: usize, other: &[f64]| -> Vec<(f64, f64)> {
                (0..a.len() - di)
                    .filter(|&i| a[i].is_finite() && other[i + di].is_finite())
                    .map(|i| (a[i], other[i + di]))
                    .collect()
            };
            for (what, di, other) in [("row", 1, &a), ("column", intr.width, &a), ("seeds", 0, &b)] {
                let p = pairs(di, other);
                let c = correlation(&p);
                // 5 standard errors of a zero correlation
                assert!(
                    c.abs() < 5.0 / (p.len() as f64).sqrt(),
                    "wall at {wall_x} m: {what} correlation {c}"
                );
            }
            // random dropout: 2 x 190k pixels at p = 0.002, sd of the count about 27
            let dropped = (dropped_a + dropped_b) as f64;
            let expect = 2.0 * wall as f64 * model.dropout_prob;
            assert!(
                (dropped - expect).abs() < 5.0 * expect.sqrt(),
                "wall at {wall_x} m: {dropped} dropped, {expect} expected"
            );
        }
    }

    /// Pixels on a depth discontinuity are dropped with the probability of an edge dropout or
    /// a random dropout (one draw against the combined probability), here 1 - 0.5 · 0.998.
    #[test]
    fn discontinuity_pixels_drop_at_the_combined_rate() {
        let intr = d435();
        let mut w = World::empty("edges");
        // a row of thin pillars in front of a wall: many vertical depth edges
        for k in 0..15 {
            w.boxes.push(BoxObstacle {
                center_x_m: 1.5,
                center_y_m: -1.4 + 0.2 * k as f64,
                yaw_rad: 0.0,
                size_x_m: 0.05,
                size_y_m: 0.05,
                height_m: 3.0,
                base_z_m: 0.0,
            });
        }
        w.boxes.push(BoxObstacle {
            center_x_m: 4.1,
            center_y_m: 0.0,
            yaw_rad: 0.0,
            size_x_m: 0.2,
            size_y_m: 40.0,
            height_m: 20.0,
            base_z_m: 0.0,
        });
        let model = DepthNoise {
            stereo_baseline_m: 0.0,
            ..DepthNoise::d435(&intr, 0.2, 10.0)
        };
        let clean = render(
            &w,
            &[],
            intr,
            mount(0.0),
            DepthNoise::none(0.2, 10.0),
            Pose2::IDENTITY,
            0,
        );
        let inv: Vec<f32> = clean
            .data_m()
            .iter()
            .map(|&z| if z > 0.0 { 1.0 / z } else { 0.0 })
            .collect();
        let (wd, thr) = (intr.width, model.edge_threshold_rel as f32);
        let (mut edge, mut edge_dropped) = (0usize, 0usize);
        for seed in 1..=4 {
            let img = render(&w, &[], intr, mount(0.0), model.clone(), Pose2::IDENTITY, seed);
            for v in 1..intr.height - 1 {
                for u in 1..wd - 1 {
                    let i = v * wd + u;
                    let on_edge = inverse_depth_jump(inv[i - 1], inv[i + 1], inv[i], thr)
                        | inverse_depth_jump(inv[i - wd], inv[i + wd], inv[i], thr);
                    if on_edge && clean.data_m()[i] > 0.0 {
                        edge += 1;
                        edge_dropped += usize::from(img.data_m()[i] == 0.0);
                    }
                }
            }
        }
        let p = 1.0 - (1.0 - model.edge_dropout) * (1.0 - model.dropout_prob);
        let frac = edge_dropped as f64 / edge as f64;
        let se = (p * (1.0 - p) / edge as f64).sqrt();
        assert!(edge > 5000, "only {edge} edge pixels");
        assert!((frac - p).abs() < 5.0 * se, "edge pixels dropped {frac}, expected {p}");
    }

    /// The AVX2 build of the noise pass gives the baseline build's image bit for bit.
    #[test]
    fn noise_pass_is_the_same_with_and_without_avx2() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx2") {
                eprintln!("skipped: this CPU has no AVX2, only the baseline noise pass runs");
                return;
            }
            let intr = small();
            let world = crate::hw::sim::procgen::furnished_room(3);
            let people = [Cylinder {
                x_m: 2.5,
                y_m: 2.0,
                radius_m: 0.25,
                height_m: 1.7,
            }];
            let pose = Pose2::new(0.9, 2.5, 0.05);
            for noise in [DepthNoise::d435(&intr, 0.2, 10.0), DepthNoise::none(0.2, 10.0)] {
                let mut r = DepthRenderer::new(intr, mount(0.0), noise);
                let mut dispatched = DepthImage::new_invalid(1, 1);
                r.render(
                    &world,
                    &people,
                    pose,
                    &mut ChaCha8Rng::seed_from_u64(9),
                    &mut dispatched,
                );
                let frame_seed: u64 = ChaCha8Rng::seed_from_u64(9).random();
                let mut baseline = DepthImage::new_invalid(intr.width, intr.height);
                r.apply_noise_body(frame_seed, &mut baseline);
                let bits = |img: &DepthImage| img.data_m().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&dispatched), bits(&baseline));
                assert!(dispatched.valid_fraction() > 0.5);
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        eprintln!("skipped: not x86-64, only the baseline noise pass exists");
    }

    /// The stereo shadow's four-chain scan marks exactly what the plain right-to-left running
    /// minimum marks.
    #[test]
    fn shadow_mask_equals_the_plain_scan() {
        use proptest::prelude::*;
        let depth = prop_oneof![Just(0.0f32), 0.2f32..10.0, 0.2f32..0.6];
        let rows = proptest::collection::vec(depth, 1..300);
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(256));
        runner
            .run(&(rows, 0.0f32..60.0), |(zrow, fb)| {
                let irow: Vec<f32> = zrow.iter().map(|&z| if z > 0.0 { 1.0 / z } else { 0.0 }).collect();
                let (mut xr, mut suffix, mut mask) = (Vec::new(), Vec::new(), vec![0u32; zrow.len()]);
                shadow_mask(&zrow, &irow, fb, &mut xr, &mut suffix, &mut mask);
                let mut min_xr = f32::INFINITY;
                for u in (0..zrow.len()).rev() {
                    let x = if zrow[u] > 0.0 {
                        u as f32 - fb * irow[u]
                    } else {
                        f32::INFINITY
                    };
                    prop_assert_eq!(mask[u], u32::from(min_xr < x - 0.25), "pixel {}", u);
                    min_xr = min_xr.min(x);
                }
                Ok(())
            })
            .unwrap();
    }

    /// The vectorisable quantisation equals the saturating cast, ties (exact half steps)
    /// included, for the D435's 1 mm step and others, over and beyond the range.
    #[test]
    fn fast_quantisation_equals_the_cast() {
        for q in [0.001f32, 0.0005, 0.01, 0.1] {
            let inv_q = 1.0 / q;
            let exact = |zm: f32| ((zm * inv_q + 0.5) as u32) as f32 * q;
            let mut zs: Vec<f32> = (0..40_000).map(|k| (k as f32 - 0.5) * q).collect();
            zs.extend((0..40_000).map(|k| k as f32 * 0.000_37 - 0.5));
            zs.extend([f32::NAN, -1e9, 1e9, f32::INFINITY, -0.0, 0.0, 4.999_999_5 * q]);
            for zm in zs {
                let (a, b) = (quantize_fast(zm, inv_q, q), exact(zm));
                // beyond 2^22 steps the fast form clamps (such depths are always rejected)
                if zm.is_nan() || zm * inv_q < (1u32 << 22) as f32 {
                    assert_eq!(a.to_bits(), b.to_bits(), "q {q} zm {zm}: {a} vs {b}");
                } else {
                    assert!(a >= (1u32 << 21) as f32 * q && b >= (1u32 << 21) as f32 * q);
                }
            }
        }
    }
}
