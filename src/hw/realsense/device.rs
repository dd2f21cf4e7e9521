//! [`RealSenseCamera`]: librealsense through `realsense-rust` (feature `realsense`).
//!
//! One pipeline carries depth (Z16, `camera.width_px` x `height_px` at `rate_hz`), the D435i's gyro
//! and accelerometer, and optionally colour; a `.bag` source plays back whatever streams the
//! recording holds, in real time. The pipeline runs in callback mode ([`super::ffi`]: the syncer
//! of a polled pipeline would cut the gyro down to the depth rate).
//! [`RealSenseCamera::poll_frame`] never blocks: it drains the
//! frames the pipeline has, keeps the newest depth frame, queues IMU samples for
//! [`Imu::poll_imu`], and runs the [`Dropout`] machine, which closes a silent camera and reopens
//! it with backoff. [`probe`] streams for a moment and measures what came, for `dpoom preflight`.
//!
//! Everything that can be done without librealsense lives in the parent module and is tested
//! there; the tests of this file run against a generated recording (tests/suite/realsense_bag.rs).

use std::time::{Duration, Instant};

use realsense_rust::frame::{AccelFrame, ColorFrame, CompositeFrame, DepthFrame as RsDepthFrame, FrameEx, GyroFrame};
use realsense_rust::kind::{Rs2CameraInfo, Rs2Format, Rs2Option, Rs2StreamKind};
use realsense_sys as sys;

use super::ffi::{self, CallbackPipeline, FrameKind, RawContext, Request};

use super::{
    depth_image_from_z16, imu_to_base, CameraSource, Dropout, DropoutStep, ImuPairing, RealSenseConfig, StampMapper,
    DEVICE,
};
use crate::config::CameraConfig;
use crate::hw::{Clock, DepthCamera, DepthFrame, HwError, Imu, ImuSample};
use crate::nav::depth::{CameraMount, Intrinsics};

/// The newest colour image (RGB8, row-major, no padding).
#[derive(Debug, Clone, PartialEq)]
pub struct ColorImage {
    pub stamp_s: f64,
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// One stream the pipeline delivers.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamInfo {
    pub kind: String,
    pub width: usize,
    pub height: usize,
    pub fps: i32,
}

impl std::fmt::Display for StreamInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.width > 0 {
            write!(f, "{} {}x{}@{}", self.kind, self.width, self.height, self.fps)
        } else {
            write!(f, "{}@{}", self.kind, self.fps)
        }
    }
}

/// What a started pipeline is.
struct Started {
    pipeline: CallbackPipeline,
    intrinsics: Intrinsics,
    depth_scale_m: f32,
    streams: Vec<StreamInfo>,
    name: String,
}

/// Counters for the console and logs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraStats {
    pub depth_frames: u64,
    pub imu_samples: u64,
    pub color_frames: u64,
    /// Camera losses (frame timeouts and pipeline errors).
    pub dropouts: u64,
    /// Successful reopens.
    pub reopens: u64,
    /// Frames that could not be converted (wrong size or format).
    pub bad_frames: u64,
}

/// A RealSense camera (or recording) as a [`DepthCamera`] + [`Imu`].
pub struct RealSenseCamera {
    ctx: RawContext,
    camera: CameraConfig,
    rs: RealSenseConfig,
    source: CameraSource,
    clock: Box<dyn Clock + Send>,
    pipeline: Option<CallbackPipeline>,
    intrinsics: Intrinsics,
    depth_scale_m: f32,
    mount: CameraMount,
    streams: Vec<StreamInfo>,
    name: String,
    depth_stamps: StampMapper,
    imu_stamps: StampMapper,
    color_stamps: StampMapper,
    pairing: ImuPairing,
    imu: Vec<ImuSample>,
    color: Option<ColorImage>,
    dropout: Dropout,
    stats: CameraStats,
}

fn rs_err(what: &str, e: impl std::fmt::Display) -> HwError {
    HwError::Disconnected {
        device: DEVICE.into(),
        detail: format!("{what}: {e}"),
    }
}

/// Opens the camera (or recording) and starts streaming.
pub fn open_camera(
    camera: &CameraConfig,
    rs: &RealSenseConfig,
    source: &CameraSource,
    clock: Box<dyn Clock + Send>,
) -> Result<RealSenseCamera, HwError> {
    rs.validate().map_err(|e| HwError::Protocol {
        device: DEVICE.into(),
        detail: e.to_string(),
    })?;
    if let CameraSource::Bag { path, .. } = source {
        if !path.is_file() {
            return Err(HwError::Disconnected {
                device: DEVICE.into(),
                detail: format!("recording {} does not exist", path.display()),
            });
        }
    }
    let ctx = RawContext::new().map_err(|e| rs_err("librealsense", e))?;
    let started = start(&ctx, camera, rs, source)?;
    // After the start, which can block: the first-frame wait begins now.
    let now = clock.now_s();
    Ok(RealSenseCamera {
        ctx,
        camera: camera.clone(),
        rs: rs.clone(),
        source: source.clone(),
        clock,
        pipeline: Some(started.pipeline),
        intrinsics: started.intrinsics,
        depth_scale_m: started.depth_scale_m,
        mount: camera.mount(),
        streams: started.streams,
        name: started.name,
        depth_stamps: StampMapper::default(),
        imu_stamps: StampMapper::default(),
        color_stamps: StampMapper::default(),
        pairing: ImuPairing::default(),
        imu: Vec::new(),
        color: None,
        dropout: Dropout::new(rs.dropout(), now),
        stats: CameraStats::default(),
    })
}

fn start(
    ctx: &RawContext,
    camera: &CameraConfig,
    rs: &RealSenseConfig,
    source: &CameraSource,
) -> Result<Started, HwError> {
    let request = match source {
        CameraSource::Device => {
            let mut streams = vec![(
                sys::rs2_stream_RS2_STREAM_DEPTH,
                camera.width_px as i32,
                camera.height_px as i32,
                sys::rs2_format_RS2_FORMAT_Z16,
                camera.rate_hz.round() as i32,
            )];
            if rs.imu {
                let motion = sys::rs2_format_RS2_FORMAT_MOTION_XYZ32F;
                streams.push((sys::rs2_stream_RS2_STREAM_GYRO, 0, 0, motion, rs.gyro_hz as i32));
                streams.push((sys::rs2_stream_RS2_STREAM_ACCEL, 0, 0, motion, rs.accel_hz as i32));
            }
            if rs.color {
                streams.push((
                    sys::rs2_stream_RS2_STREAM_COLOR,
                    rs.color_width_px as i32,
                    rs.color_height_px as i32,
                    sys::rs2_format_RS2_FORMAT_RGB8,
                    rs.color_hz as i32,
                ));
            }
            Request::Device {
                serial: &rs.serial,
                streams,
            }
        }
        // Playback: every recorded stream, at the recorded settings.
        CameraSource::Bag { path, repeat } => Request::File { path, repeat: *repeat },
    };
    let what = match source {
        CameraSource::Device => format!(
            "depth {}x{}@{}{}{} (is a camera connected, and can it stream this?)",
            camera.width_px,
            camera.height_px,
            camera.rate_hz,
            if rs.imu { " with IMU" } else { "" },
            if rs.color { " and colour" } else { "" }
        ),
        CameraSource::Bag { path, .. } => format!("playing back {}", path.display()),
    };
    if let CameraSource::Device = source {
        // A pipeline with no device to resolve waits about 15 s before failing (preflight took
        // 30 s for its two probes without a camera): ask first,
        // so preflight and the reopen loop learn "no camera" at once.
        if ctx.device_count().map_err(|e| rs_err("librealsense", e))? == 0 {
            return Err(HwError::Disconnected {
                device: DEVICE.into(),
                detail: "no RealSense camera is connected".into(),
            });
        }
    }
    let (pipeline, profile) = CallbackPipeline::start(ctx, &request).map_err(|e| rs_err(&what, e))?;
    let mut streams = Vec::new();
    let mut intrinsics = None;
    for s in profile.streams() {
        let (width, height) = match s.intrinsics() {
            Ok(i) => (i.width(), i.height()),
            Err(_) => (0, 0),
        };
        streams.push(StreamInfo {
            kind: format!("{:?}", s.kind()).to_lowercase(),
            width,
            height,
            fps: s.framerate(),
        });
        if s.kind() == Rs2StreamKind::Depth {
            let i = s.intrinsics().map_err(|e| rs_err("reading the depth intrinsics", e))?;
            intrinsics = Some(Intrinsics {
                width: i.width(),
                height: i.height(),
                fx: i.fx() as f64,
                fy: i.fy() as f64,
                cx: i.ppx() as f64,
                cy: i.ppy() as f64,
            });
        }
    }
    let Some(intrinsics) = intrinsics else {
        return Err(HwError::Device {
            device: DEVICE.into(),
            detail: format!("{what}: no depth stream among {streams:?}"),
        });
    };
    intrinsics.validate().map_err(|e| HwError::Device {
        device: DEVICE.into(),
        detail: format!("the device reports bad depth intrinsics: {e}"),
    })?;
    let device = profile.device();
    let depth_scale_m = device
        .sensors()
        .iter()
        .find_map(|s| s.get_option(Rs2Option::DepthUnits))
        .filter(|u| u.is_finite() && *u > 0.0)
        .unwrap_or(camera.depth_scale_m as f32);
    let info = |k| device.info(k).map(|c| c.to_string_lossy().into_owned());
    let name = match (info(Rs2CameraInfo::Name), info(Rs2CameraInfo::SerialNumber)) {
        (Some(n), Some(s)) => format!("{n} (serial {s})"),
        (Some(n), None) => n,
        _ => "unnamed RealSense".into(),
    };
    Ok(Started {
        pipeline,
        intrinsics,
        depth_scale_m,
        streams,
        name,
    })
}

/// At most this many frames are taken per poll, so a flood cannot stall the caller.
const MAX_FRAMES_PER_POLL: usize = 1024;

impl RealSenseCamera {
    /// The device's name and serial number (or the recording's).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The streams of the running pipeline.
    pub fn streams(&self) -> &[StreamInfo] {
        &self.streams
    }

    /// Meters per raw depth unit, from the device (the config's value when it has none).
    pub fn depth_scale_m(&self) -> f32 {
        self.depth_scale_m
    }

    pub fn stats(&self) -> CameraStats {
        self.stats
    }

    /// The newest colour image, if colour is on.
    pub fn color(&self) -> Option<&ColorImage> {
        self.color.as_ref()
    }

    fn lost_error(&self, now_s: f64) -> HwError {
        self.dropout.error(now_s).unwrap_or(HwError::Timeout {
            device: DEVICE.into(),
            silent_s: 0.0,
        })
    }

    fn close(&mut self) {
        // Dropping stops the pipeline, which releases the USB interfaces.
        self.pipeline = None;
    }

    fn reopen(&mut self, now_s: f64) {
        self.close();
        match start(&self.ctx, &self.camera, &self.rs, &self.source) {
            Ok(s) => {
                self.pipeline = Some(s.pipeline);
                self.intrinsics = s.intrinsics;
                self.depth_scale_m = s.depth_scale_m;
                self.streams = s.streams;
                self.name = s.name;
                self.depth_stamps.reset();
                self.imu_stamps.reset();
                self.color_stamps.reset();
                self.pairing.reset();
                self.stats.reopens += 1;
                // Stamped after the (blocking) start, so the first-frame wait is not eaten by it.
                self.dropout.reopened(self.clock.now_s().max(now_s), true);
            }
            Err(_) => self.dropout.reopened(now_s, false),
        }
    }

    /// Takes every frame the pipeline has queued; returns the newest depth frame among them.
    fn drain(&mut self, now_s: f64) -> Result<Option<DepthFrame>, HwError> {
        let mut newest = None;
        for _ in 0..MAX_FRAMES_PER_POLL {
            let Some(pipeline) = self.pipeline.as_mut() else {
                break;
            };
            let Some(raw) = pipeline.poll().map_err(|e| rs_err("reading frames", e))? else {
                break;
            };
            let kind = match ffi::frame_kind(raw) {
                Ok(k) => k,
                Err(_) => {
                    ffi::release(raw);
                    self.stats.bad_frames += 1;
                    continue;
                }
            };
            // Each wrapper takes ownership of the frame and releases it when dropped; a frame
            // that cannot be wrapped is released here.
            match kind {
                FrameKind::Composite => {
                    let set = CompositeFrame::from(raw);
                    if let Some(f) = self.take_frameset(&set, now_s) {
                        newest = Some(f);
                    }
                }
                FrameKind::Single(sys::rs2_stream_RS2_STREAM_GYRO) => match GyroFrame::try_from(raw) {
                    Ok(g) => self.take_gyro(&g, now_s),
                    Err(_) => self.bad(raw),
                },
                FrameKind::Single(sys::rs2_stream_RS2_STREAM_ACCEL) => match AccelFrame::try_from(raw) {
                    Ok(a) => self.take_accel(&a),
                    Err(_) => self.bad(raw),
                },
                FrameKind::Single(sys::rs2_stream_RS2_STREAM_DEPTH) => match RsDepthFrame::try_from(raw) {
                    Ok(d) => {
                        if let Some(f) = self.take_depth(&d, now_s) {
                            newest = Some(f);
                        }
                    }
                    Err(_) => self.bad(raw),
                },
                FrameKind::Single(sys::rs2_stream_RS2_STREAM_COLOR) => match ColorFrame::try_from(raw) {
                    Ok(c) => self.take_color(&c, now_s),
                    Err(_) => self.bad(raw),
                },
                FrameKind::Single(_) => ffi::release(raw),
            }
        }
        Ok(newest)
    }

    fn bad(&mut self, raw: std::ptr::NonNull<sys::rs2_frame>) {
        ffi::release(raw);
        self.stats.bad_frames += 1;
    }

    fn take_frameset(&mut self, set: &CompositeFrame, now_s: f64) -> Option<DepthFrame> {
        for a in set.frames_of_type::<AccelFrame>() {
            self.take_accel(&a);
        }
        for g in set.frames_of_type::<GyroFrame>() {
            self.take_gyro(&g, now_s);
        }
        for c in set.frames_of_type::<ColorFrame>() {
            self.take_color(&c, now_s);
        }
        let mut newest = None;
        for d in set.frames_of_type::<RsDepthFrame>() {
            if let Some(f) = self.take_depth(&d, now_s) {
                newest = Some(f);
            }
        }
        newest
    }

    fn take_accel(&mut self, a: &AccelFrame) {
        if self.rs.imu {
            let v = imu_to_base(&self.mount, *a.acceleration());
            self.pairing.on_accel(v, &mut self.imu);
        }
    }

    fn take_gyro(&mut self, g: &GyroFrame, now_s: f64) {
        if self.rs.imu {
            let t = self.imu_stamps.map(g.timestamp(), now_s);
            let v = imu_to_base(&self.mount, *g.rotational_velocity());
            let before = self.imu.len();
            self.pairing.on_gyro(t, v, &mut self.imu);
            self.stats.imu_samples += (self.imu.len() - before) as u64;
        }
    }

    fn take_color(&mut self, c: &ColorFrame, now_s: f64) {
        if let Some(img) = color_image(c, self.color_stamps.map(c.timestamp(), now_s)) {
            self.color = Some(img);
            self.stats.color_frames += 1;
        }
    }

    fn take_depth(&mut self, d: &RsDepthFrame, now_s: f64) -> Option<DepthFrame> {
        let bytes = unsafe {
            // SAFETY: librealsense guarantees `get_data_size` bytes at `get_data` while the
            // frame lives, and `d` outlives this borrow.
            std::slice::from_raw_parts(
                d.get_data() as *const std::os::raw::c_void as *const u8,
                d.get_data_size(),
            )
        };
        match depth_image_from_z16(d.width(), d.height(), d.stride(), bytes, self.depth_scale_m) {
            Ok(image) => {
                let stamp_s = self.depth_stamps.map(d.timestamp(), now_s);
                let mut intrinsics = self.intrinsics;
                if (intrinsics.width, intrinsics.height) != (image.width(), image.height()) {
                    intrinsics = intrinsics.scaled(image.width(), image.height());
                }
                self.stats.depth_frames += 1;
                Some(DepthFrame {
                    stamp_s,
                    image,
                    intrinsics,
                    mount: self.mount,
                })
            }
            Err(_) => {
                self.stats.bad_frames += 1;
                None
            }
        }
    }
}

fn color_image(c: &ColorFrame, stamp_s: f64) -> Option<ColorImage> {
    if c.stream_profile().format() != Rs2Format::Rgb8 {
        return None;
    }
    let (w, h, stride) = (c.width(), c.height(), c.stride());
    let bytes = unsafe {
        // SAFETY: as for depth frames above.
        std::slice::from_raw_parts(
            c.get_data() as *const std::os::raw::c_void as *const u8,
            c.get_data_size(),
        )
    };
    if stride < w * 3 || bytes.len() < h.saturating_sub(1) * stride + w * 3 {
        return None;
    }
    let mut rgb = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        rgb.extend_from_slice(&bytes[row * stride..row * stride + w * 3]);
    }
    Some(ColorImage {
        stamp_s,
        width: w,
        height: h,
        rgb,
    })
}

impl DepthCamera for RealSenseCamera {
    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    fn mount(&self) -> CameraMount {
        self.mount
    }

    /// The newest depth frame since the last call. A lost camera is an error on every call until
    /// frames come back (the first call after the loss closes it; later ones reopen it when the
    /// backoff allows).
    fn poll_frame(&mut self) -> Result<Option<DepthFrame>, HwError> {
        let now = self.clock.now_s();
        match self.dropout.step(now) {
            DropoutStep::Stream => {}
            DropoutStep::JustLost(e) => {
                self.stats.dropouts += 1;
                self.close();
                return Err(e);
            }
            DropoutStep::Reopen { .. } => {
                self.reopen(now);
                if self.pipeline.is_none() {
                    return Err(self.lost_error(now));
                }
            }
            DropoutStep::Lost(e) => {
                if self.pipeline.is_none() {
                    return Err(e);
                }
                // A reopened pipeline waits for its first frame: read it below.
            }
            DropoutStep::GaveUp(e) => return Err(e),
        }
        match self.drain(now) {
            Ok(Some(frame)) => {
                self.dropout.on_frame(now);
                Ok(Some(frame))
            }
            Ok(None) => match self.dropout.state() {
                super::LinkState::Streaming { .. } => Ok(None),
                _ => Err(self.lost_error(now)),
            },
            Err(e) => {
                // The pipeline broke: close it now; the dropout machine reopens it once the
                // frame timeout has passed (and counts the dropout then).
                self.close();
                Err(e)
            }
        }
    }
}

impl Imu for RealSenseCamera {
    fn poll_imu(&mut self, out: &mut Vec<ImuSample>) -> Result<(), HwError> {
        out.append(&mut self.imu);
        Ok(())
    }
}

impl Drop for RealSenseCamera {
    fn drop(&mut self) {
        self.close();
    }
}

/// What [`probe`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeReport {
    pub name: String,
    pub streams: Vec<StreamInfo>,
    pub intrinsics: Intrinsics,
    pub depth_scale_m: f32,
    pub depth_frames: u64,
    pub imu_samples: u64,
    pub duration_s: f64,
}

impl ProbeReport {
    pub fn depth_hz(&self) -> f64 {
        self.depth_frames as f64 / self.duration_s.max(1e-9)
    }
    pub fn imu_hz(&self) -> f64 {
        self.imu_samples as f64 / self.duration_s.max(1e-9)
    }
}

/// Opens the camera, streams for `duration`, and reports what came (frame and IMU rates
/// measured on the host clock). Errors when it cannot open or no depth frame arrives.
pub fn probe(
    camera: &CameraConfig,
    rs: &RealSenseConfig,
    source: &CameraSource,
    duration: Duration,
) -> Result<ProbeReport, HwError> {
    let clock = crate::hw::dynamixel::MonotonicClock::new();
    let mut cam = open_camera(camera, rs, source, Box::new(clock))?;
    let start = Instant::now();
    let mut imu = Vec::new();
    let mut first: Option<Instant> = None;
    let mut frames = 0u64;
    let mut samples = 0u64;
    while start.elapsed() < duration {
        if cam.poll_frame()?.is_some() {
            // Rates count from the first frame, so start-up latency does not lower them.
            match first {
                None => first = Some(Instant::now()),
                Some(_) => frames += 1,
            }
        }
        imu.clear();
        cam.poll_imu(&mut imu)?;
        if first.is_some() {
            samples += imu.len() as u64;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let Some(first) = first else {
        return Err(HwError::Timeout {
            device: DEVICE.into(),
            silent_s: duration.as_secs_f64(),
        });
    };
    Ok(ProbeReport {
        name: cam.name().to_string(),
        streams: cam.streams().to_vec(),
        intrinsics: cam.intrinsics(),
        depth_scale_m: cam.depth_scale_m(),
        depth_frames: frames,
        imu_samples: samples,
        duration_s: first.elapsed().as_secs_f64(),
    })
}
