//! Whole-command tests of recording a real run and replaying it: `dpoom run --headless
//! --record`, `dpoom log info`, `dpoom replay --headless --json` and `dpoom replay --rerun`.
//!
//! One 5 s headless run is recorded once per test binary (with full-rate depth, so it can be
//! re-run) and shared by these tests and the Python cross-check in `mcap_python.rs`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;

fn dpoom() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dpoom"))
}

/// The shared recording: its file and the run's JSON summary.
pub struct Recorded {
    pub file: PathBuf,
    pub summary: Value,
}

/// The world and seed of the recorded run: a room, so MORP sees walls and the step limit
/// matters.
pub const WORLD: &str = "room";
const SEED: &str = "3";

/// Records `dpoom run --headless --duration-s 5 --record --record-depth full` once.
pub fn recorded_run() -> &'static Recorded {
    static R: OnceLock<Recorded> = OnceLock::new();
    R.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("replay_cli-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let out = dpoom()
            .args([
                "run",
                "--headless",
                "--duration-s",
                "5",
                "--world",
                WORLD,
                "--seed",
                SEED,
                "--json",
            ])
            .args(["--record", "--record-depth", "full", "--log-dir"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let summary: Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
        let files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        assert_eq!(files.len(), 1, "one session file: {files:?}");
        let rec = &summary["recording"];
        assert_eq!(rec["path"].as_str().map(PathBuf::from), Some(files[0].clone()));
        assert_eq!(rec["dropped"], 0, "{rec}");
        assert!(rec["error"].is_null(), "{rec}");
        Recorded {
            file: files[0].clone(),
            summary,
        }
    })
}

fn json_of(out: &std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON output")
}

/// `[x, y, yaw]` of a JSON pose.
fn xyyaw(v: &Value) -> [f64; 3] {
    [
        v["x_m"].as_f64().unwrap(),
        v["y_m"].as_f64().unwrap(),
        v["yaw_rad"].as_f64().unwrap(),
    ]
}

#[test]
fn log_info_lists_the_recorded_channels() {
    let r = recorded_run();
    let out = dpoom().args(["log", "info"]).arg(&r.file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("state:     finished"), "{text}");
    for topic in [
        "/tf",
        "/pose",
        "/odom",
        "/map",
        "/scan",
        "/camera/depth",
        "/dpoom/state",
        "/dpoom/lanes",
        "/dpoom/cmd_vel",
        "/dpoom/wheels",
        "/dpoom/imu",
        "/log",
    ] {
        assert!(text.contains(topic), "{topic} missing:\n{text}");
    }
    assert!(text.contains(&format!("world:     {WORLD}")), "{text}");
}

#[test]
fn replay_headless_reproduces_the_recorded_poses() {
    let r = recorded_run();
    let v = json_of(
        &dpoom()
            .args(["replay", "--headless", "--json"])
            .arg(&r.file)
            .output()
            .unwrap(),
    );
    let poses = v["poses"].as_array().unwrap();
    // One replayed pose per decision of the run.
    assert_eq!(poses.len() as u64, r.summary["decisions"].as_u64().unwrap());
    assert!(v["finished"].as_bool().unwrap());
    // The last decision is at most one camera frame before the run's end: its pose is within a
    // frame's travel (0.26 m/s / 30 Hz < 1 cm) of the run's final pose.
    let last = poses.last().unwrap();
    let fin = xyyaw(&r.summary["final_pose"]);
    let d = (last["x_m"].as_f64().unwrap() - fin[0]).hypot(last["y_m"].as_f64().unwrap() - fin[1]);
    assert!(d < 0.02, "last replayed pose {last} vs final {fin:?}: {d} m");
    // It moved, so reproducing it is not trivial.
    assert!(r.summary["distance_m"].as_f64().unwrap() > 0.1, "{}", r.summary);
    // Stamps increase; the replay steps through every state in order.
    let stamps: Vec<f64> = poses.iter().map(|p| p["stamp_s"].as_f64().unwrap()).collect();
    assert!(stamps.windows(2).all(|w| w[1] > w[0]));
}

#[test]
fn a_cut_recording_replays_up_to_the_cut() {
    let r = recorded_run();
    let full = json_of(
        &dpoom()
            .args(["replay", "--headless", "--json"])
            .arg(&r.file)
            .output()
            .unwrap(),
    );
    let full_poses = full["poses"].as_array().unwrap().clone();
    let bytes = std::fs::read(&r.file).unwrap();
    let dir = r.file.parent().unwrap();
    let mut last_count = 0;
    // Arbitrary cuts, including inside the header region and one byte short of the end.
    for (k, cut) in [bytes.len() / 7, bytes.len() / 3, bytes.len() * 5 / 8, bytes.len() - 1]
        .into_iter()
        .enumerate()
    {
        let path = dir.join(format!("cut-{k}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let v = json_of(
            &dpoom()
                .args(["replay", "--headless", "--json"])
                .arg(&path)
                .output()
                .unwrap(),
        );
        assert!(!v["finished"].as_bool().unwrap(), "cut at {cut} reads as finished");
        let poses = v["poses"].as_array().unwrap();
        // What was read is exactly a prefix of the full recording, growing with the cut.
        assert!(poses.len() <= full_poses.len());
        assert_eq!(poses.as_slice(), &full_poses[..poses.len()], "cut at {cut}");
        assert!(poses.len() >= last_count, "cut at {cut}");
        last_count = poses.len();
        let info = dpoom().args(["log", "info"]).arg(&path).output().unwrap();
        assert!(String::from_utf8_lossy(&info.stdout).contains("unfinished"));
    }
    assert!(
        last_count > full_poses.len() / 2,
        "a file cut near its end keeps most of it"
    );
}

#[test]
fn rerun_on_the_recorded_config_reproduces_lanes_and_commands() {
    let r = recorded_run();
    let v = json_of(
        &dpoom()
            .args(["replay", "--rerun", "--json"])
            .arg(&r.file)
            .output()
            .unwrap(),
    );
    assert_eq!(v["config"], "recorded");
    let decisions = v["decisions"].as_u64().unwrap();
    assert!(decisions > 100, "{v}");
    assert_eq!(
        v["rerun"].as_u64().unwrap(),
        decisions,
        "every decision has its frame: {v}"
    );
    assert_eq!(v["missing_depth"], 0);
    assert_eq!(v["lane_stop_mismatches"], 0, "{v}");
    assert_eq!(v["commander_mismatches"], 0, "{v}");
    for ch in ["lane_range_m", "lane_lateral_m", "cmd_linear_mps", "cmd_angular_radps"] {
        let d = &v["channels"][ch];
        assert!(d["n"].as_u64().unwrap() >= decisions, "{ch}: {d}");
        assert!(d["max_abs"].as_f64().unwrap() <= 1e-9, "{ch}: {d}");
    }
    // Wheel odometry re-integrated from the recorded ticks and IMU.
    let odom = &v["channels"]["odom_xy_m"];
    assert!(odom["n"].as_u64().unwrap() > 100, "{odom}");
    assert!(odom["max_abs"].as_f64().unwrap() <= 1e-6, "{odom}");
    // SLAM on every recorded frame, graded against the recorded pose (the simulator's truth in
    // a headless run).
    let slam = &v["channels"]["slam_xy_m"];
    assert_eq!(slam["n"].as_u64().unwrap(), decisions, "{slam}");
    assert!(slam["max_abs"].as_f64().unwrap() < 0.15, "{slam}");
    assert!(v["channels"]["slam_yaw_rad"]["max_abs"].as_f64().unwrap() < 0.1, "{v}");
}

#[test]
fn rerun_with_a_changed_step_limit_changes_the_dead_ends() {
    let r = recorded_run();
    let dir = r.file.parent().unwrap();
    let cfg = dir.join("step-limit.toml");
    // The recorded run used the default 20 mm; 2 mm makes floor noise read as steps.
    std::fs::write(&cfg, "[morp]\nmax_step_mm = 2.0\n").unwrap();
    let out = dpoom()
        .arg("--config")
        .arg(&cfg)
        .args(["replay", "--rerun", "--json"])
        .arg(&r.file)
        .output()
        .unwrap();
    let v = json_of(&out);
    assert_eq!(v["config"].as_str().map(PathBuf::from), Some(cfg.clone()));
    let range = v["channels"]["lane_range_m"]["max_abs"].as_f64().unwrap();
    let stops = v["lane_stop_mismatches"].as_u64().unwrap();
    assert!(range > 0.05 || stops > 0, "a 2 mm step limit changed nothing: {v}");
    // The text report names the channels.
    let out = dpoom()
        .arg("--config")
        .arg(&cfg)
        .args(["replay", "--rerun"])
        .arg(&r.file)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("lane_range_m") && text.contains("cmd_angular_radps"),
        "{text}"
    );
}

#[test]
fn rerun_refuses_a_recording_without_full_rate_depth() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("replay_cli-throttled-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dpoom()
        .args([
            "run",
            "--headless",
            "--duration-s",
            "1",
            "--world",
            "empty",
            "--record",
            "--log-dir",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file = std::fs::read_dir(&dir).unwrap().next().unwrap().unwrap().path();
    let out = dpoom().args(["replay", "--rerun"]).arg(&file).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--record-depth full") && !err.contains("panicked"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Drives the console on a pseudo-terminal (Python's `pty`, standard library) with `--record`:
/// a typed bookmark, a goal, recording off and on again, then Ctrl-C. Two finished files must
/// result, the first with the bookmark and the operator actions. Skips without Python.
#[test]
fn console_records_toggles_and_bookmarks() {
    let Some(py) = crate::pty::python_with_pty() else {
        return;
    };
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("replay_cli-console-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let driver = format!(
        "{}{}",
        crate::pty::PRELUDE,
        r#"
pump(3)
for k in [b"B", b"d", b"o", b"o", b"r", b"\r"]:
    key(k)
pump(0.5)
key(b"g"); pump(0.2); os.write(fd, b"\r"); pump(1)
os.write(fd, b"r"); pump(1.5)
os.write(fd, b"r"); pump(1.5)
os.write(fd, b"\x03"); pump(2)
finish()
"#
    );
    let out = Command::new(&py)
        .args(["-c", &driver, env!("CARGO_BIN_EXE_dpoom")])
        .arg(&dir)
        .args(["--world", "room"])
        .output()
        .unwrap();
    assert!(out.status.success(), "console exited with {:?}", out.status.code());
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert_eq!(files.len(), 2, "r off then on makes a second file: {files:?}");
    let info = |f: &Path| {
        let o = dpoom().args(["log", "info"]).arg(f).output().unwrap();
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let first = info(&files[0]);
    assert!(first.contains("state:     finished"), "{first}");
    assert!(first.contains("/dpoom/bookmark") && first.contains("door"), "{first}");
    assert!(
        first.contains("/dpoom/operator") && first.contains("/dpoom/state"),
        "{first}"
    );
    let second = info(&files[1]);
    assert!(
        second.contains("state:     finished") && second.contains("/dpoom/state"),
        "{second}"
    );
    // The console's recording replays like a headless one.
    let v = json_of(
        &dpoom()
            .args(["replay", "--headless", "--json"])
            .arg(&files[0])
            .output()
            .unwrap(),
    );
    assert!(v["poses"].as_array().unwrap().len() > 30, "{v}");
    assert_eq!(v["bookmarks"][0][1], "door");
    let _ = std::fs::remove_dir_all(&dir);
}
