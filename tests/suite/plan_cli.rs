//! `dpoom plan` end to end through `cmd_plan::execute`/`run`: fixture maps in both formats,
//! the optimal-length guarantee of plain A*, the PNG, and the error paths.

use std::path::{Path, PathBuf};

use dpoom::app::cmd_plan::{execute, run, PlanArgs};
use dpoom::config::Config;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/maps")
        .join(name)
}

fn args(map: PathBuf, start: (f64, f64), goal: (f64, f64)) -> PlanArgs {
    PlanArgs {
        map,
        start,
        goal,
        cells: false,
        distance_weight: None,
        distance_method: None,
        inflation_m: None,
        no_smooth: false,
        json: true,
        png: None,
    }
}

#[test]
fn movingai_plain_astar_is_the_8_connected_optimum() {
    // maze.map: the optimum without corner cutting is 15 straight + 3 diagonal steps (checked
    // with an independent Dijkstra); with corner cutting it would be 7 + 7√2 ≈ 16.90.
    let a = PlanArgs {
        cells: true,
        distance_weight: Some(0.0),
        inflation_m: Some(0.0),
        no_smooth: true,
        ..args(fixture("maze.map"), (1.0, 1.0), (12.0, 7.0))
    };
    let (r, _) = execute(&a, &Config::default()).unwrap();
    assert!(r.found, "{:?}", r.error);
    assert_eq!(r.units, "cells");
    let optimum = 15.0 + 3.0 * std::f64::consts::SQRT_2;
    assert!((r.length - optimum).abs() < 1e-9, "length {} vs {optimum}", r.length);
    assert!((r.cost - optimum).abs() < 1e-9);
    assert_eq!(r.path.first(), Some(&[1.0, 1.0]));
    assert_eq!(r.path.last(), Some(&[12.0, 7.0]));
    // Every waypoint is a passable cell of the file.
    let text = std::fs::read_to_string(fixture("maze.map")).unwrap();
    let rows: Vec<&str> = text.lines().skip(4).collect();
    for p in &r.path {
        let ch = rows[p[1] as usize].as_bytes()[p[0] as usize];
        assert!(matches!(ch, b'.' | b'S' | b'G'), "waypoint {p:?} on {:?}", ch as char);
    }
    // The JSON has the documented keys.
    let v = serde_json::to_value(&r).unwrap();
    for k in [
        "found",
        "length",
        "cost",
        "expansions",
        "plan_ms",
        "distance_ms",
        "path",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
}

#[test]
fn map_server_world_query_with_png() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("plan.png");
    let a = PlanArgs {
        inflation_m: Some(0.05),
        png: Some(png.clone()),
        ..args(fixture("room.yaml"), (-0.6, 0.6), (0.6, 0.3))
    };
    let (r, plan) = execute(&a, &Config::default()).unwrap();
    assert!(r.found, "{:?}", r.error);
    assert_eq!(r.units, "m");
    let plan = plan.unwrap();
    // Through the door (x ≈ 0, -0.3 < y < 0): some waypoint segment crosses x = 0 there.
    let crosses = plan
        .waypoints
        .windows(2)
        .any(|w| (w[0].x < 0.0) != (w[1].x < 0.0) && w[0].y < 0.0 && w[1].y < 0.0);
    assert!(crosses, "{:?}", plan.waypoints);
    // Euclidean lower bound and a sane upper bound.
    assert!(r.length > 1.2 && r.length < 3.0, "{}", r.length);
    let img = dpoom::nav::raster::decode(&std::fs::read(&png).unwrap(), "plan picture").unwrap();
    let scale = 600 / 40;
    assert_eq!(
        (img.width, img.height, img.channels),
        (2 * 40 * scale + 8, 30 * scale, 3)
    );
    run(&a, &Config::default()).unwrap();
}

#[test]
fn narrow_door_with_robot_inflation_has_no_path() {
    // The 0.30 m door is narrower than the DPoom robot (circumscribed radius 0.235 m).
    let a = args(fixture("room.yaml"), (-0.6, 0.6), (0.6, 0.3));
    let (r, _) = execute(&a, &Config::default()).unwrap();
    assert!(!r.found);
    assert!(r.error.as_deref().unwrap_or("").contains("no path"), "{:?}", r.error);
    let e = run(&a, &Config::default()).unwrap_err().to_string();
    assert!(e.contains("room.yaml") && e.contains("no path"), "{e}");
}

#[test]
fn bad_queries_and_bad_files_are_errors_with_names() {
    let cfg = Config::default();
    let outside = args(fixture("room.yaml"), (5.0, 0.0), (0.6, 0.3));
    let e = execute(&outside, &cfg).unwrap_err().to_string();
    assert!(e.contains("start") && e.contains("outside"), "{e}");
    let on_wall = PlanArgs {
        inflation_m: Some(0.05),
        ..args(fixture("room.yaml"), (-0.99, 0.0), (0.6, 0.3))
    };
    let (r, _) = execute(&on_wall, &cfg).unwrap();
    assert!(
        !r.found && r.error.as_deref().unwrap_or("").contains("start cell"),
        "{:?}",
        r.error
    );
    let cell_outside = PlanArgs {
        cells: true,
        ..args(fixture("maze.map"), (1.0, 1.0), (14.0, 7.0))
    };
    assert!(execute(&cell_outside, &cfg)
        .unwrap_err()
        .to_string()
        .contains("outside"));
    let not_integer = PlanArgs {
        cells: true,
        ..args(fixture("maze.map"), (1.5, 1.0), (12.0, 7.0))
    };
    assert!(execute(&not_integer, &cfg).is_err());
    let bad_weight = PlanArgs {
        distance_weight: Some(-2.0),
        ..args(fixture("room.yaml"), (-0.6, 0.6), (0.6, 0.3))
    };
    assert!(format!("{:#}", execute(&bad_weight, &cfg).unwrap_err()).contains("planner.distance_weight"));
    for (file, needle) in [
        ("missing_image.yaml", "does_not_exist.pgm"),
        ("truncated.yaml", "truncated.pgm"),
        ("bad_header.yaml", "bad_header.pgm"),
        ("bad_resolution.yaml", "resolution"),
        ("no_such_map.yaml", "no_such_map.yaml"),
    ] {
        let e = execute(&args(fixture(file), (0.1, 0.1), (0.2, 0.2)), &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{file}: {e}");
    }
}

#[test]
fn willow_garage_across_the_building() {
    let yaml = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/maps/willow/willow-full-0.05.yaml");
    let yaml = if yaml.exists() {
        yaml
    } else {
        PathBuf::from("/work/shared/data/maps/willow/willow-full-0.05.yaml")
    };
    if !yaml.exists() {
        eprintln!("skipping: the Willow Garage map is absent");
        return;
    }
    let map = dpoom::app::maps::load_map(&yaml).unwrap();
    let planning = dpoom::nav::planner::PlanningMap::new(map.grid, &dpoom::nav::planner::PlannerParams::default());
    let (s, g) = dpoom::app::bench_planning::corner_query(&planning).expect("a corner-to-corner query");
    let plan = planning
        .plan_cells(s, g, &mut dpoom::nav::astar::Workspace::new(), None)
        .unwrap();
    let straight = (planning.grid().limits().center_of(s) - planning.grid().limits().center_of(g)).norm();
    assert!(
        plan.length_m >= straight - 1e-9 && plan.length_m < 3.0 * straight,
        "{} vs {straight}",
        plan.length_m
    );
    assert!(plan.min_clearance_m >= 0.235 - 1e-9, "{}", plan.min_clearance_m);
}
