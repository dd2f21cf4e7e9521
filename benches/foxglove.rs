//! What the live Foxglove stream costs the recorder thread, per 30 Hz control frame.
//!
//! Each iteration is one frame of a file-less recorder ([`Recorder::without_file`]) feeding a
//! live server: `write_telemetry` (state, transforms, poses, lanes, command, path and map on
//! change), an explicit `write_lanes` and `write_command`, and a full 848x480 depth frame every
//! 10th frame (downsampled 4x, 16UC1): the same frame as `benches/recorder.rs`'s
//! `recorder thread per frame`, so the two compare.
//!
//! - `nobody connected`: the stream of a robot nobody watches: only the latched channels are
//!   built (the rest, depth included, is skipped).
//! - `one client on every channel`: a real client on loopback (its own thread) subscribed to
//!   all channels and reading as fast as it can; the recorder builds everything and queues it.
//!   The frames are not paced, so a client that cannot keep up loses messages (printed at the
//!   end); what is timed is only the recorder side, which never waits for the client.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use dpoom::app::foxglove_ws::{channel_id, FoxgloveParams, FoxgloveServer, ServerInfo, SUBPROTOCOL};
use dpoom::app::recorder::schema::Topic;
use dpoom::app::recorder::{synth, Recorder, RecorderParams};
use dpoom::app::telemetry::{Commander, Telemetry};
use dpoom::hw::VelocityCommand;
use dpoom::nav::geom::Pose2;

use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::Message;

#[path = "common/telemetry.rs"]
mod telemetry_fixture;
use telemetry_fixture::telemetry;

/// A client on its own thread that subscribes to every channel and reads until the server
/// closes; returns how many message frames it got.
fn reading_client(addr: std::net::SocketAddr) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let stream = tokio::net::TcpStream::connect(addr).await.expect("connect");
            let mut req = format!("ws://{addr}/").into_client_request().expect("request");
            req.headers_mut()
                .insert("Sec-WebSocket-Protocol", HeaderValue::from_static(SUBPROTOCOL));
            let (mut ws, _) = tokio_tungstenite::client_async(req, stream).await.expect("handshake");
            let subs: Vec<serde_json::Value> = Topic::ALL
                .iter()
                .map(|&t| serde_json::json!({"id": channel_id(t), "channelId": channel_id(t)}))
                .collect();
            let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
            ws.send(Message::text(msg.to_string())).await.expect("subscribe");
            let mut frames = 0u64;
            while let Some(Ok(m)) = ws.next().await {
                if matches!(&m, Message::Binary(b) if b.first() == Some(&1)) {
                    frames += 1;
                }
            }
            frames
        })
    })
}

fn frame(rec: &mut Recorder, t: &mut Telemetry, depth: &mut dpoom::hw::DepthFrame, k: u64) {
    let s = k as f64 / 30.0;
    t.stamp_s = s;
    t.pose = Pose2::new(0.01 * s, 0.0, 0.001 * s);
    t.lanes = synth::lanes(s);
    rec.write_telemetry(t).expect("telemetry");
    rec.write_lanes(s, &t.lanes).expect("lanes");
    rec.write_command(s, VelocityCommand::new(0.2, 0.1), Commander::MorpRb)
        .expect("command");
    if k % 10 == 0 {
        depth.stamp_s = s;
        rec.write_depth(depth).expect("depth");
    }
}

fn live(c: &mut Criterion) {
    let params = RecorderParams {
        depth_rate_hz: 30.0,
        ..RecorderParams::default()
    };
    let mut g = c.benchmark_group("foxglove live stream, recorder thread per frame (+ depth every 10th)");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    for watched in [false, true] {
        let addr = "127.0.0.1:0".parse().expect("addr");
        let server =
            FoxgloveServer::start(addr, &ServerInfo::default(), &FoxgloveParams::default(), |_| {}).expect("server");
        let client = watched.then(|| reading_client(server.local_addr()));
        if watched {
            while server.stats().subscriptions < Topic::ALL.len() {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        let mut rec = Recorder::without_file(&params).with_output(Box::new(server.output()));
        let (mut t, mut depth) = (telemetry(), synth::depth_frame(0.0, 848, 480, 2.0));
        let mut k = 0u64;
        let name = if watched {
            "one client on every channel"
        } else {
            "nobody connected"
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                frame(&mut rec, &mut t, &mut depth, k)
            })
        });
        let built = rec.finish().expect("finish").messages;
        let stats = server.shutdown();
        let got = client.map(|c| c.join().expect("client"));
        eprintln!(
            "{name}: {built} messages built, {} sent, {} dropped for slow clients, client read {got:?}",
            stats.sent, stats.dropped
        );
    }
    g.finish();
}

criterion_group!(benches, live);
criterion_main!(benches);
