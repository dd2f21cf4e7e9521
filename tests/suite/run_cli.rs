//! Whole-command tests of `dpoom run --headless` and of bad input at the front door.

use std::process::Command;

fn dpoom() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dpoom"))
}

#[test]
fn headless_run_prints_the_summary_json() {
    let out = dpoom()
        .args(["run", "--headless", "--duration-s", "3", "--world", "empty", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    for key in ["sim_s", "wall_s", "distance_m", "goal_reached", "rates_hz"] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert!((v["sim_s"].as_f64().unwrap() - 3.0).abs() < 0.05);
    let camera = v["rates_hz"]["camera"].as_f64().unwrap();
    assert!((camera - 30.0).abs() < 2.0, "camera at {camera} Hz");
}

#[test]
fn the_same_seed_reproduces_a_run_bit_for_bit() {
    let run = || {
        let out = dpoom()
            .args([
                "run",
                "--headless",
                "--duration-s",
                "2",
                "--world",
                "empty",
                "--json",
                "--seed",
                "9",
            ])
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        (v["final_pose"].clone(), v["distance_m"].clone())
    };
    let first = run();
    // a robot standing still would reproduce trivially
    assert!(first.1.as_f64().unwrap() > 0.1, "the robot did not move: {first:?}");
    assert_eq!(first, run());
}

#[test]
fn bad_config_and_missing_map_exit_non_zero_with_a_message() {
    let out = dpoom()
        .args([
            "--config",
            "tests/fixtures/config/invalid_range.toml",
            "run",
            "--headless",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("camera.max_range_m"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let out = dpoom()
        .args(["run", "--headless", "--world", "/nonexistent/map.yaml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/map.yaml") && !err.contains("panicked"),
        "{err}"
    );
}

/// `--foxglove`: a headless run serves the live stream on the address asked for and reports
/// what it sent; a taken port is an error that names it.
#[test]
fn foxglove_stream_binds_reports_and_names_a_taken_address() {
    let run = |addr: &str| {
        let args = [
            "run",
            "--headless",
            "--duration-s",
            "2",
            "--world",
            "empty",
            "--foxglove",
            addr,
        ];
        let out = dpoom().args(args).output().unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (ok, err) = run("127.0.0.1:0");
    assert!(ok, "{err}");
    assert!(err.contains("streaming to Foxglove on ws://127.0.0.1:"), "{err}");
    assert!(err.contains("Foxglove stream: 0 connections"), "{err}");
    assert!(!err.contains("not loopback"), "{err}");

    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let (ok, err) = run(&addr);
    assert!(!ok);
    assert!(err.contains(&addr), "the error names the address: {err}");
}

/// Stdout whose reader is already gone (`dpoom ... | head` after head has quit): a pipe
/// whose read end is closed before the command starts, so every write fails.
#[cfg(unix)]
fn closed_pipe() -> std::process::Stdio {
    use std::os::fd::{FromRawFd, OwnedFd};
    let mut fds = [0; 2];
    // SAFETY: pipe() fills two new descriptors, each owned exactly once below.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    let (read, write) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
    drop(read);
    write.into()
}

/// A command piped into a reader that stops early ends as Unix tools do, by SIGPIPE, not
/// with a panic; `run` (which may drive a robot, so takes no signal) finishes its run and
/// drops the summary without an error.
#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let out = dpoom()
        .args(["config", "--print"])
        .stdout(closed_pipe())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.signal(), Some(libc::SIGPIPE), "{:?}: {err}", out.status);

    let out = dpoom()
        .args(["run", "--headless", "--duration-s", "1", "--world", "empty", "--json"])
        .stdout(closed_pipe())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success(), "{:?}: {err}", out.status);
}
