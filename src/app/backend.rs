//! The backend task: owns the robot (simulated or real) and runs it in real time.
//!
//! It publishes the newest depth frame through a `watch` channel (stale frames are simply
//! overwritten: the control loop never queues behind), streams odometry and IMU samples through a
//! bounded channel that drops on overflow (counted), and applies the newest command from the
//! control task. Safety lives here, closest to the wheels: the robot stops when the e-stop is
//! engaged, when the newest command is older than the command timeout, and when the task ends for
//! any reason (a dropped guard stops the base).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{mpsc, watch};

use crate::hw::sim::simulator::Simulator;
use crate::hw::sim::world::Cylinder;
use crate::hw::{Battery, Clock, DepthCamera, DepthFrame, DriveBase, Imu, ImuSample, VelocityCommand, WheelTicks};
use crate::nav::geom::Pose2;

/// A command with the backend-clock time it was issued.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedCommand {
    pub stamp_s: f64,
    pub cmd: VelocityCommand,
}

/// Odometry-rate data for SLAM and the control loop.
#[derive(Debug, Clone)]
pub enum SensorMsg {
    Wheels(WheelTicks),
    Imu(ImuSample),
}

/// What the simulator alone can tell (ground truth, for the console's overlays and checks).
#[derive(Debug, Clone, Default)]
pub struct SimTruth {
    pub stamp_s: f64,
    pub pose: Pose2,
    pub people: Vec<Cylinder>,
    pub contact: Option<String>,
}

/// Shared switches between tasks.
#[derive(Debug, Default)]
pub struct Shared {
    pub estop: AtomicBool,
    pub shutdown: AtomicBool,
    pub frames: AtomicU64,
    pub sensor_drops: AtomicU64,
    /// Bits of the newest battery voltage (f64), 0 = unknown.
    pub battery_v_bits: AtomicU64,
    /// Bits of the backend clock (f64 seconds).
    pub clock_s_bits: AtomicU64,
}

impl Shared {
    pub fn battery_v(&self) -> Option<f64> {
        let b = self.battery_v_bits.load(Ordering::Relaxed);
        (b != 0).then(|| f64::from_bits(b))
    }
    pub fn clock_s(&self) -> f64 {
        f64::from_bits(self.clock_s_bits.load(Ordering::Relaxed))
    }
}

/// The channels the backend writes to.
pub struct BackendOutputs {
    pub frames: watch::Sender<Option<Arc<DepthFrame>>>,
    pub sensors: mpsc::Sender<SensorMsg>,
    pub truth: watch::Sender<Arc<SimTruth>>,
}

/// How long a command stays valid before the backend stops the robot, seconds.
pub const COMMAND_TIMEOUT_S: f64 = 0.2;

/// Runs the simulator in real time until `shared.shutdown` is set. Blocking: run it on its own
/// thread (`spawn_blocking`).
pub fn run_sim_backend(
    mut sim: Simulator,
    commands: watch::Receiver<StampedCommand>,
    out: BackendOutputs,
    shared: Arc<Shared>,
) -> anyhow::Result<()> {
    let wall0 = Instant::now();
    let t0 = sim.now_s();
    let mut imu = Vec::new();
    let mut truth_next_s = 0.0;
    // Physics in slices of 5 ms of simulated time, paced to the wall clock.
    let slice_s = 0.005;
    while !shared.shutdown.load(Ordering::Relaxed) {
        let target = t0 + wall0.elapsed().as_secs_f64();
        let cmd = *commands.borrow();
        let now = sim.now_s();
        let stale = now - cmd.stamp_s > COMMAND_TIMEOUT_S;
        if shared.estop.load(Ordering::Relaxed) || stale {
            sim.stop()?;
        } else {
            sim.command(cmd.cmd)?;
        }
        if now < target {
            sim.run_until((now + slice_s).min(target + slice_s))
                .map_err(|e| anyhow::anyhow!("simulator: {e}"))?;
        } else {
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        shared.clock_s_bits.store(sim.now_s().to_bits(), Ordering::Relaxed);
        // Truth with every frame, and before it: whoever reads the frame finds the truth of
        // its moment (the overlays and the recorded true pose line up with the estimate).
        let frame = sim.poll_frame()?;
        if frame.is_some() || sim.now_s() >= truth_next_s {
            truth_next_s = sim.now_s() + 0.05;
            out.truth.send_replace(Arc::new(SimTruth {
                stamp_s: sim.now_s(),
                pose: sim.true_pose(),
                people: sim.people().to_vec(),
                contact: sim.first_contact().map(|(t, c)| format!("{c:?} at {t:.1} s")),
            }));
        }
        if let Some(frame) = frame {
            shared.frames.fetch_add(1, Ordering::Relaxed);
            out.frames.send_replace(Some(Arc::new(frame)));
        }
        if let Some(w) = sim.poll_wheels()? {
            if out.sensors.try_send(SensorMsg::Wheels(w)).is_err() {
                shared.sensor_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        imu.clear();
        sim.poll_imu(&mut imu)?;
        for s in imu.drain(..) {
            if out.sensors.try_send(SensorMsg::Imu(s)).is_err() {
                shared.sensor_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        if let Some(b) = sim.poll_battery()? {
            shared.battery_v_bits.store(b.voltage_v.to_bits(), Ordering::Relaxed);
        }
    }
    sim.stop()?;
    Ok(())
}
