//! Per-frame cost of the SLAM frame loop on a synthetic 848x480 depth frame: the depth front
//! end alone, and front end + scan matching against a submap (`SlamSystem::push_depth_frame`
//! on a frame that does not become a keyframe).

use criterion::{criterion_group, criterion_main, Criterion};
use dpoom::config::Config;
use dpoom::hw::DepthFrame;
use dpoom::nav::depth::{CameraMount, DepthImage, Intrinsics};
use dpoom::nav::geom::Pose2;
use dpoom::nav::slam::{SlamParams, SlamSystem, VirtualScanner, WheelGeometry};

/// A corridor junction: walls at x = 3 m, y = ±1.2 m, a box, and the floor, rendered exactly.
fn render(intr: &Intrinsics, mount: &CameraMount) -> DepthImage {
    let mut img = DepthImage::new_invalid(intr.width, intr.height);
    let o = mount.origin_in_base();
    for v in 0..intr.height {
        for u in 0..intr.width {
            let d = mount.ray_in_base(intr, u as f64, v as f64);
            let mut t = if d[2] < 0.0 { -o[2] / d[2] } else { f64::INFINITY };
            if d[0] > 0.0 {
                t = t.min((3.0 - o[0]) / d[0]);
            }
            if d[1] > 0.0 {
                t = t.min((1.2 - o[1]) / d[1]);
            } else if d[1] < 0.0 {
                t = t.min((-1.2 - o[1]) / d[1]);
            }
            // a 0.4 m box face at x = 1.5, y in [0.2, 0.6], up to 0.5 m high
            if d[0] > 0.0 {
                let tb = (1.5 - o[0]) / d[0];
                let (y, z) = (o[1] + tb * d[1], o[2] + tb * d[2]);
                if (0.2..=0.6).contains(&y) && (0.0..=0.5).contains(&z) {
                    t = t.min(tb);
                }
            }
            if t.is_finite() && t < 10.0 {
                img.set_m(u, v, t as f32);
            }
        }
    }
    img
}

fn bench(c: &mut Criterion) {
    let cfg = Config::default();
    let intr = cfg.camera.intrinsics();
    let mount = cfg.camera.mount();
    let image = render(&intr, &mount);
    let params = SlamParams::default();
    let mut scanner = VirtualScanner::new(params.scan.clone());
    c.bench_function("virtual_scan_848x480", |b| {
        b.iter(|| scanner.scan(&image, &intr, &mount))
    });

    // The default frame loop tracks on odometry; the matched one is what a laser log runs
    // (and the worst case of the robot's frame loop).
    for (name, track_with_scan_matching) in [("frame_loop_848x480", false), ("frame_loop_848x480_matched", true)] {
        let p = SlamParams {
            track_with_scan_matching,
            ..params.clone()
        };
        let mut sys = SlamSystem::new(p, WheelGeometry::from_robot(&cfg.robot)).expect("default params are valid");
        let frame = DepthFrame {
            stamp_s: 0.0,
            image: image.clone(),
            intrinsics: intr,
            mount,
        };
        // One keyframe builds the submap; the timed frames then only track against it.
        let scan = VirtualScanner::new(sys.params().scan.clone()).scan(&frame.image, &intr, &mount);
        sys.push_scan(0.0, Pose2::IDENTITY, scan)
            .expect("synthetic scans are valid");
        c.bench_function(name, |b| b.iter(|| sys.push_depth_frame(&frame).expect("frame")));
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
