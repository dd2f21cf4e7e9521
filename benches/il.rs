//! MORP-IL decision speed (issue 10: at most 100 us per decision on one core; the paper reports
//! 1.44 ms). One decision = encode the history window + the MLP forward + limits, on 7 lanes
//! with H = 4 (48 -> 48 -> 96 -> 144 -> 48 -> 2). Timed beside the same forward through candle's
//! tensors and one MORP-RB decision, in the same process, so ratios can be quoted.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dpoom::config::RobotConfig;
use dpoom::hw::VelocityCommand;
use dpoom::nav::geom::Point2;
use dpoom::nav::morp::{DeadEnd, LaneResult, LaneStop};
use dpoom::nav::policy::il::{IlNet, LayoutSpec, ModelMeta, MorpIl};
use dpoom::nav::policy::rb::{MorpRb, RbParams};
use dpoom::nav::policy::{LocalPolicy, PolicyInput};

fn benches(c: &mut Criterion) {
    let meta = ModelMeta::original_shape(LayoutSpec::native(4, 7), "bench");
    let net = IlNet::from_tensors(meta.clone(), &IlNet::init_tensors(&meta, 1).unwrap()).unwrap();
    let lanes: Vec<LaneResult> = (0..7)
        .map(|i| LaneResult {
            offset_m: (i as f64 - 3.0) * 0.1,
            dead_end: DeadEnd {
                range_m: 1.0 + 0.2 * i as f64,
                lateral_m: 0.0,
                row: Some(300),
                reason: LaneStop::ObstacleRising,
                ground_samples: 20,
            },
        })
        .collect();
    let input = PolicyInput {
        lanes: &lanes,
        goal_in_robot: Point2::new(4.0, 1.0),
        velocity_now: VelocityCommand::new(0.2, 0.0),
        last_command: VelocityCommand::new(0.2, 0.0),
        dt_s: 1.0 / 30.0,
    };
    let robot = RobotConfig::default();
    let mut il = MorpIl::new(net.clone(), robot.clone(), 7).unwrap();
    c.bench_function("il_decision_h4_7lanes", |b| b.iter(|| il.decide(black_box(&input))));
    let x = vec![0.3f32; 48];
    c.bench_function("il_forward_candle_h4", |b| {
        b.iter(|| net.predict_candle(black_box(&x)).unwrap())
    });
    let mut rb = MorpRb::new(RbParams::default(), robot).unwrap();
    c.bench_function("rb_decision_7lanes", |b| b.iter(|| rb.decide(black_box(&input))));
}

criterion_group!(benches_il, benches);
criterion_main!(benches_il);
