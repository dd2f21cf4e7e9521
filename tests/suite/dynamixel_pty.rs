//! The Dynamixel driver against an emulated pair of XM430s on a pseudo-terminal: real
//! `serialport` file descriptors, real timeouts, faults injected on the line.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::thread::sleep;
use std::time::{Duration, Instant};

use dpoom::app::cmd_preflight::{preflight, PreflightArgs};
use dpoom::config::{Config, RobotConfig};
use dpoom::hw::dynamixel::emulator::{PtyEmulator, Xm430, Xm430Bus};
use dpoom::hw::dynamixel::xm430::{self, HardwareError};
use dpoom::hw::dynamixel::{DynamixelConfig, DynamixelDrive, MonotonicClock};
use dpoom::hw::{Battery, DriveBase, HwError, VelocityCommand};

type SerialDrive = DynamixelDrive<Box<dyn serialport::SerialPort>>;

fn cfg() -> DynamixelConfig {
    DynamixelConfig {
        response_timeout_ms: 20.0,
        retries: 2,
        ..Default::default()
    }
}

/// The emulator, the drive on the slave end of its pty.
fn rig(bus: Xm430Bus) -> (PtyEmulator, SerialDrive) {
    let (emu, slave) = PtyEmulator::spawn(bus).expect("pty pair");
    let port: Box<dyn serialport::SerialPort> = Box::new(slave);
    let drive = DynamixelDrive::open(port, &cfg(), &RobotConfig::default(), Box::new(MonotonicClock::new()))
        .expect("drive comes up");
    (emu, drive)
}

/// Commands `cmd` every 20 ms for `duration`, polling the wheels each time.
fn drive_for(drive: &mut SerialDrive, cmd: VelocityCommand, duration: Duration) {
    let end = Instant::now() + duration;
    while Instant::now() < end {
        drive.command(cmd).unwrap();
        drive.poll_wheels().unwrap();
        sleep(Duration::from_millis(20));
    }
}

/// Sync Write gets no reply, so the emulator thread applies it a moment after the call
/// returns: wait (up to 500 ms) for its effect instead of racing it.
fn eventually(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_millis(500);
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for: {what}");
        sleep(Duration::from_millis(2));
    }
}

#[test]
fn emanual_ping_bytes_get_the_emanual_status_bytes_over_the_pty() {
    // e-Manual Protocol 2.0, Ping example 1: ID 1, XM430-W210 (model 1030), firmware 38.
    let bus = Xm430Bus::new(vec![Xm430::new(1, xm430::MODEL_XM430_W210, 38)]);
    let (_emu, mut slave) = PtyEmulator::spawn(bus).unwrap();
    slave
        .write_all(&[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E])
        .unwrap();
    let expected = [
        0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D,
    ];
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(1);
    let mut buf = [0u8; 64];
    while got.len() < expected.len() && Instant::now() < deadline {
        if let Ok(n) = slave.read(&mut buf) {
            got.extend_from_slice(&buf[..n]);
        }
    }
    assert_eq!(got, expected);
}

#[test]
fn normal_driving_counts_forward_ticks_on_both_wheels_and_reads_the_battery() {
    let (emu, mut drive) = rig(Xm430Bus::wheel_pair());
    let start = drive.poll_wheels().unwrap().unwrap();
    let t0 = Instant::now();
    drive_for(&mut drive, VelocityCommand::new(0.26, 0.0), Duration::from_millis(400));
    drive.stop().unwrap();
    let elapsed = t0.elapsed().as_secs_f64();
    let end = drive.poll_wheels().unwrap().unwrap();
    let expected = 329.0 * xm430::RPM_PER_VELOCITY_UNIT / 60.0 * xm430::TICKS_PER_REV * elapsed;
    for (name, d) in [
        ("left", end.left_ticks - start.left_ticks),
        ("right", end.right_ticks - start.right_ticks),
    ] {
        assert!(d > 0, "{name} wheel must count forward: {d}");
        assert!(
            (d as f64 - expected).abs() < 0.25 * expected,
            "{name}: {d} ticks, expected about {expected:.0}"
        );
    }
    {
        let bus = emu.bus();
        assert_eq!(bus.motor(1).unwrap().goal_velocity(), 0);
        assert!(
            bus.motor(2).unwrap().present_position() < 0,
            "the mirrored motor turned the other way"
        );
    }
    let battery = drive.poll_battery().unwrap().unwrap();
    assert!((battery.voltage_v - 12.0).abs() < 1e-9);
    let s = drive.status();
    // A loaded test machine may miss a 20 ms deadline now and then (a retry, a late reply), but
    // a clean line never shows a CRC error.
    assert_eq!(s.bus.crc_errors, 0, "{s:?}");
    assert!(s.fault.is_none());
}

#[test]
fn crc_errors_and_noise_on_the_line_are_counted_and_survived() {
    let (emu, mut drive) = rig(Xm430Bus::wheel_pair());
    {
        let mut bus = emu.bus();
        bus.faults.corrupt_replies = 3;
        bus.faults.noise = vec![0xFF, 0xFF, 0xFD, 0x00, 0x01, 0xFF, 0xFF, 0x42, 0x00, 0x13];
        bus.faults.noisy_replies = 4;
    }
    for _ in 0..10 {
        drive.command(VelocityCommand::new(0.1, 0.0)).unwrap();
        drive.poll_wheels().unwrap();
    }
    let s = drive.status();
    assert_eq!(s.bus.crc_errors, 3, "{s:?}");
    assert!(
        s.bus.bad_lengths >= 1,
        "the fake header with LEN 0xFFFF is rejected: {s:?}"
    );
    assert!(s.bus.garbage_bytes >= 40, "{s:?}");
    assert!(s.bus.retries >= 2, "{s:?}");
    assert!(s.fault.is_none());
}

#[test]
fn a_motor_that_stops_answering_faults_the_drive_and_stops_the_other_wheel() {
    let (emu, mut drive) = rig(Xm430Bus::wheel_pair());
    drive.command(VelocityCommand::new(0.2, 0.0)).unwrap();
    emu.bus().faults.silent_ids.insert(1);
    let t0 = Instant::now();
    let e = drive.poll_wheels().unwrap_err();
    assert!(
        matches!(&e, HwError::Timeout { device, .. } if device.contains("ID 1")),
        "{e}"
    );
    assert!(
        t0.elapsed() < Duration::from_millis(500),
        "retries are bounded: {:?}",
        t0.elapsed()
    );
    eventually("the other wheel stopped with torque off", || {
        let bus = emu.bus();
        let other = bus.motor(2).unwrap();
        (other.goal_velocity(), other.torque_on()) == (0, false)
    });
    // The silent motor still obeys the broadcast stop and torque-off.
    eventually("the silent motor's torque off", || {
        !emu.bus().motor(1).unwrap().torque_on()
    });
    assert!(drive.command(VelocityCommand::new(0.2, 0.0)).is_err());
    emu.bus().faults.silent_ids.clear();
    drive.recover().unwrap();
    drive.command(VelocityCommand::new(0.2, 0.0)).unwrap();
}

#[test]
fn the_port_disappearing_is_a_disconnect_not_a_panic() {
    let (mut emu, mut drive) = rig(Xm430Bus::wheel_pair());
    drive.command(VelocityCommand::new(0.2, 0.0)).unwrap();
    emu.vanish();
    let e = drive.poll_wheels().unwrap_err();
    assert!(
        matches!(e, HwError::Disconnected { .. } | HwError::Timeout { .. }),
        "{e}"
    );
    assert!(drive.command(VelocityCommand::STOP).is_err());
    assert!(drive.status().fault.is_some());
    drop(drive); // the torque-off attempt on a dead link must not panic
}

#[test]
fn bus_watchdog_stops_the_motors_when_the_host_goes_silent() {
    let (emu, mut drive) = rig(Xm430Bus::wheel_pair());
    drive.command(VelocityCommand::new(0.2, 0.0)).unwrap();
    eventually("the goal reached the motor", || {
        emu.bus().motor(1).unwrap().goal_velocity() != 0
    });
    sleep(Duration::from_millis(350)); // a hung process: nothing on the bus
    {
        let bus = emu.bus();
        for id in [1, 2] {
            let m = bus.motor(id).unwrap();
            assert_eq!((m.goal_velocity(), m.bus_watchdog()), (0, -1), "ID {id}");
        }
    }
    // The host notices its own silence and re-arms before the next command.
    drive.command(VelocityCommand::new(0.2, 0.0)).unwrap();
    assert_eq!(
        emu.bus().motor(1).unwrap().bus_watchdog(),
        10,
        "re-armed with confirmed writes"
    );
    eventually("the new goal was accepted", || {
        emu.bus().motor(1).unwrap().goal_velocity() != 0
    });
    assert_eq!(drive.status().bus_watchdog_rearms, 1);
}

#[test]
fn host_watchdog_stops_the_wheels_200_ms_after_the_last_command() {
    let (emu, mut drive) = rig(Xm430Bus::wheel_pair());
    drive.command(VelocityCommand::new(0.2, 0.0)).unwrap();
    let t0 = Instant::now();
    let mut stopped_after = None;
    while t0.elapsed() < Duration::from_millis(400) {
        drive.poll_wheels().unwrap();
        if stopped_after.is_none() && emu.bus().motor(1).unwrap().goal_velocity() == 0 {
            stopped_after = Some(t0.elapsed());
        }
        sleep(Duration::from_millis(10));
    }
    let after = stopped_after.expect("the host watchdog stopped the wheels");
    assert!(
        after >= Duration::from_millis(200) && after < Duration::from_millis(320),
        "{after:?}"
    );
    assert_eq!(drive.status().host_watchdog_trips, 1);
}

#[test]
fn hardware_errors_reach_the_console_and_quit_turns_torque_off() {
    let (emu, mut drive) = rig(Xm430Bus::wheel_pair());
    drive.command(VelocityCommand::new(0.1, 0.0)).unwrap();
    emu.bus()
        .motor_mut(2)
        .unwrap()
        .inject_hardware_error(HardwareError::OVERHEATING);
    let e = drive.poll_wheels().unwrap_err();
    assert!(e.to_string().contains("overheating"), "{e}");
    assert_eq!(
        drive.status().hardware_error_text,
        vec!["dynamixel ID 2 (right wheel): overheating (0x04)".to_string()]
    );
    drop(drive);
    eventually("torque off on the healthy wheel", || {
        !emu.bus().motor(1).unwrap().torque_on()
    });
}

fn preflight_args(port: &str) -> PreflightArgs {
    PreflightArgs {
        config: Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dynamixel/bench.toml")),
        port: Some(port.to_string()),
        skip_camera: true,
        json: true,
        log_dir: std::env::temp_dir(),
        min_free_mib: 1,
    }
}

#[test]
fn preflight_passes_on_healthy_emulated_motors_opened_by_path() {
    let (emu, _slave) = PtyEmulator::spawn(Xm430Bus::wheel_pair()).unwrap();
    let report = preflight(&preflight_args(emu.slave_path()), &Config::default(), &cfg());
    assert!(report.all_ok(), "{}", report.table());
    assert_eq!(report.battery_v, Some(12.0));
    let names: Vec<&str> = report.checks.iter().map(|c| c.name.as_str()).collect();
    for n in [
        "config",
        "serial port",
        "motor left (ID 1)",
        "motor right (ID 2)",
        "battery",
        "disk for logs",
        "camera",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    // Preflight only looks: torque stays off.
    assert!(!emu.bus().motor(1).unwrap().torque_on());
}

#[test]
fn preflight_fails_on_an_overloaded_motor_and_a_flat_battery() {
    let mut bus = Xm430Bus::wheel_pair();
    bus.motor_mut(2).unwrap().inject_hardware_error(HardwareError::OVERLOAD);
    for m in &mut bus.motors {
        m.set_input_voltage(10.2);
    }
    let (emu, _slave) = PtyEmulator::spawn(bus).unwrap();
    let report = preflight(&preflight_args(emu.slave_path()), &Config::default(), &cfg());
    assert_eq!(
        report.failed(),
        vec!["motor right (ID 2)", "battery"],
        "{}",
        report.table()
    );
    assert!((report.battery_v.unwrap() - 10.2).abs() < 1e-9);
}
