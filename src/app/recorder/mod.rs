//! Session recording to MCAP: one file per session under `logs/`, readable by Foxglove with no
//! set-up, and still readable when the process dies mid-write.
//!
//! Entry points:
//! - [`Recorder::create`] opens `DIR/dpoom-YYYYMMDD-HHMMSS.mcap` (UTC start time passed in) and
//!   writes the [`SessionMeta`] as an MCAP metadata record; typed `write_*` methods record one
//!   thing each; [`Recorder::finish`] writes the summary and footer.
//! - [`RecordMsg`] and [`run_recorder`]: the blocking loop the app runs on its own thread, fed by a
//!   bounded channel, so the control loop only pays for a channel send.
//! - [`Record`] and [`RecordOutput`]: every message the recorder builds is one (topic, log time,
//!   JSON bytes) record; the MCAP file and any extra outputs ([`Recorder::with_output`], e.g. the
//!   live Foxglove stream in [`crate::app::foxglove_ws`]) consume the same records, so a live
//!   viewer sees exactly the bytes that are written. [`Recorder::without_file`] builds the
//!   messages for extra outputs only (streaming without `--record`).
//! - [`read`]: a streaming reader that tolerates unfinished files, [`read::recover`] and
//!   [`read::info`] (behind `dpoom log recover|info`).
//! - [`session`]: the running stack's side: [`session::RecordSink`] (the recorder thread behind
//!   a bounded channel; `try_send` and drop counting on real-time loops) and the session
//!   metadata; [`tap`]: what the headless runner and the console's control task send per sensor
//!   sample, frame, decision and operator command. `dpoom replay` reads the files back
//!   ([`crate::app::replay`]).
//!
//! Channels and schemas are listed in [`schema::Topic`]. Message log time is the robot/sim clock
//! in nanoseconds (the `stamp_s` of what is recorded), publish time equals log time.
//!
//! Crash safety: chunks are buffered in memory and written whole (`disable_seeking`), are at most
//! [`RecorderParams::chunk_size_bytes`] uncompressed, and are closed and flushed (and fsynced when
//! [`RecorderParams::fsync`]) at least every [`RecorderParams::flush_interval_s`] of wall time, so
//! a SIGKILL or power cut loses at most that interval plus what waits in the channel. A file cut
//! anywhere reads up to its last complete chunk.
//!
//! Compression: zstd (level [`RecorderParams::zstd_level`], single-threaded). zstd over lz4
//! because the data rate is low (~0.3 MB/s with depth at 2 Hz) so its CPU cost is negligible on
//! the recorder's own thread, it shrinks the JSON and depth frames about twice as much as lz4
//! (long sessions on a small SD card), and it is what Foxglove and the `mcap` CLI default to.

pub mod convert;
pub mod read;
pub mod schema;
pub mod session;
pub mod synth;
pub mod tap;

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use thiserror::Error;

use crate::app::telemetry::{Blocker, Command, Commander, LaneView, LocalPolicyKind, LogLine, SlamMode, Telemetry};
use crate::config::{check_count, check_range, ConfigError};
use crate::hw::{DepthFrame, ImuSample, VelocityCommand, WheelTicks};
use crate::nav::depth::CameraMount;
use crate::nav::geom::Pose2;
use crate::nav::grid::OccupancyGrid;

use convert::{DepthEncoding, FrameTransform, FrameTransforms, Pose, PoseInFrame, PosesInFrame, Time};
use schema::Topic;

#[derive(Debug, Error)]
pub enum RecorderError {
    #[error("cannot create recording in {dir}: {source}")]
    CreateDir { dir: String, source: std::io::Error },
    #[error("cannot create recording {path}: {source}")]
    CreateFile { path: String, source: std::io::Error },
    #[error("no free file name for a recording started at {stamp} in {dir}")]
    NameTaken { dir: String, stamp: String },
    #[error("recording {path}: {source}")]
    Mcap { path: String, source: mcap::McapError },
    #[error("recording {path}: {what} {source}")]
    Stamp {
        path: String,
        what: &'static str,
        source: convert::BadStamp,
    },
    #[error("recording {path}: cannot encode {what}: {source}")]
    Json {
        path: String,
        what: &'static str,
        source: serde_json::Error,
    },
    #[error("recording {path} is already finished")]
    Finished { path: String },
}

/// Tunable recording parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderParams {
    /// Folder for session files (relative to the working directory).
    pub dir: PathBuf,
    /// Depth frames recorded per second of robot time; 0 records none.
    pub depth_rate_hz: f64,
    /// Integer downsampling factor of recorded depth frames (4: 848x480 -> 212x120).
    pub depth_downsample: usize,
    /// `16UC1` (millimetres) or `32FC1` (metres).
    pub depth_encoding: DepthEncoding,
    /// Highest rate of occupancy-grid messages, Hz (the grid is also written only on change).
    pub map_max_rate_hz: f64,
    /// Rate of the slowly-changing status topics (battery, task rates, camera transform), Hz.
    pub status_rate_hz: f64,
    /// Target uncompressed chunk size, bytes.
    pub chunk_size_bytes: usize,
    /// Longest wall time between forced chunk flushes, seconds.
    pub flush_interval_s: f64,
    /// Also fsync the file at each flush (survives a power cut, not just a killed process).
    pub fsync: bool,
    /// zstd compression level (1 fastest .. 19 smallest).
    pub zstd_level: u32,
    /// Record every depth frame the control loop decides on, at full resolution as `32FC1`
    /// (overrides `depth_rate_hz`, `depth_downsample` and `depth_encoding`). This is what
    /// `dpoom replay --rerun` needs to run MORP again bit for bit; it costs ~1.6 MB of JSON per
    /// 848x480 frame before compression (`dpoom run --record-depth full`).
    pub depth_full: bool,
}

impl Default for RecorderParams {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("logs"),
            depth_rate_hz: 2.0,
            depth_downsample: 4,
            depth_encoding: DepthEncoding::Mm16,
            map_max_rate_hz: 1.0,
            status_rate_hz: 1.0,
            chunk_size_bytes: 256 * 1024,
            flush_interval_s: 0.5,
            fsync: true,
            zstd_level: 3,
            depth_full: false,
        }
    }
}

impl RecorderParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("recorder.depth_rate_hz", self.depth_rate_hz, 0.0, 240.0)?;
        check_count("recorder.depth_downsample", self.depth_downsample, 1, 64)?;
        check_range("recorder.map_max_rate_hz", self.map_max_rate_hz, 0.01, 100.0)?;
        check_range("recorder.status_rate_hz", self.status_rate_hz, 0.01, 100.0)?;
        check_count(
            "recorder.chunk_size_bytes",
            self.chunk_size_bytes,
            4 * 1024,
            64 * 1024 * 1024,
        )?;
        check_range("recorder.flush_interval_s", self.flush_interval_s, 0.01, 10.0)?;
        check_count("recorder.zstd_level", self.zstd_level as usize, 1, 19)?;
        if self.dir.as_os_str().is_empty() {
            return Err(ConfigError::Invalid {
                key: "recorder.dir".into(),
                value: "\"\"".into(),
                rule: "must name a folder".into(),
            });
        }
        Ok(())
    }
}

/// What a session was: written once, as the MCAP metadata record `dpoom.session`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionMeta {
    /// Wall-clock start, seconds since the Unix epoch (UTC); names the file.
    pub started_unix_s: i64,
    /// dpoom's version (`CARGO_PKG_VERSION`).
    pub version: String,
    /// `git describe` of the build, or "unknown".
    pub git_revision: String,
    /// "sim" or "hardware" (or a backend's own name).
    pub backend: String,
    /// The simulated world's name, or the hardware's description.
    pub world: String,
    /// The whole validated configuration, as TOML.
    pub config_toml: String,
    /// Anything else worth keeping (command line, host, clock kind).
    pub extra: BTreeMap<String, String>,
}

impl SessionMeta {
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = self.extra.clone();
        m.insert("started_unix_s".into(), self.started_unix_s.to_string());
        m.insert("started_utc".into(), format_utc(self.started_unix_s, true));
        m.insert("version".into(), self.version.clone());
        m.insert("git_revision".into(), self.git_revision.clone());
        m.insert("backend".into(), self.backend.clone());
        m.insert("world".into(), self.world.clone());
        m.insert("config_toml".into(), self.config_toml.clone());
        m
    }
}

/// Civil UTC date and time of a Unix time: `YYYYMMDD-HHMMSS`, or ISO 8601 when `iso`.
pub fn format_utc(unix_s: i64, iso: bool) -> String {
    let days = unix_s.div_euclid(86_400);
    let secs = unix_s.rem_euclid(86_400);
    // Howard Hinnant's days-from-civil inverse (proleptic Gregorian).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let (hh, mm, ss) = (secs / 3600, secs % 3600 / 60, secs % 60);
    if iso {
        format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
    } else {
        format!("{y:04}{m:02}{d:02}-{hh:02}{mm:02}{ss:02}")
    }
}

/// A buffered file whose `flush` also reaches the disk when asked to (the MCAP writer calls
/// `flush` from [`mcap::Writer::flush`], which closes the open chunk first).
struct SyncFile {
    inner: BufWriter<File>,
    fsync: bool,
}

impl Write for SyncFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.inner.write(buf)
    }
    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.inner.write_all(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()?;
        if self.fsync {
            self.inner.get_ref().sync_data()?;
        }
        Ok(())
    }
}

impl Seek for SyncFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
    fn stream_position(&mut self) -> std::io::Result<u64> {
        self.inner.stream_position()
    }
}

/// The mode fields whose changes are recorded on `/dpoom/mode`.
#[derive(Debug, Clone, PartialEq)]
struct Modes {
    commander: Commander,
    local_policy: LocalPolicyKind,
    slam_mode: SlamMode,
    estop: bool,
    localized: bool,
    blocker: Blocker,
}

impl Modes {
    fn of(t: &Telemetry) -> Self {
        Self {
            commander: t.commander,
            local_policy: t.local_policy,
            slam_mode: t.slam_mode,
            estop: t.estop,
            localized: t.localized,
            blocker: t.blocker.clone(),
        }
    }

    fn changed_from(&self, old: Option<&Modes>) -> Vec<&'static str> {
        let Some(o) = old else {
            return vec![
                "commander",
                "local_policy",
                "slam_mode",
                "estop",
                "localized",
                "blocker",
            ];
        };
        let mut c = Vec::new();
        if o.commander != self.commander {
            c.push("commander");
        }
        if o.local_policy != self.local_policy {
            c.push("local_policy");
        }
        if o.slam_mode != self.slam_mode {
            c.push("slam_mode");
        }
        if o.estop != self.estop {
            c.push("estop");
        }
        if o.localized != self.localized {
            c.push("localized");
        }
        if o.blocker != self.blocker {
            c.push("blocker");
        }
        c
    }
}

/// What the recorder wrote, for the console and the session's end.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecorderStats {
    pub messages: u64,
    /// Messages dropped because their content was invalid (a bad stamp); the last reason.
    pub rejected: u64,
    pub last_error: Option<String>,
    pub flushes: u64,
}

/// One message as the recorder built it: what the MCAP writer and every [`RecordOutput`] receive.
/// The channel's schema is [`schema::schema_text`] of the topic.
#[derive(Debug, Clone, Copy)]
pub struct Record<'a> {
    pub topic: Topic,
    /// Robot/sim clock, nanoseconds (also the MCAP log and publish time).
    pub log_time_ns: u64,
    /// The message, JSON-encoded against the topic's schema.
    pub json: &'a [u8],
}

/// A consumer of records besides the session file. Runs on the recorder's thread after each
/// message is built, so it must not block: a live stream queues or drops, it never waits.
pub trait RecordOutput: Send {
    fn put(&mut self, record: &Record<'_>);
    /// Whether this output takes messages on `topic` now (a live stream with nobody subscribed
    /// does not). A recorder without a file builds only what some output wants.
    fn wants(&self, _topic: Topic) -> bool {
        true
    }
    /// The log time of a message nobody wanted, so an output can still follow the robot clock.
    fn skipped(&mut self, _log_time_ns: u64) {}
}

/// One session: the message builder, its file (if any) and its extra outputs.
pub struct Recorder {
    /// The session file; empty when there is none ([`Recorder::without_file`]).
    path: PathBuf,
    params: RecorderParams,
    /// `None` when the recorder has no file.
    writer: Option<mcap::Writer<SyncFile>>,
    outputs: Vec<Box<dyn RecordOutput>>,
    channels: [Option<u16>; Topic::ALL.len()],
    sequence: u32,
    buf: Vec<u8>,
    last_flush: Instant,
    stats: RecorderStats,
    // Change tracking and throttles (robot clock, seconds).
    odom_from_base: Option<Pose2>,
    last_goal: Option<Option<Pose2>>,
    last_path: Option<Arc<Vec<Pose2>>>,
    last_modes: Option<Modes>,
    last_status_s: Option<f64>,
    last_camera_tf_s: Option<f64>,
    camera_mount: Option<CameraMount>,
    last_depth_s: Option<f64>,
    map_written: Option<(u64, f64)>,
    map_pending: Option<(f64, u64, Arc<OccupancyGrid>)>,
}

impl Recorder {
    /// Creates `dir/dpoom-YYYYMMDD-HHMMSS.mcap` (a `-2`, `-3`... suffix if taken; never
    /// overwrites) and writes the session metadata.
    pub fn create(dir: &Path, meta: &SessionMeta, params: &RecorderParams) -> Result<Self, RecorderError> {
        std::fs::create_dir_all(dir).map_err(|source| RecorderError::CreateDir {
            dir: dir.display().to_string(),
            source,
        })?;
        let stamp = format_utc(meta.started_unix_s, false);
        let mut opened = None;
        for n in 1..=100 {
            let name = if n == 1 {
                format!("dpoom-{stamp}.mcap")
            } else {
                format!("dpoom-{stamp}-{n}.mcap")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(f) => {
                    opened = Some((path, f));
                    break;
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(source) => {
                    return Err(RecorderError::CreateFile {
                        path: path.display().to_string(),
                        source,
                    })
                }
            }
        }
        let (path, file) = opened.ok_or_else(|| RecorderError::NameTaken {
            dir: dir.display().to_string(),
            stamp: stamp.clone(),
        })?;
        Self::from_file(path, file, meta, params)
    }

    fn from_file(
        path: PathBuf,
        file: File,
        meta: &SessionMeta,
        params: &RecorderParams,
    ) -> Result<Self, RecorderError> {
        let sink = SyncFile {
            inner: BufWriter::with_capacity(64 * 1024, file),
            fsync: params.fsync,
        };
        let opts = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(params.zstd_level)
            // The recorder already has its own thread; zstd workers would compete with the
            // control loop for the robot's few cores.
            .compression_threads(0)
            .chunk_size(Some(params.chunk_size_bytes as u64))
            // Buffer each chunk and write it whole: a crash then never leaves a chunk header
            // whose length was still a placeholder.
            .disable_seeking(true)
            .profile("")
            .library(format!("dpoom {}", env!("CARGO_PKG_VERSION")));
        let p = path.display().to_string();
        let mut writer = opts.create(sink).map_err(|source| RecorderError::Mcap {
            path: p.clone(),
            source,
        })?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: schema::SESSION_METADATA_NAME.into(),
                metadata: meta.to_metadata(),
            })
            .map_err(|source| RecorderError::Mcap {
                path: p.clone(),
                source,
            })?;
        writer
            .flush()
            .map_err(|source| RecorderError::Mcap { path: p, source })?;
        Ok(Self::with_parts(path, Some(writer), params))
    }

    /// A recorder without a file: it builds the same messages with the same throttles and hands
    /// them to the outputs added with [`Self::with_output`] only.
    pub fn without_file(params: &RecorderParams) -> Self {
        Self::with_parts(PathBuf::new(), None, params)
    }

    /// Adds an output that receives every record after the file does.
    pub fn with_output(mut self, output: Box<dyn RecordOutput>) -> Self {
        self.outputs.push(output);
        self
    }

    fn with_parts(path: PathBuf, writer: Option<mcap::Writer<SyncFile>>, params: &RecorderParams) -> Self {
        Self {
            path,
            params: params.clone(),
            writer,
            outputs: Vec::new(),
            channels: [None; Topic::ALL.len()],
            sequence: 0,
            buf: Vec::with_capacity(16 * 1024),
            last_flush: Instant::now(),
            stats: RecorderStats::default(),
            odom_from_base: None,
            last_goal: None,
            last_path: None,
            last_modes: None,
            last_status_s: None,
            last_camera_tf_s: None,
            camera_mount: None,
            last_depth_s: None,
            map_written: None,
            map_pending: None,
        }
    }

    /// The session file (empty without one).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What errors name: the file, or the outputs when there is none.
    fn label(&self) -> String {
        if self.writer.is_some() {
            self.path.display().to_string()
        } else {
            "(no file; live outputs only)".into()
        }
    }

    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecorderError {
        RecorderError::Mcap {
            path: self.path.display().to_string(),
            source,
        }
    }

    fn stamp(&mut self, what: &'static str, stamp_s: f64) -> Result<u64, RecorderError> {
        convert::stamp_to_ns(stamp_s).map_err(|source| {
            self.stats.rejected += 1;
            let e = RecorderError::Stamp {
                path: self.label(),
                what,
                source,
            };
            self.stats.last_error = Some(e.to_string());
            e
        })
    }

    fn channel(&mut self, topic: Topic) -> Result<u16, RecorderError> {
        if let Some(id) = self.channels[topic.index()] {
            return Ok(id);
        }
        let path = self.path.display().to_string();
        let writer = self
            .writer
            .as_mut()
            .ok_or(RecorderError::Finished { path: path.clone() })?;
        let schema = schema::schema_text(topic);
        let sid = writer
            .add_schema(topic.schema_name(), schema::SCHEMA_ENCODING, schema.as_bytes())
            .map_err(|source| RecorderError::Mcap {
                path: path.clone(),
                source,
            })?;
        let cid = writer
            .add_channel(sid, topic.name(), schema::MESSAGE_ENCODING, &BTreeMap::new())
            .map_err(|source| RecorderError::Mcap { path, source })?;
        self.channels[topic.index()] = Some(cid);
        Ok(cid)
    }

    /// Whether the file or some output takes `topic` now.
    fn wanted(&self, topic: Topic) -> bool {
        self.writer.is_some() || self.outputs.iter().any(|o| o.wants(topic))
    }

    fn skip(&mut self, log_time_ns: u64) {
        for o in &mut self.outputs {
            o.skipped(log_time_ns);
        }
    }

    /// Serializes `msg` once into the [`Record`] on `topic` at `log_time_ns`, writes it to the
    /// file and hands the same bytes to every output (nothing when nobody wants the topic).
    fn put<T: Serialize>(&mut self, topic: Topic, log_time_ns: u64, msg: &T) -> Result<(), RecorderError> {
        if !self.wanted(topic) {
            self.skip(log_time_ns);
            return Ok(());
        }
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).map_err(|source| RecorderError::Json {
            path: self.label(),
            what: topic.schema_name(),
            source,
        })?;
        if self.writer.is_some() {
            let channel_id = self.channel(topic)?;
            self.sequence = self.sequence.wrapping_add(1);
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            };
            let path = self.path.display().to_string();
            let writer = self.writer.as_mut().ok_or(RecorderError::Finished { path })?;
            if let Err(e) = writer.write_to_known_channel(&header, &self.buf) {
                return Err(self.mcap_err(e));
            }
        }
        let record = Record {
            topic,
            log_time_ns,
            json: &self.buf,
        };
        for o in &mut self.outputs {
            o.put(&record);
        }
        self.stats.messages += 1;
        Ok(())
    }

    /// Closes the open chunk and flushes if `flush_interval_s` of wall time has passed. Called
    /// after every write; [`run_recorder`] also calls it when the channel is quiet.
    pub fn flush_if_due(&mut self, now: Instant) -> Result<(), RecorderError> {
        if now.duration_since(self.last_flush).as_secs_f64() >= self.params.flush_interval_s {
            self.flush()?;
            self.last_flush = now;
        }
        Ok(())
    }

    /// Closes the open chunk and flushes the file (a rate-limited map stays pending: flushes
    /// follow wall time, and the map's rate limit is on the robot clock).
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        let Some(writer) = self.writer.as_mut() else {
            // Nothing buffered: outputs take records as they are built.
            return Ok(());
        };
        writer.flush().map_err(|e| RecorderError::Mcap {
            path: self.path.display().to_string(),
            source: e,
        })?;
        self.stats.flushes += 1;
        Ok(())
    }

    fn due(last: Option<f64>, now_s: f64, rate_hz: f64) -> bool {
        match last {
            None => true,
            Some(l) => now_s - l >= 1.0 / rate_hz || now_s < l,
        }
    }

    /// Records one telemetry snapshot: transforms, poses, the navigation state, lanes and command
    /// at full rate; goal, path, modes on change; the map on change at most
    /// `map_max_rate_hz`; battery, task rates and the camera transform at `status_rate_hz`.
    /// (So lanes and commands that travel in the telemetry need no separate
    /// [`Self::write_lanes`]/[`Self::write_command`] call.)
    pub fn write_telemetry(&mut self, t: &Telemetry) -> Result<(), RecorderError> {
        let ns = self.stamp("telemetry", t.stamp_s)?;
        let ts = Time::from_ns(ns);
        // map -> odom -> base_link. Without odometry the whole estimate is odom -> base_link.
        let odom_from_base = self.odom_from_base.unwrap_or(t.pose);
        let map_from_odom = t.pose.compose(&odom_from_base.inverse());
        let mut transforms = vec![
            FrameTransform::planar(ts, convert::MAP_FRAME, convert::ODOM_FRAME, &map_from_odom),
            FrameTransform::planar(ts, convert::ODOM_FRAME, convert::BASE_FRAME, &odom_from_base),
        ];
        if let Some(mount) = self.camera_mount {
            if Self::due(self.last_camera_tf_s, t.stamp_s, self.params.status_rate_hz) {
                transforms.extend(convert::camera_transforms(ts, &mount));
                self.last_camera_tf_s = Some(t.stamp_s);
            }
        }
        self.put(Topic::Tf, ns, &FrameTransforms { transforms })?;
        self.put(
            Topic::Pose,
            ns,
            &PoseInFrame {
                timestamp: ts,
                frame_id: convert::MAP_FRAME.into(),
                pose: Pose::from_pose2(&t.pose),
            },
        )?;
        if let Some(tp) = &t.true_pose {
            self.put(
                Topic::TruePose,
                ns,
                &PoseInFrame {
                    timestamp: ts,
                    frame_id: convert::MAP_FRAME.into(),
                    pose: Pose::from_pose2(tp),
                },
            )?;
        }
        let state = json!({
            "timestamp": ts,
            "stamp_s": t.stamp_s,
            "pose": convert::pose2_value(&t.pose),
            "true_pose": t.true_pose.as_ref().map(convert::pose2_value),
            "velocity": convert::velocity_value(&t.velocity),
            "command": convert::velocity_value(&t.command),
            "commander": convert::commander_name(t.commander),
            "local_policy": convert::policy_name(t.local_policy),
            "estop": t.estop,
            "slam_mode": convert::slam_mode_name(t.slam_mode),
            "localized": t.localized,
            "blocker": convert::blocker_value(&t.blocker),
            "goal": t.goal.as_ref().map(convert::pose2_value),
            "goal_in_base": t.goal.as_ref().map(|g| convert::goal_in_base_value(&t.pose, g)),
            "distance_remaining_m": t.distance_remaining_m.filter(|d| d.is_finite()),
            "eta_s": t.eta_s.filter(|d| d.is_finite()),
            "replans": t.replans,
            "max_step_mm": convert::finite_or_zero(t.max_step_mm),
            "map_revision": t.map_revision,
        });
        self.put(Topic::State, ns, &state)?;
        self.write_lanes(t.stamp_s, &t.lanes)?;
        self.write_command(t.stamp_s, t.command, t.commander)?;

        if self.last_goal != Some(t.goal) {
            if let Some(g) = &t.goal {
                self.put(
                    Topic::Goal,
                    ns,
                    &PoseInFrame {
                        timestamp: ts,
                        frame_id: convert::MAP_FRAME.into(),
                        pose: Pose::from_pose2(g),
                    },
                )?;
            }
            self.last_goal = Some(t.goal);
        }
        let path_changed = match &self.last_path {
            None => true,
            Some(p) => !Arc::ptr_eq(p, &t.path) && **p != *t.path,
        };
        if path_changed {
            self.write_path(t.stamp_s, &t.path)?;
            self.last_path = Some(t.path.clone());
        }
        let modes = Modes::of(t);
        let changed = modes.changed_from(self.last_modes.as_ref());
        if !changed.is_empty() {
            let msg = json!({
                "timestamp": ts,
                "commander": convert::commander_name(modes.commander),
                "local_policy": convert::policy_name(modes.local_policy),
                "slam_mode": convert::slam_mode_name(modes.slam_mode),
                "estop": modes.estop,
                "localized": modes.localized,
                "blocker": convert::blocker_value(&modes.blocker),
                "changed": changed,
            });
            self.put(Topic::Mode, ns, &msg)?;
            self.last_modes = Some(modes);
        }
        if let Some(map) = &t.map {
            self.write_map(t.stamp_s, t.map_revision, map)?;
        }
        if Self::due(self.last_status_s, t.stamp_s, self.params.status_rate_hz) {
            if let Some(v) = t.battery_v {
                let msg = json!({
                    "timestamp": ts,
                    "voltage_v": convert::finite_or_zero(v),
                    "warn_v": t.battery_warn_v,
                    "full_v": t.battery_full_v,
                    "empty_v": t.battery_empty_v,
                });
                self.put(Topic::Battery, ns, &msg)?;
            }
            let tasks: Vec<Value> = t
                .rates
                .iter()
                .map(|r| {
                    json!({
                        "name": r.name,
                        "target_hz": convert::finite_or_zero(r.target_hz),
                        "achieved_hz": convert::finite_or_zero(r.achieved_hz),
                        "staleness_s": convert::finite_or_zero(r.staleness_s),
                    })
                })
                .collect();
            self.put(Topic::TaskRates, ns, &json!({"timestamp": ts, "tasks": tasks}))?;
            self.last_status_s = Some(t.stamp_s);
        }
        self.flush_if_due(Instant::now())
    }

    /// Records the wheel-odometry estimate `odom_from_base`; later transforms split the
    /// telemetry's `map_from_base` into `map -> odom` (the SLAM correction) and this.
    pub fn write_odometry(&mut self, stamp_s: f64, odom_from_base: Pose2) -> Result<(), RecorderError> {
        let ns = self.stamp("odometry", stamp_s)?;
        self.odom_from_base = Some(odom_from_base);
        let msg = PoseInFrame {
            timestamp: Time::from_ns(ns),
            frame_id: convert::ODOM_FRAME.into(),
            pose: Pose::from_pose2(&odom_from_base),
        };
        self.put(Topic::Odom, ns, &msg)?;
        self.flush_if_due(Instant::now())
    }

    /// Whether a depth frame stamped `stamp_s` would be recorded now (so a caller can skip
    /// copying frames that [`Self::write_depth`] would throttle away).
    pub fn depth_due(params: &RecorderParams, last_depth_s: Option<f64>, stamp_s: f64) -> bool {
        params.depth_full || (params.depth_rate_hz > 0.0 && Self::due(last_depth_s, stamp_s, params.depth_rate_hz))
    }

    /// Records a depth frame if `depth_rate_hz` allows, downsampled, with its calibration (every
    /// frame at full resolution as `32FC1` with `depth_full`). Returns whether it was written.
    pub fn write_depth(&mut self, frame: &DepthFrame) -> Result<bool, RecorderError> {
        self.camera_mount = Some(frame.mount);
        if !Self::depth_due(&self.params, self.last_depth_s, frame.stamp_s) {
            return Ok(false);
        }
        let ns = self.stamp("depth frame", frame.stamp_s)?;
        let ts = Time::from_ns(ns);
        let (f, encoding) = if self.params.depth_full {
            (1, DepthEncoding::F32)
        } else {
            (self.params.depth_downsample, self.params.depth_encoding)
        };
        // The costliest message (downsampling, base64): not built when nobody takes it.
        if self.wanted(Topic::Depth) {
            let img = convert::depth_message(ts, &frame.image, f, encoding);
            self.put(Topic::Depth, ns, &img)?;
        } else {
            self.skip(ns);
        }
        self.put(
            Topic::DepthCalibration,
            ns,
            &convert::calibration_message(ts, &frame.intrinsics, f),
        )?;
        self.last_depth_s = Some(frame.stamp_s);
        self.flush_if_due(Instant::now())?;
        Ok(true)
    }

    pub fn write_wheels(&mut self, w: &WheelTicks) -> Result<(), RecorderError> {
        let ns = self.stamp("wheel ticks", w.stamp_s)?;
        let msg = json!({"timestamp": Time::from_ns(ns), "left_ticks": w.left_ticks, "right_ticks": w.right_ticks});
        self.put(Topic::Wheels, ns, &msg)?;
        self.flush_if_due(Instant::now())
    }

    pub fn write_imu(&mut self, s: &ImuSample) -> Result<(), RecorderError> {
        let ns = self.stamp("IMU sample", s.stamp_s)?;
        let f = |v: [f64; 3]| v.map(convert::finite_or_zero);
        let msg = json!({"timestamp": Time::from_ns(ns), "gyro_radps": f(s.gyro_radps), "accel_mps2": f(s.accel_mps2)});
        self.put(Topic::Imu, ns, &msg)?;
        self.flush_if_due(Instant::now())
    }

    pub fn write_command(
        &mut self,
        stamp_s: f64,
        cmd: VelocityCommand,
        commander: Commander,
    ) -> Result<(), RecorderError> {
        let ns = self.stamp("velocity command", stamp_s)?;
        let msg = json!({
            "timestamp": Time::from_ns(ns),
            "linear_mps": convert::finite_or_zero(cmd.linear_mps),
            "angular_radps": convert::finite_or_zero(cmd.angular_radps),
            "commander": convert::commander_name(commander),
        });
        self.put(Topic::Command, ns, &msg)
    }

    pub fn write_lanes(&mut self, stamp_s: f64, lanes: &[LaneView]) -> Result<(), RecorderError> {
        let ns = self.stamp("lanes", stamp_s)?;
        let msg = convert::lanes_value(Time::from_ns(ns), lanes);
        self.put(Topic::Lanes, ns, &msg)
    }

    /// Records an operator action; a [`Command::Bookmark`] is also written as a bookmark.
    pub fn write_operator(&mut self, stamp_s: f64, cmd: &Command) -> Result<(), RecorderError> {
        let ns = self.stamp("operator action", stamp_s)?;
        self.put(Topic::Operator, ns, &convert::operator_value(Time::from_ns(ns), cmd))?;
        if let Command::Bookmark(text) = cmd {
            self.bookmark(stamp_s, text)?;
        }
        self.flush_if_due(Instant::now())
    }

    pub fn bookmark(&mut self, stamp_s: f64, text: &str) -> Result<(), RecorderError> {
        let ns = self.stamp("bookmark", stamp_s)?;
        self.put(
            Topic::Bookmark,
            ns,
            &json!({"timestamp": Time::from_ns(ns), "text": text}),
        )
    }

    pub fn write_log(&mut self, line: &LogLine) -> Result<(), RecorderError> {
        let ns = self.stamp("log line", line.stamp_s)?;
        let msg = json!({
            "timestamp": Time::from_ns(ns),
            "level": convert::log_level(line.level),
            "message": line.text,
            "name": "dpoom",
            "file": "",
            "line": 0,
        });
        self.put(Topic::Log, ns, &msg)?;
        self.flush_if_due(Instant::now())
    }

    /// Records the occupancy grid when `revision` differs from the last one written, at most
    /// `map_max_rate_hz`; a newer revision that arrives too soon is kept and written by the first
    /// call after the interval, or at finish, stamped with the latest call.
    pub fn write_map(&mut self, stamp_s: f64, revision: u64, grid: &Arc<OccupancyGrid>) -> Result<(), RecorderError> {
        if self.map_written.is_some_and(|(rev, _)| rev == revision) {
            self.map_pending = None;
            return Ok(());
        }
        self.stamp("map", stamp_s)?;
        // The grid is still current at this stamp, so a pending revision takes the newest one
        // (which also keeps log times in order).
        self.map_pending = Some((stamp_s, revision, grid.clone()));
        self.write_pending_map(false)
    }

    fn write_pending_map(&mut self, force: bool) -> Result<(), RecorderError> {
        let Some((stamp_s, revision, grid)) = self.map_pending.clone() else {
            return Ok(());
        };
        let last_s = self.map_written.map(|(_, s)| s);
        if !force && !Self::due(last_s, stamp_s, self.params.map_max_rate_hz) {
            return Ok(());
        }
        let ns = self.stamp("map", stamp_s)?;
        let msg = convert::grid_message(Time::from_ns(ns), &grid);
        self.put(Topic::Map, ns, &msg)?;
        self.map_written = Some((revision, stamp_s));
        self.map_pending = None;
        Ok(())
    }

    /// Records the global path in `map`.
    pub fn write_path(&mut self, stamp_s: f64, path: &[Pose2]) -> Result<(), RecorderError> {
        let ns = self.stamp("path", stamp_s)?;
        let msg = PosesInFrame {
            timestamp: Time::from_ns(ns),
            frame_id: convert::MAP_FRAME.into(),
            poses: path.iter().map(Pose::from_pose2).collect(),
        };
        self.put(Topic::Path, ns, &msg)
    }

    /// Records MORP's virtual scan in `base_link`: `ranges_m` at equal steps from
    /// `start_angle_rad` to `end_angle_rad` (counter-clockwise from +x).
    pub fn write_scan(
        &mut self,
        stamp_s: f64,
        start_angle_rad: f64,
        end_angle_rad: f64,
        ranges_m: &[f64],
    ) -> Result<(), RecorderError> {
        let ns = self.stamp("scan", stamp_s)?;
        let msg = convert::scan_message(Time::from_ns(ns), start_angle_rad, end_angle_rad, ranges_m);
        self.put(Topic::Scan, ns, &msg)
    }

    /// Writes what is pending, the summary section and the footer; the file is then complete.
    pub fn finish(mut self) -> Result<RecorderStats, RecorderError> {
        self.write_pending_map(true)?;
        let path = self.path.display().to_string();
        let Some(mut writer) = self.writer.take() else {
            return Ok(self.stats);
        };
        writer.finish().map_err(|source| RecorderError::Mcap {
            path: path.clone(),
            source,
        })?;
        let mut sink = writer.into_inner();
        sink.flush()
            .map_err(|e| RecorderError::Mcap { path, source: e.into() })?;
        Ok(self.stats)
    }
}

/// One thing to record, as sent from the control loop to the recorder thread.
#[derive(Debug, Clone)]
pub enum RecordMsg {
    Telemetry(Box<Telemetry>),
    Odometry {
        stamp_s: f64,
        odom_from_base: Pose2,
    },
    /// Shared with whoever else holds the frame (the console's frame channel), so queueing it
    /// costs no copy.
    Depth(Arc<DepthFrame>),
    Wheels(WheelTicks),
    Imu(ImuSample),
    Command {
        stamp_s: f64,
        cmd: VelocityCommand,
        commander: Commander,
    },
    Lanes {
        stamp_s: f64,
        lanes: Vec<LaneView>,
    },
    Operator {
        stamp_s: f64,
        cmd: Command,
    },
    Bookmark {
        stamp_s: f64,
        text: String,
    },
    Log(LogLine),
    Map {
        stamp_s: f64,
        revision: u64,
        grid: Arc<OccupancyGrid>,
    },
    Path {
        stamp_s: f64,
        path: Arc<Vec<Pose2>>,
    },
    Scan {
        stamp_s: f64,
        start_angle_rad: f64,
        end_angle_rad: f64,
        ranges_m: Vec<f64>,
    },
    /// Finish the file and return.
    Stop,
}

impl Recorder {
    /// Records one message.
    pub fn record(&mut self, msg: &RecordMsg) -> Result<(), RecorderError> {
        match msg {
            RecordMsg::Telemetry(t) => self.write_telemetry(t),
            RecordMsg::Odometry {
                stamp_s,
                odom_from_base,
            } => self.write_odometry(*stamp_s, *odom_from_base),
            RecordMsg::Depth(f) => self.write_depth(f).map(|_| ()),
            RecordMsg::Wheels(w) => self.write_wheels(w),
            RecordMsg::Imu(s) => self.write_imu(s),
            RecordMsg::Command {
                stamp_s,
                cmd,
                commander,
            } => self.write_command(*stamp_s, *cmd, *commander),
            RecordMsg::Lanes { stamp_s, lanes } => self.write_lanes(*stamp_s, lanes),
            RecordMsg::Operator { stamp_s, cmd } => self.write_operator(*stamp_s, cmd),
            RecordMsg::Bookmark { stamp_s, text } => self.bookmark(*stamp_s, text),
            RecordMsg::Log(l) => self.write_log(l),
            RecordMsg::Map {
                stamp_s,
                revision,
                grid,
            } => self.write_map(*stamp_s, *revision, grid),
            RecordMsg::Path { stamp_s, path } => self.write_path(*stamp_s, path),
            RecordMsg::Scan {
                stamp_s,
                start_angle_rad,
                end_angle_rad,
                ranges_m,
            } => self.write_scan(*stamp_s, *start_angle_rad, *end_angle_rad, ranges_m),
            RecordMsg::Stop => Ok(()),
        }
    }
}

/// Records messages from `rx` until [`RecordMsg::Stop`] or until every sender is gone, then
/// finishes the file. Flushes on time even when the channel is quiet. A message with bad
/// content (a non-finite stamp) is skipped and counted in [`RecorderStats::rejected`]; an I/O or
/// MCAP failure ends the loop with the error (the file then reads up to its last flush).
pub fn run_recorder(rx: Receiver<RecordMsg>, mut recorder: Recorder) -> Result<RecorderStats, RecorderError> {
    let tick = Duration::from_secs_f64(recorder.params.flush_interval_s / 2.0);
    loop {
        match rx.recv_timeout(tick) {
            Ok(RecordMsg::Stop) | Err(RecvTimeoutError::Disconnected) => break,
            Ok(msg) => match recorder.record(&msg) {
                Ok(()) | Err(RecorderError::Stamp { .. }) => {}
                Err(e) => return Err(e),
            },
            Err(RecvTimeoutError::Timeout) => {}
        }
        recorder.flush_if_due(Instant::now())?;
    }
    recorder.finish()
}

#[cfg(test)]
pub(crate) mod tests;
