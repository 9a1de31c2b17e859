//! `--live`: the running trial served over the Foxglove WebSocket protocol, so Foxglove (or
//! any client of the `foxglove.sdk.v1` subprotocol) plots it as it happens. The messages are
//! the log's own: the same topics, ROS 2 schemas and CDR bytes as a CDR log (a JSON log's
//! trial is still served in CDR, so a layout works whatever the file holds), stamped with the
//! wall clock as they are sent.
//!
//! Nothing here may slow the control loop: a message goes into each subscribed client's
//! bounded queue, and a client that does not keep up loses the oldest messages, never a
//! cycle (the foxglove crate's lossy send). With no client connected a message costs one
//! atomic load.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use foxglove::{ChannelBuilder, Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};

use crate::records::messages::{self, LogEncoding, MessageType};

/// Where `--live` listens when no address is given: loopback, Foxglove's default port.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// The topics a trial log has, in the order [`Topic`] numbers them.
const TOPICS: [(&str, &MessageType); 5] = [
    (messages::JOINT_STATES_TOPIC, &messages::JOINT_STATE),
    (messages::CYCLE_TOPIC, &messages::CYCLE),
    (messages::EVENTS_TOPIC, &messages::EVENT),
    (messages::LOOP_TOPIC, &messages::LOOP_TIMING),
    (messages::TF_TOPIC, &messages::TF_MESSAGE),
];

/// One of a trial log's topics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    JointStates = 0,
    Cycle = 1,
    Events = 2,
    Loop = 3,
    Tf = 4,
}

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("--live {addr}: cannot serve the Foxglove WebSocket protocol there")]
    Serve { addr: SocketAddr, source: foxglove::FoxgloveError },
    #[error("--live: cannot set up the channel {topic}")]
    Channel { topic: &'static str, source: foxglove::FoxgloveError },
}

/// A running `--live` server and its channels. One trial at a time is shown: the first to
/// start while none is, until it ends (trials run in parallel on the plant unless paced).
pub struct LiveView {
    /// Held for as long as the server runs: it and the channels refer to it weakly.
    _context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    addr: SocketAddr,
    channels: Vec<Arc<RawChannel>>,
    showing: AtomicBool,
}

impl LiveView {
    /// Listen on `addr` (port 0: any free port; [`LiveView::addr`] says which).
    pub fn serve(addr: SocketAddr) -> Result<Arc<LiveView>, LiveError> {
        // A context of our own, not the crate's global one: nothing else logs into it, and a
        // process (a test) may serve more than one.
        let context = Context::new();
        let mut channels = Vec::with_capacity(TOPICS.len());
        for (topic, ty) in TOPICS {
            let schema =
                Schema::new(ty.name, LogEncoding::Cdr.schema_encoding(), LogEncoding::Cdr.schema(ty).into_bytes());
            let channel = ChannelBuilder::new(topic)
                .context(&context)
                .message_encoding(LogEncoding::Cdr.message_encoding())
                .schema(schema)
                .build_raw()
                .map_err(|source| LiveError::Channel { topic, source })?;
            channels.push(channel);
        }
        let server = WebSocketServer::new()
            .name(concat!("softtrack ", env!("CARGO_PKG_VERSION")))
            .context(&context)
            .bind(addr.ip().to_string(), addr.port())
            .start_blocking()
            .map_err(|source| LiveError::Serve { addr, source })?;
        let addr = SocketAddr::new(addr.ip(), server.port());
        Ok(Arc::new(LiveView {
            _context: context,
            server: Some(server),
            addr,
            channels,
            showing: AtomicBool::new(false),
        }))
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The trial starting now is shown, if no other is: its stream, until it is dropped.
    pub fn show(self: &Arc<LiveView>) -> Option<TrialStream> {
        self.showing
            .compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .ok()
            .map(|_| TrialStream { view: Arc::clone(self) })
    }
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView").field("addr", &self.addr).finish_non_exhaustive()
    }
}

/// `--live`'s value: `HOST:PORT` (an IP address, e.g. 0.0.0.0:8765 for every interface), or
/// a port alone, on loopback.
pub fn parse_addr(s: &str) -> Result<SocketAddr, String> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    s.parse::<SocketAddr>().map_err(|_| {
        let hint = if s.ends_with(".toml") {
            "; it looks like the experiment, which --live took as its address: \
             put the experiment before --live, or write --live=ADDR"
        } else {
            ""
        };
        format!("expected IP:PORT (e.g. 127.0.0.1:8765 or 0.0.0.0:8765) or a port; got {s:?}{hint}")
    })
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            // Closes the clients' connections; the trials are over.
            drop(server.stop());
        }
    }
}

/// The live stream of one trial.
pub struct TrialStream {
    view: Arc<LiveView>,
}

impl TrialStream {
    /// Send a message of `topic`, CDR-encoded as in the log. (The channel drops it at once
    /// when no client is subscribed.)
    pub fn send(&self, topic: Topic, cdr: &[u8]) {
        self.view.channels[topic as usize].log(cdr);
    }

    /// Whether any client is subscribed to `topic`: a JSON log's trial is encoded in CDR a
    /// second time only then.
    pub fn wanted(&self, topic: Topic) -> bool {
        self.view.channels[topic as usize].has_sinks()
    }
}

impl Drop for TrialStream {
    fn drop(&mut self) {
        self.view.showing.store(false, Ordering::Release);
    }
}
