//! MORP speed: 7-lane scan and dense scan of an 848x480 frame, the Gazebo compatibility
//! pipeline on 640x480, and one MORP-RB decision. Targets (issue 3): lanes <= 50 us, dense
//! <= 2 ms, decision <= 5 us, on one core (with and without MORP-RB's obstacle memory).

mod common;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dpoom::config::RobotConfig;
use dpoom::nav::depth::Intrinsics;
use dpoom::nav::morp::{compat, DenseScanner, MorpOutput, MorpParams, MorpScanner};
use dpoom::nav::policy::rb::{MorpRb, RbParams};
use dpoom::nav::policy::LocalPolicy;

fn benches(c: &mut Criterion) {
    let (intr, mount) = common::d435_848x480();
    let img = common::render(&intr, &mount);
    let params = MorpParams::default();

    let scanner = MorpScanner::new(&intr, &mount, &params).unwrap();
    let mut out = MorpOutput::default();
    c.bench_function("morp_lanes_848x480_7", |b| {
        b.iter(|| scanner.scan(black_box(&img), &mut out).unwrap())
    });

    let dense = DenseScanner::new(&intr, &mount, &params).unwrap();
    let mut cols = Vec::new();
    c.bench_function("morp_dense_848x480", |b| {
        b.iter(|| dense.scan(black_box(&img), &mut cols).unwrap())
    });

    let gz_intr = Intrinsics::from_fov(640, 480, 1.349721, 2.0 * (240.0f64 / 400.0).atan());
    let gz = common::render(&gz_intr, &mount);
    c.bench_function("morp_gazebo_compat_640x480", |b| {
        b.iter(|| compat::gazebo_lanes(black_box(&gz)).unwrap())
    });

    scanner.scan(&img, &mut out).unwrap();
    let mut rb = MorpRb::new(RbParams::default(), RobotConfig::default()).unwrap();
    let input = common::rb_input(&out.lanes);
    c.bench_function("morp_rb_decide", |b| b.iter(|| rb.decide(black_box(&input))));
    // The same decision with the obstacle memory off (the paper's memoryless policy), and with
    // it full: the robot drives on at 0.2 m/s past the frame's obstacles, so their dead-ends
    // trail beside and behind it up to the memory's range and point bound.
    let memoryless = RbParams {
        memory_s: 0.0,
        ..RbParams::default()
    };
    let mut rb0 = MorpRb::new(memoryless, RobotConfig::default()).unwrap();
    c.bench_function("morp_rb_decide_memoryless", |b| {
        b.iter(|| rb0.decide(black_box(&input)))
    });
    let mut full = MorpRb::new(RbParams::default(), RobotConfig::default()).unwrap();
    for _ in 0..300 {
        full.decide(&input);
    }
    c.bench_function("morp_rb_decide_memory_full", |b| {
        b.iter(|| full.decide(black_box(&input)))
    });
}

criterion_group!(morp, benches);
criterion_main!(morp);
