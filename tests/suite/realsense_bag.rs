//! The RealSense backend against real librealsense, on a recording whose every value is known
//! (`scripts/realsense_make_bag.py`; keep the constants below in step with it). Built only with
//! the `realsense` feature. The recording is `$DPOOM_REALSENSE_BAG` if set, else generated into
//! a temporary folder with `$DPOOM_REALSENSE_PYTHON` (set by `scripts/realsense-sdk.sh --env`);
//! with neither, the tests skip with a printed reason.
#![cfg(feature = "realsense")]

use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use dpoom::app::cmd_preflight::{camera_check_from_probe, PreflightReport};
use dpoom::config::CameraConfig;
use dpoom::hw::dynamixel::MonotonicClock;
use dpoom::hw::realsense::{open_camera, probe, CameraSource, RealSenseConfig};
use dpoom::hw::{DepthCamera, HwError, Imu};

const WIDTH: usize = 64;
const HEIGHT: usize = 48;
const FRAMES: u64 = 30;

/// The recording, made once per test run.
fn bag() -> Option<PathBuf> {
    static BAG: OnceLock<Option<PathBuf>> = OnceLock::new();
    BAG.get_or_init(|| {
        if let Some(p) = std::env::var_os("DPOOM_REALSENSE_BAG") {
            return Some(PathBuf::from(p));
        }
        let Some(py) = std::env::var_os("DPOOM_REALSENSE_PYTHON") else {
            eprintln!("skipping: neither DPOOM_REALSENSE_BAG nor DPOOM_REALSENSE_PYTHON is set");
            return None;
        };
        let dir = std::env::temp_dir().join(format!("dpoom-realsense-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let path = dir.join("test.bag");
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/realsense_make_bag.py");
        let out = std::process::Command::new(py).arg(&script).arg(&path).output().ok()?;
        if !out.status.success() {
            eprintln!(
                "skipping: {} failed: {}",
                script.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            return None;
        }
        Some(path)
    })
    .clone()
}

fn source(path: PathBuf, repeat: bool) -> CameraSource {
    CameraSource::Bag { path, repeat }
}

#[test]
fn recording_plays_back_as_meters_with_its_intrinsics_scale_and_imu_in_base_link() {
    let Some(path) = bag() else { return };
    let mut cam = open_camera(
        &CameraConfig::default(),
        &RealSenseConfig::default(),
        &source(path, false),
        Box::new(MonotonicClock::new()),
    )
    .expect("the recording opens");
    let i = cam.intrinsics();
    assert_eq!((i.width, i.height), (WIDTH, HEIGHT));
    assert_eq!((i.fx, i.fy, i.cx, i.cy), (40.0, 41.0, 31.5, 23.5));
    assert!((cam.depth_scale_m() - 0.001).abs() < 1e-7);
    let kinds: Vec<String> = cam.streams().iter().map(|s| s.to_string()).collect();
    assert!(kinds.contains(&"depth 64x48@30".to_string()), "{kinds:?}");

    let mut frames = Vec::new();
    let mut imu = Vec::new();
    let deadline = Instant::now() + Duration::from_millis(1600);
    // Until the recording ends, which the camera reports as lost (frame timeout).
    while Instant::now() < deadline && (frames.len() as u64) < FRAMES {
        match cam.poll_frame() {
            Ok(Some(f)) => frames.push(f),
            Ok(None) => {}
            Err(e) => {
                assert!(frames.len() >= 20, "{e} after only {} frames", frames.len());
                break;
            }
        }
        cam.poll_imu(&mut imu).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    // librealsense may drop the odd frame in playback; most arrive.
    assert!(frames.len() >= 20, "only {} of {FRAMES} frames", frames.len());
    let mut last_n = -1i64;
    for f in &frames {
        assert_eq!((f.image.width(), f.image.height()), (WIDTH, HEIGHT));
        assert_eq!(f.intrinsics, i);
        // Pixel (u, v) of frame n is 1000 + u + 2 v + n units; column 0 is invalid.
        let n = (f.image.get_m(1, 0).unwrap() * 1000.0).round() as i64 - 1001;
        assert!(
            (0..FRAMES as i64).contains(&n) && n > last_n,
            "frame {n} after {last_n}"
        );
        last_n = n;
        for v in 0..HEIGHT {
            assert_eq!(f.image.get_m(0, v), None);
            for u in (1..WIDTH).step_by(7) {
                let want = (1000 + u as i64 + 2 * v as i64 + n) as f32 * 0.001;
                let got = f.image.get_m(u, v).unwrap();
                assert!((got - want).abs() < 1e-5, "frame {n} ({u}, {v}): {got} != {want}");
            }
        }
    }
    for w in frames.windows(2) {
        assert!(w[1].stamp_s > w[0].stamp_s);
    }
    // 200 Hz gyro over the time played: far more samples than frames.
    assert!(imu.len() > 3 * frames.len(), "{} IMU samples", imu.len());
    for s in &imu {
        // A level camera turning left at 0.5 rad/s, gravity up: in base_link.
        assert!(
            (s.gyro_radps[2] - 0.5).abs() < 1e-6 && s.gyro_radps[0].abs() < 1e-6,
            "{s:?}"
        );
        assert!(
            (s.accel_mps2[2] - 9.81).abs() < 1e-5 && s.accel_mps2[1].abs() < 1e-6,
            "{s:?}"
        );
    }
    for w in imu.windows(2) {
        assert!(w[1].stamp_s >= w[0].stamp_s);
    }
}

#[test]
fn the_end_of_a_recording_is_a_lost_camera_and_reopening_it_recovers() {
    let Some(path) = bag() else { return };
    let rs = RealSenseConfig {
        frame_timeout_ms: 200.0,
        reopen_backoff_ms: 50.0,
        reopen_backoff_max_ms: 100.0,
        max_reopen_attempts: 3,
        ..Default::default()
    };
    let mut cam = open_camera(
        &CameraConfig::default(),
        &rs,
        &source(path, false),
        Box::new(MonotonicClock::new()),
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(4);
    let (mut before, mut lost, mut after) = (0, None, 0);
    while Instant::now() < deadline && after < 5 {
        match cam.poll_frame() {
            Ok(Some(_)) if lost.is_none() => before += 1,
            Ok(Some(_)) => after += 1,
            Ok(None) => {}
            Err(e) => {
                assert!(after == 0, "no error once streaming again: {e}");
                if lost.is_none() {
                    lost = Some(e);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(before >= 20, "{before} frames before the end");
    match lost {
        Some(HwError::Timeout { device, silent_s }) => {
            assert_eq!(device, "realsense");
            assert!(silent_s > 0.2, "{silent_s}");
        }
        other => panic!("the end of the recording should be a timeout, got {other:?}"),
    }
    // Reopening a recording plays it from the start: frames come back.
    assert!(after >= 5, "only {after} frames after the reopen");
    let stats = cam.stats();
    assert_eq!(stats.dropouts, 1);
    assert!(stats.reopens >= 1);
}

#[test]
fn probe_measures_the_recorded_rate_and_a_missing_recording_is_an_error() {
    let Some(path) = bag() else { return };
    let report = probe(
        &CameraConfig::default(),
        &RealSenseConfig::default(),
        // Not looped: librealsense plays a looped recording faster than real time after the
        // first pass (measured: 189 depth frames in 0.7 s of a 30 Hz recording).
        &source(path, false),
        Duration::from_millis(700),
    )
    .unwrap();
    assert!(
        (20.0..40.0).contains(&report.depth_hz()),
        "depth at {:.1} Hz",
        report.depth_hz()
    );
    assert!(report.imu_hz() > 100.0, "IMU at {:.1} Hz", report.imu_hz());
    assert_eq!(report.intrinsics.width, WIDTH);
    assert!(report.name.contains("dpoom test recording"), "{}", report.name);

    // Preflight's camera lines from it: all pass when 20 Hz is wanted (the bar is 80% of it; a
    // loaded test machine may drop the odd frame of the 30 Hz recording), the rate fails at 60 Hz.
    let mut pf = PreflightReport {
        checks: Vec::new(),
        battery_v: None,
    };
    camera_check_from_probe(&mut pf, Ok(report.clone()), 20.0);
    assert!(pf.all_ok(), "{}", pf.table());
    assert!(
        pf.checks[0].detail.contains("depth 64x48@30"),
        "{}",
        pf.checks[0].detail
    );
    assert!(
        pf.checks[1].detail.starts_with("64x48 fx 40.0 fy 41.0 cx 31.5 cy 23.5"),
        "{}",
        pf.checks[1].detail
    );
    let mut pf = PreflightReport {
        checks: Vec::new(),
        battery_v: None,
    };
    camera_check_from_probe(&mut pf, Ok(report), 60.0);
    assert_eq!(pf.failed(), vec!["camera: frame rate"], "{}", pf.table());

    let err = open_camera(
        &CameraConfig::default(),
        &RealSenseConfig::default(),
        &source("/nonexistent/dpoom.bag".into(), false),
        Box::new(MonotonicClock::new()),
    )
    .err()
    .expect("a missing file does not open");
    assert!(err.to_string().contains("/nonexistent/dpoom.bag"), "{err}");
}

#[test]
fn the_headless_robot_loop_runs_on_the_recording_and_stops_the_wheels_when_it_ends() {
    use dpoom::app::backend::Shared;
    use dpoom::app::backend_robot::{drive_headless, HeadlessRun, RobotBackendParams, WallClock};
    use dpoom::config::Config;
    use dpoom::hw::dynamixel::emulator::emulated_wheel_drive;
    use std::sync::Arc;

    let Some(path) = bag() else { return };
    let clock = WallClock::new();
    let rs = RealSenseConfig {
        frame_timeout_ms: 200.0,
        ..Default::default()
    };
    let camera = open_camera(
        &CameraConfig::default(),
        &rs,
        &source(path.clone(), false),
        Box::new(clock),
    )
    .unwrap();
    let (bus, _, drive) = emulated_wheel_drive(clock).unwrap();
    let run = HeadlessRun {
        camera_label: path.display().to_string(),
        goal: None,
        slam: dpoom::app::slam_task::SlamStart::Mapping {
            from: dpoom::nav::geom::Pose2::IDENTITY,
        },
        // Past the end of the 1 s recording: the camera is lost, then reopened.
        duration_s: 1.6,
        params: RobotBackendParams::default(),
    };
    let s = drive_headless(
        drive,
        camera,
        clock,
        &Config::default(),
        &run,
        Arc::new(Shared::default()),
    )
    .unwrap();
    assert!(s.frames >= 20 && s.decisions >= 10, "{s:?}");
    assert!(
        s.status.camera_dropouts >= 1,
        "the end of the recording is a dropout: {s:?}"
    );
    assert!(s.status.stopped_cycles > 0 && s.ended_by.is_none(), "{s:?}");
    let b = bus.lock().unwrap();
    assert!(!b.motor(1).unwrap().torque_on() && b.motor(1).unwrap().goal_velocity() == 0);
}

/// The console on the robot backend, end to end: the real binary in a pseudo-terminal, the wheels
/// on the XM430 emulator's pty (opened by path like a U2D2 adapter), the camera playing the
/// recording. SLAM maps from scratch (no map given); the session is recorded and read back.
#[test]
fn the_console_runs_on_the_robot_backend_and_leaves_the_torque_off() {
    use dpoom::app::replay::Timeline;
    use dpoom::app::telemetry::SlamMode;
    use dpoom::hw::dynamixel::emulator::{PtyEmulator, Xm430Bus};

    let Some(path) = bag() else { return };
    let Some(py) = crate::pty::python_with_pty() else {
        return;
    };
    let (emu, _slave) = PtyEmulator::spawn(Xm430Bus::wheel_pair()).unwrap();
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("robot-console-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // The recording runs out after a second (the camera is lost, the wheels are held); then
    // Ctrl-C.
    let driver = format!(
        "{}{}",
        crate::pty::PRELUDE,
        "pump(3)\nos.write(fd, b\"\\x03\"); pump(2)\nfinish()\n"
    );
    let out = std::process::Command::new(&py)
        .args(["-c", &driver, env!("CARGO_BIN_EXE_dpoom")])
        .arg(&dir)
        .args(["--backend", "robot", "--port", emu.slave_path(), "--camera-bag"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "console exited with {:?}", out.status.code());
    let files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let tl = Timeline::load(&files[0], false).unwrap();
    assert_eq!(
        tl.meta.get("backend").map(String::as_str),
        Some("robot"),
        "{:?}",
        tl.meta
    );
    assert!(
        tl.states.len() >= 5,
        "decided on the recording's frames: {}",
        tl.states.len()
    );
    assert!(
        tl.states.iter().all(|s| s.true_pose.is_none()),
        "no ground truth on a robot"
    );
    assert!(tl.states.iter().all(|s| s.slam_mode == SlamMode::Mapping));
    let bus = emu.bus();
    for id in [1, 2] {
        let m = bus.motor(id).unwrap();
        assert!(!m.torque_on() && m.goal_velocity() == 0, "motor {id} left running");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
