//! MORP-IL end to end through the binary: import the original network, evaluate it on a
//! demonstration, train a small model on demonstrations (original and native), refuse bad
//! files, and drive a benchmark episode with a native model.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dpoom(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpoom"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .expect("running dpoom")
}

fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipped: {} is absent", p.display());
        None
    }
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "dpoom failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn import_then_eval_reproduces_the_recorded_commands() {
    let (Some(pth), Some(csv)) = (shared("dpoom/models/history4.pth"), shared("dpoom/demos/d3_s3.csv")) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("h4.safetensors");
    ok(&dpoom(&[
        "policy",
        "import",
        pth.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    let info: serde_json::Value =
        serde_json::from_str(&ok(&dpoom(&["policy", "info", out.to_str().unwrap()]))).unwrap();
    assert_eq!(info["input"]["layout"], "original-gazebo");
    assert_eq!(info["input"]["history"], 4);
    let eval = ok(&dpoom(&[
        "policy",
        "eval",
        "--model",
        out.to_str().unwrap(),
        "--demos",
        csv.to_str().unwrap(),
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(&eval).unwrap();
    assert_eq!(v["samples"], 1181);
    assert!((v["rmse_v"].as_f64().unwrap() - 0.0109).abs() < 3e-4, "{v}");
    assert!((v["rmse_omega"].as_f64().unwrap() - 0.0213).abs() < 3e-4, "{v}");
}

#[test]
fn train_on_original_demos_writes_a_model_curves_and_holds_out_by_file() {
    let Some(demos) = shared("dpoom/demos") else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bc.safetensors");
    let curves = dir.path().join("curves");
    let files: Vec<String> = ["d0_s0.csv", "d0_s1.csv", "d3_s3.csv"]
        .iter()
        .map(|f| demos.join(f).display().to_string())
        .collect();
    let mut args = vec!["train", "--demos"];
    args.extend(files.iter().map(String::as_str));
    args.extend([
        "--val-files",
        "d3_s3.csv",
        "--epochs",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--curves",
        curves.to_str().unwrap(),
    ]);
    let report: serde_json::Value = serde_json::from_str(&ok(&dpoom(&args))).unwrap();
    assert_eq!(report["layout"], "original-gazebo");
    let bc = &report["stages"][0];
    assert_eq!(bc["epochs"], 3);
    // d3_s3 alone is the validation set: 1181 windows (see the import test).
    assert_eq!(bc["val_samples"], 1181);
    let csv = std::fs::read_to_string(curves.join("loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(std::fs::read_to_string(curves.join("loss.svg"))
        .unwrap()
        .contains("<polyline"));
    let info: serde_json::Value =
        serde_json::from_str(&ok(&dpoom(&["policy", "info", out.to_str().unwrap()]))).unwrap();
    assert!(info["validation_rmse"].is_array());
}

/// Rollouts take a fixed simulated latency per decision (`--latency-ms`), so one recipe gives
/// one model: before, the measured compute time moved rollouts and two runs differed.
#[test]
fn dagger_training_repeats_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let train = |name: &str| -> Vec<u8> {
        let out = dir.path().join(name);
        ok(&dpoom(&[
            "train",
            "--expert-episodes",
            "2",
            "--dagger",
            "--iterations",
            "1",
            "--episodes-per-iteration",
            "2",
            "--epochs",
            "2",
            "--dagger-epochs",
            "2",
            "--seed",
            "5",
            "--rb-labels-near-m",
            "100",
            "--jobs",
            "2",
            "--out",
            out.to_str().unwrap(),
        ]));
        std::fs::read(&out).unwrap()
    };
    let first = train("a.safetensors");
    assert!(
        first == train("b.safetensors"),
        "two runs of one recipe gave different models"
    );
    // The flag is checked (before any rollout, so nothing is written).
    let refused = dir.path().join("refused.safetensors");
    let o = dpoom(&[
        "train",
        "--expert-episodes",
        "1",
        "--latency-ms=-1",
        "--out",
        refused.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--latency-ms -1"), "{err}");
    assert!(!refused.exists());
}

#[test]
fn bad_models_and_demos_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"\x08\0\0\0\0\0\0\0{}garbage").unwrap();
    let o = dpoom(&["policy", "info", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.safetensors"));
    let csv = dir.path().join("broken.csv");
    std::fs::write(&csv, "time,goal_x,goal_y,linear_x,angular_z,yaw,deadends\n1,2,3\n").unwrap();
    let o = dpoom(&[
        "train",
        "--demos",
        csv.to_str().unwrap(),
        "--out",
        dir.path().join("m").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("broken.csv") && err.contains("13"), "{err}");
}

/// `dpoom bench nav --policy il` with the shipped model, no compute delay, `extra` flags; the
/// JSON summary.
fn bench_shipped_il(extra: &[&str]) -> serde_json::Value {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/morp-il-native.safetensors");
    assert!(model.is_file(), "the native model must ship in models/");
    let mut args = vec!["bench", "nav", "--policy", "il", "--platform-factor", "0", "--json"];
    args.extend_from_slice(extra);
    serde_json::from_str(&ok(&dpoom(&args))).unwrap()
}

#[test]
fn the_shipped_native_model_drives_a_benchmark_episode() {
    let v = bench_shipped_il(&["--suite", "paper-dynamic", "--episodes", "1"]);
    assert_eq!(v["policy"], "il");
    assert_eq!(v["episodes"], 1);
    assert!(v["success_rate"].as_f64().unwrap() >= 1.0, "{v}");
}

/// The shipped model among the paper's static boxes, seed 1, no compute delay: 0.87 when it
/// was committed (session 12; the session-11 model scores 0.80, the session-10 model
/// 0.67-0.70), with a margin of one episode for floating-point differences between CPUs.
#[test]
fn the_shipped_native_model_passes_most_of_paper_static() {
    let v = bench_shipped_il(&["--suite", "paper-static", "--seed", "1"]);
    assert_eq!(v["episodes"], 30);
    assert!(v["success_rate"].as_f64().unwrap() >= 0.83, "{v}");
}
