//! Depth obstacle detection (the baselines' "Depth." column of Table II) against MORP on the
//! same 848x480 frame as `benches/morp.rs`, in one process so the ratio can be quoted:
//! voxel detection alone, the whole pipeline with tracking, MORP's 7-lane scan and MORP-RB's
//! scan plus decision.

mod common;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dpoom::config::RobotConfig;
use dpoom::nav::geom::Pose2;
use dpoom::nav::morp::{MorpOutput, MorpParams, MorpScanner};
use dpoom::nav::obstacles::{ObstacleParams, ObstaclePipeline, VoxelDetector};
use dpoom::nav::policy::rb::{MorpRb, RbParams};
use dpoom::nav::policy::LocalPolicy;

fn benches(c: &mut Criterion) {
    let (intr, mount) = common::d435_848x480();
    let img = common::render(&intr, &mount);
    let params = ObstacleParams::default();

    let mut det = VoxelDetector::new(&intr, &mount, &params).unwrap();
    let mut clusters = Vec::new();
    c.bench_function("obstacles_detect_848x480", |b| {
        b.iter(|| det.detect(black_box(&img), &mut clusters).unwrap())
    });

    let mut pipe = ObstaclePipeline::new(&intr, &mount, &params).unwrap();
    let mut t = 0.0;
    c.bench_function("obstacles_pipeline_848x480", |b| {
        b.iter(|| {
            t += 1.0 / 30.0;
            pipe.process(black_box(&img), t, Pose2::IDENTITY).unwrap().len()
        })
    });

    let scanner = MorpScanner::new(&intr, &mount, &MorpParams::default()).unwrap();
    let mut out = MorpOutput::default();
    c.bench_function("morp_lanes_848x480_7_same_frame", |b| {
        b.iter(|| scanner.scan(black_box(&img), &mut out).unwrap())
    });

    let mut rb = MorpRb::new(RbParams::default(), RobotConfig::default()).unwrap();
    c.bench_function("morp_rb_scan_and_decide_848x480", |b| {
        b.iter(|| {
            scanner.scan(black_box(&img), &mut out).unwrap();
            rb.decide(black_box(&common::rb_input(&out.lanes)))
        })
    });
}

criterion_group!(obstacles, benches);
criterion_main!(obstacles);
