//! A live view of a run: Foxglove's WebSocket protocol (subprotocol `foxglove.websocket.v1`),
//! served on a TCP address, so Foxglove (or any client of the protocol) shows e and its bounds,
//! the commands, the per-drive torques and lambda_hat (`/trace`), the CAN frames (`/can`) and
//! drive health (`/health`) as the run goes.
//!
//! The protocol as served: on connection the server sends `serverInfo` and `advertise` (JSON text
//! messages; the channels' JSON Schemas inline); the client sends `subscribe` /
//! `unsubscribe`; the server sends each message of a subscribed channel as a binary
//! `MessageData` (opcode 1, the subscription id as u32 LE, the log time in ns as u64 LE, the
//! JSON payload). Publishing never blocks the run: each client has a bounded queue and a full one
//! drops (and counts) messages; a client thread per connection does the socket work.

use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration as StdDuration;

use tungstenite::Message;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};

use crate::Error;

/// The subprotocol.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Messages queued per client before new ones are dropped.
const CLIENT_QUEUE: usize = 16_384;

/// A channel the server advertises.
#[derive(Clone, Debug)]
pub struct ChannelDef {
    /// Topic, e.g. `/trace`.
    pub topic: String,
    /// Schema name.
    pub schema_name: String,
    /// JSON Schema.
    pub schema: String,
}

struct Outgoing {
    channel: u32,
    ts_ns: u64,
    data: Vec<u8>,
}

/// The server.
pub struct LiveServer {
    addr: SocketAddr,
    clients: Arc<Mutex<Vec<SyncSender<Arc<Outgoing>>>>>,
    threads: Arc<Mutex<Vec<std::thread::JoinHandle<()>>>>,
    /// Clients with at least one subscription.
    subscribed: Arc<AtomicUsize>,
    dropped: Arc<AtomicU64>,
}

impl core::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LiveServer")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

fn advertise(channels: &[ChannelDef]) -> String {
    let list: Vec<serde_json::Value> = channels
        .iter()
        .enumerate()
        .map(|(k, c)| {
            serde_json::json!({
                "id": k + 1,
                "topic": c.topic,
                "encoding": "json",
                "schemaName": c.schema_name,
                "schema": c.schema,
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    serde_json::json!({ "op": "advertise", "channels": list }).to_string()
}

fn client(
    stream: TcpStream,
    rx: &Receiver<Arc<Outgoing>>,
    hello: &[String],
    subscribed: &AtomicUsize,
) {
    let offer = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        let asked = req
            .headers()
            .get_all("Sec-WebSocket-Protocol")
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .any(|p| p.trim() == SUBPROTOCOL);
        if asked && let Ok(v) = SUBPROTOCOL.parse() {
            resp.headers_mut().insert("Sec-WebSocket-Protocol", v);
        }
        Ok(resp)
    };
    let Ok(mut ws) = tungstenite::accept_hdr(stream, offer) else {
        return;
    };
    for h in hello {
        if ws.send(Message::text(h.clone())).is_err() {
            return;
        }
    }
    let _ = ws
        .get_mut()
        .set_read_timeout(Some(StdDuration::from_millis(2)));
    // A client that stops reading must not hold the end of the run forever.
    let _ = ws
        .get_mut()
        .set_write_timeout(Some(StdDuration::from_secs(1)));
    // channel id -> subscription id
    let mut subs: HashMap<u32, u32> = HashMap::new();
    // Whether this client counts among the subscribed (undone on every way out below).
    let mut counted = false;
    'session: loop {
        // What the client asked, without waiting.
        loop {
            match ws.read() {
                Ok(Message::Text(t)) => {
                    let Ok(v) = serde_json::from_str::<serde_json::Value>(t.as_str()) else {
                        continue;
                    };
                    let ids = |key: &str| v[key].as_array().cloned().unwrap_or_default();
                    match v["op"].as_str() {
                        Some("subscribe") => {
                            for s in ids("subscriptions") {
                                if let (Some(id), Some(ch)) =
                                    (s["id"].as_u64(), s["channelId"].as_u64())
                                {
                                    subs.insert(ch as u32, id as u32);
                                }
                            }
                        }
                        Some("unsubscribe") => {
                            let gone: Vec<u64> = ids("subscriptionIds")
                                .iter()
                                .filter_map(serde_json::Value::as_u64)
                                .collect();
                            subs.retain(|_, id| !gone.contains(&u64::from(*id)));
                        }
                        _ => {}
                    }
                }
                Ok(Message::Close(_)) => break 'session,
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break;
                }
                Err(_) => break 'session,
            }
        }
        if !subs.is_empty() && !counted {
            counted = true;
            subscribed.fetch_add(1, Ordering::Relaxed);
        }
        match rx.recv_timeout(StdDuration::from_millis(10)) {
            Ok(m) => {
                let mut pending = vec![m];
                while let Ok(m) = rx.try_recv() {
                    pending.push(m);
                }
                for m in pending {
                    let Some(sub) = subs.get(&m.channel) else {
                        continue;
                    };
                    let mut b = Vec::with_capacity(13 + m.data.len());
                    b.push(1u8);
                    b.extend_from_slice(&sub.to_le_bytes());
                    b.extend_from_slice(&m.ts_ns.to_le_bytes());
                    b.extend_from_slice(&m.data);
                    if ws.write(Message::binary(b)).is_err() {
                        break 'session;
                    }
                }
                if ws.flush().is_err() {
                    break 'session;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            // The run is over: say goodbye.
            Err(RecvTimeoutError::Disconnected) => {
                let _ = ws.close(None);
                let _ = ws.flush();
                break 'session;
            }
        }
    }
    if counted {
        subscribed.fetch_sub(1, Ordering::Relaxed);
    }
}

impl LiveServer {
    /// Listens on `addr` (e.g. `127.0.0.1:8765`; port 0 picks one) and advertises `channels`
    /// (channel id = position + 1) to every client.
    ///
    /// # Errors
    /// [`Error::Run`] when the address cannot be bound.
    pub fn bind(addr: &str, name: &str, channels: &[ChannelDef]) -> Result<Self, Error> {
        let listener = TcpListener::bind(addr)
            .map_err(|e| Error::Run(format!("--foxglove {addr}: cannot listen: {e}")))?;
        let local = listener
            .local_addr()
            .map_err(|e| Error::Run(format!("--foxglove {addr}: {e}")))?;
        let clients: Arc<Mutex<Vec<SyncSender<Arc<Outgoing>>>>> = Arc::default();
        let subscribed = Arc::new(AtomicUsize::new(0));
        let hello = vec![
            serde_json::json!({
                "op": "serverInfo",
                "name": name,
                "capabilities": [],
                "supportedEncodings": [],
                "metadata": {},
            })
            .to_string(),
            advertise(channels),
        ];
        let threads: Arc<Mutex<Vec<std::thread::JoinHandle<()>>>> = Arc::default();
        let (c, s, t) = (
            Arc::clone(&clients),
            Arc::clone(&subscribed),
            Arc::clone(&threads),
        );
        std::thread::spawn(move || {
            for stream in listener.incoming().flatten() {
                let (tx, rx) = sync_channel(CLIENT_QUEUE);
                let (Ok(mut list), Ok(mut handles)) = (c.lock(), t.lock()) else {
                    return;
                };
                list.push(tx);
                let (hello, s) = (hello.clone(), Arc::clone(&s));
                handles.push(std::thread::spawn(move || client(stream, &rx, &hello, &s)));
            }
        });
        Ok(Self {
            addr: local,
            clients,
            threads,
            subscribed,
            dropped: Arc::default(),
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients that have subscribed to something.
    pub fn subscribers(&self) -> usize {
        self.subscribed.load(Ordering::Relaxed)
    }

    /// Messages dropped because a client's queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Sends `data` on channel `channel` (from 1) with log time `ts_ns` to every client; never
    /// blocks.
    pub fn publish(&self, channel: u32, ts_ns: u64, data: &[u8]) {
        let Ok(mut list) = self.clients.lock() else {
            return;
        };
        if list.is_empty() {
            return;
        }
        let m = Arc::new(Outgoing {
            channel,
            ts_ns,
            data: data.to_vec(),
        });
        list.retain(|tx| match tx.try_send(Arc::clone(&m)) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
    }

    /// Ends every client's connection: each is sent what is queued for it, then a close frame;
    /// returns when they are done (a client that stops reading is given up after 1 s).
    pub fn close(&self) {
        if let Ok(mut list) = self.clients.lock() {
            list.clear();
        }
        let handles = self
            .threads
            .lock()
            .map(|mut h| std::mem::take(&mut *h))
            .unwrap_or_default();
        for h in handles {
            let _ = h.join();
        }
    }
}

/// The channels every command advertises (ids from 1, in this order): `/trace` (the trace rows:
/// `run`, `drives`), `/can` (the frames: `run`, `drives`), `/health` (drive health changes:
/// `run`, `controller`), `/cycle` (the control cycle's period: `controller`).
fn channels(names: &[String]) -> [ChannelDef; 4] {
    let def = |topic: &str, name: &str, schema: String| ChannelDef {
        topic: topic.into(),
        schema_name: name.into(),
        schema,
    };
    [
        def("/trace", "host_sim.TraceRow", crate::mcap_file::trace_schema(names)),
        def("/can", "host_sim.CanFrame", crate::mcap_file::CAN_SCHEMA.into()),
        def(
            "/health",
            "host_sim.DriveHealth",
            r#"{"type":"object","properties":{"t_s":{"type":"number"},"joint":{"type":"integer"},"drive":{"type":"integer"},"health":{"type":"string"}}}"#.into(),
        ),
        def(
            "/cycle",
            "host_sim.CyclePeriod",
            r#"{"type":"object","properties":{"t_s":{"type":"number"},"phase":{"type":"string"},"command_nm":{"type":"array","items":{"type":["number","null"]}},"q_rad":{"type":"array","items":{"type":["number","null"]}},"lambda_hat":{"type":"array","items":{"type":["number","null"]}}}}"#.into(),
        ),
    ]
}

/// A command's live view: the server, the JSON encoders, and (for `run`, which would otherwise
/// go hundreds of times faster) the pacing to real time from the first row.
pub struct LiveView {
    server: LiveServer,
    names: Vec<String>,
    buf: String,
    num: ryu::Buffer,
    pace: bool,
    start: Option<(std::time::Instant, seam::Instant)>,
}

impl core::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LiveView")
            .field("server", &self.server)
            .finish_non_exhaustive()
    }
}

impl LiveView {
    /// Serves on `addr`, says where on stderr, and waits up to `wait_s` for a subscriber.
    ///
    /// # Errors
    /// The address cannot be bound.
    pub fn serve(
        addr: &str,
        name: &str,
        names: &[String],
        pace: bool,
        wait_s: u64,
    ) -> Result<Self, Error> {
        let server = LiveServer::bind(addr, name, &channels(names))?;
        eprintln!(
            "foxglove: ws://{} ({SUBPROTOCOL}); waiting up to {wait_s} s for a subscriber",
            server.local_addr()
        );
        let t0 = std::time::Instant::now();
        while server.subscribers() == 0 && t0.elapsed().as_secs() < wait_s {
            std::thread::sleep(StdDuration::from_millis(20));
        }
        eprintln!("foxglove: {} subscriber(s)", server.subscribers());
        Ok(Self {
            server,
            names: names.to_vec(),
            buf: String::new(),
            num: ryu::Buffer::new(),
            pace,
            start: None,
        })
    }

    fn ns(now: seam::Instant) -> u64 {
        now.as_micros().saturating_mul(1000)
    }

    /// A trace row at virtual time `now` (paced to real time for `run`).
    pub fn row(&mut self, now: seam::Instant, cells: &[f64]) {
        if self.pace {
            let (wall0, virt0) = *self.start.get_or_insert((std::time::Instant::now(), now));
            let due = wall0 + StdDuration::from_micros(now.saturating_since(virt0).as_micros());
            if let Some(ahead) = due.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(ahead);
            }
        }
        crate::mcap_file::json_row(&mut self.buf, &mut self.num, &self.names, cells);
        self.server.publish(1, Self::ns(now), self.buf.as_bytes());
    }

    /// A CAN frame.
    pub fn frame(&mut self, now: seam::Instant, from_drive: bool, f: &seam::RawFrame) {
        crate::mcap_file::json_frame(&mut self.buf, from_drive, f);
        self.server.publish(2, Self::ns(now), self.buf.as_bytes());
    }

    /// A drive's health changed (0-based joint and drive).
    pub fn health(
        &mut self,
        now: seam::Instant,
        joint: usize,
        drive: usize,
        h: cycle::DriveHealth,
    ) {
        let m = serde_json::json!({
            "t_s": now.as_micros() as f64 * 1e-6,
            "joint": joint + 1,
            "drive": drive + 1,
            "health": format!("{h:?}"),
        });
        self.server
            .publish(3, Self::ns(now), m.to_string().as_bytes());
    }

    /// One period of the control cycle.
    pub fn cycle(&mut self, now: seam::Instant, m: &serde_json::Value) {
        self.server
            .publish(4, Self::ns(now), m.to_string().as_bytes());
    }

    /// Ends the clients' connections once they have what was published.
    pub fn close(self) {
        self.server.close();
        if self.server.dropped() > 0 {
            eprintln!(
                "foxglove: {} messages dropped (a slow client)",
                self.server.dropped()
            );
        }
    }
}
