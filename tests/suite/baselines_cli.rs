//! The baselines through `dpoom bench nav`'s library entry points: ORCA on depth obstacle
//! detection in the DPoom simulator, and ORCA in the CrowdNav test cases.

use std::path::Path;

use dpoom::app::bench_nav::suites::{build_suite, Episode};
use dpoom::app::bench_nav::{run_all, run_one, run_suite, table_markdown, NavBenchArgs, PolicyModel};
use dpoom::app::episode::{EpisodeParams, Outcome};
use dpoom::config::Config;
use dpoom::hw::sim::simulator::Scenario;
use dpoom::hw::sim::world::{Cylinder, World};
use dpoom::nav::geom::Pose2;

fn args(suite: &str, episodes: usize) -> NavBenchArgs {
    NavBenchArgs {
        policy: "orca".into(),
        model: None,
        suite: suite.into(),
        episodes: Some(episodes),
        seed: 1,
        platform_factor: 4.0,
        full_frames: false,
        out: None,
        data: "../shared/data".into(),
        json: false,
        holonomic: false,
        perception: "depth".into(),
        all: false,
        expert_view: Default::default(),
        seeds: None,
    }
}

/// A small camera keeps the whole-frame rendering the ORCA robot needs cheap in tests.
fn small_camera() -> Config {
    let mut cfg = Config::default();
    cfg.camera.width_px = 212;
    cfg.camera.height_px = 120;
    cfg
}

/// A pillar just off the straight line to the goal: the robot must see it with its camera,
/// track it, and steer round it through ORCA. (Measured: it slows to a crawl in front of the
/// pillar, dithers left and right for some 20 s, the unicycle cannot follow ORCA's sideways
/// velocity, and then passes on the right, arriving after about 40 s; hence the limit.)
#[test]
fn orca_robot_sees_and_passes_a_pillar() {
    let mut world = World::empty("pillar");
    world.cylinders.push(Cylinder {
        x_m: 2.5,
        y_m: 0.1,
        radius_m: 0.3,
        height_m: 1.0,
    });
    let goal = Pose2::new(5.0, 0.0, 0.0);
    let ep = Episode {
        name: "pillar".into(),
        scenario: Scenario {
            world,
            start: Pose2::IDENTITY,
            people: Vec::new(),
            goal: Some(goal),
        },
        goal,
        seed: 3,
    };
    // Instantaneous decisions: the outcome must not depend on this machine's load.
    let params = EpisodeParams {
        max_time_s: 60.0,
        platform_factor: 0.0,
        ..EpisodeParams::default()
    };
    let mut cfg = small_camera();
    cfg.camera.width_px = 106;
    cfg.camera.height_px = 60;
    let r = run_one(&cfg, "orca", &PolicyModel::None, &ep, &params).unwrap();
    assert_eq!(r.outcome, Outcome::Success, "{:?} at {:.1} s", r.contact, r.sim_s);
    assert!(r.min_clearance_m > 0.0);
    // It went round: somewhere beside the pillar the path is off the straight line.
    let off = r
        .trajectory
        .iter()
        .filter(|p| (2.2..2.8).contains(&p.x_m))
        .map(|p| p.y_m.abs())
        .fold(0.0, f64::max);
    assert!(off > 0.3, "passed the pillar only {off:.2} m off the line");
}

#[test]
fn orca_runs_a_paper_suite_episode_and_crowdnav_options_are_refused_there() {
    let ep = build_suite("paper-dynamic", 1, Some(1), Path::new("/nonexistent"))
        .unwrap()
        .remove(0);
    let params = EpisodeParams {
        max_time_s: 10.0,
        ..EpisodeParams::default()
    };
    let r = run_one(&small_camera(), "orca", &PolicyModel::None, &ep, &params).unwrap();
    assert!(r.decisions > 10, "{}", r.decisions);
    assert!(r.path_length_m > 0.5, "it drove: {}", r.path_length_m);
    let mut bad = args("paper-dynamic", 1);
    bad.holonomic = true;
    let e = run_suite(&small_camera(), &bad).unwrap_err().to_string();
    assert!(e.contains("CrowdNav"), "{e}");
    let mut bad = args("crowdnav-circle", 1);
    bad.perception = "lidar".into();
    assert!(run_suite(&small_camera(), &bad)
        .unwrap_err()
        .to_string()
        .contains("lidar"));
}

/// CrowdNav's holonomic robot with perfect perception on its first 40 circle-crossing cases:
/// deterministic, every case ends in one of the three outcomes, and the outcome rates add up.
#[test]
fn crowdnav_circle_holonomic_perfect_is_deterministic() {
    let mut a = args("crowdnav-circle", 40);
    a.holonomic = true;
    a.perception = "perfect".into();
    let (r1, res1) = run_suite(&Config::default(), &a).unwrap();
    let (r2, _) = run_suite(&Config::default(), &a).unwrap();
    assert_eq!(r1.episodes, 40);
    assert_eq!(r1.success_rate, r2.success_rate);
    assert_eq!(r1.collision_rate, r2.collision_rate);
    assert!((r1.success_rate + r1.collision_rate + r1.timeout_rate - 1.0).abs() < 1e-12);
    for (_, r) in &res1 {
        assert!(r.sim_s <= 25.0);
        assert_eq!(r.trajectory.len() as f64, (r.sim_s / 0.25).round());
    }
    // The square-crossing suite runs too, with the unicycle robot on rendered depth.
    let mut s = args("crowdnav-square", 2);
    s.perception = "depth".into();
    let (rs, _) = run_suite(&small_camera(), &s).unwrap();
    assert_eq!(rs.episodes, 2);
}

/// `bench nav --all`'s table: every policy on every suite it can run, CrowdNav suites only for
/// the policies CrowdNav's environment has, a missing model an entry with its reason (the rest
/// of the table still runs), and the files of each run in its own folder.
#[test]
fn the_table_runs_every_combination_and_reports_what_could_not_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args("paper-dynamic", 1);
    a.out = Some(dir.path().to_path_buf());
    let mut cfg = small_camera();
    cfg.il.model = dir.path().join("no-such-il.safetensors");
    let entries = run_all(&cfg, &a, &["rb", "il"], &["paper-dynamic", "crowdnav-circle"]).unwrap();
    let cells: Vec<(String, String, bool)> = entries
        .iter()
        .map(|e| (e.policy.clone(), e.suite.clone(), e.report.is_some()))
        .collect();
    assert_eq!(
        cells,
        vec![
            ("rb".into(), "paper-dynamic".into(), true),
            ("il".into(), "paper-dynamic".into(), false),
        ],
        "rb and il do not run in CrowdNav's environment"
    );
    assert!(
        entries[1].error.as_deref().unwrap().contains("no-such-il"),
        "{:?}",
        entries[1].error
    );
    let md = table_markdown(&entries);
    assert!(
        md.contains("| rb | paper-dynamic | 1 |") && md.contains("not run"),
        "{md}"
    );
    assert!(dir.path().join("rb-paper-dynamic/paper-dynamic-rb.json").exists());
    // The CrowdNav suite runs ORCA holonomic with perfect perception, as CrowdNav's table.
    let entries = run_all(&cfg, &a, &["orca"], &["crowdnav-circle"]).unwrap();
    let r = entries[0].report.as_ref().unwrap();
    assert_eq!((r.suite.as_str(), r.episodes), ("crowdnav-circle", 1));
}
