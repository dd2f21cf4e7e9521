//! The simulator backend: the robot body, the crowd and the depth camera on one simulated clock.
//!
//! [`Simulator::step`] advances physics by one tick (`1 / physics_hz`). Sensors sample on their
//! own schedules (camera at its frame rate, wheels and IMU at theirs) and are read through the
//! same [`crate::hw`] traits the hardware backends implement. Every random draw comes from RNG
//! streams seeded from `sim.seed`, one per subsystem, so a seed reproduces a run bit for bit and
//! changing, say, the camera noise does not reshuffle the people.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{check_count, check_range, Config, ConfigError};
use crate::hw::{
    Battery, BatteryState, Clock, DepthCamera, DepthFrame, DriveBase, HwError, Imu, ImuSample, VelocityCommand,
    WheelTicks,
};
use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::geom::{Pose2, Vector2};
use crate::nav::orca::OrcaError;

use super::collide::{clearance_m, footprint_contact, Contact, Footprint};
use super::crowd::{Crowd, PeopleConfig, PersonSpec};
use super::render::{DepthNoise, DepthRenderer};
use super::robot::{sample_normal, BatteryConfig, RobotBody, RobotNoiseConfig};
use super::world::{Cylinder, World};

/// Simulator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Master seed: the same seed gives the same run.
    pub seed: u64,
    /// The world: `building` (procedural), `room` (a furnished room), `empty`, a map_server
    /// `.yaml` file (walls extruded from the map) or a Gazebo `.world` file.
    pub world: String,
    /// How many people walk in the world (ignored where a scenario places its own).
    pub people_count: usize,
    pub people: PeopleConfig,
    /// Physics rate, Hz.
    pub physics_hz: f64,
    /// Wheel encoder read-out rate, Hz (a Dynamixel Sync Read loop).
    pub wheel_hz: f64,
    pub imu_hz: f64,
    pub battery_hz: f64,
    /// The base stops when no command arrived for this long, seconds (a motor-side watchdog).
    pub command_timeout_s: f64,
    pub noise: RobotNoiseConfig,
    pub depth_noise: DepthNoise,
    pub battery: BatteryConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            world: "building".into(),
            people_count: 3,
            people: PeopleConfig::default(),
            physics_hz: 200.0,
            wheel_hz: 50.0,
            imu_hz: 200.0,
            battery_hz: 2.0,
            command_timeout_s: 0.5,
            noise: RobotNoiseConfig::default(),
            depth_noise: DepthNoise::default(),
            battery: BatteryConfig::default(),
        }
    }
}

impl SimConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_count("sim.people_count", self.people_count, 0, 200)?;
        self.people.validate()?;
        check_range("sim.physics_hz", self.physics_hz, 20.0, 5000.0)?;
        check_range("sim.wheel_hz", self.wheel_hz, 1.0, self.physics_hz)?;
        check_range("sim.imu_hz", self.imu_hz, 1.0, self.physics_hz)?;
        check_range("sim.battery_hz", self.battery_hz, 0.01, 100.0)?;
        check_range("sim.command_timeout_s", self.command_timeout_s, 0.01, 60.0)?;
        self.noise.validate()?;
        self.depth_noise.validate()?;
        self.battery.validate()?;
        Ok(())
    }
}

/// A world with where the robot starts and who walks in it.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub world: World,
    pub start: Pose2,
    pub people: Vec<PersonSpec>,
    /// A suggested goal (benchmarks, demos).
    pub goal: Option<Pose2>,
}

/// Counters of what the simulator did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimStats {
    pub frames_rendered: u64,
    /// Frames replaced before anyone read them.
    pub frames_dropped: u64,
    pub steps: u64,
}

/// The simulated robot, its world and its sensors.
pub struct Simulator {
    robot_cfg: crate::config::RobotConfig,
    camera_cfg: crate::config::CameraConfig,
    sim_cfg: SimConfig,
    world: World,
    footprint: Footprint,
    body: RobotBody,
    crowd: Crowd,
    people: Vec<Cylinder>,
    renderer: DepthRenderer,
    intrinsics: Intrinsics,
    mount: CameraMount,
    rng_body: ChaCha8Rng,
    rng_camera: ChaCha8Rng,
    rng_imu: ChaCha8Rng,
    time_s: f64,
    step_index: u64,
    dt_s: f64,
    next_frame_s: f64,
    next_wheel_s: f64,
    next_imu_s: f64,
    next_battery_s: f64,
    pending_frame: Option<DepthFrame>,
    pending_wheels: Option<WheelTicks>,
    pending_imu: Vec<ImuSample>,
    pending_battery: Option<BatteryState>,
    command: VelocityCommand,
    command_stamp_s: f64,
    /// When set, frames carry only these pixels (see [`Simulator::set_depth_pixels`]).
    depth_pixels: Option<Vec<u32>>,
    /// Bumped by every [`Simulator::set_depth_pixels`].
    depth_pixels_gen: u64,
    /// A consumed frame's image handed back for the next frame, and whether everything outside
    /// the current pixel list is known to be invalid in it.
    spare_image: Option<(DepthImage, bool)>,
    /// (buffer address, pixel-list generation) of the last sparse frames handed out, so a
    /// recycled image is known clean outside the list without clearing 1.6 MB per frame.
    issued_sparse: [(usize, u64); 2],
    first_contact: Option<(f64, Contact)>,
    stats: SimStats,
}

impl Simulator {
    pub fn new(cfg: &Config, scenario: Scenario) -> Result<Self, OrcaError> {
        let sim_cfg = cfg.sim.clone();
        let dt_s = 1.0 / sim_cfg.physics_hz;
        let crowd = Crowd::new(
            &scenario.world,
            &scenario.people,
            &sim_cfg.people,
            cfg.robot.circumscribed_radius_m(),
            dt_s,
        )?;
        let intrinsics = cfg.camera.intrinsics();
        let mount = cfg.camera.mount();
        let mut noise = sim_cfg.depth_noise.clone();
        noise.min_range_m = cfg.camera.min_range_m;
        noise.max_range_m = cfg.camera.max_range_m;
        let renderer = DepthRenderer::new(intrinsics, mount, noise);
        let seed = sim_cfg.seed;
        let mut people = Vec::new();
        crowd.cylinders(&mut people);
        Ok(Self {
            footprint: Footprint::from_config(&cfg.robot),
            body: RobotBody::new(scenario.start, &sim_cfg.battery),
            robot_cfg: cfg.robot.clone(),
            camera_cfg: cfg.camera.clone(),
            world: scenario.world,
            crowd,
            people,
            renderer,
            intrinsics,
            mount,
            rng_body: ChaCha8Rng::seed_from_u64(seed ^ 0xB0D1),
            rng_camera: ChaCha8Rng::seed_from_u64(seed ^ 0xCA3E),
            rng_imu: ChaCha8Rng::seed_from_u64(seed ^ 0x13E5),
            time_s: 0.0,
            step_index: 0,
            dt_s,
            next_frame_s: 0.0,
            next_wheel_s: 0.0,
            next_imu_s: 0.0,
            next_battery_s: 0.0,
            pending_frame: None,
            pending_wheels: None,
            pending_imu: Vec::new(),
            pending_battery: None,
            command: VelocityCommand::STOP,
            command_stamp_s: f64::NEG_INFINITY,
            depth_pixels: None,
            depth_pixels_gen: 1,
            spare_image: None,
            issued_sparse: [(0, 0); 2],
            first_contact: None,
            stats: SimStats::default(),
            sim_cfg,
        })
    }

    /// One physics tick.
    pub fn step(&mut self) -> Result<(), OrcaError> {
        let cmd = if self.time_s - self.command_stamp_s <= self.sim_cfg.command_timeout_s {
            self.command
        } else {
            VelocityCommand::STOP
        };
        self.body.set_command(cmd, &self.robot_cfg);
        self.body.step(
            self.dt_s,
            &self.robot_cfg,
            &self.sim_cfg.noise,
            &self.sim_cfg.battery,
            &mut self.rng_body,
        );
        let v = self.body.velocity(&self.robot_cfg);
        let (s, c) = self.body.pose.yaw_rad.sin_cos();
        self.crowd
            .step(self.body.pose, Vector2::new(c * v.linear_mps, s * v.linear_mps))?;
        self.crowd.cylinders(&mut self.people);
        self.step_index += 1;
        self.stats.steps += 1;
        // Time as an integer count of ticks: no drift over long runs.
        self.time_s = self.step_index as f64 * self.dt_s;
        if self.first_contact.is_none() {
            if let Some(contact) = footprint_contact(
                &self.world,
                &self.people,
                self.body.pose,
                &self.footprint,
                self.robot_cfg.wheel_separation_m,
                self.robot_cfg.max_step_m,
                self.robot_cfg.height_m,
            ) {
                self.first_contact = Some((self.time_s, contact));
            }
        }
        self.sample_sensors();
        Ok(())
    }

    fn sample_sensors(&mut self) {
        let t = self.time_s;
        let eps = 1e-9;
        if t + eps >= self.next_imu_s {
            self.next_imu_s += 1.0 / self.sim_cfg.imu_hz;
            let n = &self.sim_cfg.noise;
            let gz =
                self.body.yaw_rate_radps + n.gyro_bias_radps + sample_normal(&mut self.rng_imu, n.gyro_noise_radps);
            let ax = self.body.accel_mps2 + sample_normal(&mut self.rng_imu, n.accel_noise_mps2);
            let v = self.body.velocity(&self.robot_cfg);
            let ay = v.linear_mps * self.body.yaw_rate_radps + sample_normal(&mut self.rng_imu, n.accel_noise_mps2);
            let az = 9.80665 + sample_normal(&mut self.rng_imu, n.accel_noise_mps2);
            self.pending_imu.push(ImuSample {
                stamp_s: t,
                gyro_radps: [0.0, 0.0, gz],
                accel_mps2: [ax, ay, az],
            });
            // A reader that never drains must not grow memory without bound.
            if self.pending_imu.len() > 4096 {
                self.pending_imu.drain(..2048);
            }
        }
        if t + eps >= self.next_wheel_s {
            self.next_wheel_s += 1.0 / self.sim_cfg.wheel_hz;
            let [l, r] = self.body.encoder_ticks();
            self.pending_wheels = Some(WheelTicks {
                stamp_s: t,
                left_ticks: l,
                right_ticks: r,
            });
        }
        if t + eps >= self.next_battery_s {
            self.next_battery_s += 1.0 / self.sim_cfg.battery_hz;
            self.pending_battery = Some(BatteryState {
                stamp_s: t,
                voltage_v: self.body.battery_voltage_v(&self.sim_cfg.battery),
            });
        }
        if t + eps >= self.next_frame_s {
            self.next_frame_s += 1.0 / self.camera_cfg.rate_hz;
            let (mut image, clean_outside) = match self.pending_frame.take() {
                Some(old) => {
                    self.stats.frames_dropped += 1;
                    let clean = self.is_clean_sparse(&old.image);
                    (old.image, clean)
                }
                None => self.spare_image.take().unwrap_or_else(|| {
                    (
                        DepthImage::new_invalid(self.intrinsics.width, self.intrinsics.height),
                        true,
                    )
                }),
            };
            match &self.depth_pixels {
                Some(pixels) => {
                    if !clean_outside {
                        image.data_m_mut().fill(0.0);
                    }
                    self.renderer.render_sparse(
                        &self.world,
                        &self.people,
                        self.body.pose,
                        &mut self.rng_camera,
                        pixels,
                        &mut image,
                    );
                    self.issued_sparse = [
                        (image.data_m().as_ptr() as usize, self.depth_pixels_gen),
                        self.issued_sparse[0],
                    ];
                }
                None => self.renderer.render(
                    &self.world,
                    &self.people,
                    self.body.pose,
                    &mut self.rng_camera,
                    &mut image,
                ),
            }
            self.stats.frames_rendered += 1;
            self.pending_frame = Some(DepthFrame {
                stamp_s: t,
                image,
                intrinsics: self.intrinsics,
                mount: self.mount,
            });
        }
    }

    /// Restricts the rendered depth to these pixels (row-major indices), every other pixel
    /// invalid; `None` renders whole frames (the default). For headless runs whose only depth
    /// consumer reads a known pixel set (MORP's lane samples): about a hundred times cheaper per
    /// frame, and each listed pixel is what the full frame has there, except for the
    /// neighbourhood effects of the error model (see `DepthRenderer::render_sparse`).
    pub fn set_depth_pixels(&mut self, pixels: Option<Vec<u32>>) {
        self.depth_pixels = pixels;
        self.depth_pixels_gen += 1;
    }

    /// Whether `image` is a sparse frame of the current pixel list (so only listed pixels can
    /// be valid in it).
    fn is_clean_sparse(&self, image: &DepthImage) -> bool {
        let key = (image.data_m().as_ptr() as usize, self.depth_pixels_gen);
        self.depth_pixels.is_some() && self.issued_sparse.contains(&key)
    }

    /// Hands a consumed frame's image back so the next frame reuses its memory (a fresh
    /// 848x480 image costs an allocation and hundreds of page faults). Optional. In sparse mode
    /// a recycled frame of the current pixel list is not cleared again: only its listed pixels
    /// are rewritten, so a consumer must not write outside the list it declared.
    pub fn recycle_image(&mut self, image: DepthImage) {
        if image.width() == self.intrinsics.width && image.height() == self.intrinsics.height {
            let clean = self.is_clean_sparse(&image);
            self.spare_image = Some((image, clean));
        }
    }

    /// Steps until the simulated clock reaches (or just passes) `t_s`. Stopping half a tick
    /// early instead would never reach an event scheduled between two ticks.
    pub fn run_until(&mut self, t_s: f64) -> Result<(), OrcaError> {
        while self.time_s + 1e-9 < t_s {
            self.step()?;
        }
        Ok(())
    }

    /// When the camera takes its next frame: `run_until` this time and the frame is pending.
    /// Sensors are sampled by the physics step, so a frame due now (the first one, at t = 0)
    /// comes with the next step, not at the current instant.
    pub fn next_frame_time_s(&self) -> f64 {
        self.next_frame_s.max(self.time_s + 0.5 * self.dt_s)
    }

    pub fn time_step_s(&self) -> f64 {
        self.dt_s
    }

    /// Ground truth `world_from_base`.
    pub fn true_pose(&self) -> Pose2 {
        self.body.pose
    }

    pub fn true_velocity(&self) -> VelocityCommand {
        self.body.velocity(&self.robot_cfg)
    }

    pub fn odometer_m(&self) -> f64 {
        self.body.odometer_m
    }

    pub fn people(&self) -> &[Cylinder] {
        &self.people
    }

    pub fn people_velocities(&self) -> Vec<Vector2<f64>> {
        self.crowd.velocities()
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// The first time the robot touched something, and what.
    pub fn first_contact(&self) -> Option<(f64, Contact)> {
        self.first_contact
    }

    /// Distance from the footprint to the nearest obstacle or person, meters.
    pub fn clearance_m(&self) -> f64 {
        clearance_m(&self.world, &self.people, self.body.pose, &self.footprint)
    }

    pub fn stats(&self) -> SimStats {
        self.stats
    }

    /// Moves the robot (a "kidnapping", or a scenario reset), keeping the clock.
    pub fn teleport(&mut self, pose: Pose2) {
        self.body.pose = pose;
        self.body.wheel_speed_mps = [0.0; 2];
    }
}

impl Clock for Simulator {
    fn now_s(&self) -> f64 {
        self.time_s
    }
}

impl DepthCamera for Simulator {
    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }
    fn mount(&self) -> CameraMount {
        self.mount
    }
    fn poll_frame(&mut self) -> Result<Option<DepthFrame>, HwError> {
        Ok(self.pending_frame.take())
    }
}

impl DriveBase for Simulator {
    fn command(&mut self, cmd: VelocityCommand) -> Result<(), HwError> {
        self.command = cmd;
        self.command_stamp_s = self.time_s;
        Ok(())
    }
    fn stop(&mut self) -> Result<(), HwError> {
        self.command = VelocityCommand::STOP;
        self.command_stamp_s = self.time_s;
        self.body.set_command(VelocityCommand::STOP, &self.robot_cfg);
        Ok(())
    }
    fn poll_wheels(&mut self) -> Result<Option<WheelTicks>, HwError> {
        Ok(self.pending_wheels.take())
    }
    fn ticks_per_rev(&self) -> f64 {
        self.robot_cfg.ticks_per_rev
    }
}

impl Imu for Simulator {
    fn poll_imu(&mut self, out: &mut Vec<ImuSample>) -> Result<(), HwError> {
        out.append(&mut self.pending_imu);
        Ok(())
    }
}

impl Battery for Simulator {
    fn poll_battery(&mut self) -> Result<Option<BatteryState>, HwError> {
        Ok(self.pending_battery.take())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `run_until(next_frame_time_s())` always ends with a frame pending, the first one at
    /// t = 0 included (it comes with the first physics step), so a frame loop cannot spin.
    #[test]
    fn running_to_the_next_frame_time_yields_a_frame() {
        let mut cfg = Config::default();
        cfg.camera.width_px = 32;
        cfg.camera.height_px = 24;
        let scenario = crate::app::worlds::load_scenario_with_people("empty", 1, 0).unwrap();
        let mut sim = Simulator::new(&cfg, scenario).unwrap();
        let mut last_t = -1.0;
        for k in 0..10 {
            let t = sim.next_frame_time_s();
            assert!(t > last_t, "frame {k}: next frame time {t} did not advance");
            sim.run_until(t).unwrap();
            let frame = sim.poll_frame().unwrap();
            assert!(frame.is_some(), "frame {k}: none pending at t = {}", sim.now_s());
            last_t = t;
        }
    }
}
