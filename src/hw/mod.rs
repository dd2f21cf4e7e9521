//! Every boundary with the world: one trait per sensor or actuator.
//!
//! The simulator ([`sim`]) implements all of them and is the default backend; hardware
//! implementations live beside it behind cargo features. Timestamps are seconds on the backend's
//! clock ([`Clock`]): simulated time for the simulator, monotonic time for hardware.

pub mod dynamixel;
pub mod realsense;
pub mod sim;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};

/// A hardware fault. Any of these stops the robot.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum HwError {
    #[error("{device} disconnected: {detail}")]
    Disconnected { device: String, detail: String },
    #[error("{device} sent nothing for {silent_s:.3} s")]
    Timeout { device: String, silent_s: f64 },
    #[error("{device} protocol error: {detail}")]
    Protocol { device: String, detail: String },
    #[error("{device} reports a hardware error: {detail}")]
    Device { device: String, detail: String },
}

/// One depth frame with the camera model it was taken with.
#[derive(Debug, Clone)]
pub struct DepthFrame {
    pub stamp_s: f64,
    pub image: DepthImage,
    pub intrinsics: Intrinsics,
    pub mount: CameraMount,
}

/// Cumulative wheel encoder counts (multi-turn, never wrapped).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WheelTicks {
    pub stamp_s: f64,
    pub left_ticks: i64,
    pub right_ticks: i64,
}

/// An IMU sample in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    pub stamp_s: f64,
    pub gyro_radps: [f64; 3],
    pub accel_mps2: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BatteryState {
    pub stamp_s: f64,
    pub voltage_v: f64,
}

/// A body velocity command in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VelocityCommand {
    pub linear_mps: f64,
    pub angular_radps: f64,
}

impl VelocityCommand {
    pub const STOP: VelocityCommand = VelocityCommand {
        linear_mps: 0.0,
        angular_radps: 0.0,
    };

    pub fn new(linear_mps: f64, angular_radps: f64) -> Self {
        Self {
            linear_mps,
            angular_radps,
        }
    }
}

/// The backend's time source.
pub trait Clock {
    fn now_s(&self) -> f64;
}

/// A depth camera.
pub trait DepthCamera {
    fn intrinsics(&self) -> Intrinsics;
    fn mount(&self) -> CameraMount;
    /// The newest frame since the last call, if any.
    fn poll_frame(&mut self) -> Result<Option<DepthFrame>, HwError>;
}

/// A differential drive base with wheel encoders.
pub trait DriveBase {
    /// Sets the velocity the base should track until the next command.
    fn command(&mut self, cmd: VelocityCommand) -> Result<(), HwError>;
    /// Stops the wheels now.
    fn stop(&mut self) -> Result<(), HwError>;
    /// The newest encoder reading since the last call, if any.
    fn poll_wheels(&mut self) -> Result<Option<WheelTicks>, HwError>;
    /// Encoder ticks per wheel revolution.
    fn ticks_per_rev(&self) -> f64;
}

/// A gyro (and accelerometer).
pub trait Imu {
    /// Appends every sample since the last call.
    fn poll_imu(&mut self, out: &mut Vec<ImuSample>) -> Result<(), HwError>;
}

/// The battery voltage.
pub trait Battery {
    fn poll_battery(&mut self) -> Result<Option<BatteryState>, HwError>;
}
