//! Per-frame cost of localization on the simulator's 848x480 depth frames (issue 6 target:
//! at most 5 ms on one core): the virtual scan + MCL sensor update + resampling +
//! scan-matching refinement (`Localizer::push_depth_frame` with the update forced on every
//! frame), while tracking, in two maps: the procedural furnished room and, when the shared data
//! is present, the Fetch office (`../shared/data/maps/fetch_office/4_26_15.yaml`). Also the
//! cost of one global branch-and-bound proposal in the office (what a lost robot pays once a
//! second).

use std::path::Path;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use dpoom::app::worlds::{load_world, scenario_in, true_map};
use dpoom::config::Config;
use dpoom::hw::sim::simulator::Simulator;
use dpoom::hw::DepthCamera;
use dpoom::hw::DepthFrame;
use dpoom::nav::localize::{LikelihoodField, LocalizeParams, Localizer};
use dpoom::nav::slam::WheelGeometry;

/// (localizer tracking at the true pose, a frame rendered there) in world `spec`.
fn setup(spec: &str, params: LocalizeParams) -> (Localizer, DepthFrame) {
    let cfg = Config::default();
    let world = load_world(spec, 1).expect("world loads");
    let scenario = scenario_in(world, 1, 0).expect("scenario");
    let grid = true_map(&scenario.world, &cfg.robot);
    let model = Localizer::field_model(&params);
    let field = Arc::new(LikelihoodField::new(&grid, model, spec).expect("field"));
    let mut sim = Simulator::new(&cfg, scenario.clone()).expect("simulator");
    let frame = loop {
        sim.run_until(sim.next_frame_time_s()).expect("sim runs");
        if let Some(f) = sim.poll_frame().expect("frame") {
            break f;
        }
    };
    let mut loc = Localizer::new(
        field,
        params,
        cfg.slam.scan.clone(),
        cfg.slam.odometry.clone(),
        WheelGeometry::from_robot(&cfg.robot),
        1,
    )
    .expect("localizer");
    loc.set_pose(scenario.start, 0.05, 0.03).expect("pose");
    // settle to the KLD steady state
    for _ in 0..20 {
        loc.push_depth_frame(&frame);
    }
    (loc, frame)
}

fn every_frame() -> LocalizeParams {
    LocalizeParams {
        update_min_distance_m: 0.0,
        update_min_angle_rad: 0.0,
        ..LocalizeParams::default()
    }
}

fn bench(c: &mut Criterion) {
    let (mut loc, frame) = setup("room", every_frame());
    eprintln!(
        "room: {} particles, state {}",
        loc.estimate().particles,
        loc.estimate().state
    );
    c.bench_function("localize_frame_room_848x480", |b| {
        b.iter(|| loc.push_depth_frame(&frame))
    });

    let office = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/maps/fetch_office/4_26_15.yaml");
    if !office.exists() {
        eprintln!("skipping the office benchmarks: {} is absent", office.display());
        return;
    }
    let spec = office.display().to_string();
    let (mut loc, frame) = setup(&spec, every_frame());
    eprintln!(
        "office: {} particles, state {}",
        loc.estimate().particles,
        loc.estimate().state
    );
    c.bench_function("localize_frame_office_848x480", |b| {
        b.iter(|| loc.push_depth_frame(&frame))
    });

    // A lost robot: every frame pays the update over the whole cloud, and a global proposal
    // every `global_search_interval_s`; a zero interval makes every frame pay it.
    let (mut loc, frame) = setup(
        &spec,
        LocalizeParams {
            global_search_interval_s: 1e-9,
            ..every_frame()
        },
    );
    let mut group = c.benchmark_group("lost");
    group.sample_size(10);
    group.bench_function("localize_frame_office_lost_with_global_proposal", |b| {
        b.iter(|| {
            loc.start_global();
            loc.push_depth_frame(&frame)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
