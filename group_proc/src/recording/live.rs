//! `run --foxglove [ADDR]`: the run's channels ([`crate::channels`], the same as
//! `run.mcap`'s) served live over the Foxglove WebSocket protocol (the `foxglove`
//! crate's server), so that Foxglove shows the robots while they drive.
//!
//! Real time: every row goes out. Lockstep runs far faster than anyone can watch, so a
//! row goes out only when 1/30 s of wall time has passed since the last one sent (and
//! the first and every event always): the display rate, not the simulation's.

use crate::recording::channels::{Catalogue, Outgoing, Row};
use crate::running::record::RowSink;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use shared_types::scenario::Scenario;
use std::io;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The default address of `--foxglove`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Lockstep: the shortest wall time between two rows sent (30 Hz).
const DISPLAY_PERIOD: Duration = Duration::from_nanos(1_000_000_000 / 30);

/// What keeps the live view from starting.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The server could not start (the port is taken, the address is not this
    /// machine's): choose another `--foxglove` address.
    #[error("--foxglove {addr}: cannot serve there: {reason}")]
    Start {
        /// The address asked for.
        addr: SocketAddr,
        /// The server's error.
        reason: String,
    },
    /// A channel could not be made (a bug: the topics are fixed).
    #[error("live view: cannot make channel {topic}: {reason}")]
    Channel {
        /// Its topic.
        topic: String,
        /// Why.
        reason: String,
    },
    /// `--foxglove-wait`: interrupted before a client subscribed.
    #[error("interrupted while waiting for a Foxglove client")]
    Interrupted,
}

/// Counts subscriptions, so that `--foxglove-wait` can block until there are enough.
#[derive(Default)]
struct Subscriptions {
    changed: Condvar,
    count: Mutex<usize>,
}

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        if let Ok(mut n) = self.count.lock() {
            *n += 1;
        }
        self.changed.notify_all();
    }

    fn on_unsubscribe(&self, _client: Client, _channel: ChannelView) {
        if let Ok(mut n) = self.count.lock() {
            *n = n.saturating_sub(1);
        }
        self.changed.notify_all();
    }
}

/// The live view of one run: a WebSocket server and the run's channels.
pub struct LiveView {
    /// The channels' context: the server holds it weakly, so it lives here.
    _context: Arc<Context>,
    server: Option<foxglove::WebSocketServerHandle>,
    channels: Vec<Arc<RawChannel>>,
    catalogue: Catalogue,
    subscriptions: Arc<Subscriptions>,
    /// Lockstep: rows go out at most at the display rate.
    throttle: bool,
    last_sent: Option<Instant>,
    out: Vec<Outgoing>,
    addr: SocketAddr,
}

impl LiveView {
    /// Starts serving on `addr` (port 0: any free port; see [`LiveView::addr`]).
    pub fn start(
        addr: SocketAddr,
        scenario: &Scenario,
        pairs: &[(u32, u32)],
        realtime: bool,
    ) -> Result<Self, LiveError> {
        let ctx = Context::new();
        let catalogue = Catalogue::new(scenario, pairs);
        let channels = catalogue
            .specs()
            .iter()
            .map(|spec| {
                ctx.channel_builder(spec.topic.as_str())
                    .message_encoding("json")
                    .schema(Schema::new(
                        spec.schema_name,
                        "jsonschema",
                        spec.schema.clone().into_bytes(),
                    ))
                    .build_raw()
                    .map_err(|e| LiveError::Channel {
                        topic: spec.topic.clone(),
                        reason: e.to_string(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let subscriptions = Arc::new(Subscriptions::default());
        let server = WebSocketServer::new()
            .name(format!("group_proc: {}", scenario.name))
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx)
            .listener(subscriptions.clone())
            .start_blocking()
            .map_err(|e| LiveError::Start {
                addr,
                reason: e.to_string(),
            })?;
        let bound = SocketAddr::new(addr.ip(), server.port());
        Ok(Self {
            _context: ctx,
            server: Some(server),
            channels,
            catalogue,
            subscriptions,
            throttle: !realtime,
            last_sent: None,
            out: Vec::new(),
            addr: bound,
        })
    }

    /// The address served (the port chosen when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Blocks until clients have subscribed to every channel, or `interrupt` is set.
    pub fn wait_for_subscribers(&self, interrupt: &AtomicBool) -> Result<(), LiveError> {
        let want = self.channels.len();
        let s = &self.subscriptions;
        let mut n = s.count.lock().map_err(|_| LiveError::Interrupted)?;
        while *n < want {
            if interrupt.load(Ordering::SeqCst) {
                return Err(LiveError::Interrupted);
            }
            // the timeout only lets an interrupt be seen; the wake-up is the condvar's
            n = s
                .changed
                .wait_timeout(n, Duration::from_millis(100))
                .map_err(|_| LiveError::Interrupted)?
                .0;
        }
        Ok(())
    }

    fn send(&self, m: &Outgoing) {
        self.channels[m.channel].log_with_meta(
            &m.data,
            PartialMetadata {
                log_time: Some(m.log_time_ns),
            },
        );
    }
}

impl RowSink for LiveView {
    fn row(&mut self, row: &Row) -> io::Result<()> {
        let due = !self.throttle || self.last_sent.is_none_or(|t| t.elapsed() >= DISPLAY_PERIOD);
        self.out.clear();
        if due {
            self.last_sent = Some(Instant::now());
            self.catalogue.messages(row, &mut self.out);
        } else {
            self.catalogue.events(row, &mut self.out);
        }
        for m in &self.out {
            self.send(m);
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>, _summary_json: Option<&str>) -> io::Result<()> {
        for c in &self.channels {
            c.close();
        }
        if let Some(server) = self.server.take() {
            // waits until the listening socket is closed: the port is free on return
            server.stop().wait_blocking();
        }
        Ok(())
    }
}
