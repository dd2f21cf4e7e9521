//! CADRL and SARL end to end: `dpoom train-rl`'s library entry point trains a small model in
//! CrowdNav's environment, the model file round-trips, and `dpoom bench nav --policy cadrl|sarl`
//! runs it in the CrowdNav suites and on the DPoom robot's camera.

use std::path::Path;

use dpoom::app::bench_nav::suites::build_suite;
use dpoom::app::bench_nav::{load_policy_model, run_one, run_suite, NavBenchArgs, PolicyModel};
use dpoom::app::episode::{EpisodeParams, Outcome};
use dpoom::app::train::rl::{load_value_model, save_value_model, train, Control, Phase, TrainRlArgs};
use dpoom::config::Config;
use dpoom::nav::policy::value::net::ValueNet;
use dpoom::nav::policy::value::{rotate, HumanState, SelfState};

fn schedule(policy: &str, il_episodes: usize, il_epochs: usize, rl_episodes: usize) -> TrainRlArgs {
    TrainRlArgs {
        il_episodes: Some(il_episodes),
        il_epochs,
        rl_episodes,
        train_batches: 4,
        epsilon_decay: 4,
        target_update: 2,
        eval_every: 0,
        eval_episodes: 20,
        checkpoint_every: 0,
        seed: 7,
        ..TrainRlArgs::defaults(policy)
    }
}

fn bench_args(policy: &str, model: &Path, suite: &str, episodes: usize) -> NavBenchArgs {
    NavBenchArgs {
        policy: policy.into(),
        model: Some(model.to_path_buf()),
        suite: suite.into(),
        episodes: Some(episodes),
        seed: 1,
        platform_factor: 0.0,
        full_frames: false,
        out: None,
        data: "../shared/data".into(),
        json: false,
        holonomic: true,
        perception: "perfect".into(),
        all: false,
        expert_view: Default::default(),
        seeds: None,
    }
}

/// Imitation of ORCA teaches CADRL that states near the goal are worth more than states far
/// from it and that a human about to collide costs; then a few RL episodes run, the model is
/// saved and loaded, and the benchmark runs it deterministically.
#[test]
fn cadrl_learns_from_orca_and_runs_in_the_benchmark() {
    let untrained = train(&schedule("cadrl", 0, 0, 0), None, None, Control::default(), &mut |_| {}).unwrap();
    assert!(untrained.evals.is_empty(), "no phase ran, so no validation");
    let il = train(
        &schedule("cadrl", 100, 4, 0),
        None,
        None,
        Control::default(),
        &mut |_| {},
    )
    .unwrap();
    assert!(il.curve.len() == 4 && il.curve.iter().all(|r| r.phase == Phase::Il));
    assert!(il.curve[3].loss < il.curve[0].loss, "the imitation loss falls");
    let value = |net: &ValueNet, robot_y: f64, human: (f64, f64)| {
        let s = SelfState {
            px: 0.0,
            py: robot_y,
            vx: 0.0,
            vy: 1.0,
            radius_m: 0.3,
            gx: 0.0,
            gy: 4.0,
            v_pref_mps: 1.0,
            theta_rad: 0.0,
        };
        let h = HumanState {
            px: human.0,
            py: human.1,
            vx: 0.0,
            vy: -1.0,
            radius_m: 0.3,
        };
        net.values(&rotate(&s, &h, true), 1, 1).unwrap()[0]
    };
    let (near, far) = (value(&il.net, 3.0, (3.0, -3.0)), value(&il.net, -3.0, (3.0, -3.0)));
    assert!(near > far + 0.1, "near the goal {near}, far {far}");
    let (clear, threatened) = (value(&il.net, 0.0, (3.0, 0.0)), value(&il.net, 0.0, (0.0, 0.8)));
    assert!(
        clear > threatened,
        "clear {clear}, a human 0.8 m ahead walking at it {threatened}"
    );

    // A few RL episodes on top: the curve has one row each, epsilon falls.
    let rl = train(
        &schedule("cadrl", 0, 0, 4),
        Some(il.net.deep_copy().unwrap()),
        None,
        Control::default(),
        &mut |_| {},
    )
    .unwrap();
    let eps: Vec<f64> = rl.curve.iter().map(|r| r.epsilon).collect();
    assert_eq!(eps.len(), 4);
    assert!(eps[0] > eps[3], "{eps:?}");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cadrl.safetensors");
    save_value_model(&il.net, &path).unwrap();
    assert_eq!(load_value_model(&path).unwrap().meta(), il.net.meta());
    // The SARL loader refuses a CADRL file.
    let e = load_policy_model(&Config::default(), "sarl", Some(&path))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cadrl"), "{e}");

    let a = bench_args("cadrl", &path, "crowdnav-circle", 10);
    let (r1, _) = run_suite(&Config::default(), &a).unwrap();
    let (r2, _) = run_suite(&Config::default(), &a).unwrap();
    assert_eq!(r1.episodes, 10);
    assert_eq!(
        (r1.success_rate, r1.collision_rate),
        (r2.success_rate, r2.collision_rate)
    );
    assert!((r1.success_rate + r1.collision_rate + r1.timeout_rate - 1.0).abs() < 1e-12);
}

/// SARL (untrained: the wiring, not the skill) drives the DPoom robot on its camera through the
/// obstacle pipeline, and runs the CrowdNav unicycle on rendered depth.
#[test]
fn sarl_runs_on_the_dpoom_camera_and_in_crowdnav_depth() {
    let net = train(&schedule("sarl", 0, 0, 0), None, None, Control::default(), &mut |_| {})
        .unwrap()
        .net;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sarl.safetensors");
    save_value_model(&net, &path).unwrap();
    let mut cfg = Config::default();
    cfg.camera.width_px = 212;
    cfg.camera.height_px = 120;
    let model = load_policy_model(&cfg, "sarl", Some(&path)).unwrap();
    assert!(matches!(model, PolicyModel::Value(_)));
    let ep = build_suite("paper-dynamic", 1, Some(1), Path::new("/nonexistent"))
        .unwrap()
        .remove(0);
    let params = EpisodeParams {
        max_time_s: 6.0,
        platform_factor: 0.0,
        ..EpisodeParams::default()
    };
    let r = run_one(&cfg, "sarl", &model, &ep, &params).unwrap();
    assert!(r.decisions > 10, "{}", r.decisions);
    assert!(r.outcome != Outcome::Success || r.path_length_m > 1.0);

    let mut a = bench_args("sarl", &path, "crowdnav-square", 1);
    a.holonomic = false;
    a.perception = "depth".into();
    let (rep, res) = run_suite(&cfg, &a).unwrap();
    assert_eq!(rep.episodes, 1);
    assert!(res[0].1.frames > 0);
    // A missing model names the file.
    let missing = dir.path().join("none.safetensors");
    let e = load_policy_model(&cfg, "cadrl", Some(&missing))
        .unwrap_err()
        .to_string();
    assert!(e.contains("none.safetensors"), "{e}");
}

/// The shipped models (`dpoom train-rl`, see the README) navigate CrowdNav's circle crossing
/// with CrowdNav's holonomic robot and perfect perception: the first 50 test cases, against
/// the rates measured when they were committed (both on CrowdNav's full schedule: CADRL 0.94,
/// session 11; SARL 0.96, session 12; a margin of two or three episodes for floating-point
/// differences between CPUs).
#[test]
fn shipped_models_navigate_crowdnav_circle_crossing() {
    for (policy, min_success) in [("cadrl", 0.88), ("sarl", 0.92)] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("models/{policy}-crowdnav.safetensors"));
        let a = bench_args(policy, &path, "crowdnav-circle", 50);
        let (r, _) = run_suite(&Config::default(), &a).unwrap();
        assert!(
            r.success_rate >= min_success,
            "{policy}: success {} collision {} timeout {}",
            r.success_rate,
            r.collision_rate,
            r.timeout_rate
        );
    }
}

/// `dpoom train-rl` as a process: the first SIGTERM (what `kill` and systemd send) stops the
/// run after its current episode with the state and the model so far written, and the command
/// fails (status 1, not the second signal's 130: the schedule did not finish) saying how to
/// resume.
#[test]
fn train_rl_stops_on_sigterm_with_its_state_written() {
    use std::io::Read;
    use std::process::{Command, Stdio};
    use std::sync::mpsc;
    use std::time::{Duration, Instant};

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.safetensors");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dpoom"))
        .args([
            "train-rl",
            "--policy",
            "cadrl",
            "--il-episodes",
            "20",
            "--il-epochs",
            "1",
        ])
        .args(["--rl-episodes", "1000000", "--train-batches", "1", "--batch", "8"])
        .args(["--eval-every", "0", "--eval-episodes", "1", "--checkpoint-every", "0"])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = stderr.read(&mut buf) {
            if n == 0 || tx.send(String::from_utf8_lossy(&buf[..n]).into_owned()).is_err() {
                break;
            }
        }
    });
    let mut text = String::new();
    let deadline = Instant::now() + Duration::from_secs(300);
    while !text.contains("rl: episode") {
        match rx.recv_timeout(Duration::from_secs(1)) {
            Ok(chunk) => text.push_str(&chunk),
            Err(mpsc::RecvTimeoutError::Timeout) if Instant::now() < deadline => {}
            Err(e) => {
                let _ = child.kill();
                panic!("no RL progress ({e:?}): {text}");
            }
        }
    }
    // SAFETY: kill(2) on the pid of a child this test spawned and has not yet waited for.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) }, 0);
    let status = child.wait().unwrap();
    reader.join().unwrap();
    text.extend(rx.try_iter());
    assert_eq!(status.code(), Some(1), "{text}");
    assert!(text.contains("stopping after this episode"), "{text}");
    assert!(
        text.contains("stopped after RL episode") && text.contains("--resume"),
        "{text}"
    );
    let state = out.with_extension("train-state");
    assert!(state.is_file(), "no state at {}: {text}", state.display());
    assert!(out.is_file(), "no model at {}", out.display());
}
