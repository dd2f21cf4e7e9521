//! The Intel RealSense D435i depth camera and IMU.
//!
//! - [`RealSenseConfig`]: the camera's config section (the depth resolution and rate come from
//!   [`CameraConfig`](crate::config::CameraConfig)); [`CameraSource`] says live device or `.bag`.
//! - Plain code, built and tested without the SDK: [`depth_image_from_z16`] (raw frame bytes to
//!   our [`DepthImage`] in meters), [`imu_to_base`] (camera IMU axes to `base_link`),
//!   [`StampMapper`] (device timestamps to the backend clock), [`ImuPairing`] (separate gyro and
//!   accel streams to [`ImuSample`]s) and [`Dropout`] (the lost-camera state machine: report,
//!   reopen with bounded backoff, recover).
//! - `device` (feature `realsense`): `RealSenseCamera`, which implements
//!   [`DepthCamera`](crate::hw::DepthCamera) and [`Imu`](crate::hw::Imu) on librealsense through
//!   `realsense-rust` and `ffi`, and `probe` for `dpoom preflight`.
//!
//! Without the feature there is no camera; [`NOT_BUILT`] says how to build with it.
//! The original DPoom code read the camera through pyrealsense2 at 1280x720 (the paper's setting);
//! we default to 848x480, the D435's best depth resolution, and keep 1280x720 a config change.

#[cfg(feature = "realsense")]
pub mod device;
#[cfg(feature = "realsense")]
pub mod ffi;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::{check_range, ConfigError};
use crate::hw::{HwError, ImuSample};
use crate::nav::depth::{CameraMount, DepthImage};

/// What `realsense` names itself in errors and logs.
pub const DEVICE: &str = "realsense";

/// The RealSense section of the config. Depth width, height and rate are
/// `camera.width_px`/`height_px`/`rate_hz`; the depth scale comes from the device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealSenseConfig {
    /// Serial number of the camera to open; empty takes the first one found.
    pub serial: String,
    /// Stream the gyro and accelerometer (D435i; a D435 has none, set this false).
    pub imu: bool,
    /// Gyro rate, Hz (D435i: 200 or 400).
    pub gyro_hz: u32,
    /// Accelerometer rate, Hz (D435i: 63, 100, 200 or 250 depending on firmware).
    pub accel_hz: u32,
    /// Stream colour too (for the console's view); off by default, it costs USB bandwidth.
    pub color: bool,
    /// Colour width, pixels.
    pub color_width_px: usize,
    /// Colour height, pixels.
    pub color_height_px: usize,
    /// Colour rate, Hz.
    pub color_hz: u32,
    /// No depth frame for this long means the camera is lost, milliseconds (at 30 Hz, 500 ms is
    /// 15 missed frames: USB hiccups stay below, a pulled cable does not).
    pub frame_timeout_ms: f64,
    /// First wait before reopening a lost camera, milliseconds; doubles per failed attempt.
    pub reopen_backoff_ms: f64,
    /// Longest wait between reopen attempts, milliseconds.
    pub reopen_backoff_max_ms: f64,
    /// How long a just-opened camera may take to its first frame, milliseconds (a D435 needs a
    /// few hundred ms after start; playback more on a loaded machine).
    pub first_frame_timeout_ms: f64,
    /// Reopen attempts before giving up (the camera then stays failed until restart).
    pub max_reopen_attempts: u32,
}

impl Default for RealSenseConfig {
    fn default() -> Self {
        Self {
            serial: String::new(),
            imu: true,
            gyro_hz: 200,
            accel_hz: 63,
            color: false,
            color_width_px: 640,
            color_height_px: 480,
            color_hz: 30,
            frame_timeout_ms: 500.0,
            reopen_backoff_ms: 250.0,
            reopen_backoff_max_ms: 4000.0,
            first_frame_timeout_ms: 3000.0,
            max_reopen_attempts: 40,
        }
    }
}

impl RealSenseConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &str, value: String, rule: &str| ConfigError::Invalid {
            key: key.into(),
            value,
            rule: rule.into(),
        };
        if self.imu {
            check_range("realsense.gyro_hz", self.gyro_hz as f64, 1.0, 1000.0)?;
            check_range("realsense.accel_hz", self.accel_hz as f64, 1.0, 1000.0)?;
        }
        if self.color {
            check_range("realsense.color_width_px", self.color_width_px as f64, 8.0, 4096.0)?;
            check_range("realsense.color_height_px", self.color_height_px as f64, 8.0, 4096.0)?;
            check_range("realsense.color_hz", self.color_hz as f64, 1.0, 240.0)?;
        }
        check_range("realsense.frame_timeout_ms", self.frame_timeout_ms, 50.0, 10_000.0)?;
        check_range("realsense.reopen_backoff_ms", self.reopen_backoff_ms, 10.0, 60_000.0)?;
        check_range(
            "realsense.reopen_backoff_max_ms",
            self.reopen_backoff_max_ms,
            self.reopen_backoff_ms,
            600_000.0,
        )?;
        check_range(
            "realsense.first_frame_timeout_ms",
            self.first_frame_timeout_ms,
            self.frame_timeout_ms,
            60_000.0,
        )?;
        if self.max_reopen_attempts == 0 {
            return Err(invalid(
                "realsense.max_reopen_attempts",
                "0".into(),
                "must be at least 1",
            ));
        }
        Ok(())
    }

    /// The lost-camera timing of this config.
    pub fn dropout(&self) -> DropoutParams {
        DropoutParams {
            frame_timeout_s: self.frame_timeout_ms / 1000.0,
            first_frame_timeout_s: self.first_frame_timeout_ms / 1000.0,
            backoff_s: self.reopen_backoff_ms / 1000.0,
            backoff_max_s: self.reopen_backoff_max_ms / 1000.0,
            max_attempts: self.max_reopen_attempts,
        }
    }
}

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSource {
    /// A connected camera (`RealSenseConfig::serial` picks one).
    Device,
    /// A `.bag` recording played back in real time by librealsense's playback device. With
    /// `repeat`, librealsense loops it, but after the first pass no longer in real time (measured
    /// with 2.56.5: 189 frames in 0.7 s of a 30 Hz recording); without, the end of the recording
    /// is a lost camera, and the reopen plays it again from the start, in real time.
    Bag { path: PathBuf, repeat: bool },
}

/// The error text of a build without the `realsense` feature.
pub const NOT_BUILT: &str = "this dpoom was built without the `realsense` feature; build it with \
     `cargo build --release --features realsense` (needs librealsense 2.56+: Intel's packages, or \
     `scripts/realsense-sdk.sh` and `eval \"$(scripts/realsense-sdk.sh --env)\"` first)";

#[cfg(feature = "realsense")]
pub use device::{open_camera, probe, ProbeReport, RealSenseCamera};

/// Why a raw frame could not be turned into an image.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FrameError {
    #[error("depth frame {width}x{height} with stride {stride} B needs {needed} B but holds {len} B")]
    TooShort {
        width: usize,
        height: usize,
        stride: usize,
        needed: usize,
        len: usize,
    },
    #[error("depth frame stride {stride} B is less than a row of {width} Z16 pixels")]
    BadStride { width: usize, stride: usize },
    #[error("depth scale {0} m/unit is not a positive number")]
    BadScale(f32),
}

impl FrameError {
    pub fn into_hw(self) -> HwError {
        HwError::Protocol {
            device: DEVICE.into(),
            detail: self.to_string(),
        }
    }
}

/// A Z16 depth frame (little-endian `u16` per pixel, rows `stride` bytes apart) in meters.
/// Zero stays zero: librealsense marks "no depth" with 0, which is [`DepthImage`]'s invalid.
pub fn depth_image_from_z16(
    width: usize,
    height: usize,
    stride: usize,
    data: &[u8],
    depth_scale_m: f32,
) -> Result<DepthImage, FrameError> {
    if !(depth_scale_m.is_finite() && depth_scale_m > 0.0) {
        return Err(FrameError::BadScale(depth_scale_m));
    }
    if stride < width * 2 {
        return Err(FrameError::BadStride { width, stride });
    }
    // The last row needs only its pixels, not the padding after them.
    let needed = if height == 0 {
        0
    } else {
        (height - 1) * stride + width * 2
    };
    if data.len() < needed {
        return Err(FrameError::TooShort {
            width,
            height,
            stride,
            needed,
            len: data.len(),
        });
    }
    let mut out = Vec::with_capacity(width * height);
    for row in 0..height {
        let bytes = &data[row * stride..row * stride + width * 2];
        out.extend(
            bytes
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]) as f32 * depth_scale_m),
        );
    }
    // Length is width * height by construction.
    DepthImage::from_vec(width, height, out).map_err(|_| FrameError::TooShort {
        width,
        height,
        stride,
        needed,
        len: data.len(),
    })
}

/// A vector in the D435i's IMU axes (librealsense reports gyro and accel in the depth camera's
/// optical axes: x right, y down, z forward) rotated into `base_link` by the camera's mount.
/// The IMU sits a few centimetres from the optical centre; for angular rate and for gravity that
/// offset does not matter, so only the rotation is applied.
pub fn imu_to_base(mount: &CameraMount, v: [f32; 3]) -> [f64; 3] {
    mount.optical_to_base_dir(v[0] as f64, v[1] as f64, v[2] as f64)
}

/// Maps device timestamps (milliseconds, any epoch) to the backend clock (seconds).
///
/// The offset `host - device` is estimated as the smallest seen (the sample that waited least in
/// USB and driver queues), allowed to creep upwards at `drift_ppm` so a device clock that runs
/// slow is followed; a jump of more than `reset_s` either way (a reopened camera, a looping
/// recording, librealsense switching clock domain) starts afresh. Stamps never go backwards.
#[derive(Debug, Clone, PartialEq)]
pub struct StampMapper {
    offset_s: Option<f64>,
    last_host_s: f64,
    last_out_s: f64,
    drift_ppm: f64,
    reset_s: f64,
}

impl Default for StampMapper {
    fn default() -> Self {
        Self::new(100.0, 0.5)
    }
}

impl StampMapper {
    pub fn new(drift_ppm: f64, reset_s: f64) -> Self {
        Self {
            offset_s: None,
            last_host_s: f64::NEG_INFINITY,
            last_out_s: f64::NEG_INFINITY,
            drift_ppm,
            reset_s,
        }
    }

    /// Forgets the offset (the next sample starts a new one).
    pub fn reset(&mut self) {
        self.offset_s = None;
    }

    /// The backend-clock time of a sample stamped `device_ms` that arrived at `host_now_s`.
    pub fn map(&mut self, device_ms: f64, host_now_s: f64) -> f64 {
        let device_s = device_ms / 1000.0;
        let observed = host_now_s - device_s;
        let offset = match self.offset_s {
            Some(o) if (observed - o).abs() <= self.reset_s => {
                let dt = (host_now_s - self.last_host_s).max(0.0);
                (o + dt * self.drift_ppm * 1e-6).min(observed)
            }
            _ => observed,
        };
        self.offset_s = Some(offset);
        self.last_host_s = self.last_host_s.max(host_now_s);
        // A stamp is never later than its arrival, nor earlier than the previous one.
        let t = (device_s + offset).min(host_now_s).max(self.last_out_s);
        self.last_out_s = t;
        t
    }
}

/// Joins the separate gyro and accelerometer streams into [`ImuSample`]s: one per gyro sample
/// (the faster stream, and the one odometry integrates), carrying the newest accelerometer
/// reading at or before it. Gyro samples before the first accel reading are held back, a few at
/// most, and released with it, so nothing is reported with a made-up acceleration.
#[derive(Debug, Clone, Default)]
pub struct ImuPairing {
    accel: Option<[f64; 3]>,
    waiting: Vec<(f64, [f64; 3])>,
}

/// How many gyro samples wait for the first accel reading before the oldest are dropped.
const MAX_WAITING_GYRO: usize = 64;

impl ImuPairing {
    pub fn on_accel(&mut self, accel_mps2: [f64; 3], out: &mut Vec<ImuSample>) {
        self.accel = Some(accel_mps2);
        for (stamp_s, gyro_radps) in self.waiting.drain(..) {
            out.push(ImuSample {
                stamp_s,
                gyro_radps,
                accel_mps2,
            });
        }
    }

    pub fn on_gyro(&mut self, stamp_s: f64, gyro_radps: [f64; 3], out: &mut Vec<ImuSample>) {
        match self.accel {
            Some(accel_mps2) => out.push(ImuSample {
                stamp_s,
                gyro_radps,
                accel_mps2,
            }),
            None => {
                if self.waiting.len() == MAX_WAITING_GYRO {
                    self.waiting.remove(0);
                }
                self.waiting.push((stamp_s, gyro_radps));
            }
        }
    }

    /// Forgets the held accel reading (after a reopen, it may be stale).
    pub fn reset(&mut self) {
        self.accel = None;
        self.waiting.clear();
    }
}

/// Timing of [`Dropout`], seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DropoutParams {
    pub frame_timeout_s: f64,
    /// Allowed wait for the first frame after an open or reopen.
    pub first_frame_timeout_s: f64,
    pub backoff_s: f64,
    pub backoff_max_s: f64,
    pub max_attempts: u32,
}

/// Where the camera link stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkState {
    /// Frames arrive; the newest came at `last_frame_s`.
    Streaming { last_frame_s: f64 },
    /// No frame since `since_s`; `attempts` reopens failed so far; the next is due at
    /// `next_try_s`, or, when `opened_s` is set, a reopen succeeded then and its first frame is
    /// awaited until `opened_s + frame_timeout_s`.
    Lost {
        since_s: f64,
        attempts: u32,
        next_try_s: f64,
        opened_s: Option<f64>,
    },
    /// Every reopen failed; the camera stays down.
    GaveUp { since_s: f64, attempts: u32 },
}

/// What the camera should do now.
#[derive(Debug, Clone, PartialEq)]
pub enum DropoutStep {
    /// Read frames as usual.
    Stream,
    /// The camera has just been found lost: report it (once), stop the robot, close it.
    JustLost(HwError),
    /// Still lost, nothing to do yet; the error says for how long.
    Lost(HwError),
    /// Close and reopen the camera now, then call [`Dropout::reopened`].
    Reopen { attempt: u32 },
    /// Given up; the error says after how many attempts.
    GaveUp(HwError),
}

/// The lost-camera state machine: a camera that sends no frame for `frame_timeout_s` (for
/// `first_frame_timeout_s` after it was opened) is lost; it is reopened at once, then after
/// `backoff_s`, doubling up to `backoff_max_s`, at most `max_attempts` times; a reopen counts as
/// failed when it errors or when its first frame does not come within `first_frame_timeout_s`.
/// Any frame brings it back to streaming.
#[derive(Debug, Clone, PartialEq)]
pub struct Dropout {
    params: DropoutParams,
    state: LinkState,
    /// No frame yet since the camera was opened.
    awaiting_first: bool,
}

impl Dropout {
    /// Streaming from `now_s` (the first frame is due within `frame_timeout_s`).
    pub fn new(params: DropoutParams, now_s: f64) -> Self {
        Self {
            params,
            state: LinkState::Streaming { last_frame_s: now_s },
            awaiting_first: true,
        }
    }

    pub fn state(&self) -> LinkState {
        self.state
    }

    pub fn is_streaming(&self) -> bool {
        matches!(self.state, LinkState::Streaming { .. })
    }

    /// The error a lost camera reports at `now_s`; `None` while streaming.
    pub fn error(&self, now_s: f64) -> Option<HwError> {
        match self.state {
            LinkState::Streaming { .. } => None,
            LinkState::Lost { since_s, .. } => Some(Self::lost_error(since_s, now_s)),
            LinkState::GaveUp { .. } => match self.clone().step(now_s) {
                DropoutStep::GaveUp(e) => Some(e),
                _ => None,
            },
        }
    }

    /// A frame arrived. Returns `true` when it ends a dropout.
    pub fn on_frame(&mut self, now_s: f64) -> bool {
        let recovered = !self.is_streaming();
        self.state = LinkState::Streaming { last_frame_s: now_s };
        self.awaiting_first = false;
        recovered
    }

    fn backoff(&self, failed: u32) -> f64 {
        let exp = failed.saturating_sub(1).min(30) as i32;
        (self.params.backoff_s * 2f64.powi(exp)).min(self.params.backoff_max_s)
    }

    fn lost_error(since_s: f64, now_s: f64) -> HwError {
        HwError::Timeout {
            device: DEVICE.into(),
            silent_s: (now_s - since_s).max(0.0),
        }
    }

    /// Advances the machine to `now_s` and says what to do.
    pub fn step(&mut self, now_s: f64) -> DropoutStep {
        match self.state {
            LinkState::Streaming { last_frame_s } => {
                let timeout = if self.awaiting_first {
                    self.params.first_frame_timeout_s
                } else {
                    self.params.frame_timeout_s
                };
                if now_s - last_frame_s <= timeout {
                    return DropoutStep::Stream;
                }
                self.state = LinkState::Lost {
                    since_s: last_frame_s,
                    attempts: 0,
                    next_try_s: now_s,
                    opened_s: None,
                };
                DropoutStep::JustLost(Self::lost_error(last_frame_s, now_s))
            }
            LinkState::Lost {
                since_s,
                attempts,
                next_try_s,
                opened_s,
            } => {
                if let Some(t) = opened_s {
                    if now_s - t <= self.params.first_frame_timeout_s {
                        return DropoutStep::Lost(Self::lost_error(since_s, now_s));
                    }
                    // The reopened camera sent nothing: that attempt failed too, when its wait
                    // ran out.
                    self.reopened(t + self.params.first_frame_timeout_s, false);
                    return self.step(now_s);
                }
                if now_s < next_try_s {
                    return DropoutStep::Lost(Self::lost_error(since_s, now_s));
                }
                if attempts >= self.params.max_attempts {
                    self.state = LinkState::GaveUp { since_s, attempts };
                    return self.step(now_s);
                }
                DropoutStep::Reopen { attempt: attempts + 1 }
            }
            LinkState::GaveUp { since_s, attempts } => DropoutStep::GaveUp(HwError::Disconnected {
                device: DEVICE.into(),
                detail: format!(
                    "no frame for {:.1} s; gave up after {attempts} reopen attempts",
                    now_s - since_s
                ),
            }),
        }
    }

    /// The outcome of the reopen that [`step`](Self::step) asked for, at `now_s`.
    pub fn reopened(&mut self, now_s: f64, ok: bool) {
        if let LinkState::Lost { since_s, attempts, .. } = self.state {
            self.state = if ok {
                LinkState::Lost {
                    since_s,
                    attempts,
                    next_try_s: now_s,
                    opened_s: Some(now_s),
                }
            } else {
                let failed = attempts + 1;
                LinkState::Lost {
                    since_s,
                    attempts: failed,
                    next_try_s: now_s + self.backoff(failed),
                    opened_s: None,
                }
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn z16(values: &[u16]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn z16_becomes_meters_with_zero_kept_invalid_and_row_padding_skipped() {
        // 3x2 image, rows padded to 8 bytes (2 bytes of padding, filled with junk).
        let mut data = z16(&[0, 1000, 2500]);
        data.extend([0xAB, 0xCD]);
        data.extend(z16(&[65535, 1, 0]));
        let img = depth_image_from_z16(3, 2, 8, &data, 0.001).unwrap();
        assert_eq!(img.width(), 3);
        assert_eq!(img.height(), 2);
        assert_eq!(img.get_m(0, 0), None);
        assert_eq!(img.get_m(1, 0), Some(1.0));
        assert_eq!(img.get_m(2, 0), Some(2.5));
        assert!((img.get_m(0, 1).unwrap() - 65.535).abs() < 1e-4);
        assert_eq!(img.get_m(1, 1), Some(0.001));
        assert_eq!(img.get_m(2, 1), None);
    }

    #[test]
    fn short_frames_bad_strides_and_bad_scales_are_errors_naming_the_numbers() {
        let data = z16(&[1, 2, 3, 4, 5]);
        let e = depth_image_from_z16(3, 2, 6, &data, 0.001).unwrap_err();
        assert_eq!(
            e,
            FrameError::TooShort {
                width: 3,
                height: 2,
                stride: 6,
                needed: 12,
                len: 10
            }
        );
        assert!(e.to_string().contains("needs 12 B but holds 10 B"), "{e}");
        assert_eq!(
            depth_image_from_z16(3, 2, 4, &data, 0.001).unwrap_err(),
            FrameError::BadStride { width: 3, stride: 4 }
        );
        assert_eq!(
            depth_image_from_z16(2, 2, 4, &data, 0.0).unwrap_err(),
            FrameError::BadScale(0.0)
        );
        assert!(matches!(
            depth_image_from_z16(2, 2, 4, &data, f32::NAN).unwrap_err(),
            FrameError::BadScale(_)
        ));
        // Exactly enough: the last row needs no padding.
        assert!(depth_image_from_z16(2, 2, 6, &z16(&[1, 2, 0, 3, 4]), 0.001).is_ok());
        let hw = e.into_hw();
        assert!(matches!(hw, HwError::Protocol { ref device, .. } if device == DEVICE));
    }

    #[test]
    fn imu_of_a_level_camera_turning_left_reads_yaw_up_and_gravity_up_in_base_link() {
        let level = CameraMount {
            height_m: 0.126,
            forward_m: 0.076,
            lateral_m: 0.0,
            pitch_down_rad: 0.0,
        };
        // A D435i at rest reads the specific force "up", which is -y in its axes.
        assert_eq!(imu_to_base(&level, [0.0, -9.81, 0.0]), [0.0, 0.0, 9.81f32 as f64]);
        // Turning left (counter-clockwise seen from above) is a negative rate about y (down).
        assert_eq!(imu_to_base(&level, [0.0, -0.5, 0.0]), [0.0, 0.0, 0.5]);
        // Rolling right (about the optical z axis) is a rate about base x.
        assert_eq!(imu_to_base(&level, [0.0, 0.0, 0.25]), [0.25, 0.0, 0.0]);
        // Pitched down 90 degrees (looking at the floor), gravity reads along optical -z.
        let down = CameraMount {
            pitch_down_rad: std::f64::consts::FRAC_PI_2,
            ..level
        };
        let g = imu_to_base(&down, [0.0, 0.0, -9.81]);
        assert!(
            g[0].abs() < 1e-9 && g[1].abs() < 1e-9 && (g[2] - 9.81).abs() < 1e-5,
            "{g:?}"
        );
    }

    #[test]
    fn stamps_take_the_least_delayed_offset_and_restart_after_a_jump() {
        let mut m = StampMapper::new(0.0, 0.5);
        // Device epoch 1000 s; arrivals 10 ms, then 2 ms, then 30 ms after capture.
        assert!((m.map(1_000_000.0, 5.010) - 5.010).abs() < 1e-9);
        assert!((m.map(1_000_100.0, 5.102) - 5.102).abs() < 1e-9);
        // The 2 ms-late sample set the offset: a 30 ms-late sample is stamped at capture + 2 ms.
        assert!((m.map(1_000_200.0, 5.230) - 5.202).abs() < 1e-9);
        // A jump of less than reset_s is taken as delay: clamped, never back in time.
        assert!((m.map(1_000_050.0, 5.240) - 5.202).abs() < 1e-9);
        // The recording looped (device time back by 2 s): a new offset.
        let t = m.map(998_000.0, 5.300);
        assert!((t - 5.300).abs() < 1e-9, "{t}");
        let t2 = m.map(998_033.0, 5.333);
        assert!((t2 - 5.333).abs() < 1e-9, "{t2}");
    }

    #[test]
    fn stamps_follow_a_slow_device_clock_within_the_drift_allowance() {
        // The device clock loses 50 ppm; the mapper allows 100 ppm of creep.
        let mut m = StampMapper::new(100.0, 0.5);
        let mut worst: f64 = 0.0;
        for k in 0..=3600 {
            let host = k as f64 * 1.0 + 0.001;
            let device_ms = k as f64 * 1000.0 * (1.0 - 50e-6);
            let t = m.map(device_ms, host);
            worst = worst.max(host - 0.001 - t);
        }
        // Without the creep the error would reach 50 ppm * 3600 s = 180 ms.
        assert!(worst < 0.002, "lag grew to {worst} s");
    }

    proptest! {
        #[test]
        fn mapped_stamps_never_go_backwards_nor_beyond_arrival(
            steps in proptest::collection::vec((0.0f64..50.0, 0.0f64..60.0, -300.0f64..300.0), 1..60)
        ) {
            let mut m = StampMapper::default();
            let mut host = 10.0;
            let mut dev_ms = 1e6;
            let mut last = f64::NEG_INFINITY;
            for (dt_ms, delay_ms, jitter_ms) in steps {
                host += dt_ms / 1000.0 + delay_ms / 1000.0;
                dev_ms += dt_ms + jitter_ms;
                let t = m.map(dev_ms, host);
                prop_assert!(t >= last);
                prop_assert!(t <= host);
                last = t;
            }
        }
    }

    #[test]
    fn gyro_is_paired_with_the_newest_accel_and_waits_for_the_first() {
        let mut p = ImuPairing::default();
        let mut out = Vec::new();
        p.on_gyro(0.000, [0.0, 0.0, 0.1], &mut out);
        p.on_gyro(0.005, [0.0, 0.0, 0.2], &mut out);
        assert!(out.is_empty(), "no accel yet");
        p.on_accel([0.0, 0.0, 9.8], &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].stamp_s, 0.0);
        assert_eq!(out[1].gyro_radps, [0.0, 0.0, 0.2]);
        assert!(out.iter().all(|s| s.accel_mps2 == [0.0, 0.0, 9.8]));
        p.on_accel([0.1, 0.0, 9.7], &mut out);
        p.on_gyro(0.010, [0.0, 0.0, 0.3], &mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(out[2].accel_mps2, [0.1, 0.0, 9.7]);
        p.reset();
        p.on_gyro(0.015, [0.0; 3], &mut out);
        assert_eq!(out.len(), 3, "after a reset the old accel is not reused");
        for k in 0..(MAX_WAITING_GYRO + 10) {
            p.on_gyro(1.0 + k as f64, [0.0; 3], &mut out);
        }
        p.on_accel([0.0; 3], &mut out);
        assert_eq!(out.len(), 3 + MAX_WAITING_GYRO, "the wait list is bounded");
        assert_eq!(out.last().unwrap().stamp_s, 1.0 + (MAX_WAITING_GYRO + 9) as f64);
    }

    fn params() -> DropoutParams {
        DropoutParams {
            frame_timeout_s: 0.5,
            first_frame_timeout_s: 0.5,
            backoff_s: 0.25,
            backoff_max_s: 1.0,
            max_attempts: 4,
        }
    }

    #[test]
    fn a_silent_camera_is_lost_once_then_reopened_with_doubling_bounded_backoff_then_given_up() {
        let mut d = Dropout::new(params(), 0.0);
        assert_eq!(d.step(0.4), DropoutStep::Stream);
        d.on_frame(0.4);
        assert_eq!(d.step(0.9), DropoutStep::Stream);
        match d.step(0.95) {
            DropoutStep::JustLost(HwError::Timeout { device, silent_s }) => {
                assert_eq!(device, DEVICE);
                assert!((silent_s - 0.55).abs() < 1e-9);
            }
            other => panic!("{other:?}"),
        }
        // Reported once; the first reopen is due at once.
        assert_eq!(d.step(0.95), DropoutStep::Reopen { attempt: 1 });
        d.reopened(0.95, false);
        // Failed attempt k waits 0.25 * 2^(k-1), capped at 1 s: 0.25, 0.5, 1.0, ...
        let mut t = 0.95;
        for (attempt, wait) in [(2, 0.25), (3, 0.5), (4, 1.0)] {
            assert!(
                matches!(d.step(t + wait - 0.01), DropoutStep::Lost(_)),
                "attempt {attempt}"
            );
            t += wait;
            assert_eq!(d.step(t), DropoutStep::Reopen { attempt });
            d.reopened(t, false);
        }
        match d.step(t + 1.0) {
            DropoutStep::GaveUp(HwError::Disconnected { detail, .. }) => {
                assert!(detail.contains("gave up after 4 reopen attempts"), "{detail}");
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(d.step(t + 100.0), DropoutStep::GaveUp(_)));
    }

    #[test]
    fn a_just_opened_camera_gets_the_longer_first_frame_timeout_then_the_short_one() {
        let p = DropoutParams {
            first_frame_timeout_s: 2.0,
            ..params()
        };
        let mut d = Dropout::new(p, 0.0);
        assert_eq!(d.step(1.9), DropoutStep::Stream, "start-up grace");
        d.on_frame(1.9);
        assert_eq!(d.step(2.4), DropoutStep::Stream);
        assert!(
            matches!(d.step(2.41), DropoutStep::JustLost(_)),
            "then the frame timeout"
        );
        let mut d = Dropout::new(p, 0.0);
        assert!(
            matches!(d.step(2.01), DropoutStep::JustLost(_)),
            "no first frame at all"
        );
        // After a reopen the first frame gets the grace too.
        assert_eq!(d.step(2.01), DropoutStep::Reopen { attempt: 1 });
        d.reopened(2.1, true);
        assert!(matches!(d.step(4.0), DropoutStep::Lost(_)));
        assert!(
            matches!(d.step(4.2), DropoutStep::Lost(_)),
            "wait expired at 4.1: failed"
        );
        assert_eq!(d.step(4.36), DropoutStep::Reopen { attempt: 2 });
    }

    #[test]
    fn a_reopen_without_a_first_frame_counts_as_failed_and_a_frame_recovers() {
        let mut d = Dropout::new(params(), 0.0);
        assert!(matches!(d.step(0.6), DropoutStep::JustLost(_)));
        assert_eq!(d.step(0.6), DropoutStep::Reopen { attempt: 1 });
        d.reopened(0.7, true);
        // Waiting for the reopened camera's first frame: no new reopen yet.
        assert!(matches!(d.step(1.1), DropoutStep::Lost(HwError::Timeout { .. })));
        // None came within the frame timeout: attempt 1 failed, attempt 2 waits 0.25 s.
        assert!(matches!(d.step(1.3), DropoutStep::Lost(_)));
        match d.state() {
            LinkState::Lost {
                since_s,
                attempts: 1,
                next_try_s,
                opened_s: None,
            } => {
                assert_eq!(since_s, 0.0);
                assert!((next_try_s - 1.45).abs() < 1e-9, "{next_try_s}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(d.step(1.45), DropoutStep::Reopen { attempt: 2 });
        d.reopened(1.5, true);
        assert!(d.on_frame(1.55), "the first frame ends the dropout");
        assert!(d.is_streaming());
        assert!(!d.on_frame(1.6));
        assert_eq!(d.step(2.0), DropoutStep::Stream);
    }

    #[test]
    fn config_defaults_validate_and_bad_values_name_their_key() {
        let c = RealSenseConfig::default();
        c.validate().unwrap();
        let d = c.dropout();
        assert_eq!(d.frame_timeout_s, 0.5);
        assert_eq!(d.max_attempts, 40);
        let bad = RealSenseConfig {
            reopen_backoff_max_ms: 100.0,
            ..Default::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("realsense.reopen_backoff_max_ms"));
        let bad = RealSenseConfig {
            max_reopen_attempts: 0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("max_reopen_attempts"));
        let parsed: RealSenseConfig = toml::from_str("imu = false\nframe_timeout_ms = 300.0").unwrap();
        assert!(!parsed.imu);
        assert_eq!(parsed.gyro_hz, 200);
        assert!(toml::from_str::<RealSenseConfig>("fps = 30").is_err());
    }
}
