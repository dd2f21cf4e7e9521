//! A recording session as the running stack sees it: a recorder thread behind a bounded channel.
//!
//! Entry points:
//! - [`RecordSink::start`] opens the file (metadata written), spawns the recorder thread
//!   ([`super::run_recorder`]) and returns the sending end; [`RecordSink::send`] queues one
//!   [`RecordMsg`]; [`RecordSink::stop`] finishes the file and reports.
//!   [`RecordSink::start_with`] also feeds extra [`RecordOutput`]s (the live Foxglove stream),
//!   with or without a file.
//! - [`session_meta`]: the [`SessionMeta`] of a run (config, version, git revision, world).
//! - [`DepthGate`]: decides before copying a frame whether the recorder would keep it.
//!
//! The control loop must never wait for the disk: with [`Backpressure::Drop`] (the console, the
//! robot) `send` is a `try_send` and a full queue drops the message and counts it. Headless runs
//! use [`Backpressure::Block`]: their clock is simulated, so waiting for the recorder slows
//! simulated time, not the robot, and the log stays complete (a lossy log of a deterministic
//! run would be worth less than a slower run). A recorder failure (disk full, I/O error) ends
//! the thread; the next `send` sees the closed channel, the error is kept for
//! [`RecordSink::stop`], and the robot keeps running.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use serde::Serialize;

use super::{
    run_recorder, RecordMsg, RecordOutput, Recorder, RecorderError, RecorderParams, RecorderStats, SessionMeta,
};
use crate::config::Config;

/// Messages the queue holds. At 30 Hz the control loop sends ~6 messages a frame, so this is
/// several seconds of slack for a slow disk; depth frames in it are shared (`Arc`), not copies.
pub const QUEUE_CAPACITY: usize = 1024;

/// What `send` does when the recorder is behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backpressure {
    /// Drop the message and count it (real-time loops).
    Drop,
    /// Wait for room (lockstep simulation, where time waits too).
    Block,
}

/// What happened to one `send`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    Queued,
    /// The queue was full; the message is lost (counted in [`RecordSink::dropped`]).
    Dropped,
    /// The recorder has stopped (after an error, see [`RecordSink::error`]).
    Closed,
}

/// How a session ended, for summaries and the console.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingReport {
    pub path: String,
    pub messages: u64,
    pub dropped: u64,
    /// Messages refused for bad content (a non-finite stamp).
    pub rejected: u64,
    /// Why recording stopped early, if it did.
    pub error: Option<String>,
}

/// The sending end of a running recorder.
pub struct RecordSink {
    tx: SyncSender<RecordMsg>,
    path: PathBuf,
    policy: Backpressure,
    dropped: Arc<AtomicU64>,
    closed: Arc<AtomicBool>,
    error: Arc<Mutex<Option<String>>>,
    thread: Option<JoinHandle<Result<RecorderStats, RecorderError>>>,
}

impl RecordSink {
    /// Creates the session file in `dir` (see [`Recorder::create`]) and starts its thread.
    pub fn start(
        dir: &Path,
        meta: &SessionMeta,
        params: &RecorderParams,
        policy: Backpressure,
    ) -> Result<Self, RecorderError> {
        Self::start_with(Some((dir, meta)), Vec::new(), params, policy)
    }

    /// Starts a recorder thread that writes the session file in `file.0` when `file` is given
    /// and hands every record to `outputs` (see [`Recorder::with_output`]). With no file the
    /// sink's [`Self::path`] is empty and its reports name no file.
    pub fn start_with(
        file: Option<(&Path, &SessionMeta)>,
        outputs: Vec<Box<dyn RecordOutput>>,
        params: &RecorderParams,
        policy: Backpressure,
    ) -> Result<Self, RecorderError> {
        let mut recorder = match file {
            Some((dir, meta)) => Recorder::create(dir, meta, params)?,
            None => Recorder::without_file(params),
        };
        for o in outputs {
            recorder = recorder.with_output(o);
        }
        let path = recorder.path().to_path_buf();
        let (tx, rx) = sync_channel(QUEUE_CAPACITY);
        let closed = Arc::new(AtomicBool::new(false));
        let error = Arc::new(Mutex::new(None));
        let (c, e) = (closed.clone(), error.clone());
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let r = run_recorder(rx, recorder);
                if let Err(err) = &r {
                    if let Ok(mut slot) = e.lock() {
                        *slot = Some(err.to_string());
                    }
                }
                c.store(true, Ordering::SeqCst);
                r
            })
            .map_err(|source| RecorderError::CreateFile {
                path: format!("{} (recorder thread)", path.display()),
                source,
            })?;
        Ok(Self {
            tx,
            path,
            policy,
            dropped: Arc::new(AtomicU64::new(0)),
            closed,
            error,
            thread: Some(thread),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file name, for the status bar ("no file" for a sink without one).
    pub fn file_name(&self) -> String {
        if self.path.as_os_str().is_empty() {
            return "no file".into();
        }
        self.path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| self.path.display().to_string())
    }

    /// Queues one message; never blocks with [`Backpressure::Drop`].
    pub fn send(&self, msg: RecordMsg) -> Sent {
        let r = match self.policy {
            Backpressure::Drop => self.tx.try_send(msg),
            Backpressure::Block => self.tx.send(msg).map_err(|e| TrySendError::Disconnected(e.0)),
        };
        match r {
            Ok(()) => Sent::Queued,
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                Sent::Dropped
            }
            Err(TrySendError::Disconnected(_)) => {
                self.closed.store(true, Ordering::SeqCst);
                Sent::Closed
            }
        }
    }

    /// Messages lost to a full queue so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Whether the recorder thread has ended (it only ends early on an error).
    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::SeqCst)
    }

    /// The recorder's error, once it has failed.
    pub fn error(&self) -> Option<String> {
        self.error.lock().ok().and_then(|e| e.clone())
    }

    /// Finishes the file (waiting for the queue to drain) and reports. A recorder that failed
    /// earlier reports its error here; the file then reads up to its last flush.
    pub fn stop(mut self) -> RecordingReport {
        // A blocking send: the session is over, nothing waits on the loop any more.
        let _ = self.tx.send(RecordMsg::Stop);
        let joined = self.thread.take().map(|t| t.join());
        let mut report = RecordingReport {
            path: self.path.display().to_string(),
            messages: 0,
            dropped: self.dropped(),
            rejected: 0,
            error: None,
        };
        match joined {
            Some(Ok(Ok(stats))) => {
                report.messages = stats.messages;
                report.rejected = stats.rejected;
            }
            Some(Ok(Err(e))) => report.error = Some(e.to_string()),
            Some(Err(_)) => report.error = Some("the recorder thread panicked".into()),
            None => report.error = self.error(),
        }
        report
    }
}

impl Drop for RecordSink {
    fn drop(&mut self) {
        // Dropped without `stop` (an early return): still finish the file.
        if let Some(t) = self.thread.take() {
            let _ = self.tx.send(RecordMsg::Stop);
            let _ = t.join();
        }
    }
}

/// `git describe` of the source tree this binary was built from, if it is still there and git
/// is installed; otherwise "unknown". (Looked up at run time: the crate has no build script.)
pub fn git_revision() -> String {
    let out = std::process::Command::new("git")
        .args(["-C", env!("CARGO_MANIFEST_DIR"), "describe", "--always", "--dirty"])
        .stderr(std::process::Stdio::null())
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let s = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if s.is_empty() {
                "unknown".into()
            } else {
                s
            }
        }
        _ => "unknown".into(),
    }
}

/// The metadata of a session starting now.
pub fn session_meta(cfg: &Config, backend: &str, world: &str, extra: &[(&str, String)]) -> SessionMeta {
    let started_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let mut m = SessionMeta {
        started_unix_s,
        version: env!("CARGO_PKG_VERSION").into(),
        git_revision: git_revision(),
        backend: backend.into(),
        world: world.into(),
        config_toml: toml::to_string(cfg).unwrap_or_else(|e| format!("# cannot serialize the config: {e}")),
        ..SessionMeta::default()
    };
    m.extra
        .insert("command_line".into(), std::env::args().collect::<Vec<_>>().join(" "));
    for (k, v) in extra {
        m.extra.insert((*k).into(), v.clone());
    }
    m
}

/// Decides on the control side whether the recorder would keep a depth frame, so frames it
/// would throttle away are never copied or queued. Mirrors [`Recorder::write_depth`]'s rule on
/// the same stamps, so both agree.
#[derive(Debug, Clone, Default)]
pub struct DepthGate {
    last_s: Option<f64>,
}

impl DepthGate {
    /// Whether to send the frame stamped `stamp_s`; remembers it when yes.
    pub fn admit(&mut self, params: &RecorderParams, stamp_s: f64) -> bool {
        let due = Recorder::depth_due(params, self.last_s, stamp_s);
        if due {
            self.last_s = Some(stamp_s);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::recorder::read;
    use crate::app::telemetry::{LogLevel, LogLine};

    fn params() -> RecorderParams {
        RecorderParams {
            fsync: false,
            ..RecorderParams::default()
        }
    }

    #[test]
    fn a_sink_records_what_it_is_sent_and_finishes_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let sink = RecordSink::start(dir.path(), &SessionMeta::default(), &params(), Backpressure::Block).unwrap();
        for k in 0..10 {
            let line = LogLine {
                stamp_s: k as f64 * 0.1,
                level: LogLevel::Info,
                text: format!("line {k}"),
            };
            assert_eq!(sink.send(RecordMsg::Log(line)), Sent::Queued);
        }
        let path = sink.path().to_path_buf();
        let report = sink.stop();
        assert_eq!((report.messages, report.dropped, report.error.clone()), (10, 0, None));
        let info = read::info(&path).unwrap();
        assert!(info.end.finished);
        assert_eq!(info.end.messages, 10);
    }

    #[test]
    fn sends_after_the_recorder_ended_report_closed_without_blocking() {
        let dir = tempfile::tempdir().unwrap();
        let sink = RecordSink::start(dir.path(), &SessionMeta::default(), &params(), Backpressure::Drop).unwrap();
        // End the thread behind the sink's back (as an I/O error would); later sends must see
        // the closed channel rather than queue into nothing.
        let _ = sink.tx.send(RecordMsg::Stop);
        for _ in 0..100 {
            if sink.is_closed() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let line = LogLine {
            stamp_s: 1.0,
            level: LogLevel::Info,
            text: "late".into(),
        };
        assert_eq!(sink.send(RecordMsg::Log(line)), Sent::Closed);
        let report = sink.stop();
        assert_eq!(report.error, None);
    }

    #[test]
    fn the_depth_gate_agrees_with_the_recorder_throttle() {
        let p = RecorderParams {
            depth_rate_hz: 2.0,
            ..params()
        };
        let mut g = DepthGate::default();
        let admitted: Vec<f64> = (0..31).map(|k| k as f64 / 10.0).filter(|t| g.admit(&p, *t)).collect();
        assert_eq!(admitted, vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]);
        let full = RecorderParams {
            depth_full: true,
            ..params()
        };
        let mut g = DepthGate::default();
        assert!((0..5).all(|k| g.admit(&full, k as f64 / 30.0)));
        let off = RecorderParams {
            depth_rate_hz: 0.0,
            ..params()
        };
        assert!(!DepthGate::default().admit(&off, 0.0));
    }
}
