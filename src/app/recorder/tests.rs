use std::collections::BTreeMap;
use std::sync::mpsc;

use super::read::{self, info, recover, replay_poses};
use super::schema::{schema_json, Topic};
use super::*;

/// A session's metadata for tests (also the live stream's tests).
pub(crate) fn meta() -> SessionMeta {
    SessionMeta {
        started_unix_s: 1_700_000_000,
        version: "0.1.0".into(),
        git_revision: "abc1234".into(),
        backend: "sim".into(),
        world: "corridor".into(),
        config_toml: "[robot]\nmax_linear_mps = 0.26\n".into(),
        extra: BTreeMap::new(),
    }
}

fn params() -> RecorderParams {
    // Small chunks so a short session spans many of them; fsync off to keep tests fast.
    RecorderParams {
        chunk_size_bytes: 8 * 1024,
        fsync: false,
        ..RecorderParams::default()
    }
}

/// Records a 3 s synthetic session at 20 Hz and returns its path and the recorded poses.
fn session(dir: &Path) -> (PathBuf, Vec<Pose2>) {
    let mut rec = Recorder::create(dir, &meta(), &params()).unwrap();
    let poses = synth::drive(&mut rec, 3.0, 20.0, (64, 48)).unwrap();
    let path = rec.path().to_path_buf();
    rec.finish().unwrap();
    (path, poses)
}

/// Checks a decoded message against the `required` keys and basic types of its schema,
/// recursively (the Python cross-check does this with a full validator).
pub(crate) fn check_against(schema: &Value, v: &Value, at: &str) {
    if let Some(one_of) = schema.get("oneOf").and_then(|o| o.as_array()) {
        assert!(
            one_of.iter().any(|s| s.get("type").is_none_or(|t| type_ok(t, v))),
            "{at}: {v} matches no alternative"
        );
        return;
    }
    if let Some(t) = schema.get("type") {
        assert!(type_ok(t, v), "{at}: {v} is not {t}");
    }
    if let Some(req) = schema.get("required").and_then(|r| r.as_array()) {
        for k in req {
            let k = k.as_str().unwrap();
            assert!(v.get(k).is_some(), "{at}: missing {k}");
        }
    }
    if let (Some(props), Some(obj)) = (schema.get("properties").and_then(|p| p.as_object()), v.as_object()) {
        for (k, s) in props {
            if let Some(x) = obj.get(k) {
                check_against(s, x, &format!("{at}.{k}"));
            }
        }
    }
    if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
        for (i, x) in arr.iter().enumerate() {
            check_against(items, x, &format!("{at}[{i}]"));
        }
    }
}

fn type_ok(t: &Value, v: &Value) -> bool {
    match t.as_str().unwrap_or("") {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64(),
        "boolean" => v.is_boolean(),
        "null" => v.is_null(),
        _ => true,
    }
}

#[test]
fn a_session_reads_back_through_the_mcap_crate_and_matches_its_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let (path, poses) = session(dir.path());
    assert_eq!(
        path.file_name().unwrap().to_str().unwrap(),
        "dpoom-20231114-221320.mcap"
    );
    let bytes = std::fs::read(&path).unwrap();
    // The crate's own strict reader (end magic required) reads it: the file is finished.
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        let topic = Topic::from_name(&m.channel.topic).unwrap();
        assert_eq!(schema.name, topic.schema_name());
        let declared: Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(declared, schema_json(&schema.name).unwrap());
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        check_against(&declared, &v, &m.channel.topic);
        // The message timestamp is the log time.
        // foxglove.FrameTransforms has no timestamp of its own: each transform carries one.
        let stamp = if topic == Topic::Tf {
            &v["transforms"][0]["timestamp"]
        } else {
            &v["timestamp"]
        };
        let ts: convert::Time = serde_json::from_value(stamp.clone()).unwrap();
        assert_eq!(ts.to_ns(), m.log_time, "{}", m.channel.topic);
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
    }
    let n = poses.len();
    assert_eq!(n, 60);
    for t in [
        Topic::Pose,
        Topic::State,
        Topic::Lanes,
        Topic::Command,
        Topic::Tf,
        Topic::Odom,
        Topic::Wheels,
        Topic::Imu,
        Topic::Scan,
    ] {
        assert_eq!(counts[t.name()], n, "{} at full rate", t.name());
    }
    // Depth throttled to 2 Hz over 3 s (frames at 0.05 .. 3.0 s): 0.05, 0.55, ..., 2.55.
    assert_eq!(counts[Topic::Depth.name()], 6);
    assert_eq!(counts[Topic::DepthCalibration.name()], 6);
    // Map changes at 2 Hz but is written at most at 1 Hz, plus the last revision at finish.
    let maps = counts[Topic::Map.name()];
    assert!((3..=4).contains(&maps), "{maps} maps");
    assert_eq!(counts[Topic::Goal.name()], 1);
    assert_eq!(counts[Topic::Bookmark.name()], 1);
    assert_eq!(counts[Topic::Operator.name()], 2);
    // Modes: the first snapshot, then the switch from teleop to MORP-RB.
    assert_eq!(counts[Topic::Mode.name()], 2);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() > 5,
        "small chunks: {}",
        summary.chunk_indexes.len()
    );
    assert!(summary.chunk_indexes.iter().all(|c| c.compression == "zstd"));
}

#[test]
fn the_last_map_revision_is_written_even_when_it_came_too_soon() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    let grid = Arc::new(OccupancyGrid::new(
        crate::nav::grid::MapLimits::new(4, 4, 0.1, 0.0, 0.0),
        crate::nav::grid::CellState::Free,
    ));
    rec.write_map(0.0, 1, &grid).unwrap();
    rec.write_map(0.2, 2, &grid).unwrap(); // too soon: pending
    rec.write_map(0.3, 2, &grid).unwrap(); // same revision, still pending
    let path = rec.path().to_path_buf();
    rec.finish().unwrap();
    let i = info(&path).unwrap();
    let maps: Vec<_> = i.channels.values().filter(|c| c.topic == "/map").collect();
    assert_eq!(maps[0].count, 2);
    assert_eq!(maps[0].last_ns, 300_000_000);
}

#[test]
fn info_lists_duration_channels_rates_and_bookmarks() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = session(dir.path());
    let i = info(&path).unwrap();
    assert!(i.end.finished);
    assert!((i.duration_s() - 3.0).abs() < 1e-9, "{}", i.duration_s());
    assert_eq!(i.bookmarks.len(), 1);
    assert_eq!(i.bookmarks[0].text, "doorway");
    assert_eq!(i.bookmarks[0].log_time_ns, 1_000_000_000);
    let state = i.channels.values().find(|c| c.topic == "/dpoom/state").unwrap();
    assert!((state.rate_hz().unwrap() - 20.0).abs() < 1e-6);
    let meta = &i.end.metadata[schema::SESSION_METADATA_NAME];
    assert_eq!(meta["git_revision"], "abc1234");
    assert_eq!(meta["started_utc"], "2023-11-14T22:13:20Z");
    let text = i.render("x.mcap");
    assert!(text.contains("finished") && !text.contains("unfinished"), "{text}");
    assert!(
        text.contains("foxglove.FrameTransforms") && text.contains("doorway"),
        "{text}"
    );
}

#[test]
fn replay_reproduces_the_recorded_poses_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (path, poses) = session(dir.path());
    let (replayed, end) = replay_poses(&path).unwrap();
    assert!(end.finished);
    let replayed: Vec<Pose2> = replayed.into_iter().map(|(_, p)| p).collect();
    assert_eq!(replayed, poses);
}

/// Messages as (topic, log time, bytes) in file order.
fn messages(bytes: &[u8]) -> Vec<(String, u64, Vec<u8>)> {
    let mut out = Vec::new();
    read::scan(
        bytes,
        |m| -> Result<(), ()> {
            out.push((m.channel.topic.clone(), m.log_time_ns, m.data.to_vec()));
            Ok(())
        },
        |_| Ok(()),
    )
    .unwrap();
    out
}

#[test]
fn a_file_cut_anywhere_reads_up_to_the_cut_and_recovers_into_a_finished_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = session(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    let all = messages(&bytes);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    // Messages per chunk, to know how many a cut must keep at least.
    let per_chunk: Vec<(u64, usize)> = summary
        .chunk_indexes
        .iter()
        .map(|c| {
            (
                c.chunk_start_offset + c.chunk_length,
                summary.stream_chunk(&bytes, c).unwrap().count(),
            )
        })
        .collect();
    let len = bytes.len();
    let cuts = [
        9,
        100,
        len / 7,
        len / 3 + 13,
        len / 2,
        2 * len / 3 + 1,
        len - 100,
        len - 1,
    ];
    for cut in cuts {
        let cut_path = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let i = info(&cut_path).unwrap();
        assert!(!i.end.finished, "cut at {cut}");
        assert!(i.render("c").contains("unfinished"));
        let must_keep: usize = per_chunk
            .iter()
            .filter(|(end, _)| *end as usize <= cut)
            .map(|(_, n)| n)
            .sum();
        let out = dir.path().join(format!("cut-{cut}.recovered.mcap"));
        let end = recover(&cut_path, &out).unwrap();
        assert!(!end.finished);
        let got = std::fs::read(&out).unwrap();
        // The recovered file is finished (strict reader, summary present) ...
        assert!(mcap::Summary::read(&got).unwrap().is_some(), "cut at {cut}");
        let rec = messages(&got);
        assert_eq!(rec.len() as u64, end.messages);
        // ... holds at least every message of the chunks before the cut, and exactly the
        // original messages in order.
        assert!(rec.len() >= must_keep, "cut at {cut}: {} < {must_keep}", rec.len());
        assert_eq!(&all[..rec.len()], &rec[..], "cut at {cut}");
        // The session metadata survives whenever its record was before the cut.
        if cut > 200 {
            assert!(info(&out)
                .unwrap()
                .end
                .metadata
                .contains_key(schema::SESSION_METADATA_NAME));
        }
        assert!(matches!(
            recover(&cut_path, &out),
            Err(read::ReadError::OutputExists { .. })
        ));
    }
    // Cut just before the closing magic: every message is still there.
    let out_full = dir.path().join("cut-1.recovered.mcap");
    std::fs::write(dir.path().join("cut-1.mcap"), &bytes[..len - 1]).unwrap();
    recover(&dir.path().join("cut-1.mcap"), &out_full).unwrap();
    assert_eq!(messages(&std::fs::read(&out_full).unwrap()).len(), all.len());
}

#[test]
fn what_was_flushed_before_a_crash_is_on_disk_and_recoverable() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    synth::drive(&mut rec, 1.0, 20.0, (32, 24)).unwrap();
    rec.flush().unwrap();
    let written = rec.stats().messages;
    // The file as a SIGKILL would leave it now: no summary, no footer.
    let crashed = dir.path().join("crashed.mcap");
    std::fs::copy(rec.path(), &crashed).unwrap();
    let i = info(&crashed).unwrap();
    assert!(!i.end.finished);
    assert_eq!(i.end.messages, written);
    let out = dir.path().join("fixed.mcap");
    assert_eq!(recover(&crashed, &out).unwrap().messages, written);
    assert!(info(&out).unwrap().end.finished);
    rec.finish().unwrap();
}

#[test]
fn run_recorder_records_from_a_channel_and_finishes_on_stop() {
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    let path = rec.path().to_path_buf();
    let (tx, rx) = mpsc::sync_channel(64);
    let worker = std::thread::spawn(move || run_recorder(rx, rec));
    for k in 0..50 {
        let mut t = Telemetry::empty("sim");
        t.stamp_s = k as f64 * 0.05;
        tx.send(RecordMsg::Telemetry(Box::new(t))).unwrap();
    }
    // A bad stamp is skipped and counted, not fatal.
    tx.send(RecordMsg::Bookmark {
        stamp_s: f64::NAN,
        text: "bad".into(),
    })
    .unwrap();
    tx.send(RecordMsg::Bookmark {
        stamp_s: 2.5,
        text: "end".into(),
    })
    .unwrap();
    tx.send(RecordMsg::Stop).unwrap();
    let stats = worker.join().unwrap().unwrap();
    assert_eq!(stats.rejected, 1);
    assert!(
        stats.last_error.as_deref().unwrap_or("").contains("NaN"),
        "{:?}",
        stats.last_error
    );
    let i = info(&path).unwrap();
    assert!(i.end.finished);
    assert_eq!(i.bookmarks.iter().map(|b| b.text.as_str()).collect::<Vec<_>>(), ["end"]);
    assert_eq!(i.channels.values().find(|c| c.topic == "/pose").unwrap().count, 50);
}

#[test]
fn a_dropped_recorder_leaves_a_finished_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    rec.bookmark(0.5, "x").unwrap();
    let path = rec.path().to_path_buf();
    drop(rec);
    assert!(info(&path).unwrap().end.finished);
}

#[test]
fn file_names_come_from_the_start_time_and_never_overwrite() {
    assert_eq!(format_utc(0, false), "19700101-000000");
    assert_eq!(format_utc(951_782_400, true), "2000-02-29T00:00:00Z");
    assert_eq!(format_utc(-1, true), "1969-12-31T23:59:59Z");
    let dir = tempfile::tempdir().unwrap();
    let a = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    let b = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    assert_eq!(
        b.path().file_name().unwrap().to_str().unwrap(),
        "dpoom-20231114-221320-2.mcap"
    );
    assert_ne!(a.path(), b.path());
}

#[test]
fn not_an_mcap_file_is_named_in_the_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, b"hello world, not mcap").unwrap();
    let e = info(&p).unwrap_err().to_string();
    assert!(e.contains("notes.txt") && e.contains("not an MCAP"), "{e}");
}

#[test]
fn params_default_is_valid_and_bad_values_are_named() {
    RecorderParams::default().validate().unwrap();
    let e = RecorderParams {
        depth_downsample: 0,
        ..RecorderParams::default()
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(e.contains("recorder.depth_downsample"), "{e}");
    let e = RecorderParams {
        flush_interval_s: f64::NAN,
        ..RecorderParams::default()
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(e.contains("recorder.flush_interval_s"), "{e}");
    let p: RecorderParams = toml::from_str("depth_encoding = \"32FC1\"\n").unwrap();
    assert_eq!(p.depth_encoding, DepthEncoding::F32);
    assert!(toml::from_str::<RecorderParams>("depth_rate = 1.0\n").is_err());
}

#[test]
fn transforms_split_the_estimate_into_slam_correction_and_odometry() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::create(dir.path(), &meta(), &params()).unwrap();
    let odom = Pose2::new(1.0, 0.0, 0.0);
    rec.write_odometry(1.0, odom).unwrap();
    let mut t = Telemetry::empty("sim");
    t.stamp_s = 1.0;
    t.pose = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
    rec.write_telemetry(&t).unwrap();
    let path = rec.path().to_path_buf();
    rec.finish().unwrap();
    let bytes = std::fs::read(path).unwrap();
    let tf = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .find(|m| m.channel.topic == "/tf")
        .unwrap();
    let tf: convert::FrameTransforms = serde_json::from_slice(&tf.data).unwrap();
    let map_from_odom = Pose2::new(
        tf.transforms[0].translation.x,
        tf.transforms[0].translation.y,
        tf.transforms[0].rotation.yaw_rad(),
    );
    let odom_from_base = Pose2::new(
        tf.transforms[1].translation.x,
        tf.transforms[1].translation.y,
        tf.transforms[1].rotation.yaw_rad(),
    );
    assert_eq!(
        (
            tf.transforms[0].parent_frame_id.as_str(),
            tf.transforms[1].child_frame_id.as_str()
        ),
        ("map", "base_link")
    );
    let composed = map_from_odom.compose(&odom_from_base);
    assert!(composed.distance_to(&t.pose) < 1e-12 && (composed.yaw_rad - t.pose.yaw_rad).abs() < 1e-12);
    assert!(odom_from_base.distance_to(&odom) < 1e-12);
}
