//! `dpoom morp` end to end through the library entry point: a 16-bit depth PNG of a level
//! DPoom camera looking at a floor with a wall 1.5 m ahead on the left half.

use std::path::Path;

use dpoom::app::cmd_morp::{run_to, MorpArgs};
use dpoom::config::Config;

const W: u32 = 848;
const H: u32 = 480;

fn intrinsics() -> [f64; 4] {
    let fx = W as f64 / 2.0 / (85.2f64.to_radians() / 2.0).tan();
    let fy = H as f64 / 2.0 / (58f64.to_radians() / 2.0).tan();
    [fx, fy, (W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0]
}

/// Floor seen from 0.126 m, camera 0.076 m ahead of the base; a wall face at x = 1.5 m for
/// y >= -0.04 (the left half and the centre lane), 1 m tall. Depth in millimetres (z-depth).
fn write_png(path: &Path) {
    let [fx, fy, cx, cy] = intrinsics();
    let (h, fwd) = (0.126, 0.076);
    let mut raw = vec![0u16; (W * H) as usize];
    for v in 0..H {
        for u in 0..W {
            let (a, b) = ((u as f64 - cx) / fx, (v as f64 - cy) / fy);
            let mut t = if b > 0.0 { h / b } else { f64::INFINITY };
            let t_wall = 1.5 - fwd;
            let (y, z) = (-a * t_wall, h - b * t_wall);
            if y >= -0.04 && (0.0..=1.0).contains(&z) && t_wall < t {
                t = t_wall;
            }
            if t.is_finite() && t < 60.0 {
                raw[(v * W + u) as usize] = (t * 1000.0).round() as u16;
            }
        }
    }
    let png = dpoom::nav::raster::encode_png_gray16(W as usize, H as usize, &raw).unwrap();
    std::fs::write(path, png).unwrap();
}

fn args(path: &Path, json: bool) -> MorpArgs {
    MorpArgs {
        depth: path.to_path_buf(),
        depth_scale: 0.001,
        intrinsics: intrinsics(),
        camera_height: Some(0.126),
        camera_pitch: Some(0.0),
        lanes: Some(7),
        max_step_mm: None,
        json,
        gazebo: false,
    }
}

#[test]
fn json_lists_the_lanes_left_to_right_with_the_wall_on_the_left() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("wall.png");
    write_png(&png);
    let mut out = Vec::new();
    run_to(&args(&png, true), &Config::default(), &mut out).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let lanes = v["lanes"].as_array().unwrap();
    assert_eq!(lanes.len(), 7);
    for (k, l) in lanes.iter().enumerate() {
        let range = l["range_m"].as_f64().unwrap();
        assert!(l["lateral_m"].is_f64() && l["row"].is_u64(), "{l}");
        let reason = l["reason"].as_str().unwrap();
        if k <= 3 {
            // Lanes 0..=3 are at y >= 0: blocked by the wall (mm quantisation included).
            assert_eq!(reason, "obstacle_rising", "lane {k}: {l}");
            assert!((range - 1.5).abs() < 0.05, "lane {k}: {l}");
        } else {
            assert_eq!(reason, "free", "lane {k}: {l}");
            assert!(range > 2.7, "lane {k}: {l}");
        }
    }
    let mut text = Vec::new();
    run_to(&args(&png, false), &Config::default(), &mut text).unwrap();
    let text = String::from_utf8(text).unwrap();
    assert!(text.contains("ObstacleRising") && text.lines().count() == 9, "{text}");
}

#[test]
fn errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.png");
    let e = run_to(&args(&missing, true), &Config::default(), &mut Vec::new()).unwrap_err();
    assert!(format!("{e:#}").contains("nope.png"), "{e:#}");
    let rgb = dir.path().join("rgb.png");
    std::fs::write(&rgb, dpoom::nav::raster::encode_png(4, 4, 3, &[0; 48]).unwrap()).unwrap();
    let e = run_to(&args(&rgb, true), &Config::default(), &mut Vec::new()).unwrap_err();
    assert!(
        format!("{e:#}").contains("rgb.png") && format!("{e:#}").contains("16-bit"),
        "{e:#}"
    );
}

#[test]
fn gazebo_mode_rejects_a_non_640x480_image() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("wall.png");
    write_png(&png);
    let a = MorpArgs {
        gazebo: true,
        ..args(&png, true)
    };
    let e = run_to(&a, &Config::default(), &mut Vec::new()).unwrap_err();
    assert!(
        format!("{e:#}").contains("640x480") && format!("{e:#}").contains("wall.png"),
        "{e:#}"
    );
}
