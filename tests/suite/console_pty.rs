//! The console end to end: the real binary in a pseudo-terminal on the simulator, a goal typed
//! on the keyboard, the e-stop key pressed on the way and released (Space, then `y` to confirm), and the recording of the
//! session read back to see what the robot did. SLAM runs in the loop (localization in the
//! world's map), so this also checks that the pose the robot drives on stays on the truth. The
//! session also streams live (`--foxglove`, loopback): a Foxglove-protocol client subscribes to
//! the navigation state while the robot drives.

use std::path::{Path, PathBuf};
use std::process::Command;

use dpoom::app::replay::Timeline;
use dpoom::app::telemetry::Blocker;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

/// The room world's own goal (seed 1): `dpoom run --headless --world room` reaches it in about
/// 15 s of simulated time.
const GOAL: (f64, f64) = (5.45, 3.65);

#[test]
fn a_typed_goal_is_reached_and_the_e_stop_key_holds_the_robot_on_the_way() {
    let Some(py) = crate::pty::python_with_pty() else {
        return;
    };
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("console_pty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let script = format!(
        r#"
pump(3)
key(b"G")
for c in b"{},{}":
    key(bytes([c]))
key(b"\r")
pump(5)
key(b" ")
pump(2.5)
key(b" ")
key(b"y")
pump(22)
os.write(fd, b"\x03"); pump(2)
finish()
"#,
        GOAL.0, GOAL.1
    );
    let driver = format!("{}{script}", crate::pty::PRELUDE);
    let port = free_port();
    let client = std::thread::spawn(move || watch_live(port));
    let out = Command::new(&py)
        .args(["-c", &driver, env!("CARGO_BIN_EXE_dpoom")])
        .arg(&dir)
        .args(["--world", "room", "--seed", "1", "--foxglove"])
        .arg(format!("127.0.0.1:{port}"))
        .output()
        .unwrap();
    assert!(out.status.success(), "console exited with {:?}", out.status.code());
    let live = client.join().unwrap();
    assert!(
        live.advertised.iter().any(|t| t == "/dpoom/state"),
        "{:?}",
        live.advertised
    );
    assert!(live.states >= 30, "{} live states in 3 s", live.states);
    let files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let tl = Timeline::load(&files[0], false).unwrap();
    let states = &tl.states;
    assert!(states.len() > 300, "{} states", states.len());
    let truth = |i: usize| states[i].true_pose.expect("the simulator records the true pose");

    // The goal arrived as typed.
    let with_goal = states.iter().position(|s| s.goal.is_some()).expect("a goal was set");
    let g = states[with_goal].goal.unwrap();
    assert!((g.x_m - GOAL.0).abs() < 1e-9 && (g.y_m - GOAL.1).abs() < 1e-9, "{g:?}");

    // The e-stop: engaged once and released once, after the robot had set off.
    let on = states.iter().position(|s| s.estop).expect("the e-stop was engaged");
    let off = on + states[on..].iter().position(|s| !s.estop).expect("and released");
    let moved = truth(with_goal).distance_to(&truth(on));
    // (About 0.8 m on an idle machine; simulated time falls behind the wall clock under load.)
    assert!(moved > 0.15, "the robot drove {moved:.2} m before the e-stop");
    let (t_on, t_off) = (states[on].stamp_s, states[off].stamp_s);
    // 2.5 s of wall time; simulated time runs slower when the machine is loaded.
    assert!(t_off - t_on > 1.0, "held for {:.2} s", t_off - t_on);
    for s in &states[on..off] {
        assert_eq!(
            s.command.linear_mps, 0.0,
            "a command under the e-stop at {:.2}",
            s.stamp_s
        );
        assert_eq!(s.command.angular_radps, 0.0);
        assert_eq!(s.blocker, Blocker::EStop);
    }
    // Stopped within its braking distance, then held still.
    let settled = on + states[on..off].iter().position(|s| s.stamp_s >= t_on + 0.5).unwrap();
    let drift = truth(settled).distance_to(&truth(off - 1));
    assert!(drift < 0.005, "moved {drift:.3} m while held");
    let braking = truth(on).distance_to(&truth(settled));
    assert!(braking < 0.1, "took {braking:.3} m to stop");

    // Released, it carries on and reaches the goal.
    let reached = states[off..]
        .iter()
        .position(|s| s.blocker == Blocker::GoalReached)
        .map(|i| off + i)
        .expect("the goal was reached after the release");
    let end = truth(reached);
    assert!((end.x_m - GOAL.0).hypot(end.y_m - GOAL.1) < 0.6, "reached at {end:?}");
    assert!(states[reached + 1..].iter().all(|s| s.goal.is_none()));

    // SLAM (localization in the world's map) kept the navigation pose on the truth.
    // (Its error is about 0.1 m, with transients to about 0.27 m while turning in place; a
    // wrong hypothesis reported as tracking was 2.9 m off.)
    let errors: Vec<f64> = (0..states.len())
        .map(|i| states[i].pose.distance_to(&truth(i)))
        .collect();
    let worst = errors.iter().copied().fold(0.0, f64::max);
    let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    assert!(worst < 0.4, "the pose estimate was up to {worst:.2} m off the truth");
    assert!(rmse < 0.15, "the pose estimate was {rmse:.3} m RMS off the truth");
    assert!(states.iter().all(|s| s.localized));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A port free a moment ago on loopback (the console binds it a few seconds later).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// What a live client saw.
struct Live {
    advertised: Vec<String>,
    /// `/dpoom/state` messages received in 3 s, each parsed as JSON with a pose.
    states: usize,
}

/// Connects to the console's Foxglove server once it is up (retrying for 10 s), subscribes to
/// `/dpoom/state` and counts the messages of the next 3 s.
fn watch_live(port: u16) -> Live {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async move {
        let addr = format!("127.0.0.1:{port}");
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let stream = loop {
            match tokio::net::TcpStream::connect(&addr).await {
                Ok(s) => break s,
                Err(e) if std::time::Instant::now() < deadline => {
                    let _ = e;
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                }
                Err(e) => panic!("no Foxglove server on {addr}: {e}"),
            }
        };
        let mut req = format!("ws://{addr}/").into_client_request().unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse().unwrap());
        let (mut ws, _) = tokio_tungstenite::client_async(req, stream).await.unwrap();
        let mut advertised = Vec::new();
        let mut state_channel = None;
        while state_channel.is_none() {
            let Some(Ok(Message::Text(t))) = ws.next().await else {
                panic!("no advertisement")
            };
            let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    let topic = c["topic"].as_str().unwrap().to_string();
                    if topic == "/dpoom/state" {
                        state_channel = c["id"].as_u64();
                    }
                    advertised.push(topic);
                }
            }
        }
        let sub = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": state_channel}]});
        ws.send(Message::Text(sub.to_string().into())).await.unwrap();
        let mut states = 0;
        let end = tokio::time::Instant::now() + std::time::Duration::from_secs(3);
        while let Ok(Some(Ok(m))) = tokio::time::timeout_at(end, ws.next()).await {
            // messageData: opcode 1, u32 subscription id, u64 timestamp, then the JSON.
            if let Message::Binary(b) = m {
                if b.first() == Some(&1) && b.len() > 13 {
                    let v: serde_json::Value = serde_json::from_slice(&b[13..]).unwrap();
                    assert!(v["pose"]["x_m"].is_number(), "{v}");
                    states += 1;
                }
            }
        }
        Live { advertised, states }
    })
}
