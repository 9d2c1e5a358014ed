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
//! drops (and counts) messages; a client thread per connection does the socket work. A client
//! whose socket stays full for 100 ms is behind: its messages are counted as not sent until it
//! reads again, and at the end it gets [`ClientLimits::close_wait`] to take what is buffered.
//! How each client's session went (messages written, not sent, how it ended) is said when the
//! server closes, so a client that fell behind or went away mid-run is never silent.

use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration as StdDuration;

use tungstenite::Message;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::WebSocketConfig;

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
    threads: Arc<Mutex<Vec<std::thread::JoinHandle<ClientEnd>>>>,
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

/// How a client's session ended, given by [`LiveServer::close`] so that a client that fell
/// behind or went away mid-run is said, not silent.
#[derive(Clone, Debug)]
pub struct ClientEnd {
    /// The client's address.
    pub peer: String,
    /// MessageData frames handed to the connection.
    pub written: u64,
    /// Frames not sent because the client was behind (its socket and our buffer full).
    pub unsent: u64,
    /// How the session ended.
    pub how: String,
}

impl core::fmt::Display for ClientEnd {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "client {}: {} messages written, {} not sent (the client was behind); {}",
            self.peer, self.written, self.unsent, self.how
        )
    }
}

/// What the server allows a client that does not keep up.
#[derive(Clone, Copy, Debug)]
pub struct ClientLimits {
    /// How long the end of the run waits for a client to take what is still buffered for it.
    pub close_wait: StdDuration,
    /// The most a client's connection buffers while the client does not read, bytes.
    pub max_write_buffer: usize,
}

impl Default for ClientLimits {
    fn default() -> Self {
        Self {
            close_wait: StdDuration::from_secs(10),
            max_write_buffer: 64 << 20,
        }
    }
}

/// A write that could not finish within the socket's timeout: tungstenite keeps the frame in its
/// buffer and a later write or flush carries on.
fn would_block(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(e) if matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    ))
}

fn client(
    stream: TcpStream,
    rx: &Receiver<Arc<Outgoing>>,
    hello: &[String],
    subscribed: &AtomicUsize,
    limits: ClientLimits,
) -> ClientEnd {
    let mut end = ClientEnd {
        peer: stream
            .peer_addr()
            .map_or_else(|_| "?".into(), |a| a.to_string()),
        written: 0,
        unsent: 0,
        how: String::new(),
    };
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
    let config = WebSocketConfig::default().max_write_buffer_size(limits.max_write_buffer);
    let mut ws = match tungstenite::accept_hdr_with_config(stream, offer, Some(config)) {
        Ok(ws) => ws,
        Err(e) => {
            end.how = format!("handshake failed: {e}");
            return end;
        }
    };
    for h in hello {
        if let Err(e) = ws.send(Message::text(h.clone())) {
            end.how = format!("failed sending serverInfo/advertise: {e}");
            return end;
        }
    }
    let _ = ws
        .get_mut()
        .set_read_timeout(Some(StdDuration::from_millis(2)));
    // A client that stops reading must neither block this thread for long nor make it buffer
    // without bound: a write waits at most 100 ms, then stays buffered (up to
    // max_write_buffer) and the client counts as behind.
    let _ = ws
        .get_mut()
        .set_write_timeout(Some(StdDuration::from_millis(100)));
    // channel id -> subscription id
    let mut subs: HashMap<u32, u32> = HashMap::new();
    // Whether this client counts among the subscribed (undone on every way out below).
    let mut counted = false;
    // Whether the last write or flush could not finish (the client is not keeping up).
    let mut behind = false;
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
                Ok(Message::Close(_)) => {
                    "the client closed the connection".clone_into(&mut end.how);
                    break 'session;
                }
                Ok(_) => {}
                Err(e) if would_block(&e) => break,
                Err(e) => {
                    end.how = format!("reading from the client failed: {e}");
                    break 'session;
                }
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
                // A client behind (the socket full) gets one flush attempt per batch, not one
                // per message: each attempt may wait the socket's write timeout.
                if behind {
                    match ws.flush() {
                        Ok(()) => behind = false,
                        Err(e) if would_block(&e) => {}
                        Err(e) => {
                            end.how = format!("writing to the client failed: {e}");
                            break 'session;
                        }
                    }
                }
                for m in pending {
                    let Some(sub) = subs.get(&m.channel) else {
                        continue;
                    };
                    if behind {
                        end.unsent += 1;
                        continue;
                    }
                    let mut b = Vec::with_capacity(13 + m.data.len());
                    b.push(1u8);
                    b.extend_from_slice(&sub.to_le_bytes());
                    b.extend_from_slice(&m.ts_ns.to_le_bytes());
                    b.extend_from_slice(&m.data);
                    match ws.write(Message::binary(b)) {
                        Ok(()) => end.written += 1,
                        // Buffered: it goes out with a later flush.
                        Err(e) if would_block(&e) => {
                            end.written += 1;
                            behind = true;
                        }
                        Err(tungstenite::Error::WriteBufferFull(_)) => {
                            end.unsent += 1;
                            behind = true;
                        }
                        Err(e) => {
                            end.how = format!("writing to the client failed: {e}");
                            break 'session;
                        }
                    }
                }
                if !behind {
                    match ws.flush() {
                        Ok(()) => {}
                        Err(e) if would_block(&e) => behind = true,
                        Err(e) => {
                            end.how = format!("writing to the client failed: {e}");
                            break 'session;
                        }
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            // The run is over: what is buffered, then goodbye, within close_wait. The
            // connection ends when the client answers the close (RFC 6455 5.5.1), which it does
            // only after reading everything before it. Closing the socket at once would lose the
            // tail whenever the client had sent anything not yet read here (a keepalive ping):
            // the kernel then answers with a reset and discards what is still unsent.
            Err(RecvTimeoutError::Disconnected) => {
                let t0 = std::time::Instant::now();
                let _ = ws.close(None);
                end.how = loop {
                    match ws.read() {
                        // Pings (answered by tungstenite) and anything else until the reply.
                        Ok(_) => {}
                        Err(tungstenite::Error::ConnectionClosed) => {
                            break "closed at the end of the run".into();
                        }
                        Err(e) if would_block(&e) && t0.elapsed() < limits.close_wait => {}
                        Err(e) if would_block(&e) => {
                            break format!(
                                "given up {:.1} s after the end of the run: the client did not \
                                 read what was left",
                                limits.close_wait.as_secs_f64()
                            );
                        }
                        Err(e) => break format!("closing failed: {e}"),
                    }
                };
                break 'session;
            }
        }
    }
    if counted {
        subscribed.fetch_sub(1, Ordering::Relaxed);
    }
    end
}

impl LiveServer {
    /// Listens on `addr` (e.g. `127.0.0.1:8765`; port 0 picks one) and advertises `channels`
    /// (channel id = position + 1) to every client.
    ///
    /// # Errors
    /// [`Error::Run`] when the address cannot be bound.
    pub fn bind(addr: &str, name: &str, channels: &[ChannelDef]) -> Result<Self, Error> {
        Self::bind_with(addr, name, channels, ClientLimits::default())
    }

    /// [`LiveServer::bind`] with other limits for slow clients.
    ///
    /// # Errors
    /// [`Error::Run`] when the address cannot be bound.
    pub fn bind_with(
        addr: &str,
        name: &str,
        channels: &[ChannelDef],
        limits: ClientLimits,
    ) -> Result<Self, Error> {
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
        let threads: Arc<Mutex<Vec<std::thread::JoinHandle<ClientEnd>>>> = Arc::default();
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
                handles.push(std::thread::spawn(move || {
                    client(stream, &rx, &hello, &s, limits)
                }));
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
    /// returns when they are done (a client that stops reading is given up after
    /// [`ClientLimits::close_wait`]), with how each session went.
    pub fn close(&self) -> Vec<ClientEnd> {
        if let Ok(mut list) = self.clients.lock() {
            list.clear();
        }
        let handles = self
            .threads
            .lock()
            .map(|mut h| std::mem::take(&mut *h))
            .unwrap_or_default();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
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
    num: zmij::Buffer,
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
            num: zmij::Buffer::new(),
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
        for c in self.server.close() {
            eprintln!("foxglove: {c}");
        }
        if self.server.dropped() > 0 {
            eprintln!(
                "foxglove: {} messages dropped (a slow client)",
                self.server.dropped()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use tungstenite::client::IntoClientRequest;

    fn subscribed_client(server: &LiveServer) -> tungstenite::WebSocket<TcpStream> {
        let mut req = format!("ws://{}", server.local_addr())
            .into_client_request()
            .unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", SUBPROTOCOL.parse().unwrap());
        let stream = TcpStream::connect(server.local_addr()).unwrap();
        let (mut ws, _) = tungstenite::client(req, stream).unwrap();
        let sub = r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1}]}"#;
        ws.send(Message::text(sub)).unwrap();
        let t0 = std::time::Instant::now();
        while server.subscribers() == 0 {
            assert!(
                t0.elapsed().as_secs() < 10,
                "the subscription never arrived"
            );
            std::thread::sleep(StdDuration::from_millis(5));
        }
        ws
    }

    fn server(limits: ClientLimits) -> LiveServer {
        let ch = ChannelDef {
            topic: "/t".into(),
            schema_name: "t".into(),
            schema: "{}".into(),
        };
        LiveServer::bind_with("127.0.0.1:0", "test", &[ch], limits).unwrap()
    }

    /// A client that reads gets every message published after it subscribed, and the server
    /// reports it closed normally with that count.
    #[test]
    fn a_client_that_reads_gets_every_message_and_is_reported() {
        let s = server(ClientLimits::default());
        let mut ws = subscribed_client(&s);
        let reader = std::thread::spawn(move || {
            let mut n = 0u64;
            while let Ok(m) = ws.read() {
                if let Message::Binary(b) = m {
                    assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
                    assert_eq!(&b[13..], format!("{n}").as_bytes());
                    n += 1;
                }
            }
            n
        });
        for k in 0..5_000u64 {
            s.publish(1, k, format!("{k}").as_bytes());
        }
        let ends = s.close();
        assert_eq!(reader.join().unwrap(), 5_000);
        assert_eq!(ends.len(), 1);
        assert_eq!(ends[0].written, 5_000);
        assert_eq!(ends[0].unsent, 0);
        assert_eq!(ends[0].how, "closed at the end of the run");
        assert_eq!(s.dropped(), 0);
    }

    /// The connection ends with the closing handshake: the server's close waits for the client's
    /// reply (which comes only after the client has read everything) instead of closing the
    /// socket under it, where a frame from the client not yet read (a keepalive ping) makes the
    /// kernel reset the connection and drop what it has not sent (the HIL stage's live view lost
    /// its last 36 rows that way).
    #[test]
    fn the_close_waits_for_the_clients_reply() {
        let s = server(ClientLimits::default());
        let mut ws = subscribed_client(&s);
        let hold = StdDuration::from_millis(300);
        let client = std::thread::spawn(move || {
            let mut n = 0u64;
            loop {
                match ws.read().unwrap() {
                    Message::Binary(_) => n += 1,
                    Message::Close(_) => break,
                    _ => {}
                }
            }
            // The reply is queued by the read that returned the close; it goes out with the next
            // flush, which this client holds back.
            std::thread::sleep(hold);
            let _ = ws.flush();
            n
        });
        for k in 0..100u64 {
            s.publish(1, k, b"x");
        }
        let t0 = std::time::Instant::now();
        let ends = s.close();
        let took = t0.elapsed();
        assert_eq!(client.join().unwrap(), 100);
        assert!(
            took >= hold,
            "the server closed {took:?} after the end, before the reply"
        );
        assert_eq!(ends[0].how, "closed at the end of the run", "{}", ends[0]);
    }

    /// A client that subscribes and then stops reading neither blocks the publisher nor holds
    /// the close beyond its wait, and what it did not get is counted and said.
    #[test]
    fn a_client_that_stops_reading_is_counted_and_given_up() {
        let limits = ClientLimits {
            close_wait: StdDuration::from_millis(300),
            max_write_buffer: 1 << 20,
        };
        let s = server(limits);
        let _ws = subscribed_client(&s);
        let payload = vec![b'x'; 4096];
        let t0 = std::time::Instant::now();
        for k in 0..20_000u64 {
            s.publish(1, k, &payload);
        }
        assert!(t0.elapsed().as_secs() < 5, "publishing blocked");
        let t1 = std::time::Instant::now();
        let ends = s.close();
        // A few blocked writes (100 ms each) and the wait.
        assert!(
            t1.elapsed() < StdDuration::from_secs(3),
            "{:?}",
            t1.elapsed()
        );
        assert_eq!(ends.len(), 1);
        let e = &ends[0];
        assert!(e.how.starts_with("given up"), "{e}");
        assert!(e.unsent + s.dropped() > 0, "{e}, dropped {}", s.dropped());
        assert!(e.written < 20_000, "{e}");
    }
}
