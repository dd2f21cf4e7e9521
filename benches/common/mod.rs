//! The benchmark frame shared by `benches/morp.rs` and `benches/obstacles.rs`, so MORP and the
//! depth obstacle detection are timed on the same pixels.

use dpoom::nav::depth::{CameraMount, DepthImage, Intrinsics};

/// The D435i at 848x480 on the DPoom mount: the configuration's default camera.
pub fn d435_848x480() -> (Intrinsics, CameraMount) {
    let cam = dpoom::config::CameraConfig::default();
    (cam.intrinsics(), cam.mount())
}

/// A camera over a floor with a 1 m tall box face 2 m ahead covering y in [-0.2, 0.1].
pub fn render(intr: &Intrinsics, mount: &CameraMount) -> DepthImage {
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

/// MORP-RB's input for the benchmark decision: the goal 4 m ahead and 1 m left, driving straight
/// at 0.2 m/s, one 30 Hz frame since the last decision.
pub fn rb_input(lanes: &[dpoom::nav::morp::LaneResult]) -> dpoom::nav::policy::PolicyInput<'_> {
    use dpoom::hw::VelocityCommand;
    dpoom::nav::policy::PolicyInput {
        lanes,
        goal_in_robot: dpoom::nav::geom::Point2::new(4.0, 1.0),
        velocity_now: VelocityCommand::new(0.2, 0.0),
        last_command: VelocityCommand::new(0.2, 0.0),
        dt_s: 0.033,
    }
}
