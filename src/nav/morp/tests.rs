use super::testscene::{corrupt, dpoom_camera, pitched_camera, Scene};
use super::*;

fn scan(scene: &Scene, cam: (Intrinsics, CameraMount), params: &MorpParams) -> MorpOutput {
    let (intr, mount) = cam;
    morp_scan(&scene.render(&intr, &mount), &intr, &mount, params).unwrap()
}

/// A box 2 m ahead, 0.5 m deep, spanning y in [-0.13, 0.22]: it covers lanes 1..=4
/// (offsets 0.18, 0.09, 0, -0.09) and not lanes 0, 5, 6 (0.27, -0.18, -0.27).
fn box_scene() -> Scene {
    Scene::floor().with_box([2.0, -0.13, 0.0], [2.5, 0.22, 0.5])
}

fn assert_box_lanes(out: &MorpOutput, tol_m: f64) {
    assert_eq!(out.lanes.len(), 7);
    for (k, lane) in out.lanes.iter().enumerate() {
        let d = lane.dead_end;
        if (1..=4).contains(&k) {
            assert_eq!(d.reason, LaneStop::ObstacleRising, "lane {k}: {d:?}");
            assert!((d.range_m - 2.0).abs() <= tol_m, "lane {k}: {d:?}");
            assert!((d.lateral_m - lane.offset_m).abs() < 0.045, "lane {k}: {d:?}");
        } else {
            assert_ne!(d.reason, LaneStop::ObstacleRising, "lane {k}: {d:?}");
            assert!(d.range_m > 2.1, "lane {k} must reach past the box's front: {d:?}");
        }
    }
}

#[test]
fn box_two_meters_ahead_blocks_exactly_the_lanes_it_covers() {
    let out = scan(&box_scene(), dpoom_camera(), &MorpParams::default());
    assert_box_lanes(&out, 0.05);
    // The uncovered outer lanes either run free or end where the box hides them, never at 2 m.
    assert_eq!(out.lanes[6].dead_end.reason, LaneStop::Free);
}

#[test]
fn box_is_found_at_the_same_range_by_a_pitched_higher_camera() {
    let out = scan(&box_scene(), pitched_camera(), &MorpParams::default());
    assert_box_lanes(&out, 0.05);
}

#[test]
fn one_cm_sill_is_traversable_and_four_cm_is_not_with_a_two_cm_step_limit() {
    let p = MorpParams::default();
    assert_eq!(p.max_step_mm, 20.0);
    for cam in [dpoom_camera(), pitched_camera()] {
        let low = scan(&Scene::floor().with_sill(1.5, 0.01), cam, &p);
        for l in &low.lanes {
            assert_eq!(l.dead_end.reason, LaneStop::Free, "{l:?}");
            assert!(l.dead_end.range_m > 2.5, "{l:?}");
        }
        let high = scan(&Scene::floor().with_sill(1.5, 0.04), cam, &p);
        for l in &high.lanes {
            assert_eq!(l.dead_end.reason, LaneStop::ObstacleRising, "{l:?}");
            assert!((l.dead_end.range_m - 1.5).abs() < 0.05, "{l:?}");
        }
    }
}

#[test]
fn raising_the_step_limit_lets_the_robot_over_the_four_cm_sill() {
    let p = MorpParams {
        max_step_mm: 50.0,
        ..MorpParams::default()
    };
    let out = scan(&Scene::floor().with_sill(1.5, 0.04), dpoom_camera(), &p);
    assert!(out.lanes.iter().all(|l| l.dead_end.reason == LaneStop::Free), "{out:?}");
}

#[test]
fn drop_off_is_a_step_down_at_its_edge() {
    for cam in [dpoom_camera(), pitched_camera()] {
        let scene = Scene {
            drop_off: Some((1.5, -0.3)),
            ..Scene::default()
        };
        let out = scan(&scene, cam, &MorpParams::default());
        for l in &out.lanes {
            assert_eq!(l.dead_end.reason, LaneStop::StepDownOrHole, "{l:?}");
            assert!(l.dead_end.range_m <= 1.5 && l.dead_end.range_m > 1.4, "{l:?}");
        }
    }
}

#[test]
fn flat_floor_is_free_to_the_range_limit() {
    for cam in [dpoom_camera(), pitched_camera()] {
        let p = MorpParams::default();
        let out = scan(&Scene::floor(), cam, &p);
        for l in &out.lanes {
            assert_eq!(l.dead_end.reason, LaneStop::Free, "{l:?}");
            // The last floor sample before max_range; one row spans ~0.15 m at 3 m.
            assert!(
                l.dead_end.range_m <= p.max_range_m && l.dead_end.range_m > p.max_range_m - 0.2,
                "{l:?}"
            );
            assert!(l.dead_end.ground_samples > 20);
        }
    }
}

#[test]
fn noise_and_ten_percent_invalid_pixels_move_the_answer_by_a_few_cm() {
    let (intr, mount) = dpoom_camera();
    let p = MorpParams::default();
    let clean_img = box_scene().render(&intr, &mount);
    let clean = morp_scan(&clean_img, &intr, &mount, &p).unwrap();
    for seed in 0..4 {
        // D435-like: 0.5 % depth noise (about 1 cm at 2 m) and 10 % dropouts.
        let noisy_img = corrupt(&clean_img, 0.005, 0.10, seed);
        let noisy = morp_scan(&noisy_img, &intr, &mount, &p).unwrap();
        assert_box_lanes(&noisy, 0.05);
        for (c, n) in clean.lanes.iter().zip(&noisy.lanes).skip(1).take(4) {
            assert!(
                (c.dead_end.range_m - n.dead_end.range_m).abs() < 0.04,
                "seed {seed}: {c:?} vs {n:?}"
            );
        }
        let floor = morp_scan(
            &corrupt(&Scene::floor().render(&intr, &mount), 0.005, 0.10, seed),
            &intr,
            &mount,
            &p,
        )
        .unwrap();
        assert!(
            floor.lanes.iter().all(|l| l.dead_end.reason == LaneStop::Free),
            "seed {seed}: {floor:?}"
        );
    }
}

#[test]
fn unmeasurable_near_rows_are_bridged_but_a_blind_camera_is_invalid() {
    let (intr, mount) = dpoom_camera();
    // The bottom rows see the floor at about 0.3 m; a 0.35 m sensor minimum hides them.
    let p = MorpParams {
        min_depth_m: 0.35,
        ..MorpParams::default()
    };
    let out = morp_scan(&Scene::floor().render(&intr, &mount), &intr, &mount, &p).unwrap();
    assert!(out.lanes.iter().all(|l| l.dead_end.reason == LaneStop::Free), "{out:?}");
    let blind = DepthImage::new_invalid(intr.width, intr.height);
    let out = morp_scan(&blind, &intr, &mount, &MorpParams::default()).unwrap();
    for l in &out.lanes {
        assert_eq!(l.dead_end.reason, LaneStop::InvalidOrTooClose, "{l:?}");
        assert_eq!(l.dead_end.ground_samples, 0);
        assert!(l.dead_end.range_m < 0.5, "{l:?}");
    }
}

#[test]
fn a_wall_right_in_front_is_an_obstacle_at_its_range() {
    let out = scan(
        &Scene::floor().with_box([0.5, -3.0, 0.0], [0.6, 3.0, 1.0]),
        dpoom_camera(),
        &MorpParams::default(),
    );
    for l in &out.lanes {
        assert_eq!(l.dead_end.reason, LaneStop::ObstacleRising, "{l:?}");
        assert!((l.dead_end.range_m - 0.5).abs() < 0.02, "{l:?}");
    }
}

#[test]
fn lanes_are_ordered_left_to_right_and_centred() {
    let p = MorpParams::default();
    let offs: Vec<f64> = (0..p.lanes).map(|k| p.lane_offset_m(k)).collect();
    assert!(offs.windows(2).all(|w| w[0] > w[1]));
    assert!(offs[3].abs() < 1e-12 && (offs[0] - 0.27).abs() < 1e-12);
    assert!((MorpParams::spacing_for_width(0.335, 0.1, 7) - 0.535 / 6.0).abs() < 1e-12);
    assert!((p.gradient_threshold() - 0.02 / 0.15).abs() < 1e-12);
}

#[test]
fn bad_inputs_are_typed_errors_naming_the_value() {
    let (intr, mount) = dpoom_camera();
    let small = DepthImage::new_invalid(10, 10);
    let e = morp_scan(&small, &intr, &mount, &MorpParams::default()).unwrap_err();
    assert!(matches!(e, MorpError::ImageSize { got_w: 10, .. }), "{e}");
    let e = MorpParams {
        max_step_mm: -1.0,
        ..MorpParams::default()
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(e.contains("morp.max_step_mm") && e.contains("-1"), "{e}");
    let e = MorpParams {
        weight_start: 0.0,
        weight_previous: 0.0,
        ..MorpParams::default()
    }
    .validate();
    assert!(e.is_err());
    let up = CameraMount {
        pitch_down_rad: -1.2,
        ..mount
    };
    let e = MorpScanner::new(&intr, &up, &MorpParams::default()).unwrap_err();
    assert!(matches!(e, MorpError::NoFloorInView(..)), "{e}");
    let e = MorpScanner::new(&intr, &CameraMount { height_m: 0.0, ..mount }, &MorpParams::default()).unwrap_err();
    assert!(e.to_string().contains("height_m = 0"), "{e}");
    let toml_err = toml::from_str::<MorpParams>("max_stepmm = 3").unwrap_err().to_string();
    assert!(toml_err.contains("max_stepmm"), "{toml_err}");
}

#[test]
fn dense_mode_agrees_with_the_box_geometry() {
    let (intr, mount) = dpoom_camera();
    let img = box_scene().render(&intr, &mount);
    let mut out = Vec::new();
    morp_dense(&img, &intr, &mount, &MorpParams::default(), &mut out).unwrap();
    assert_eq!(out.len(), intr.width);
    let mut blocked = 0;
    for (u, d) in out.iter().enumerate() {
        if d.reason == LaneStop::ObstacleRising {
            blocked += 1;
            assert!((d.range_m - 2.0).abs() < 0.05, "column {u}: {d:?}");
            assert!(d.lateral_m > -0.14 && d.lateral_m < 0.23, "column {u}: {d:?}");
        } else {
            assert_eq!(d.reason, LaneStop::Free, "column {u}: {d:?}");
        }
    }
    // The box spans 0.35 m at 2 m: about 0.35 / 2 * fx = 80 columns.
    assert!((70..=90).contains(&blocked), "{blocked}");
    // A reused scanner gives the same answer.
    let scanner = DenseScanner::new(&intr, &mount, &MorpParams::default()).unwrap();
    let mut again = Vec::new();
    scanner.scan(&img, &mut again).unwrap();
    scanner.scan(&img, &mut again).unwrap();
    assert_eq!(again, out);
}

#[test]
fn scanner_reuses_its_output_buffer() {
    let (intr, mount) = dpoom_camera();
    let scanner = MorpScanner::new(&intr, &mount, &MorpParams::default()).unwrap();
    let img = box_scene().render(&intr, &mount);
    let mut out = MorpOutput::default();
    scanner.scan(&img, &mut out).unwrap();
    let cap = out.lanes.capacity();
    let first = out.clone();
    scanner.scan(&img, &mut out).unwrap();
    assert_eq!(out, first);
    assert_eq!(out.lanes.capacity(), cap);
    assert!((out.nearest_range_m().unwrap() - 2.0).abs() < 0.05);
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10))]
        /// Any level-to-pitched mount over a flat floor: every lane is free, and the scan never
        /// reports ground beyond max_range.
        #[test]
        fn flat_floor_is_free_for_any_mount(h in 0.08f64..0.6, pitch_deg in 0.0f64..35.0) {
            let intr = Intrinsics::from_fov(212, 120, 85.2f64.to_radians(), 58f64.to_radians());
            let mount = CameraMount { height_m: h, forward_m: 0.05, lateral_m: 0.0, pitch_down_rad: pitch_deg.to_radians() };
            let p = MorpParams { lanes: 5, ..MorpParams::default() };
            let out = morp_scan(&Scene::floor().render(&intr, &mount), &intr, &mount, &p).unwrap();
            for l in &out.lanes {
                prop_assert_eq!(l.dead_end.reason, LaneStop::Free);
                prop_assert!(l.dead_end.range_m <= p.max_range_m);
            }
        }
    }
}
