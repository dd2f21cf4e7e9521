//! `dpoom preflight`: is this robot fit to drive?
//!
//! Checks, in order: the configuration, the serial port, each wheel motor (ping, model number,
//! firmware, operating mode, torque, hardware error status, input voltage), the battery voltage,
//! free disk space for logs, and the depth camera (with the `realsense` feature: opens it, streams
//! for 2 s, and checks the streams, intrinsics, depth scale and frame rate). Prints a pass/fail
//! table (or, with `--json`, one JSON object with a `checks` array of `{name, ok, detail}` and
//! `battery_v`), and [`run`] returns an error, hence a non-zero exit, when any check failed.
//!
//! Preflight only reads from the motors: it never enables torque or moves a wheel.
//! [`preflight`] does the work and returns a [`PreflightReport`]; it is what the tests call.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::config::Config;
use crate::hw::dynamixel::{self, xm430, DynamixelBus, DynamixelConfig, Port};

#[derive(Debug, Clone, clap::Args)]
pub struct PreflightArgs {
    /// Configuration file to check (default: the one the program was started with).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Serial device of the wheel motors (overrides the config).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Do not check the depth camera (e.g. on a bench without one).
    #[arg(long)]
    pub skip_camera: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Directory whose file system must have room for logs.
    #[arg(long, value_name = "DIR", default_value = "logs")]
    pub log_dir: PathBuf,
    /// Free space needed under the log directory, MiB.
    #[arg(long, value_name = "MIB", default_value_t = 1024)]
    pub min_free_mib: u64,
}

/// One line of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub name: String,
    pub ok: bool,
    pub detail: String,
}

/// Everything preflight found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PreflightReport {
    pub checks: Vec<Check>,
    /// Mean input voltage of the wheel motors, volts, when they could be read.
    pub battery_v: Option<f64>,
}

impl PreflightReport {
    pub fn all_ok(&self) -> bool {
        self.checks.iter().all(|c| c.ok)
    }

    pub fn failed(&self) -> Vec<&str> {
        self.checks.iter().filter(|c| !c.ok).map(|c| c.name.as_str()).collect()
    }

    /// The human-readable table.
    pub fn table(&self) -> String {
        let width = self.checks.iter().map(|c| c.name.len()).max().unwrap_or(0).max(5);
        let mut out = format!("{:<width$}  {:<4}  detail\n", "check", "ok");
        for c in &self.checks {
            out.push_str(&format!(
                "{:<width$}  {:<4}  {}\n",
                c.name,
                if c.ok { "PASS" } else { "FAIL" },
                c.detail
            ));
        }
        match self.battery_v {
            Some(v) => out.push_str(&format!("battery: {v:.1} V\n")),
            None => out.push_str("battery: unknown\n"),
        }
        out.push_str(if self.all_ok() {
            "preflight: PASS\n"
        } else {
            "preflight: FAIL\n"
        });
        out
    }

    fn push(&mut self, name: impl Into<String>, ok: bool, detail: impl Into<String>) {
        self.checks.push(Check {
            name: name.into(),
            ok,
            detail: detail.into(),
        });
    }
}

/// Runs preflight, prints the result, and fails when any check failed (the caller turns that
/// into a non-zero exit code).
///
/// The wheel settings come from [`DynamixelConfig::default`] until the root config carries a
/// `dynamixel` section; `--port` overrides the device either way.
pub fn run(args: &PreflightArgs, cfg: &Config) -> anyhow::Result<()> {
    let report = preflight(args, cfg, &cfg.dynamixel);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    if report.all_ok() {
        Ok(())
    } else {
        anyhow::bail!("preflight failed: {}", report.failed().join(", "))
    }
}

/// All checks; never fails itself, every problem becomes a failed check.
pub fn preflight(args: &PreflightArgs, cfg: &Config, dxl: &DynamixelConfig) -> PreflightReport {
    let mut report = PreflightReport {
        checks: Vec::new(),
        battery_v: None,
    };

    match &args.config {
        Some(path) => match Config::load(path) {
            Ok(_) => report.push("config", true, format!("{} is valid", path.display())),
            Err(e) => report.push("config", false, e.to_string()),
        },
        None => match cfg.validate() {
            Ok(()) => report.push("config", true, "valid"),
            Err(e) => report.push("config", false, e.to_string()),
        },
    }

    let mut dxl = dxl.clone();
    if let Some(p) = &args.port {
        dxl.port = p.clone();
    }
    match dxl.validate() {
        Ok(()) => report.push(
            "config: wheels",
            true,
            format!("IDs {:?} at {} bps", dxl.ids, dxl.baud_rate),
        ),
        Err(e) => report.push("config: wheels", false, e.to_string()),
    }

    match dynamixel::open_serial(&dxl) {
        Ok(port) => {
            report.push("serial port", true, format!("{} at {} bps", dxl.port, dxl.baud_rate));
            check_motors(&mut report, port, &dxl);
        }
        Err(e) => {
            report.push("serial port", false, e.to_string());
            for (w, id) in dxl.ids.iter().enumerate() {
                report.push(
                    format!("motor {} (ID {id})", WHEEL[w]),
                    false,
                    "not checked: no serial port",
                );
            }
            report.push("battery", false, "unknown: motors not reachable");
        }
    }

    check_disk(&mut report, &args.log_dir, args.min_free_mib);
    check_camera(&mut report, args.skip_camera, cfg);
    report
}

const WHEEL: [&str; 2] = ["left", "right"];

/// Pings and reads each motor through `port`; adds one check per motor and the battery check.
pub fn check_motors<P: Port>(report: &mut PreflightReport, port: P, dxl: &DynamixelConfig) {
    let mut bus = DynamixelBus::new(port, dxl.timing());
    let mut volts = Vec::new();
    for (w, &id) in dxl.ids.iter().enumerate() {
        let name = format!("motor {} (ID {id})", WHEEL[w]);
        match inspect_motor(&mut bus, id, dxl) {
            Ok(m) => {
                volts.push(m.voltage_v);
                report.push(name, m.problems.is_empty(), m.describe());
            }
            Err(e) => report.push(name, false, e.to_string()),
        }
    }
    let stats = bus.stats();
    if stats.crc_errors + stats.garbage_bytes + stats.retries > 0 {
        report.push(
            "bus line quality",
            true,
            format!(
                "{} CRC errors, {} noise bytes, {} retries (check cabling if this grows)",
                stats.crc_errors, stats.garbage_bytes, stats.retries
            ),
        );
    }
    if volts.len() == dxl.ids.len() {
        let v = volts.iter().sum::<f64>() / volts.len() as f64;
        report.battery_v = Some(v);
        let ok = v >= dxl.min_battery_v;
        let verdict = if ok { "ok" } else { "too low, charge the battery" };
        report.push(
            "battery",
            ok,
            format!("{v:.1} V (minimum {:.1} V): {verdict}", dxl.min_battery_v),
        );
    } else {
        report.push("battery", false, "unknown: not every motor answered");
    }
}

struct MotorReport {
    model_number: u16,
    firmware: u8,
    operating_mode: u8,
    torque_on: bool,
    hardware_error: xm430::HardwareError,
    voltage_v: f64,
    problems: Vec<String>,
}

impl MotorReport {
    fn describe(&self) -> String {
        let model =
            xm430::model_name(self.model_number).map_or_else(|| format!("model {}", self.model_number), String::from);
        let mut s = format!(
            "{model} (model {}), firmware {}, {:.1} V, torque {}, mode {}, {}",
            self.model_number,
            self.firmware,
            self.voltage_v,
            if self.torque_on { "on" } else { "off" },
            self.operating_mode,
            self.hardware_error
        );
        if !self.problems.is_empty() {
            s.push_str(&format!("; {}", self.problems.join("; ")));
        }
        s
    }
}

fn inspect_motor<P: Port>(
    bus: &mut DynamixelBus<P>,
    id: u8,
    dxl: &DynamixelConfig,
) -> Result<MotorReport, dynamixel::BusError> {
    let ping = bus.ping(id)?;
    let hardware_error = xm430::HardwareError(bus.read_u8(id, xm430::ADDR_HARDWARE_ERROR_STATUS)?);
    let torque_on = bus.read_u8(id, xm430::ADDR_TORQUE_ENABLE)? == 1;
    let operating_mode = bus.read_u8(id, xm430::ADDR_OPERATING_MODE)?;
    let voltage_v = xm430::voltage_units_to_v(bus.read_u16(id, xm430::ADDR_PRESENT_INPUT_VOLTAGE)?);
    let mut problems = Vec::new();
    if !dxl.expected_models.contains(&ping.model_number) {
        problems.push(format!(
            "model {} is not one of {:?}",
            ping.model_number, dxl.expected_models
        ));
    }
    if !hardware_error.is_empty() {
        problems.push("hardware error: reboot the motor (power cycle)".into());
    }
    if ping.firmware < xm430::BUS_WATCHDOG_MIN_FIRMWARE && dxl.bus_watchdog_ms > 0.0 {
        // Not fatal: the host watchdog still works; the motor just cannot stop on its own.
        problems.push(format!(
            "firmware {} has no bus watchdog (needs {})",
            ping.firmware,
            xm430::BUS_WATCHDOG_MIN_FIRMWARE
        ));
    }
    Ok(MotorReport {
        model_number: ping.model_number,
        firmware: ping.firmware,
        operating_mode,
        torque_on,
        hardware_error,
        voltage_v,
        problems,
    })
}

/// Free space on the file system holding `dir` (its nearest existing ancestor when it does not
/// exist yet, since the logger creates it).
pub fn check_disk(report: &mut PreflightReport, dir: &Path, min_free_mib: u64) {
    let probe = dir
        .ancestors()
        .find(|p| p.exists() && !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    match free_bytes(probe) {
        Ok(free) => {
            let mib = free / (1024 * 1024);
            let ok = mib >= min_free_mib;
            report.push(
                "disk for logs",
                ok,
                format!("{mib} MiB free under {} (need {min_free_mib} MiB)", probe.display()),
            );
        }
        Err(e) => report.push("disk for logs", false, format!("cannot stat {}: {e}", probe.display())),
    }
}

fn free_bytes(path: &Path) -> Result<u64, nix::Error> {
    let s = nix::sys::statvfs::statvfs(path)?;
    // Blocks available to unprivileged users, in fragment-size units.
    Ok(s.blocks_available() as u64 * s.fragment_size() as u64)
}

fn check_camera(report: &mut PreflightReport, skip: bool, cfg: &Config) {
    if skip {
        report.push("camera", true, "skipped (--skip-camera)");
        return;
    }
    #[cfg(feature = "realsense")]
    {
        use crate::hw::realsense::{probe, CameraSource};
        let probed = probe(
            &cfg.camera,
            &cfg.realsense,
            &CameraSource::Device,
            std::time::Duration::from_secs(2),
        );
        camera_check_from_probe(report, probed, cfg.camera.rate_hz);
    }
    #[cfg(not(feature = "realsense"))]
    {
        let _ = cfg;
        report.push(
            "camera",
            false,
            "built without realsense (feature off): no camera check; use --skip-camera on a bench",
        );
    }
}

/// The camera lines from a [`probe`](crate::hw::realsense::probe): the device and its streams,
/// the intrinsics and depth scale, and the measured rates, which must reach 80% of `want_hz`.
#[cfg(feature = "realsense")]
pub fn camera_check_from_probe(
    report: &mut PreflightReport,
    probed: Result<crate::hw::realsense::ProbeReport, crate::hw::HwError>,
    want_hz: f64,
) {
    match probed {
        Err(e) => report.push("camera", false, e.to_string()),
        Ok(p) => {
            let streams: Vec<String> = p.streams.iter().map(|s| s.to_string()).collect();
            report.push("camera", true, format!("{}: {}", p.name, streams.join(", ")));
            let i = p.intrinsics;
            report.push(
                "camera: intrinsics",
                i.validate().is_ok() && p.depth_scale_m > 0.0,
                format!(
                    "{}x{} fx {:.1} fy {:.1} cx {:.1} cy {:.1}, depth scale {} m",
                    i.width, i.height, i.fx, i.fy, i.cx, i.cy, p.depth_scale_m
                ),
            );
            let hz = p.depth_hz();
            report.push(
                "camera: frame rate",
                hz >= 0.8 * want_hz,
                format!(
                    "depth {hz:.1} Hz (want {want_hz:.0}), IMU {:.0} Hz, over {:.1} s",
                    p.imu_hz(),
                    p.duration_s
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use super::*;
    use crate::hw::dynamixel::emulator::{EmulatedPort, ManualClock, Xm430Bus};

    fn fast() -> DynamixelConfig {
        DynamixelConfig {
            response_timeout_ms: 5.0,
            retries: 1,
            ..Default::default()
        }
    }

    fn motors_report(bus: Xm430Bus) -> PreflightReport {
        let clock = ManualClock::new(0.0);
        let port = EmulatedPort::new(Arc::new(Mutex::new(bus)), Box::new(clock));
        let mut r = PreflightReport {
            checks: Vec::new(),
            battery_v: None,
        };
        check_motors(&mut r, port, &fast());
        r
    }

    #[test]
    fn healthy_motors_pass_and_report_the_battery() {
        let r = motors_report(Xm430Bus::wheel_pair());
        assert!(r.all_ok(), "{}", r.table());
        assert_eq!(r.battery_v, Some(12.0));
        assert!(
            r.checks[0]
                .detail
                .contains("XM430-W210 (model 1030), firmware 46, 12.0 V, torque off"),
            "{}",
            r.checks[0].detail
        );
    }

    #[test]
    fn overload_low_battery_and_a_missing_motor_fail() {
        let mut bus = Xm430Bus::wheel_pair();
        bus.motor_mut(1)
            .unwrap()
            .inject_hardware_error(xm430::HardwareError::OVERLOAD);
        let r = motors_report(bus);
        assert_eq!(r.failed(), vec!["motor left (ID 1)"], "{}", r.table());
        assert!(r.checks[0].detail.contains("overload"));

        let mut bus = Xm430Bus::wheel_pair();
        for m in &mut bus.motors {
            m.set_input_voltage(10.4);
        }
        let r = motors_report(bus);
        assert_eq!(r.failed(), vec!["battery"]);

        let mut bus = Xm430Bus::wheel_pair();
        bus.faults.silent_ids.insert(2);
        let r = motors_report(bus);
        assert_eq!(r.failed(), vec!["motor right (ID 2)", "battery"], "{}", r.table());
        assert!(r.checks[1].detail.contains("did not answer"), "{}", r.checks[1].detail);
        assert_eq!(r.battery_v, None);
    }

    #[test]
    fn disk_check_uses_the_nearest_existing_directory() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = PreflightReport {
            checks: Vec::new(),
            battery_v: None,
        };
        check_disk(&mut r, &dir.path().join("not/yet/created"), 0);
        assert!(r.checks[0].ok, "{:?}", r.checks[0]);
        check_disk(&mut r, dir.path(), u64::MAX / (1024 * 1024));
        assert!(!r.checks[1].ok);
    }

    #[test]
    fn missing_port_and_camera_fail_and_json_has_the_fields() {
        let args = PreflightArgs {
            config: None,
            port: Some("/dev/dpoom-no-such-port".into()),
            skip_camera: false,
            json: true,
            log_dir: PathBuf::from("."),
            min_free_mib: 0,
        };
        let r = preflight(&args, &Config::default(), &fast());
        assert!(!r.all_ok());
        let failed = r.failed();
        assert!(
            failed.contains(&"serial port") && failed.contains(&"camera") && failed.contains(&"battery"),
            "{failed:?}"
        );
        let v: serde_json::Value = serde_json::to_value(&r).unwrap();
        assert!(v["battery_v"].is_null());
        let first = &v["checks"][0];
        assert_eq!(first["name"], "config");
        assert_eq!(first["ok"], true);
        assert!(first["detail"].is_string());
        assert!(
            run(&args, &Config::default()).is_err(),
            "a failed preflight is an error (non-zero exit)"
        );
    }
}
