//! MORP speed: 7-lane scan and dense scan of an 848x480 frame, the Gazebo compatibility
//! pipeline on 640x480, and one MORP-RB decision. Targets (issue 3): lanes <= 50 us, dense
//! <= 2 ms, decision <= 5 us, on one core.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dpoom::config::RobotConfig;
use dpoom::hw::VelocityCommand;
use dpoom::nav::depth::{CameraMount, DepthImage, Intrinsics};
use dpoom::nav::geom::Point2;
use dpoom::nav::morp::{compat, DenseScanner, MorpOutput, MorpParams, MorpScanner};
use dpoom::nav::policy::rb::{MorpRb, RbParams};
use dpoom::nav::policy::{LocalPolicy, PolicyInput};

/// A camera over a floor with a 1 m tall box face 2 m ahead covering y in [-0.2, 0.1].
fn render(intr: &Intrinsics, mount: &CameraMount) -> DepthImage {
    let mut img = DepthImage::new_invalid(intr.width, intr.height);
    for v in 0..intr.height {
        for u in 0..intr.width {
            let d = mount.ray_in_base(intr, u as f64, v as f64);
            let mut t = if d[2] < 0.0 {
                -mount.height_m / d[2]
            } else {
                f64::INFINITY
            };
            let tb = (2.0 - mount.forward_m) / d[0];
            let (y, z) = (d[1] * tb, mount.height_m + d[2] * tb);
            if tb > 0.0 && tb < t && (-0.2..=0.1).contains(&y) && (0.0..=1.0).contains(&z) {
                t = tb;
            }
            if t.is_finite() && t < 20.0 {
                img.set_m(u, v, t as f32);
            }
        }
    }
    img
}

fn benches(c: &mut Criterion) {
    let intr = Intrinsics::from_fov(848, 480, 85.2f64.to_radians(), 58f64.to_radians());
    let mount = CameraMount {
        height_m: 0.126,
        forward_m: 0.076,
        lateral_m: 0.0,
        pitch_down_rad: 0.0,
    };
    let img = render(&intr, &mount);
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
    let gz = render(&gz_intr, &mount);
    c.bench_function("morp_gazebo_compat_640x480", |b| {
        b.iter(|| compat::gazebo_lanes(black_box(&gz)).unwrap())
    });

    scanner.scan(&img, &mut out).unwrap();
    let mut rb = MorpRb::new(RbParams::default(), RobotConfig::default()).unwrap();
    let input = PolicyInput {
        lanes: &out.lanes,
        goal_in_robot: Point2::new(4.0, 1.0),
        velocity_now: VelocityCommand::new(0.2, 0.0),
        last_command: VelocityCommand::new(0.2, 0.0),
        dt_s: 0.033,
    };
    c.bench_function("morp_rb_decide", |b| b.iter(|| rb.decide(black_box(&input))));
}

criterion_group!(morp, benches);
criterion_main!(morp);
