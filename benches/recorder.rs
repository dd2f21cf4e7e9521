//! What recording costs, per 30 Hz control frame (budget: 1 ms on the control loop).
//!
//! - `control loop, recording on`: what the console's control task pays per frame with a
//!   recording running: the tap's work and the `try_send`s of one frame's messages (the decided
//!   depth frame as an `Arc`, the telemetry snapshot, the lane scan, one wheel sample and seven
//!   IMU samples, as the 200 Hz IMU delivers between frames), into a real [`RecordSink`] whose
//!   recorder thread writes a real file concurrently (default parameters, fsync included, depth
//!   at 2 Hz). Frames are paced at 30 Hz of wall time so the recorder thread runs as it would on
//!   the robot, competing for the cores; only the control-side work is timed. Drops are printed
//!   at the end (a non-zero count means the recorder could not keep up at 30 Hz).
//! - `recorder thread`: the serialization, compression and writing one frame costs the recorder
//!   thread (must stay well under the 33 ms frame period): `write_telemetry` (state, transforms,
//!   poses, lanes, command), an explicit `write_lanes` and `write_command`, and a full 848x480
//!   depth frame every 10th frame (downsampled 4x, 16UC1).
//! - `recorder thread, one full-rate depth frame`: what `--record-depth full` adds per frame on
//!   the recorder thread (848x480 32FC1, every pixel valid: the incompressible worst case); above
//!   33 ms the recorder cannot keep up at 30 Hz and the console drops (and counts) messages.

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use dpoom::app::recorder::session::{Backpressure, RecordSink};
use dpoom::app::recorder::tap::StackTap;
use dpoom::app::recorder::{synth, Recorder, RecorderParams, SessionMeta};
use dpoom::app::telemetry::Commander;
use dpoom::config::Config;
use dpoom::hw::{ImuSample, VelocityCommand, WheelTicks};
use dpoom::nav::geom::{Point2, Pose2};

#[path = "common/telemetry.rs"]
mod telemetry_fixture;
use telemetry_fixture::telemetry;

fn control_loop(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = Config::default();
    let params = RecorderParams::default();
    let meta = SessionMeta {
        started_unix_s: 1_750_000_000,
        ..SessionMeta::default()
    };
    let sink = RecordSink::start(dir.path(), &meta, &params, Backpressure::Drop).expect("start");
    let mut tap = StackTap::new(&cfg, &params);
    let base = telemetry();
    let frame = Arc::new(synth::depth_frame(0.0, 848, 480, 2.0));
    let path: Vec<Point2<f64>> = (0..200).map(|i| Point2::new(i as f64 * 0.05, 0.0)).collect();
    let mut k = 0u64;
    let period = Duration::from_secs_f64(1.0 / 30.0);
    let mut g = c.benchmark_group("recording");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8));
    g.bench_function("control loop per frame, recording on (30 Hz paced)", |b| {
        b.iter_custom(|iters| {
            let mut spent = Duration::ZERO;
            for _ in 0..iters {
                let next = Instant::now() + period;
                k += 1;
                let s = k as f64 / 30.0;
                // The frame arrives from the backend already in an Arc: only its stamp differs.
                let mut f = (*frame).clone();
                f.stamp_s = s;
                let f = Arc::new(f);
                let mut t = base.clone();
                t.stamp_s = s;
                t.pose = Pose2::new(0.01 * s, 0.0, 0.001 * s);
                t.lanes = synth::lanes(s);
                let t0 = Instant::now();
                tap.on_wheels(
                    &sink,
                    &WheelTicks {
                        stamp_s: s,
                        left_ticks: k as i64 * 10,
                        right_ticks: k as i64 * 11,
                    },
                );
                for j in 0..7 {
                    tap.on_imu(
                        &sink,
                        &ImuSample {
                            stamp_s: s - 0.005 * j as f64,
                            gyro_radps: [0.0, 0.0, 0.1],
                            accel_mps2: [0.0, 0.0, 9.81],
                        },
                    );
                }
                tap.on_frame(&sink, &f);
                t.path = tap.path(&path);
                tap.on_decision(&sink, t);
                spent += t0.elapsed();
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
            spent
        })
    });
    g.finish();
    let lost = tap.lost;
    let report = sink.stop();
    eprintln!(
        "recording: {} messages written, {} dropped by the queue, {} lost in the tap, error {:?}",
        report.messages, report.dropped, lost, report.error
    );
}

fn recorder_thread(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let meta = SessionMeta {
        started_unix_s: 1_750_000_000,
        ..SessionMeta::default()
    };
    // Depth rate high enough that every 10th frame is really written, not throttled away.
    let params = RecorderParams {
        depth_rate_hz: 30.0,
        ..RecorderParams::default()
    };
    let mut rec = Recorder::create(dir.path(), &meta, &params).expect("create");
    let mut t = telemetry();
    let mut depth = synth::depth_frame(0.0, 848, 480, 2.0);
    let mut k = 0u64;
    c.bench_function("recorder thread per frame (+ depth every 10th)", |b| {
        b.iter(|| {
            k += 1;
            let s = k as f64 / 30.0;
            t.stamp_s = s;
            t.pose = Pose2::new(0.01 * s, 0.0, 0.001 * s);
            t.lanes = synth::lanes(s);
            rec.write_telemetry(&t).expect("telemetry");
            rec.write_lanes(s, &t.lanes).expect("lanes");
            rec.write_command(s, VelocityCommand::new(0.2, 0.1), Commander::MorpRb)
                .expect("command");
            if k % 10 == 0 {
                depth.stamp_s = s;
                rec.write_depth(&depth).expect("depth");
            }
        })
    });
    rec.finish().expect("finish");
}

fn full_depth(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = RecorderParams {
        depth_full: true,
        ..RecorderParams::default()
    };
    let mut rec = Recorder::create(dir.path(), &SessionMeta::default(), &params).expect("create");
    let mut depth = synth::depth_frame(0.0, 848, 480, 2.0);
    let mut k = 0u64;
    let mut g = c.benchmark_group("recording");
    g.sample_size(20);
    g.bench_function("recorder thread, one full-rate depth frame (848x480 32FC1)", |b| {
        b.iter(|| {
            k += 1;
            depth.stamp_s = k as f64 / 30.0;
            rec.write_depth(&depth).expect("depth")
        })
    });
    g.finish();
    rec.finish().expect("finish");
}

criterion_group!(benches, control_loop, recorder_thread, full_depth);
criterion_main!(benches);
