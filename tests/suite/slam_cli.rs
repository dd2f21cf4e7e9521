//! The `dpoom slam` front doors end to end, through `app::cmd_slam::run`: g2o optimisation of a
//! fixture ring, CARMEN mapping of a log rendered here from a known room, and the line-numbered
//! errors for malformed input.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use dpoom::app::cmd_slam::{run, SlamArgs};
use dpoom::config::Config;
use dpoom::nav::geom::{wrap_angle, Pose2};
use dpoom::nav::slam::g2o::parse_g2o;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/slam")
        .join(name)
}

fn args() -> SlamArgs {
    SlamArgs {
        carmen: None,
        g2o: None,
        sim: None,
        duration_s: 120.0,
        json: false,
        sim_resolution: None,
        localize: None,
        initial_error: "1,30".into(),
        trials: 1,
        kidnap_at: None,
        out: None,
        dump_graph: None,
        map: None,
        max_range_m: 20.0,
        robust: false,
        iterations: 100,
    }
}

#[test]
fn g2o_ring_is_optimised_to_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("opt.g2o");
    let a = SlamArgs {
        g2o: Some(fixture("ring40.g2o")),
        out: Some(out.clone()),
        ..args()
    };
    run(&a, &Config::default()).unwrap();
    let before = parse_g2o(&std::fs::read_to_string(fixture("ring40.g2o")).unwrap()).unwrap();
    let after = parse_g2o(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(
        after.graph.chi2() < 0.2 * before.graph.chi2(),
        "{} -> {}",
        before.graph.chi2(),
        after.graph.chi2()
    );
    let truth: Vec<Pose2> = std::fs::read_to_string(fixture("ring40_truth.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            Pose2::new(v[1], v[2], v[3])
        })
        .collect();
    let err = |g: &[Pose2]| g.iter().zip(&truth).map(|(p, t)| p.distance_to(t)).fold(0.0, f64::max);
    assert!(err(&before.graph.poses) > 0.5);
    assert!(err(&after.graph.poses) < 0.1, "max error {}", err(&after.graph.poses));
}

#[test]
fn malformed_inputs_name_the_line() {
    let a = SlamArgs {
        g2o: Some(fixture("malformed.g2o")),
        ..args()
    };
    let e = format!("{:#}", run(&a, &Config::default()).unwrap_err());
    assert!(e.contains("line 4") && e.contains("oops"), "{e}");
    let a = SlamArgs {
        carmen: Some(fixture("malformed.carmen")),
        ..args()
    };
    let e = format!("{:#}", run(&a, &Config::default()).unwrap_err());
    assert!(e.contains("line 3"), "{e}");
    let e = format!("{:#}", run(&args(), &Config::default()).unwrap_err());
    assert!(e.contains("--carmen") && e.contains("--g2o"), "{e}");
}

type Seg = ((f64, f64), (f64, f64));

/// An 8 x 6 m room with a box in the middle.
fn room() -> Vec<Seg> {
    let mut w = vec![
        ((-4.0, -3.0), (4.0, -3.0)),
        ((4.0, -3.0), (4.0, 3.0)),
        ((4.0, 3.0), (-4.0, 3.0)),
        ((-4.0, 3.0), (-4.0, -3.0)),
    ];
    w.extend([
        ((-0.5, -0.5), (0.5, -0.5)),
        ((0.5, -0.5), (0.5, 0.5)),
        ((0.5, 0.5), (-0.5, 0.5)),
        ((-0.5, 0.5), (-0.5, -0.5)),
    ]);
    w.push(((2.0, 1.5), (3.0, 2.5)));
    w
}

fn cast(world: &[Seg], p: &Pose2, angle: f64) -> f64 {
    let a = p.yaw_rad + angle;
    let (dx, dy) = (a.cos(), a.sin());
    let mut best = 81.9;
    for &((x0, y0), (x1, y1)) in world {
        let (ex, ey) = (x1 - x0, y1 - y0);
        let den = dx * ey - dy * ex;
        if den.abs() < 1e-12 {
            continue;
        }
        let (wx, wy) = (x0 - p.x_m, y0 - p.y_m);
        let t = (wx * ey - wy * ex) / den;
        let u = (wx * dy - wy * dx) / den;
        if t > 0.0 && (0.0..=1.0).contains(&u) && t < best {
            best = t;
        }
    }
    best
}

#[test]
fn carmen_log_is_mapped_with_one_pose_per_scan() {
    // A loop around the box, twice, scans every 5 cm; odometry drifts in yaw.
    let corners = [(-2.5, -2.0), (2.5, -2.0), (2.5, 2.0), (-2.5, 2.0), (-2.5, -2.0)];
    let mut truth = Vec::new();
    for _ in 0..2 {
        for w in corners.windows(2) {
            let ((ax, ay), (bx, by)): ((f64, f64), (f64, f64)) = (w[0], w[1]);
            let yaw = (by - ay).atan2(bx - ax);
            let n = ((bx - ax).hypot(by - ay) / 0.05).round() as usize;
            for k in 0..n {
                let t = k as f64 / n as f64;
                truth.push(Pose2::new(ax + t * (bx - ax), ay + t * (by - ay), yaw));
            }
        }
    }
    let world = room();
    let mut log = String::from("# synthetic CARMEN log\nPARAM robot_front_laser_max 81.9\n");
    let mut odom = truth[0];
    for (k, t) in truth.iter().enumerate() {
        if k > 0 {
            let z = truth[k - 1].between(t);
            odom = odom.compose(&Pose2::new(z.x_m * 1.02, z.y_m, z.yaw_rad + 0.003));
        }
        let stamp = k as f64 * 0.1;
        write!(
            log,
            "ODOM {} {} {} 0.5 0 0 {stamp} host {stamp}\nFLASER 181",
            odom.x_m, odom.y_m, odom.yaw_rad
        )
        .unwrap();
        for b in 0..181 {
            let a = -std::f64::consts::FRAC_PI_2 + b as f64 * std::f64::consts::PI / 180.0;
            write!(log, " {:.3}", cast(&world, t, a)).unwrap();
        }
        writeln!(
            log,
            " 0 0 0 {} {} {} {stamp} host {stamp}",
            odom.x_m, odom.y_m, odom.yaw_rad
        )
        .unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let log_path = dir.path().join("room.log");
    std::fs::write(&log_path, log).unwrap();
    let poses = dir.path().join("room.poses");
    let stem = dir.path().join("maps/room");
    let a = SlamArgs {
        carmen: Some(log_path),
        out: Some(poses.clone()),
        map: Some(stem.clone()),
        ..args()
    };
    run(&a, &Config::default()).unwrap();
    let text = std::fs::read_to_string(&poses).unwrap();
    let est: Vec<(f64, Pose2)> = text
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            (v[0], Pose2::new(v[1], v[2], v[3]))
        })
        .collect();
    assert_eq!(est.len(), truth.len());
    // The map frame is the odometry frame; the first odometry pose equals the first truth pose.
    let rmse = (est
        .iter()
        .zip(&truth)
        .map(|((_, p), t)| p.distance_to(t).powi(2))
        .sum::<f64>()
        / truth.len() as f64)
        .sqrt();
    let max_yaw = est
        .iter()
        .zip(&truth)
        .map(|((_, p), t)| wrap_angle(p.yaw_rad - t.yaw_rad).abs())
        .fold(0.0, f64::max);
    assert!(rmse < 0.05, "ATE RMSE {rmse}");
    assert!(max_yaw < 0.03, "max yaw error {max_yaw}");
    let yaml = std::fs::read_to_string(dir.path().join("maps/room.yaml")).unwrap();
    assert!(
        yaml.contains("image: room.pgm") && yaml.contains("resolution: 0.05"),
        "{yaml}"
    );
    let pgm = std::fs::read(dir.path().join("maps/room.pgm")).unwrap();
    assert!(pgm.starts_with(b"P5"));
    assert!(pgm.iter().filter(|&&b| b == 0).count() > 300, "few occupied cells");
    assert!(dir.path().join("maps/room.graph.json").exists());
    assert!(dir.path().join("maps/room.ply").exists());
}

/// Simulated seconds of the test tour, and the ATE it must stay under (the bound is the issue's
/// target, not yet a measured pass).
const SIM_TEST_DURATION_S: f64 = 40.0;
const SIM_TEST_ATE_BOUND_M: f64 = 0.05;

/// `dpoom slam --sim building`: a short seeded tour of the procedural building with rendered
/// depth (424x240 to keep the test quick), wheel ticks and gyro with the default noise.
#[test]
fn sim_tour_of_the_building_is_tracked_and_mapped() {
    let mut cfg = Config::default();
    cfg.camera.width_px = 424;
    cfg.camera.height_px = 240;
    let r = dpoom::app::slam_sim::run_slam_sim(&cfg, "building", SIM_TEST_DURATION_S).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&r).unwrap());
    assert!(r.path_length_m > 5.0, "the route barely moved: {} m", r.path_length_m);
    assert!(r.keyframes > 20, "{} keyframes", r.keyframes);
    assert!(r.ate_rmse_m < SIM_TEST_ATE_BOUND_M, "ATE RMSE {} m", r.ate_rmse_m);
    assert!(
        r.map.occupied_cells > 200 && r.map.occupied_near_truth > 0.95,
        "map off the walls: {:?}",
        r.map
    );
    // the CLI front door on the same world, JSON out
    let a = SlamArgs {
        sim: Some("building".into()),
        duration_s: 2.0,
        json: true,
        sim_resolution: Some("212x120".into()),
        ..args()
    };
    run(&a, &cfg).unwrap();
    let bad = SlamArgs {
        sim_resolution: Some("212by120".into()),
        ..a
    };
    let e = format!("{:#}", run(&bad, &cfg).unwrap_err());
    assert!(e.contains("212by120"), "{e}");
}

/// `--sim WORLD --localize MAP` end to end on a small map written here: the world and the map
/// are the same file, so the grading frame is the identity. Converges from the 1 m /
/// 30 deg guess and tracks; the flags are parsed and dispatched through `run`.
#[test]
fn localize_in_a_saved_map_converges_and_tracks() {
    use dpoom::app::localize_sim::{run_localize_sim, LocalizeSimOptions};
    use dpoom::app::maps::{save_map_server, ImageFormat};
    use dpoom::nav::localize::LocalizeParams;
    let mut cfg = Config::default();
    // a small camera keeps the dev-profile render fast
    cfg.camera.width_px = 212;
    cfg.camera.height_px = 120;
    let world = dpoom::app::worlds::load_world("room", 4).unwrap();
    let grid = dpoom::app::worlds::true_map(&world, &cfg.robot);
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("room.yaml");
    save_map_server(&grid, &yaml, ImageFormat::Pgm).unwrap();
    let spec = yaml.display().to_string();
    let opts = LocalizeSimOptions {
        world: spec.clone(),
        map: spec.clone(),
        duration_s: 8.0,
        initial_error_m: 1.0,
        initial_error_deg: 30.0,
        trials: 1,
        kidnap_at_s: None,
        params: LocalizeParams {
            max_particles: 5000,
            ..LocalizeParams::default()
        },
    };
    let r = run_localize_sim(&cfg, &opts).unwrap();
    assert_eq!(r.map_from_world, Pose2::IDENTITY);
    let t = r.converged_s.unwrap_or_else(|| panic!("never converged: {r:?}"));
    assert!(t <= 6.0, "converged after {t} s");
    let rmse = r.tracking_rmse_m.unwrap();
    assert!(rmse < 0.1, "tracking RMSE {rmse} m");
    assert!(r.false_tracking_fraction < 0.05, "{r:?}");
    // the CLI path: flags parsed, bad values named
    let a = SlamArgs {
        sim: Some(spec.clone()),
        localize: Some(yaml.clone()),
        duration_s: 0.5,
        sim_resolution: Some("212x120".into()),
        ..args()
    };
    run(&a, &Config::default()).unwrap();
    let bad = SlamArgs {
        initial_error: "1;30".into(),
        ..a.clone()
    };
    let e = format!("{:#}", run(&bad, &Config::default()).unwrap_err());
    assert!(e.contains("--initial-error") && e.contains("1;30"), "{e}");
    let missing = SlamArgs {
        localize: Some(dir.path().join("nope.yaml")),
        ..a
    };
    let e = format!("{:#}", run(&missing, &Config::default()).unwrap_err());
    assert!(e.contains("nope.yaml"), "{e}");
}
