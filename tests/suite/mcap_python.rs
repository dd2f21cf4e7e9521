//! Cross-check of a recorded session by an independent reader: the PyPI `mcap` package runs
//! `scripts/check_mcap.py`, which decodes every message and validates it against its channel's
//! JSON schema. Uses `$DPOOM_PYTHON` (default `python3`); skips with a printed reason when
//! Python or its `mcap` package is missing. Checked: a synthetic session that feeds every topic,
//! a real recorded headless run (shared with `replay_cli.rs`), and recovered cut files.

use std::path::Path;
use std::process::Command;

use dpoom::app::recorder::{read, schema::Topic, synth, Recorder, RecorderParams, SessionMeta};

fn python() -> String {
    std::env::var("DPOOM_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn has_python_mcap(py: &str) -> Result<(), String> {
    match Command::new(py).args(["-c", "import mcap"]).output() {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "`{py} -c 'import mcap'` failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Err(format!("cannot run {py}: {e}")),
    }
}

fn record(dir: &Path, seconds: f64) -> std::path::PathBuf {
    let meta = SessionMeta {
        started_unix_s: 1_750_000_000,
        version: env!("CARGO_PKG_VERSION").into(),
        git_revision: "test".into(),
        backend: "sim".into(),
        world: "synthetic arc".into(),
        config_toml: toml::to_string(&dpoom::config::Config::default()).unwrap_or_default(),
        ..SessionMeta::default()
    };
    let params = RecorderParams {
        chunk_size_bytes: 16 * 1024,
        fsync: false,
        ..RecorderParams::default()
    };
    let mut rec = Recorder::create(dir, &meta, &params).expect("create recording");
    synth::drive(&mut rec, seconds, 30.0, (848, 480)).expect("record");
    let path = rec.path().to_path_buf();
    rec.finish().expect("finish");
    path
}

fn check(py: &str, file: &Path) -> std::process::Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_mcap.py");
    let mut cmd = Command::new(py);
    cmd.arg(script).arg(file);
    for t in Topic::ALL {
        cmd.args(["--expect-topic", t.name()]);
    }
    cmd.output().expect("run check_mcap.py")
}

#[test]
fn python_mcap_reads_and_validates_every_message() {
    let py = python();
    if let Err(why) = has_python_mcap(&py) {
        eprintln!("skipping: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = record(dir.path(), 2.0);
    // The synthetic session feeds every topic, so each must hold at least one message.
    let out = check(&py, &file);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "check_mcap.py failed ({:?}):\n{stdout}\n{stderr}",
        out.status.code()
    );
    assert!(stdout.contains("checked"), "{stdout}");
}

#[test]
fn python_mcap_reads_a_recovered_cut_file() {
    let py = python();
    if let Err(why) = has_python_mcap(&py) {
        eprintln!("skipping: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = record(dir.path(), 1.0);
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    // The cut file itself is not readable by the strict Python reader ...
    let out = check(&py, &cut);
    assert!(!out.status.success(), "a cut file should not pass as finished");
    // ... the recovered one is, and every message in it validates.
    let fixed = dir.path().join("fixed.mcap");
    let end = read::recover(&cut, &fixed).unwrap();
    assert!(end.messages > 0);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_mcap.py");
    let out = Command::new(&py).arg(script).arg(&fixed).output().unwrap();
    assert!(
        out.status.success(),
        "recovered file failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The topics a headless run records: all but the operator's (no one at the keys: no operator
/// actions or bookmarks).
fn headless_topics() -> impl Iterator<Item = Topic> {
    Topic::ALL
        .into_iter()
        .filter(|t| !matches!(t, Topic::Operator | Topic::Bookmark))
}

#[test]
fn python_mcap_validates_a_real_recorded_run_and_its_poses() {
    let py = python();
    if let Err(why) = has_python_mcap(&py) {
        eprintln!("skipping: {why}");
        return;
    }
    let r = crate::replay_cli::recorded_run();
    let dump = r.file.with_extension("poses.json");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_mcap.py");
    let mut cmd = Command::new(&py);
    cmd.arg(script).arg(&r.file).arg("--dump-poses").arg(&dump);
    for t in headless_topics() {
        cmd.args(["--expect-topic", t.name()]);
    }
    let out = cmd.output().expect("run check_mcap.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "check_mcap.py failed on the recorded run ({:?}):\n{stdout}\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("checked"), "{stdout}");
    // The poses the independent reader found are, bit for bit, those dpoom replays.
    let python_poses: Vec<[f64; 4]> = serde_json::from_slice(&std::fs::read(&dump).unwrap()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_dpoom"))
        .args(["replay", "--headless", "--json"])
        .arg(&r.file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let replayed: Vec<[f64; 4]> = v["poses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            [
                p["stamp_s"].as_f64().unwrap(),
                p["x_m"].as_f64().unwrap(),
                p["y_m"].as_f64().unwrap(),
                p["yaw_rad"].as_f64().unwrap(),
            ]
        })
        .collect();
    assert!(!replayed.is_empty());
    assert_eq!(replayed, python_poses);
}

#[test]
fn python_mcap_reads_a_real_run_cut_at_arbitrary_bytes_once_recovered() {
    let py = python();
    if let Err(why) = has_python_mcap(&py) {
        eprintln!("skipping: {why}");
        return;
    }
    let r = crate::replay_cli::recorded_run();
    let bytes = std::fs::read(&r.file).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let full = read::info(&r.file).unwrap().end.messages;
    for (k, cut) in [bytes.len() / 5, bytes.len() / 2 + 17, bytes.len() - 9]
        .into_iter()
        .enumerate()
    {
        let path = dir.path().join(format!("cut{k}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let fixed = dir.path().join(format!("fixed{k}.mcap"));
        let end = read::recover(&path, &fixed).unwrap();
        // A cut inside the summary section (after the last message) loses no message.
        assert!(
            !end.finished && end.messages > 0 && end.messages <= full,
            "cut at {cut}: {end:?}"
        );
        let out = check(&py, &fixed);
        // `check` expects every topic; a cut run lacks the operator topics at least, so only
        // the exit status for a readable file with valid messages matters: 0 or 1 with nothing
        // but missing topics.
        let stderr = String::from_utf8_lossy(&out.stderr);
        let bad: Vec<&str> = stderr
            .lines()
            .filter(|l| l.starts_with("FAIL") && !l.contains("no messages on"))
            .collect();
        assert!(
            matches!(out.status.code(), Some(0) | Some(1)) && bad.is_empty(),
            "cut at {cut}: {:?}\n{stderr}",
            out.status.code()
        );
    }
}
