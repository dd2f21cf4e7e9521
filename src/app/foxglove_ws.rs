//! The live stream: the recording's channels served to the Foxglove app over the Foxglove
//! WebSocket protocol v1 (subprotocol `foxglove.websocket.v1`), behind `dpoom run --foxglove ADDR`.
//!
//! Entry points:
//! - [`parse_addr`] (`ADDR`: `IP:PORT`, `[IPv6]:PORT`, `localhost:PORT` or a bare port, which
//!   means loopback) and [`exposure_warning`] (printed when the address is not loopback).
//! - [`FoxgloveServer::start`] binds (a bind failure names the address), runs the server on its
//!   own thread and returns the handle; [`FoxgloveServer::output`] is the
//!   [`RecordOutput`] to give a recorder ([`crate::app::recorder::Recorder::with_output`], or
//!   [`crate::app::recorder::session::RecordSink::start_with`] with or without a file);
//!   [`FoxgloveServer::shutdown`] closes every connection and reports [`LiveStats`].
//! - [`LiveStream`]: a server plus its own file-less recorder thread, for a run whose recording
//!   starts and stops independently (the console's `r` key); [`FoxgloveArgs`] is the flag.
//!
//! What a client sees: on connect a `serverInfo` (the session metadata as `metadata`, the `time`
//! capability when [`FoxgloveParams::send_time`]) and one `advertise` of every channel in
//! [`Topic::ALL`] with the recorder's own schema text ([`schema::schema_text`]), JSON encoding.
//! `subscribe`/`unsubscribe` by subscription id; `messageData` frames carry the very bytes the
//! recorder wrote to the MCAP file, stamped with the record's log time (the robot clock), and
//! `time` frames advance the client's clock to the newest log time. The on-change channels (map,
//! path, goal, modes, camera calibration) are latched: a new subscriber gets the last message at
//! once rather than waiting for the next change. Anything else a client sends gets a `status`
//! reply; client publishing, parameters and services are not offered.
//!
//! A client never slows the robot: the recorder thread only offers each message to a bounded
//! per-client queue ([`FoxgloveParams::client_queue_messages`] and
//! [`FoxgloveParams::client_queue_bytes`]) and a message that does not fit is dropped for that
//! client and counted. One slow link loses its own messages and nobody else's. A disconnect is
//! an event ([`LiveEvent`], handed to the caller's callback), not an error.
//!
//! No authentication or TLS (the protocol has none): the default is loopback, and a laptop
//! reaches the robot through an SSH tunnel.

use std::collections::BTreeMap;
use std::fmt;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use thiserror::Error;
use tokio::sync::{mpsc, watch};
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::Message;

use crate::app::recorder::schema::{self, Topic};
use crate::app::recorder::session::{Backpressure, RecordSink, RecordingReport};
use crate::app::recorder::{Record, RecordOutput, RecorderError, RecorderParams, SessionMeta};
use crate::config::{check_count, ConfigError};

/// The WebSocket subprotocol of Foxglove's protocol v1.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Foxglove's conventional port (its "Open connection" dialog suggests `ws://localhost:8765`).
pub const DEFAULT_PORT: u16 = 8765;
/// Binary opcode of a message data frame (server to client).
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Binary opcode of a time frame (server to client).
pub const OP_TIME: u8 = 0x02;

/// How long a connecting peer has to finish the WebSocket handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// How long connections get to say goodbye at shutdown before they are cut.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(1);

#[derive(Debug, Error)]
pub enum LiveError {
    #[error("--foxglove `{value}`: {reason} (expected PORT, IP:PORT, [IPv6]:PORT or localhost:PORT)")]
    BadAddress { value: String, reason: String },
    #[error("cannot listen for Foxglove clients on {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("cannot start the Foxglove server on {addr}: {source}")]
    Start { addr: SocketAddr, source: std::io::Error },
    #[error("cannot start the Foxglove stream's recorder: {0}")]
    Recorder(#[from] RecorderError),
}

/// `dpoom run --foxglove ADDR` (flatten into the run's arguments).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct FoxgloveArgs {
    /// Stream the recording's channels live to the Foxglove app (WebSocket) on ADDR: PORT
    /// (loopback), IP:PORT or [IPv6]:PORT. Off by default. From a laptop:
    /// `ssh -L 8765:127.0.0.1:8765 robot`, then Foxglove "Open connection" ws://localhost:8765.
    #[arg(long, value_name = "ADDR", value_parser = parse_addr_arg)]
    pub foxglove: Option<SocketAddr>,
}

/// Tunable parameters of the live stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FoxgloveParams {
    /// Messages waiting to be sent to one client before newer ones are dropped for it.
    pub client_queue_messages: usize,
    /// Payload bytes waiting for one client before newer messages are dropped for it (bounds the
    /// memory a stalled client can hold with depth frames in the stream).
    pub client_queue_bytes: usize,
    /// Declare the `time` capability and send the robot clock (the newest log time) as `time`
    /// frames, so Foxglove's timeline follows the robot (or the simulation) rather than the
    /// laptop's wall clock.
    pub send_time: bool,
}

impl Default for FoxgloveParams {
    fn default() -> Self {
        Self {
            // ~10 s of the recorder's ~100 messages/s: a short network hiccup loses nothing.
            client_queue_messages: 1024,
            // A few seconds of throttled depth (~70 kB each at 2 Hz) plus everything else; one
            // `depth_full` frame is ~1.6 MB, so this still holds several of those.
            client_queue_bytes: 16 * 1024 * 1024,
            send_time: true,
        }
    }
}

impl FoxgloveParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_count("foxglove.client_queue_messages", self.client_queue_messages, 8, 1 << 20)?;
        check_count(
            "foxglove.client_queue_bytes",
            self.client_queue_bytes,
            64 * 1024,
            1 << 32,
        )?;
        Ok(())
    }
}

/// Parses `--foxglove ADDR`: a bare port means loopback (`127.0.0.1:PORT`), `localhost:PORT`
/// too; otherwise a literal `IP:PORT` or `[IPv6]:PORT` (no name lookup: the flag names an
/// interface of this machine).
pub fn parse_addr(text: &str) -> Result<SocketAddr, LiveError> {
    let s = text.trim();
    let bad = |reason: &str| LiveError::BadAddress {
        value: text.to_string(),
        reason: reason.to_string(),
    };
    if s.is_empty() {
        return Err(bad("empty address"));
    }
    if s.bytes().all(|b| b.is_ascii_digit()) {
        let port: u16 = s.parse().map_err(|_| bad("port out of range 0..=65535"))?;
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    if let Some(port) = s.strip_prefix("localhost:") {
        let port: u16 = port.parse().map_err(|_| bad("port is not a number in 0..=65535"))?;
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    s.parse::<SocketAddr>().map_err(|e| bad(&e.to_string()))
}

/// [`parse_addr`] for clap's `value_parser`.
pub fn parse_addr_arg(text: &str) -> Result<SocketAddr, String> {
    parse_addr(text).map_err(|e| e.to_string())
}

/// The warning to print when `addr` is reachable from other machines (not loopback).
pub fn exposure_warning(addr: &SocketAddr) -> Option<String> {
    if addr.ip().is_loopback() {
        return None;
    }
    Some(format!(
        "warning: the Foxglove stream listens on {addr}, which is not a loopback address: anyone \
         who can reach this port sees the robot's live data (the protocol has no authentication). \
         Prefer the default 127.0.0.1:{DEFAULT_PORT} and an SSH tunnel \
         (`ssh -L {DEFAULT_PORT}:127.0.0.1:{DEFAULT_PORT} robot`)."
    ))
}

/// The `serverInfo` a client receives.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ServerInfo {
    pub name: String,
    /// Distinguishes a reconnect to the same server from a new session.
    pub session_id: String,
    pub metadata: BTreeMap<String, String>,
}

impl ServerInfo {
    /// Named after dpoom's version, identified by the session's start, with the session metadata
    /// (config, version, git revision, world) that the MCAP file carries.
    pub fn from_session(meta: &SessionMeta) -> Self {
        Self {
            name: format!("dpoom {}", meta.version),
            session_id: format!("dpoom-{}-{}", meta.started_unix_s, std::process::id()),
            metadata: meta.to_metadata(),
        }
    }
}

/// Something the server did that the operator may want in the log.
#[derive(Debug, Clone, PartialEq)]
pub enum LiveEvent {
    Connected {
        peer: SocketAddr,
        clients: usize,
    },
    Disconnected {
        peer: SocketAddr,
        reason: String,
        /// Message data frames written to this client.
        sent: u64,
        /// Messages dropped for this client because its queue was full.
        dropped: u64,
    },
    /// A peer that did not complete a Foxglove WebSocket handshake.
    Refused {
        peer: SocketAddr,
        reason: String,
    },
    AcceptFailed {
        reason: String,
    },
}

impl fmt::Display for LiveEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LiveEvent::Connected { peer, clients } => {
                write!(f, "Foxglove client {peer} connected ({clients} connected)")
            }
            LiveEvent::Disconnected {
                peer,
                reason,
                sent,
                dropped,
            } => write!(
                f,
                "Foxglove client {peer} disconnected: {reason} ({sent} messages sent, {dropped} dropped)"
            ),
            LiveEvent::Refused { peer, reason } => write!(f, "Foxglove connection from {peer} refused: {reason}"),
            LiveEvent::AcceptFailed { reason } => write!(f, "Foxglove server cannot accept a connection: {reason}"),
        }
    }
}

type EventFn = Box<dyn Fn(&LiveEvent) + Send + Sync>;

/// Counts over the server's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct LiveStats {
    /// Clients connected now.
    pub clients: usize,
    /// Active subscriptions over all clients now.
    pub subscriptions: usize,
    /// Connections accepted so far (handshake completed).
    pub connections: u64,
    /// Message data frames written to clients.
    pub sent: u64,
    /// Messages dropped for clients that fell behind.
    pub dropped: u64,
}

/// Channel id of a topic: its place in [`Topic::ALL`], from 1.
pub fn channel_id(topic: Topic) -> u32 {
    topic.index() as u32 + 1
}

fn topic_of_channel(id: u64) -> Option<Topic> {
    let i = usize::try_from(id.checked_sub(1)?).ok()?;
    Topic::ALL.get(i).copied()
}

/// The channels whose messages are written only on change: a new subscriber gets the last one.
fn latched(topic: Topic) -> bool {
    matches!(
        topic,
        Topic::Map | Topic::Path | Topic::Goal | Topic::Mode | Topic::DepthCalibration
    )
}

/// The `advertise` of every recorded channel (the same schema text as the MCAP file).
fn advertise_json() -> String {
    let channels: Vec<Value> = Topic::ALL
        .iter()
        .map(|&t| {
            json!({
                "id": channel_id(t),
                "topic": t.name(),
                "encoding": schema::MESSAGE_ENCODING,
                "schemaName": t.schema_name(),
                "schema": schema::schema_text(t),
                "schemaEncoding": schema::SCHEMA_ENCODING,
            })
        })
        .collect();
    json!({"op": "advertise", "channels": channels}).to_string()
}

fn server_info_json(info: &ServerInfo, params: &FoxgloveParams) -> String {
    let capabilities: Vec<&str> = if params.send_time { vec!["time"] } else { Vec::new() };
    json!({
        "op": "serverInfo",
        "name": info.name,
        "capabilities": capabilities,
        "metadata": info.metadata,
        "sessionId": info.session_id,
    })
    .to_string()
}

fn status_json(level: u8, message: &str) -> String {
    json!({"op": "status", "level": level, "message": message}).to_string()
}

const STATUS_WARNING: u8 = 1;
const STATUS_ERROR: u8 = 2;

/// One frame waiting for a client.
#[derive(Debug)]
enum Outgoing {
    Text(String),
    Data {
        subscription_id: u32,
        log_time_ns: u64,
        payload: Arc<[u8]>,
    },
    Time(u64),
}

impl Outgoing {
    /// What it counts against the client's byte budget.
    fn cost(&self) -> usize {
        match self {
            Outgoing::Text(t) => t.len(),
            Outgoing::Data { payload, .. } => payload.len() + 13,
            Outgoing::Time(_) => 9,
        }
    }

    fn into_message(self) -> Message {
        match self {
            Outgoing::Text(t) => Message::text(t),
            Outgoing::Data {
                subscription_id,
                log_time_ns,
                payload,
            } => {
                let mut b = Vec::with_capacity(13 + payload.len());
                b.push(OP_MESSAGE_DATA);
                b.extend_from_slice(&subscription_id.to_le_bytes());
                b.extend_from_slice(&log_time_ns.to_le_bytes());
                b.extend_from_slice(&payload);
                Message::binary(b)
            }
            Outgoing::Time(ns) => {
                let mut b = Vec::with_capacity(9);
                b.push(OP_TIME);
                b.extend_from_slice(&ns.to_le_bytes());
                Message::binary(b)
            }
        }
    }
}

#[derive(Debug, Default)]
struct ClientCounters {
    queued_bytes: AtomicUsize,
    sent: AtomicU64,
    dropped: AtomicU64,
}

struct ClientSlot {
    id: u64,
    tx: mpsc::Sender<Outgoing>,
    /// The client's subscription id on each channel (the protocol allows one per channel).
    subs: [Option<u32>; Topic::ALL.len()],
    counters: Arc<ClientCounters>,
}

/// The last message of a channel: log time and payload.
type Latest = Option<(u64, Arc<[u8]>)>;

/// What the recorder thread and the connection tasks share.
struct Hub {
    params: FoxgloveParams,
    clients: Mutex<Vec<ClientSlot>>,
    /// Subscriptions per channel over all clients (kept with `clients`, read without its lock
    /// by [`RecordOutput::wants`] on every message).
    subscribers: [AtomicUsize; Topic::ALL.len()],
    /// The last message of each latched channel: log time and payload.
    latched: Mutex<[Latest; Topic::ALL.len()]>,
    /// Newest log time sent as a `time` frame.
    clock_ns: AtomicU64,
    next_client: AtomicU64,
    connections: AtomicU64,
    sent: AtomicU64,
    dropped: AtomicU64,
    server_info: String,
    advertise: String,
    on_event: EventFn,
}

/// A poisoned lock only means a thread panicked while holding it; the tables stay consistent
/// (every critical section is a few plain assignments), so keep serving.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Hub {
    /// Queues `o` for a client unless that would exceed its budget; counts what it drops.
    fn offer(&self, c: &ClientSlot, o: Outgoing) -> bool {
        let cost = o.cost();
        let before = c.counters.queued_bytes.fetch_add(cost, Ordering::SeqCst);
        let fits = before + cost <= self.params.client_queue_bytes;
        if fits && c.tx.try_send(o).is_ok() {
            return true;
        }
        // Full (or the connection is ending): dropped for this client only.
        c.counters.queued_bytes.fetch_sub(cost, Ordering::SeqCst);
        c.counters.dropped.fetch_add(1, Ordering::Relaxed);
        self.dropped.fetch_add(1, Ordering::Relaxed);
        false
    }

    /// Sends `log_time_ns` as a `time` frame to every client when it is the newest yet.
    fn tick(&self, clients: &[ClientSlot], log_time_ns: u64) {
        if !self.params.send_time || clients.is_empty() {
            return;
        }
        if self.clock_ns.fetch_max(log_time_ns, Ordering::SeqCst) < log_time_ns {
            for c in clients {
                self.offer(c, Outgoing::Time(log_time_ns));
            }
        }
    }

    /// Hands one record to every client subscribed to its channel; never waits.
    fn publish(&self, r: &Record<'_>) {
        let i = r.topic.index();
        let mut payload: Option<Arc<[u8]>> = None;
        if latched(r.topic) {
            let p: Arc<[u8]> = Arc::from(r.json);
            lock(&self.latched)[i] = Some((r.log_time_ns, p.clone()));
            payload = Some(p);
        }
        let clients = lock(&self.clients);
        // The clock first, so a client never holds a message newer than its time.
        self.tick(&clients, r.log_time_ns);
        for c in clients.iter() {
            if let Some(subscription_id) = c.subs[i] {
                let p = payload.get_or_insert_with(|| Arc::from(r.json)).clone();
                self.offer(
                    c,
                    Outgoing::Data {
                        subscription_id,
                        log_time_ns: r.log_time_ns,
                        payload: p,
                    },
                );
            }
        }
    }

    fn add_client(&self, tx: mpsc::Sender<Outgoing>) -> (u64, Arc<ClientCounters>, usize) {
        let id = self.next_client.fetch_add(1, Ordering::Relaxed);
        let counters = Arc::new(ClientCounters::default());
        let mut clients = lock(&self.clients);
        clients.push(ClientSlot {
            id,
            tx,
            subs: [None; Topic::ALL.len()],
            counters: counters.clone(),
        });
        self.connections.fetch_add(1, Ordering::Relaxed);
        (id, counters, clients.len())
    }

    fn remove_client(&self, id: u64) {
        let mut clients = lock(&self.clients);
        if let Some(k) = clients.iter().position(|c| c.id == id) {
            let gone = clients.swap_remove(k);
            for (i, s) in gone.subs.iter().enumerate() {
                if s.is_some() {
                    self.subscribers[i].fetch_sub(1, Ordering::SeqCst);
                }
            }
        }
    }

    /// Applies one text message from client `id`; problems are answered with a `status`.
    ///
    /// All of it happens under the clients lock, latched messages included: [`Self::publish`]
    /// stores a latched message before it takes that lock, so a new subscriber gets either the
    /// newest message from the latch or an older one followed by the newest, never the
    /// newest followed by a stale one.
    fn handle_text(&self, id: u64, text: &str) {
        let mut replies: Vec<(u8, String)> = Vec::new();
        let mut latched_now: Vec<Outgoing> = Vec::new();
        let mut clients = lock(&self.clients);
        let Some(c) = clients.iter_mut().find(|c| c.id == id) else {
            return;
        };
        match serde_json::from_str::<Value>(text) {
            Err(e) => replies.push((STATUS_ERROR, format!("not a JSON message: {e}"))),
            Ok(v) => match v.get("op").and_then(Value::as_str) {
                Some("subscribe") => self.subscribe(c, &v, &mut replies, &mut latched_now),
                Some("unsubscribe") => self.unsubscribe(c, &v, &mut replies),
                Some(op) => replies.push((STATUS_WARNING, format!("op `{op}` is not supported by this server"))),
                None => replies.push((STATUS_ERROR, "message has no string `op` field".into())),
            },
        }
        for (level, message) in replies {
            self.offer(c, Outgoing::Text(status_json(level, &message)));
        }
        for o in latched_now {
            self.offer(c, o);
        }
    }

    fn subscribe(
        &self,
        c: &mut ClientSlot,
        v: &Value,
        replies: &mut Vec<(u8, String)>,
        latched_now: &mut Vec<Outgoing>,
    ) {
        let Some(items) = v.get("subscriptions").and_then(Value::as_array) else {
            replies.push((STATUS_ERROR, "subscribe without a `subscriptions` array".into()));
            return;
        };
        let latest = lock(&self.latched).clone();
        for item in items {
            let sub = item
                .get("id")
                .and_then(Value::as_u64)
                .and_then(|s| u32::try_from(s).ok());
            let channel = item.get("channelId").and_then(Value::as_u64);
            let (Some(sub), Some(channel)) = (sub, channel) else {
                replies.push((
                    STATUS_ERROR,
                    format!("subscription {item} needs a u32 `id` and a `channelId`"),
                ));
                continue;
            };
            let Some(topic) = topic_of_channel(channel) else {
                replies.push((STATUS_ERROR, format!("subscription {sub}: no channel {channel}")));
                continue;
            };
            if c.subs.contains(&Some(sub)) {
                replies.push((STATUS_ERROR, format!("subscription id {sub} is already in use")));
                continue;
            }
            if let Some(old) = c.subs[topic.index()] {
                replies.push((
                    STATUS_ERROR,
                    format!("channel {channel} ({}) is already subscribed as {old}", topic.name()),
                ));
                continue;
            }
            c.subs[topic.index()] = Some(sub);
            self.subscribers[topic.index()].fetch_add(1, Ordering::SeqCst);
            if let Some((log_time_ns, payload)) = &latest[topic.index()] {
                latched_now.push(Outgoing::Data {
                    subscription_id: sub,
                    log_time_ns: *log_time_ns,
                    payload: payload.clone(),
                });
            }
        }
    }

    fn unsubscribe(&self, c: &mut ClientSlot, v: &Value, replies: &mut Vec<(u8, String)>) {
        let Some(ids) = v.get("subscriptionIds").and_then(Value::as_array) else {
            replies.push((STATUS_ERROR, "unsubscribe without a `subscriptionIds` array".into()));
            return;
        };
        for s in ids {
            let found = s
                .as_u64()
                .and_then(|s| u32::try_from(s).ok())
                .and_then(|s| c.subs.iter().position(|x| *x == Some(s)));
            match found {
                Some(i) => {
                    c.subs[i] = None;
                    self.subscribers[i].fetch_sub(1, Ordering::SeqCst);
                }
                None => replies.push((STATUS_WARNING, format!("no subscription {s} to end"))),
            }
        }
    }

    fn stats(&self) -> LiveStats {
        let clients = lock(&self.clients);
        LiveStats {
            clients: clients.len(),
            subscriptions: clients.iter().map(|c| c.subs.iter().flatten().count()).sum(),
            connections: self.connections.load(Ordering::Relaxed),
            sent: self.sent.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
        }
    }
}

/// The [`RecordOutput`] that feeds a running server (cheap to clone, one per recorder).
#[derive(Clone)]
pub struct LiveOutput {
    hub: Arc<Hub>,
}

impl RecordOutput for LiveOutput {
    fn put(&mut self, record: &Record<'_>) {
        self.hub.publish(record);
    }

    /// Subscribed channels, and the latched ones always (a later subscriber gets their last
    /// message).
    fn wants(&self, topic: Topic) -> bool {
        latched(topic) || self.hub.subscribers[topic.index()].load(Ordering::SeqCst) > 0
    }

    fn skipped(&mut self, log_time_ns: u64) {
        let clients = lock(&self.hub.clients);
        self.hub.tick(&clients, log_time_ns);
    }
}

/// A running server: its thread, and the handle that feeds and stops it.
pub struct FoxgloveServer {
    addr: SocketAddr,
    hub: Arc<Hub>,
    shutdown: watch::Sender<bool>,
    thread: Option<JoinHandle<()>>,
}

impl FoxgloveServer {
    /// Binds `addr` (port 0: any free port, see [`Self::local_addr`]) and serves on a thread of
    /// its own (a single-threaded tokio runtime: the stream needs little CPU and must not take
    /// the control loop's). `on_event` receives connects and disconnects, on that thread.
    pub fn start(
        addr: SocketAddr,
        info: &ServerInfo,
        params: &FoxgloveParams,
        on_event: impl Fn(&LiveEvent) + Send + Sync + 'static,
    ) -> Result<Self, LiveError> {
        // Bound here, not on the server thread, so the caller gets the error.
        let listener = std::net::TcpListener::bind(addr).map_err(|source| LiveError::Bind { addr, source })?;
        let local = listener
            .local_addr()
            .map_err(|source| LiveError::Bind { addr, source })?;
        listener
            .set_nonblocking(true)
            .map_err(|source| LiveError::Start { addr: local, source })?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(|source| LiveError::Start { addr: local, source })?;
        let hub = Arc::new(Hub {
            params: params.clone(),
            clients: Mutex::new(Vec::new()),
            subscribers: std::array::from_fn(|_| AtomicUsize::new(0)),
            latched: Mutex::new(std::array::from_fn(|_| None)),
            clock_ns: AtomicU64::new(0),
            next_client: AtomicU64::new(0),
            connections: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            server_info: server_info_json(info, params),
            advertise: advertise_json(),
            on_event: Box::new(on_event),
        });
        let (shutdown, stop_rx) = watch::channel(false);
        let h = hub.clone();
        let thread = std::thread::Builder::new()
            .name("foxglove-ws".into())
            .spawn(move || runtime.block_on(serve(listener, h, stop_rx)))
            .map_err(|source| LiveError::Start { addr: local, source })?;
        Ok(Self {
            addr: local,
            hub,
            shutdown,
            thread: Some(thread),
        })
    }

    /// The address actually bound.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The output to add to a recorder; every record it is given reaches the subscribers.
    pub fn output(&self) -> LiveOutput {
        LiveOutput { hub: self.hub.clone() }
    }

    pub fn stats(&self) -> LiveStats {
        self.hub.stats()
    }

    /// Closes every connection (a close frame, then at most a second's grace), stops listening
    /// and reports. Outputs still held by a recorder then reach nobody.
    pub fn shutdown(mut self) -> LiveStats {
        self.stop();
        self.hub.stats()
    }

    fn stop(&mut self) {
        let _ = self.shutdown.send(true);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        self.stop();
    }
}

async fn serve(listener: std::net::TcpListener, hub: Arc<Hub>, mut stop: watch::Receiver<bool>) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            (hub.on_event)(&LiveEvent::AcceptFailed { reason: e.to_string() });
            return;
        }
    };
    let mut conns = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    conns.spawn(connection(stream, peer, hub.clone(), stop.clone()));
                }
                Err(e) => {
                    // Out of file descriptors and the like: say so, back off, keep serving.
                    (hub.on_event)(&LiveEvent::AcceptFailed { reason: e.to_string() });
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            // Reap finished connections so the set does not grow over a long session.
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
        }
    }
    drop(listener);
    // Connections saw the same signal and are closing; cut the ones stuck on a dead socket.
    let drained = tokio::time::timeout(SHUTDOWN_GRACE, async { while conns.join_next().await.is_some() {} }).await;
    if drained.is_err() {
        conns.abort_all();
        while conns.join_next().await.is_some() {}
    }
}

/// Accepts only clients that offer Foxglove's subprotocol, and selects it.
#[allow(clippy::result_large_err)] // the handshake callback's signature is tungstenite's
fn select_subprotocol(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let offered = req
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        let mut e = ErrorResponse::new(Some(format!(
            "this server speaks only the {SUBPROTOCOL} WebSocket subprotocol"
        )));
        *e.status_mut() = StatusCode::BAD_REQUEST;
        return Err(e);
    }
    resp.headers_mut()
        .insert("Sec-WebSocket-Protocol", HeaderValue::from_static(SUBPROTOCOL));
    Ok(resp)
}

/// Removes the client from the hub however its task ends (also when aborted at shutdown).
struct Registered<'a> {
    hub: &'a Hub,
    id: u64,
}

impl Drop for Registered<'_> {
    fn drop(&mut self) {
        self.hub.remove_client(self.id);
    }
}

async fn connection(stream: tokio::net::TcpStream, peer: SocketAddr, hub: Arc<Hub>, mut stop: watch::Receiver<bool>) {
    // Small frames (poses, commands) should leave at once, not wait for Nagle.
    let _ = stream.set_nodelay(true);
    let handshake = tokio::time::timeout(
        HANDSHAKE_TIMEOUT,
        tokio_tungstenite::accept_hdr_async(stream, select_subprotocol),
    )
    .await;
    let ws = match handshake {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => {
            (hub.on_event)(&LiveEvent::Refused {
                peer,
                reason: e.to_string(),
            });
            return;
        }
        Err(_) => {
            (hub.on_event)(&LiveEvent::Refused {
                peer,
                reason: format!("no WebSocket handshake within {} s", HANDSHAKE_TIMEOUT.as_secs()),
            });
            return;
        }
    };
    let (mut write, mut read) = ws.split();
    for text in [hub.server_info.clone(), hub.advertise.clone()] {
        if let Err(e) = write.send(Message::text(text)).await {
            (hub.on_event)(&LiveEvent::Refused {
                peer,
                reason: format!("lost while sending serverInfo/advertise: {e}"),
            });
            return;
        }
    }
    let (tx, mut rx) = mpsc::channel(hub.params.client_queue_messages);
    let (id, counters, clients) = hub.add_client(tx);
    let registered = Registered { hub: &hub, id };
    (hub.on_event)(&LiveEvent::Connected { peer, clients });
    let reason = loop {
        tokio::select! {
            _ = stop.changed() => {
                let frame = CloseFrame { code: CloseCode::Away, reason: "dpoom is shutting down".into() };
                let _ = write.send(Message::Close(Some(frame))).await;
                break "the server shut down".to_string();
            }
            out = rx.recv() => {
                let Some(out) = out else { break "the server dropped the client".to_string() };
                counters.queued_bytes.fetch_sub(out.cost(), Ordering::SeqCst);
                let data = matches!(out, Outgoing::Data { .. });
                if let Err(e) = write.send(out.into_message()).await {
                    break format!("send failed: {e}");
                }
                if data {
                    counters.sent.fetch_add(1, Ordering::Relaxed);
                    hub.sent.fetch_add(1, Ordering::Relaxed);
                }
            }
            incoming = read.next() => match incoming {
                Some(Ok(Message::Text(t))) => hub.handle_text(id, t.as_str()),
                Some(Ok(Message::Binary(_))) => {
                    let status = status_json(STATUS_WARNING, "this server accepts no client data (no clientPublish)");
                    if let Some(c) = lock(&hub.clients).iter().find(|c| c.id == id) {
                        hub.offer(c, Outgoing::Text(status));
                    }
                }
                // Pings are answered by tungstenite on the next write.
                Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => {}
                Some(Ok(Message::Close(frame))) => {
                    break match frame {
                        Some(f) if !f.reason.is_empty() => format!("closed by the client ({})", f.reason),
                        _ => "closed by the client".to_string(),
                    };
                }
                Some(Err(e)) => break format!("connection error: {e}"),
                None => break "connection lost".to_string(),
            },
        }
    };
    drop(registered);
    (hub.on_event)(&LiveEvent::Disconnected {
        peer,
        reason,
        sent: counters.sent.load(Ordering::Relaxed),
        dropped: counters.dropped.load(Ordering::Relaxed),
    });
}

/// A live stream that lives for the whole run: the server and a recorder thread of its own with
/// no file ([`RecordSink::start_with`]), so starting and stopping the recording does not touch
/// it. Feed [`Self::sink`] with the same [`crate::app::recorder::tap::StackTap`] calls as a
/// recording (a second tap: each keeps its own throttles). When a run records from start to end
/// anyway (headless), one sink with the file and [`FoxgloveServer::output`] builds each message
/// once for both instead.
pub struct LiveStream {
    server: FoxgloveServer,
    sink: RecordSink,
}

impl LiveStream {
    /// Binds `addr` (see [`FoxgloveServer::start`]) and starts the recorder thread; with
    /// [`Backpressure::Drop`] a busy stream never delays the control loop.
    pub fn start(
        addr: SocketAddr,
        meta: &SessionMeta,
        recorder: &RecorderParams,
        params: &FoxgloveParams,
        policy: Backpressure,
        on_event: impl Fn(&LiveEvent) + Send + Sync + 'static,
    ) -> Result<Self, LiveError> {
        let server = FoxgloveServer::start(addr, &ServerInfo::from_session(meta), params, on_event)?;
        let sink = RecordSink::start_with(None, vec![Box::new(server.output())], recorder, policy)?;
        Ok(Self { server, sink })
    }

    pub fn sink(&self) -> &RecordSink {
        &self.sink
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.server.local_addr()
    }

    pub fn stats(&self) -> LiveStats {
        self.server.stats()
    }

    /// Sends what is queued, then closes the connections.
    pub fn stop(self) -> (RecordingReport, LiveStats) {
        let report = self.sink.stop();
        (report, self.server.shutdown())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::recorder::tests::{check_against, meta};
    use crate::app::recorder::{synth, Recorder, RecorderParams};
    use tokio::net::TcpStream;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::WebSocketStream;

    type Ws = WebSocketStream<TcpStream>;
    type Events = Arc<Mutex<Vec<LiveEvent>>>;

    /// Generous bound for anything a test waits on (a hang fails the test instead of the run).
    const PATIENCE: Duration = Duration::from_secs(10);

    fn loopback() -> SocketAddr {
        parse_addr("127.0.0.1:0").unwrap()
    }

    fn start(params: &FoxgloveParams) -> (FoxgloveServer, Events) {
        let events: Events = Arc::default();
        let e = events.clone();
        let server = FoxgloveServer::start(loopback(), &ServerInfo::from_session(&meta()), params, move |ev| {
            lock(&e).push(ev.clone())
        })
        .unwrap();
        (server, events)
    }

    async fn connect(addr: SocketAddr) -> Ws {
        handshake(TcpStream::connect(addr).await.unwrap(), addr).await
    }

    async fn handshake(stream: TcpStream, addr: SocketAddr) -> Ws {
        let mut req = format!("ws://{addr}/").into_client_request().unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", HeaderValue::from_static(SUBPROTOCOL));
        let (ws, resp) = tokio_tungstenite::client_async(req, stream).await.unwrap();
        assert_eq!(resp.headers().get("Sec-WebSocket-Protocol").unwrap(), SUBPROTOCOL);
        ws
    }

    async fn next(ws: &mut Ws) -> Option<Message> {
        match tokio::time::timeout(PATIENCE, ws.next()).await {
            Ok(Some(Ok(m))) => Some(m),
            Ok(Some(Err(_)) | None) => None,
            Err(_) => panic!("nothing from the server within {PATIENCE:?}"),
        }
    }

    async fn next_json(ws: &mut Ws) -> Value {
        match next(ws).await {
            Some(Message::Text(t)) => serde_json::from_str(t.as_str()).unwrap(),
            other => panic!("expected a JSON message, got {other:?}"),
        }
    }

    async fn send_json(ws: &mut Ws, v: Value) {
        ws.send(Message::text(v.to_string())).await.unwrap();
    }

    /// Waits (bounded) until the server's counts satisfy `ok`.
    async fn until(server: &FoxgloveServer, ok: impl Fn(&LiveStats) -> bool) {
        let t0 = tokio::time::Instant::now();
        while !ok(&server.stats()) {
            assert!(t0.elapsed() < PATIENCE, "server never got there: {:?}", server.stats());
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// A message data frame's subscription id, timestamp and payload.
    fn data_frame(b: &[u8]) -> Option<(u32, u64, &[u8])> {
        if b.len() < 13 || b[0] != OP_MESSAGE_DATA {
            return None;
        }
        let sub = u32::from_le_bytes(b[1..5].try_into().ok()?);
        let ns = u64::from_le_bytes(b[5..13].try_into().ok()?);
        Some((sub, ns, &b[13..]))
    }

    fn time_frame(b: &[u8]) -> Option<u64> {
        (b.len() == 9 && b[0] == OP_TIME).then(|| u64::from_le_bytes(b[1..9].try_into().unwrap_or_default()))
    }

    /// The (log time, bytes) of every message on `topic` in an MCAP file.
    fn mcap_messages(path: &std::path::Path, topic: Topic) -> Vec<(u64, Vec<u8>)> {
        let bytes = std::fs::read(path).unwrap();
        mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == topic.name())
            .map(|m| (m.log_time, m.data.to_vec()))
            .collect()
    }

    #[test]
    fn a_client_gets_the_recordings_channels_and_exactly_its_bytes() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let (server, events) = start(&FoxgloveParams::default());
        let addr = server.local_addr();
        let dir = tempfile::tempdir().unwrap();
        let mut output = server.output();
        let server = rt.block_on(async move {
            let mut ws = connect(addr).await;
            let info = next_json(&mut ws).await;
            assert_eq!(info["op"], "serverInfo");
            assert_eq!(info["capabilities"], json!(["time"]));
            assert_eq!(info["metadata"], json!(meta().to_metadata()));
            let adv = next_json(&mut ws).await;
            assert_eq!(adv["op"], "advertise");
            let channels = adv["channels"].as_array().unwrap();
            assert_eq!(channels.len(), Topic::ALL.len());
            let mut schemas: BTreeMap<u64, (Topic, Value)> = BTreeMap::new();
            for (c, t) in channels.iter().zip(Topic::ALL) {
                assert_eq!(c["topic"], t.name());
                assert_eq!(c["encoding"], "json");
                assert_eq!(c["schemaName"], t.schema_name());
                assert_eq!(c["schemaEncoding"], "jsonschema");
                let text = c["schema"].as_str().unwrap();
                assert_eq!(text, schema::schema_text(t), "the MCAP file's schema text");
                let s: Value = serde_json::from_str(text).unwrap();
                assert_eq!(Some(&s), schema::schema_json(t.schema_name()).as_ref());
                schemas.insert(c["id"].as_u64().unwrap(), (t, s));
            }
            let id = |t: Topic| channel_id(t) as u64;
            send_json(
                &mut ws,
                json!({"op": "subscribe", "subscriptions": [
                    {"id": 10, "channelId": id(Topic::State)},
                    {"id": 11, "channelId": id(Topic::Depth)},
                ]}),
            )
            .await;
            until(&server, |s| s.subscriptions == 2).await;

            // The recorder writes its file and feeds the stream from the same records.
            let d = dir.path().to_path_buf();
            let path = tokio::task::spawn_blocking(move || {
                let params = RecorderParams {
                    fsync: false,
                    ..RecorderParams::default()
                };
                let mut rec = Recorder::create(&d, &meta(), &params)
                    .unwrap()
                    .with_output(Box::new(output.clone()));
                synth::drive(&mut rec, 2.0, 20.0, (32, 24)).unwrap();
                let path = rec.path().to_path_buf();
                rec.finish().unwrap();
                (path, output)
            })
            .await
            .unwrap();
            let (path, back) = path;
            output = back;
            let want_state = mcap_messages(&path, Topic::State);
            let want_depth = mcap_messages(&path, Topic::Depth);
            assert_eq!(want_state.len(), 40);
            assert!(want_depth.len() >= 3, "{}", want_depth.len());

            let (mut got_state, mut got_depth) = (Vec::new(), Vec::new());
            let mut clock = 0u64;
            while got_state.len() < want_state.len() || got_depth.len() < want_depth.len() {
                let Some(Message::Binary(b)) = next(&mut ws).await else {
                    panic!("expected only binary frames")
                };
                if let Some(ns) = time_frame(&b) {
                    assert!(ns > clock, "time goes forward");
                    clock = ns;
                    continue;
                }
                let (sub, ns, payload) = data_frame(&b).expect("a message data frame");
                assert!(ns <= clock, "a message never runs ahead of the time frames");
                let topic = match sub {
                    10 => Topic::State,
                    11 => Topic::Depth,
                    _ => panic!("unknown subscription {sub}"),
                };
                let v: Value = serde_json::from_slice(payload).unwrap();
                check_against(&schemas[&id(topic)].1, &v, topic.name());
                let got = if topic == Topic::State {
                    &mut got_state
                } else {
                    &mut got_depth
                };
                got.push((ns, payload.to_vec()));
            }
            assert_eq!(got_state, want_state, "same stamps, same bytes as the file");
            assert_eq!(got_depth, want_depth);

            // A late subscriber to an on-change channel gets its last message at once.
            let want_map = mcap_messages(&path, Topic::Map);
            send_json(
                &mut ws,
                json!({"op": "subscribe", "subscriptions": [{"id": 12, "channelId": id(Topic::Map)}]}),
            )
            .await;
            let Some(Message::Binary(b)) = next(&mut ws).await else {
                panic!("expected the map")
            };
            let (sub, ns, payload) = data_frame(&b).unwrap();
            assert_eq!(
                (sub, ns, payload),
                (12, want_map.last().unwrap().0, &want_map.last().unwrap().1[..])
            );

            // After unsubscribing, depth stops; the state channel goes on.
            send_json(&mut ws, json!({"op": "unsubscribe", "subscriptionIds": [11]})).await;
            until(&server, |s| s.subscriptions == 2).await;
            for k in 1..=3u64 {
                let ns = clock + k * 1_000_000;
                for topic in [Topic::Depth, Topic::State] {
                    output.put(&Record {
                        topic,
                        log_time_ns: ns,
                        json: br#"{"late":true}"#,
                    });
                }
            }
            let mut late_state = 0;
            while late_state < 3 {
                let Some(Message::Binary(b)) = next(&mut ws).await else {
                    panic!("expected binary")
                };
                if time_frame(&b).is_some() {
                    continue;
                }
                let (sub, _, payload) = data_frame(&b).unwrap();
                assert_eq!(sub, 10, "nothing more on the unsubscribed depth channel");
                assert_eq!(payload, br#"{"late":true}"#);
                late_state += 1;
            }

            // Shutting down closes the connection from the server's side.
            let stopping = tokio::task::spawn_blocking(move || server.shutdown());
            loop {
                match next(&mut ws).await {
                    Some(Message::Close(f)) => {
                        assert_eq!(f.map(|f| f.code), Some(CloseCode::Away));
                        break;
                    }
                    None => panic!("the server should say goodbye"),
                    Some(_) => {}
                }
            }
            stopping.await.unwrap()
        });
        assert_eq!(server.clients, 0);
        assert_eq!(server.connections, 1);
        assert_eq!(server.dropped, 0);
        assert!(server.sent >= 40 + 3 + 1 + 3, "{server:?}");
        let ev = lock(&events).clone();
        assert!(
            matches!(ev.first(), Some(LiveEvent::Connected { clients: 1, .. })),
            "{ev:?}"
        );
        assert!(
            matches!(ev.last(), Some(LiveEvent::Disconnected { reason, dropped: 0, .. }) if reason == "the server shut down"),
            "{ev:?}"
        );
    }

    #[test]
    fn a_client_that_never_reads_loses_its_own_messages_and_blocks_nobody() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        // The byte budget is what the stalled client hits; the message count is ample so the
        // reading client keeps up even on a loaded machine.
        let params = FoxgloveParams {
            client_queue_messages: 4096,
            client_queue_bytes: 256 * 1024,
            send_time: false,
        };
        let (server, events) = start(&params);
        let addr = server.local_addr();
        let (stalled_peer, published) = rt.block_on(async {
            let sub =
                |topic: Topic| json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel_id(topic)}]});
            // A small receive buffer, so the kernel cannot absorb much of what it never reads.
            let socket = tokio::net::TcpSocket::new_v4().unwrap();
            socket.set_recv_buffer_size(16 * 1024).unwrap();
            let mut stalled = handshake(socket.connect(addr).await.unwrap(), addr).await;
            next_json(&mut stalled).await;
            next_json(&mut stalled).await;
            send_json(&mut stalled, sub(Topic::Depth)).await;
            let mut healthy = connect(addr).await;
            next_json(&mut healthy).await;
            next_json(&mut healthy).await;
            send_json(&mut healthy, sub(Topic::Log)).await;
            until(&server, |s| s.subscriptions == 2).await;

            const N: usize = 300;
            let reader = tokio::spawn(async move {
                let mut stamps = Vec::new();
                while stamps.len() < N {
                    let Some(Message::Binary(b)) = next(&mut healthy).await else {
                        panic!("expected binary")
                    };
                    stamps.push(data_frame(&b).unwrap().1);
                }
                stamps
            });
            // ~40 MB of depth for a client whose socket is never read: far more than the
            // kernel's buffers and its queue hold.
            let mut out = server.output();
            let producer = tokio::task::spawn_blocking(move || {
                let big = vec![b'7'; 128 * 1024];
                for k in 0..N as u64 {
                    out.put(&Record {
                        topic: Topic::Depth,
                        log_time_ns: k,
                        json: &big,
                    });
                    out.put(&Record {
                        topic: Topic::Log,
                        log_time_ns: k,
                        json: b"{}",
                    });
                    std::thread::sleep(Duration::from_millis(1));
                }
            });
            producer.await.unwrap();
            let stamps = tokio::time::timeout(PATIENCE, reader).await.unwrap().unwrap();
            assert_eq!(
                stamps,
                (0..N as u64).collect::<Vec<_>>(),
                "the reading client lost nothing"
            );
            let peer = stalled.get_ref().local_addr().unwrap();
            (peer, N as u64)
        });
        let stats = server.shutdown();
        assert!(stats.dropped > 0, "{stats:?}");
        assert!(stats.sent < 2 * published, "{stats:?}");
        let ev = lock(&events).clone();
        let dropped_for = |peer: SocketAddr| {
            ev.iter().find_map(|e| match e {
                LiveEvent::Disconnected { peer: p, dropped, .. } if *p == peer => Some(*dropped),
                _ => None,
            })
        };
        assert_eq!(
            dropped_for(stalled_peer),
            Some(stats.dropped),
            "all drops were the stalled client's: {ev:?}"
        );
    }

    #[test]
    fn clients_without_the_subprotocol_or_with_bad_requests_get_refusals_and_statuses() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let (server, events) = start(&FoxgloveParams {
            send_time: false,
            ..FoxgloveParams::default()
        });
        let addr = server.local_addr();
        rt.block_on(async {
            // A plain WebSocket client (no subprotocol) is refused at the handshake.
            let stream = TcpStream::connect(addr).await.unwrap();
            let req = format!("ws://{addr}/").into_client_request().unwrap();
            assert!(tokio_tungstenite::client_async(req, stream).await.is_err());

            let mut ws = connect(addr).await;
            let info = next_json(&mut ws).await;
            assert_eq!(info["capabilities"], json!([]));
            next_json(&mut ws).await;
            let state = channel_id(Topic::State);
            let cases = [
                ("not json".to_string(), 2),
                (json!({"nop": 1}).to_string(), 2),
                (json!({"op": "getParameters", "parameterNames": []}).to_string(), 1),
                (
                    json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}).to_string(),
                    2,
                ),
                (
                    json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 0}]}).to_string(),
                    2,
                ),
                (
                    json!({"op": "subscribe", "subscriptions": [{"id": -1, "channelId": state}]}).to_string(),
                    2,
                ),
                (json!({"op": "subscribe"}).to_string(), 2),
                (json!({"op": "unsubscribe", "subscriptionIds": [5]}).to_string(), 1),
            ];
            for (text, level) in cases {
                ws.send(Message::text(text.clone())).await.unwrap();
                let s = next_json(&mut ws).await;
                assert_eq!(
                    (s["op"].as_str(), s["level"].as_u64()),
                    (Some("status"), Some(level)),
                    "{text}: {s}"
                );
            }
            // One subscription per id and per channel.
            let subscribe =
                |id: u32, ch: u32| json!({"op": "subscribe", "subscriptions": [{"id": id, "channelId": ch}]});
            send_json(&mut ws, subscribe(1, state)).await;
            send_json(&mut ws, subscribe(1, channel_id(Topic::Pose))).await;
            assert!(next_json(&mut ws).await["message"]
                .as_str()
                .unwrap()
                .contains("already in use"));
            send_json(&mut ws, subscribe(2, state)).await;
            assert!(next_json(&mut ws).await["message"]
                .as_str()
                .unwrap()
                .contains("already subscribed"));
            ws.send(Message::binary(vec![1u8, 0, 0, 0, 0])).await.unwrap();
            assert_eq!(next_json(&mut ws).await["level"], 1);
            until(&server, |s| s.subscriptions == 1).await;
            ws.close(None).await.unwrap();
            until(&server, |s| s.clients == 0).await;
        });
        let stats = server.shutdown();
        assert_eq!(stats.connections, 1);
        let ev = lock(&events).clone();
        assert!(ev.iter().any(|e| matches!(e, LiveEvent::Refused { .. })), "{ev:?}");
        assert!(
            ev.iter()
                .any(|e| matches!(e, LiveEvent::Disconnected { reason, .. } if reason == "closed by the client")),
            "{ev:?}"
        );
    }

    #[test]
    fn a_live_stream_without_a_file_builds_only_what_is_subscribed_or_latched() {
        use crate::app::recorder::tap::StackTap;
        use crate::app::telemetry::Telemetry;
        use crate::config::Config;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let recorder = RecorderParams::default();
        let live = LiveStream::start(
            loopback(),
            &meta(),
            &recorder,
            &FoxgloveParams::default(),
            Backpressure::Drop,
            |_| {},
        )
        .unwrap();
        assert_eq!(live.sink().file_name(), "no file");
        const N: usize = 20;
        let live = rt.block_on(async move {
            let mut ws = connect(live.local_addr()).await;
            next_json(&mut ws).await;
            next_json(&mut ws).await;
            let subs = json!({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": channel_id(Topic::Pose)},
                {"id": 2, "channelId": channel_id(Topic::Scan)},
            ]});
            send_json(&mut ws, subs).await;
            let server = &live.server;
            until(server, |s| s.subscriptions == 2).await;
            let mut tap = StackTap::new(&Config::default(), &recorder);
            for k in 0..N {
                let mut t = Telemetry::empty("sim");
                t.stamp_s = k as f64 * 0.1;
                tap.on_decision(live.sink(), t);
            }
            let mut got = [0usize; 2];
            while got.iter().sum::<usize>() < 2 * N {
                let Some(Message::Binary(b)) = next(&mut ws).await else {
                    panic!("expected binary")
                };
                if let Some((sub, _, payload)) = data_frame(&b) {
                    let topic = [Topic::Pose, Topic::Scan][sub as usize - 1];
                    let v: Value = serde_json::from_slice(payload).unwrap();
                    check_against(&schema::schema_json(topic.schema_name()).unwrap(), &v, topic.name());
                    got[sub as usize - 1] += 1;
                }
            }
            assert_eq!(got, [N, N]);
            assert_eq!(tap.lost, 0);
            live
        });
        let (report, stats) = live.stop();
        // Poses and scans, plus the first path and modes (latched); no state, transforms, lanes...
        assert_eq!(
            (report.messages, report.dropped, report.error),
            (2 * N as u64 + 2, 0, None)
        );
        assert_eq!(report.path, "");
        assert_eq!((stats.sent, stats.dropped), (2 * N as u64, 0));
    }

    #[test]
    fn addresses_default_to_loopback_and_others_are_warned_about() {
        let lo = |port| SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port);
        assert_eq!(parse_addr("8765").unwrap(), lo(8765));
        assert_eq!(parse_addr(" localhost:9000 ").unwrap(), lo(9000));
        assert_eq!(parse_addr("127.0.0.1:8765").unwrap(), lo(8765));
        assert_eq!(parse_addr("[::1]:8765").unwrap(), "[::1]:8765".parse().unwrap());
        assert_eq!(parse_addr("0.0.0.0:8765").unwrap(), "0.0.0.0:8765".parse().unwrap());
        for bad in ["", "70000", "robot:8765", "127.0.0.1", "localhost:x"] {
            let e = parse_addr(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
        assert_eq!(exposure_warning(&lo(8765)), None);
        assert_eq!(exposure_warning(&"[::1]:1".parse().unwrap()), None);
        let w = exposure_warning(&"0.0.0.0:8765".parse().unwrap()).unwrap();
        assert!(w.contains("0.0.0.0:8765") && w.contains("ssh -L"), "{w}");
        assert!(exposure_warning(&"192.168.1.5:8765".parse().unwrap()).is_some());
    }

    #[test]
    fn a_taken_port_is_an_error_naming_the_address() {
        let (server, _) = start(&FoxgloveParams::default());
        let addr = server.local_addr();
        let e = FoxgloveServer::start(addr, &ServerInfo::default(), &FoxgloveParams::default(), |_| {})
            .err()
            .expect("the port is taken");
        assert!(matches!(e, LiveError::Bind { .. }));
        assert!(e.to_string().contains(&addr.to_string()), "{e}");
        drop(server);
    }

    #[test]
    fn params_default_is_valid_and_bad_values_are_named() {
        FoxgloveParams::default().validate().unwrap();
        let p = FoxgloveParams {
            client_queue_messages: 0,
            ..FoxgloveParams::default()
        };
        assert!(p.validate().unwrap_err().to_string().contains("client_queue_messages"));
        let toml_text = "client_queue_bytes = 1048576\n";
        let p: FoxgloveParams = toml::from_str(toml_text).unwrap();
        assert_eq!(p.client_queue_bytes, 1 << 20);
        assert!(toml::from_str::<FoxgloveParams>("queue = 1\n").is_err());
    }
}
