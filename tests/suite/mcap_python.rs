//! Cross-check of a recorded session by an independent reader: the PyPI `mcap` package runs
//! `scripts/check_mcap.py`, which decodes every message and validates it against its channel's
//! JSON schema. Uses `$DPOOM_PYTHON` (default `python3`); skips with a printed reason when
//! Python or its `mcap` package is missing.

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
