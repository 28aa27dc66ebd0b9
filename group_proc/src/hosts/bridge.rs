//! `group_proc bridge`: one process per host of a run across hosts, forwarding the
//! services that cross hosts between this host's iceoryx2 domain and Zenoh keys
//! `formation/<run>/…`, both ways.
//!
//! Which services cross follows from the scenario's `[placement]` ([`Plan`]): a robot's
//! state and command when the plant is elsewhere, its peer messages when a neighbour
//! is, its telemetry when the supervisor is, the supervisor's control messages to every
//! other host, and the ready calls of robots starting far from the plant. Nothing is
//! polled. Two threads, each with its own iceoryx2 node, block with a timeout:
//!
//! * the main thread waits on the cmd event — robots notify it after publishing (in
//!   real time too, in a run with a placement), the supervisor after a control
//!   message — and on the plant's host on the tick event too, and sends states,
//!   commands, peer messages, telemetry, control and ready calls, in an order that
//!   keeps a lockstep run across two hosts exactly the run on one host (with three
//!   or more, peer messages between two hosts without the plant take another path
//!   than the states, and no order between them is promised),
//! * `in` waits on the channel Zenoh's subscriber callbacks fill, checks every frame
//!   ([`shared_types::wire`]: a bad one is dropped and counted, a stale one — a tick
//!   already forwarded — dropped), publishes it into iceoryx2 and wakes who waits for
//!   it. On the first host it also reports every host's link and counters to the
//!   supervisor (`bridge/status`); the others send their counters to the first host.
//!
//! A host is up while its bridge's Zenoh liveliness token is seen: a cut link shows as
//! the token's deletion once the lease runs out, and as its return once Zenoh has
//! reconnected by itself.

use crate::hosts::seal;
use shared_types::child::RunContext;
use shared_types::messages::{
    BridgeHostStatus, BridgeStatus, ControlMessage, LinkStats, PeerEntry, PeerHeader, PlantState,
    TelemetryHeader, VelocityCommand,
};
use shared_types::placement::{try_host_prefix, Placement, MAX_HOSTS};
use shared_types::scenario::Scenario;
use shared_types::services::{self, event_ids, keys, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, Pub, Qos, SlicePub, SliceSub, Sub, Transport, WhenFull,
    ZeroCopySend, WAIT_SLICE, WAIT_TIMEOUT,
};
use shared_types::wire;
use std::fmt::Debug;
use std::os::unix::fs::OpenOptionsExt;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What ends a bridge with an error.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The scenario has no `[placement]`, or it has no such host.
    #[error("{0}")]
    Placement(String),
    /// iceoryx2 failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] crate::hosts::net::NetError),
    /// The process that started this bridge is gone.
    #[error("bridge of host {0}: the process that started it is gone")]
    ParentGone(String),
}

/// One service that crosses hosts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// `state/i`, plant → robot i.
    State(u32),
    /// `cmd/i`, robot i → plant.
    Cmd(u32),
    /// `peer/i`, robot i → its neighbours.
    Peer(u32),
    /// `telemetry/robot/i`, robot i → supervisor.
    Telemetry(u32),
    /// Robot i's ready call (an event id, no data).
    Ready(u32),
    /// `control`, supervisor → everyone.
    Control,
}

impl Route {
    /// The route's Zenoh key in run `run`.
    pub fn key(&self, run: &RunPrefix) -> String {
        match *self {
            Route::State(i) => keys::state(run, i),
            Route::Cmd(i) => keys::cmd(run, i),
            Route::Peer(i) => keys::peer(run, i),
            Route::Telemetry(i) => keys::telemetry(run, i),
            Route::Ready(i) => keys::ready(run, i),
            Route::Control => keys::control(run),
        }
    }

    /// The route's iceoryx2 service on a host with prefix `prefix`, and its QoS
    /// (`peer`: the run's QoS of peer messages); `None` for a ready call, which is an
    /// event id and no data.
    pub fn service(&self, prefix: &RunPrefix, peer: Qos) -> Option<(String, Qos)> {
        Some(match *self {
            Route::State(i) => (services::state(prefix, i), Qos::STATE),
            Route::Cmd(i) => (services::cmd(prefix, i), Qos::CMD),
            Route::Peer(i) => (services::peer(prefix, i), peer),
            Route::Telemetry(i) => (services::robot_telemetry(prefix, i), Qos::TELEMETRY),
            Route::Control => (services::control(prefix), Qos::CONTROL),
            Route::Ready(_) => return None,
        })
    }

    /// The host of `placement` whose frames on this route are taken: the plant's
    /// (the first) for states and control, robot i's for everything robot i sends.
    pub fn owner(&self, placement: &Placement) -> usize {
        match *self {
            Route::State(_) | Route::Control => 0,
            Route::Cmd(i) | Route::Peer(i) | Route::Telemetry(i) | Route::Ready(i) => {
                placement.host_of(i).unwrap_or(0)
            }
        }
    }

    /// How many ticks a frame of this route may lead the newest state tick its
    /// receiver knows (in lockstep the state of tick k + 1 follows the commands of k;
    /// everything else a robot sends answers a state it has).
    fn lead(&self) -> u64 {
        u64::from(matches!(self, Route::State(_)))
    }

    /// The robot the route belongs to (0: control).
    pub fn robot(&self) -> u32 {
        match *self {
            Route::State(i)
            | Route::Cmd(i)
            | Route::Peer(i)
            | Route::Telemetry(i)
            | Route::Ready(i) => i,
            Route::Control => 0,
        }
    }
}

/// What one host's bridge forwards: out (iceoryx2 → Zenoh) and in (Zenoh → iceoryx2).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// This host's index in the placement (0: the supervisor's and the plant's).
    pub host: usize,
    /// Services published on this host and needed elsewhere.
    pub outbound: Vec<Route>,
    /// Services published elsewhere and needed here.
    pub inbound: Vec<Route>,
}

impl Plan {
    /// The plan of host `host` of `scenario`'s placement.
    pub fn new(scenario: &Scenario, placement: &Placement, host: usize) -> Plan {
        let here = |id: u32| placement.host_of(id) == Some(host);
        let plant_here = host == 0;
        let mut outbound = Vec::new();
        let mut inbound = Vec::new();
        for id in scenario.robot_ids() {
            let neighbours = scenario.neighbours(id);
            if here(id) {
                // a peer message goes out before the command of its tick (a lockstep
                // plant waits for the command, and then the peer message is there)
                if neighbours.iter().any(|&j| !here(j)) {
                    outbound.push(Route::Peer(id));
                }
                if !plant_here {
                    outbound.extend([Route::Ready(id), Route::Cmd(id), Route::Telemetry(id)]);
                    inbound.push(Route::State(id));
                }
            } else {
                if plant_here {
                    outbound.push(Route::State(id));
                    inbound.extend([Route::Ready(id), Route::Cmd(id), Route::Telemetry(id)]);
                }
                // robot id's messages are needed here if a robot here listens to it
                if scenario
                    .robot_ids()
                    .into_iter()
                    .any(|j| here(j) && scenario.neighbours(j).contains(&id))
                {
                    inbound.push(Route::Peer(id));
                }
            }
        }
        if plant_here {
            outbound.push(Route::Control);
        } else {
            inbound.push(Route::Control);
        }
        Plan {
            host,
            outbound,
            inbound,
        }
    }
}

/// Counters every thread of the bridge adds to.
#[derive(Debug, Default)]
struct Counters {
    frames_in: AtomicU64,
    frames_out: AtomicU64,
    rejected: AtomicU64,
    stale: AtomicU64,
    /// Lockstep: frames known lost in flight (a gap in a route's ticks, or a
    /// predecessor that died holding frames). Once it is not 0 nothing more goes in.
    lost: AtomicU64,
}

/// In a run folder: the bridge of this host has forwarded frames. A bridge started
/// again that finds it cannot know what its predecessor held when it died.
const FORWARDED_MARK: &str = "bridge-forwarded";

/// Per robot: the tick and time (ns) of the last state sent to it, for the cycle.
type SentStates = Arc<Mutex<Vec<(u64, u64)>>>;

/// The newest state tick this host knows the run has reached — the plant's host: the
/// newest state it sent out; another host: the newest state it took in, or command its
/// robots sent — and when it moved. A receiver's own progress: a frame whose tick is
/// far beyond it is refused, whatever the network says.
#[derive(Debug)]
struct Progress {
    newest: AtomicU64,
    at_ns: AtomicU64,
}

impl Progress {
    const NONE: u64 = u64::MAX;

    fn new() -> Self {
        Self {
            newest: AtomicU64::new(Self::NONE),
            at_ns: AtomicU64::new(0),
        }
    }

    /// Tick `tick` was reached here.
    fn saw(&self, tick: u64) {
        let mut cur = self.newest.load(Ordering::SeqCst);
        while cur == Self::NONE || cur < tick {
            match self
                .newest
                .compare_exchange(cur, tick, Ordering::SeqCst, Ordering::SeqCst)
            {
                Ok(_) => {
                    self.at_ns
                        .store(transport::monotonic_ns(), Ordering::SeqCst);
                    return;
                }
                Err(c) => cur = c,
            }
        }
    }

    /// The newest tick and when it was reached (ns), if any.
    fn get(&self) -> Option<(u64, u64)> {
        let n = self.newest.load(Ordering::SeqCst);
        (n != Self::NONE).then(|| (n, self.at_ns.load(Ordering::SeqCst)))
    }
}

/// How far ahead of its receiver's progress a frame's tick may be.
#[derive(Debug, Clone, Copy)]
struct Window {
    /// The newest state tick known here (None: none yet; a bridge started again
    /// mid-run knows nothing until the next one).
    newest: Option<u64>,
    /// Ticks the run may have gone on since (real time: the wall clock since the newest
    /// moved, in ticks; lockstep: 0 — nothing moves without this host).
    since: u64,
    /// Reordering between routes (a neighbour's peer message of tick k may overtake
    /// the state of k), and jitter in real time.
    slack: u64,
}

/// Slack of the progress window in lockstep, ticks.
const LOCKSTEP_SLACK: u64 = 2;
/// … in real time, ticks (on top of the wall clock's).
const REALTIME_SLACK: u64 = 10;

impl Window {
    fn of(progress: &Progress, realtime: bool, dt_s: f64, now: u64) -> Self {
        let newest = progress.get();
        let since = match newest {
            Some((_, at)) if realtime && dt_s > 0.0 => {
                (now.saturating_sub(at) as f64 / (dt_s * 1e9)).ceil() as u64
            }
            _ => 0,
        };
        Self {
            newest: newest.map(|(n, _)| n),
            since,
            slack: if realtime {
                REALTIME_SLACK
            } else {
                LOCKSTEP_SLACK
            },
        }
    }

    /// The largest tick a frame of a route with lead `lead` may carry now.
    fn bound(&self, lead: u64) -> Option<u64> {
        self.newest.map(|n| {
            n.saturating_add(lead)
                .saturating_add(self.since)
                .saturating_add(self.slack)
        })
    }
}

/// What the Zenoh callbacks hand to the `in` thread.
enum Inbound {
    /// A frame on inbound route `usize`.
    Frame(usize, Vec<u8>),
    /// Another host's bridge counters (first host only).
    Stats(usize, Vec<u8>),
    /// Host `usize`'s bridge was seen (true) or lost (false).
    Host(usize, bool),
    /// The bridge is stopping: the `in` thread looks at once, not at its next report.
    Wake,
}

/// Frames waiting for the `in` thread at most; beyond, they are dropped (and counted
/// as stale): the thread is stuck, and newer frames will come.
const INBOUND_QUEUE: usize = 4096;

/// How often the counters go out (first host: to the supervisor; others: to the first).
const STATUS_PERIOD: Duration = Duration::from_secs(1);

fn put(publisher: &zenoh::pubsub::Publisher<'static>, bytes: Vec<u8>, c: &Counters) {
    // a put fails only when the session is closing; frames are fire-and-forget
    if publisher.put(bytes).wait().is_ok() {
        c.frames_out.fetch_add(1, Ordering::Relaxed);
    }
}

fn publisher(
    session: &zenoh::Session,
    key: String,
    reliable_block: bool,
) -> Result<zenoh::pubsub::Publisher<'static>, crate::hosts::net::NetError> {
    use zenoh::qos::CongestionControl;
    session
        .declare_publisher(key.clone())
        // lossless: wait while the link is congested (bounded by the link's lease, after
        // which the session closes); else drop
        .congestion_control(if reliable_block {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        })
        .express(true)
        .wait()
        .map_err(|e| crate::hosts::net::NetError::Key {
            what: "declare publisher",
            key,
            detail: e.to_string(),
        })
}

/// Which end of a route's iceoryx2 service a bridge holds: the subscriber on the way
/// out ([`Taking`]), the publisher on the way in ([`Giving`]).
trait Side {
    /// The port on a service of payload `T`.
    type Port<T: Debug + ZeroCopySend + Copy + 'static>;
    /// The port on a service of header `H` and a slice of `E` (peer messages,
    /// telemetry).
    type Sliced<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    >;
    /// Opens that port on service `name`.
    fn open<T: Debug + ZeroCopySend + Copy + 'static>(
        t: &Transport,
        name: &str,
        qos: Qos,
    ) -> Result<Self::Port<T>, IpcError>;
    /// Opens the sliced port on service `name`, whose samples have at most `max_len`
    /// entries.
    fn open_sliced<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    >(
        t: &Transport,
        name: &str,
        qos: Qos,
        max_len: usize,
    ) -> Result<Self::Sliced<H, E>, IpcError>;
}

/// iceoryx2 → Zenoh: the bridge subscribes what is published here.
struct Taking;

impl Side for Taking {
    type Port<T: Debug + ZeroCopySend + Copy + 'static> = Sub<T>;
    type Sliced<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    > = SliceSub<H, E>;
    fn open<T: Debug + ZeroCopySend + Copy + 'static>(
        t: &Transport,
        name: &str,
        qos: Qos,
    ) -> Result<Sub<T>, IpcError> {
        t.subscriber(name, qos)
    }
    fn open_sliced<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    >(
        t: &Transport,
        name: &str,
        qos: Qos,
        _: usize,
    ) -> Result<SliceSub<H, E>, IpcError> {
        t.sliced_subscriber(name, qos)
    }
}

/// Zenoh → iceoryx2: the bridge publishes what came from elsewhere.
struct Giving;

impl Side for Giving {
    type Port<T: Debug + ZeroCopySend + Copy + 'static> = Pub<T>;
    type Sliced<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    > = SlicePub<H, E>;
    fn open<T: Debug + ZeroCopySend + Copy + 'static>(
        t: &Transport,
        name: &str,
        qos: Qos,
    ) -> Result<Pub<T>, IpcError> {
        t.publisher(name, qos)
    }
    fn open_sliced<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    >(
        t: &Transport,
        name: &str,
        qos: Qos,
        max_len: usize,
    ) -> Result<SlicePub<H, E>, IpcError> {
        t.sliced_publisher(name, qos, max_len, WhenFull::Wait)
    }
}

/// One route's iceoryx2 port, of the route's payload type; each port knows its
/// service's name.
enum RoutePort<S: Side> {
    State(S::Port<PlantState>),
    Cmd(S::Port<VelocityCommand>),
    Peer(S::Sliced<PeerHeader, PeerEntry>),
    Telemetry(S::Sliced<TelemetryHeader, LinkStats>),
    Control(S::Port<ControlMessage>),
    /// A ready call: an event id, no port.
    Ready,
}

impl<S: Side> RoutePort<S> {
    /// The port of `route` on this host's service of it ([`Route::service`]).
    fn open(
        route: Route,
        t: &Transport,
        prefix: &RunPrefix,
        s: &Scenario,
    ) -> Result<Self, IpcError> {
        let Some((name, qos)) = route.service(prefix, Qos::peer(s.max_neighbours())) else {
            return Ok(RoutePort::Ready);
        };
        Ok(match route {
            Route::State(_) => RoutePort::State(S::open(t, &name, qos)?),
            Route::Cmd(_) => RoutePort::Cmd(S::open(t, &name, qos)?),
            Route::Peer(j) => RoutePort::Peer(S::open_sliced(t, &name, qos, s.peer_entries(j))?),
            Route::Telemetry(i) => {
                RoutePort::Telemetry(S::open_sliced(t, &name, qos, s.neighbours(i).len())?)
            }
            Route::Control => RoutePort::Control(S::open(t, &name, qos)?),
            Route::Ready(_) => RoutePort::Ready,
        })
    }
}

/// Runs the bridge of host `host` of run `run` until SIGTERM or its parent's death.
pub fn run(
    scenario: &Scenario,
    ctx: &RunContext,
    run: &RunPrefix,
    security: &crate::hosts::net::Security,
) -> Result<shared_types::child::Outcome, BridgeError> {
    let (placement, host) = this_host(scenario, ctx, run)?;
    let plan = Plan::new(scenario, &placement, host);
    // every host's key: frames are taken only as sealed by their route's owner
    let host_keys: Vec<seal::HostKey> = {
        let run_key = ctx
            .run_dir
            .as_deref()
            .ok_or_else(|| BridgeError::Placement("the bridge has no run folder".into()))
            .and_then(|dir| seal::RunKey::read(dir).map_err(BridgeError::Placement))?;
        placement
            .hosts
            .iter()
            .map(|h| run_key.host(&h.name))
            .collect()
    };
    let me = &placement.hosts[host];
    // every host listens on its own endpoint and connects to the hosts listed before it
    let connect: Vec<String> = placement.hosts[..host]
        .iter()
        .map(|h| h.bridge.clone())
        .collect();
    let links = security.links(&me.name)?;
    let acl = match &links {
        crate::hosts::net::Links::Tls(id) => {
            Some(crate::hosts::acl::Policy::run(&placement, &id.members, run))
        }
        crate::hosts::net::Links::Insecure => None,
    };
    let session = crate::hosts::net::open(
        std::slice::from_ref(&me.bridge),
        &connect,
        placement.lease_ms,
        &links,
        acl.as_ref(),
    )?;

    let t = Transport::join(&ctx.prefix, "bridge", true)?;
    // a bridge that was killed and started again finds its old ports here
    t.cleanup_dead_nodes();
    let stop = AtomicBool::new(false);
    let resend = AtomicBool::new(false);
    let counters = Arc::new(Counters::default());
    let progress = Progress::new();
    let fresh_start = Mutex::new(Vec::new());
    let mark_path = ctx.run_dir.as_deref().map(|d| d.join(FORWARDED_MARK));
    let inherited = mark_path.as_deref().is_some_and(|p| p.exists());
    let mark = Mark {
        path: mark_path,
        done: AtomicBool::new(inherited),
    };
    if inherited && !ctx.realtime {
        // its predecessor died with frames on their way in or out that nobody else
        // holds: the run can no longer be the run on one host
        counters.lost.store(1, Ordering::SeqCst);
        tracing::error!(
            "bridge of host {}: started again after its predecessor had forwarded frames; what it held is lost, so this lockstep run cannot stay equal to the run on one host and is stopped here",
            me.name
        );
    }
    let sent: SentStates = Arc::new(Mutex::new(vec![
        (u64::MAX, 0);
        shared_types::MAX_ROBOTS + 1
    ]));
    let link = Link {
        plan: &plan,
        placement: &placement,
        scenario,
        run,
        prefix: &ctx.prefix,
        session: &session,
        counters: &counters,
        sent: &sent,
        stop: &stop,
        resend: &resend,
        keys: &host_keys,
        progress: &progress,
        realtime: ctx.realtime,
        fresh_start: &fresh_start,
        mark: &mark,
    };
    let listening = Listening::declare(&link)?;
    let token = crate::hosts::net::token(&session, keys::alive(run, &me.name))?;

    let Listening {
        frames,
        wake,
        events,
        subscribers,
        liveliness,
    } = listening;
    let result = std::thread::scope(|scope| -> Result<(), BridgeError> {
        let inbound = scope.spawn(move || {
            let r = inbound_loop(&link, frames, events);
            if r.is_err() {
                link.stop.store(true, Ordering::SeqCst);
            }
            r
        });
        let out = outbound_loop(&link, ctx, &t);
        tracing::debug!("outbound forwarding ended");
        stop.store(true, Ordering::SeqCst);
        // (a full queue wakes it as well)
        let _ = wake.try_send(Inbound::Wake);
        let inbound = inbound.join().unwrap_or_else(|_| {
            Err(BridgeError::Placement(
                "the bridge's inbound thread panicked".into(),
            ))
        });
        out.and(inbound)
    });
    tracing::debug!("forwarding ended; closing the Zenoh session");
    drop(token);
    drop(liveliness);
    drop(subscribers);
    crate::hosts::net::close(&session);
    tracing::debug!("done with the Zenoh session");
    transport::leave(t, &ctx.prefix, ctx.run_dir.as_deref());
    result.map(|_| shared_types::child::Outcome::Stopped)
}

/// The scenario's placement and this bridge's host in it (`--host`), checked against
/// the prefix it was given.
fn this_host(
    scenario: &Scenario,
    ctx: &RunContext,
    run: &RunPrefix,
) -> Result<(Placement, usize), BridgeError> {
    let host_name = ctx
        .host
        .clone()
        .ok_or_else(|| BridgeError::Placement("the bridge needs --host".into()))?;
    let placement = scenario.placement.clone().ok_or_else(|| {
        BridgeError::Placement("the scenario has no [placement]: nothing to bridge".into())
    })?;
    let host = placement
        .index_of(&host_name)
        .ok_or_else(|| BridgeError::Placement(format!("no host {host_name:?} in [placement]")))?;
    let prefix = try_host_prefix(run, host).map_err(|e| BridgeError::Placement(e.to_string()))?;
    if prefix != ctx.prefix {
        return Err(BridgeError::Placement(format!(
            "--prefix {} is not host {host_name}'s prefix {prefix} of run {run}",
            ctx.prefix
        )));
    }
    Ok((placement, host))
}

/// What the bridge hears from Zenoh, and the channels that hand it to the `in` thread.
struct Listening {
    /// The frames of the inbound routes.
    frames: mpsc::Receiver<Inbound>,
    /// Into `frames`: [`Inbound::Wake`] on a stop.
    wake: mpsc::SyncSender<Inbound>,
    /// Hosts coming and going, and other hosts' counters: rare, and never dropped.
    events: mpsc::Receiver<Inbound>,
    /// Held while the bridge runs.
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    liveliness: zenoh::pubsub::Subscriber<()>,
}

impl Listening {
    /// Subscribes every inbound route's key, on the first host the other hosts'
    /// counters, and every host's liveliness token.
    fn declare(link: &Link<'_>) -> Result<Self, BridgeError> {
        let (session, run, counters) = (link.session, link.run, link.counters);
        let (tx, frames) = mpsc::sync_channel::<Inbound>(INBOUND_QUEUE);
        let (events_tx, events) = mpsc::channel::<Inbound>();
        let mut subscribers = Vec::new();
        for (k, route) in link.plan.inbound.iter().enumerate() {
            let tx = tx.clone();
            let c = Arc::clone(counters);
            subscribers.push(crate::hosts::net::subscribe(
                session,
                route.key(run),
                move |b| {
                    if tx.try_send(Inbound::Frame(k, b)).is_err() {
                        c.stale.fetch_add(1, Ordering::Relaxed);
                    }
                },
            )?);
        }
        if link.plan.host == 0 {
            for (k, h) in link.placement.hosts.iter().enumerate().skip(1) {
                let tx = events_tx.clone();
                let key = keys::stats(run, &h.name);
                subscribers.push(crate::hosts::net::subscribe(session, key, move |b| {
                    let _ = tx.send(Inbound::Stats(k, b));
                })?);
            }
        }
        let names: Vec<String> = link
            .placement
            .hosts
            .iter()
            .map(|h| h.name.clone())
            .collect();
        let alive_key = format!("{}/alive/*", keys::run(run));
        let liveliness = crate::hosts::net::watch(session, alive_key, move |key, up| {
            let name = key.rsplit('/').next().unwrap_or("");
            if let Some(k) = names.iter().position(|n| n == name) {
                let _ = events_tx.send(Inbound::Host(k, up));
            }
        })?;
        Ok(Self {
            frames,
            wake: tx,
            events,
            subscribers,
            liveliness,
        })
    }
}

/// What both threads of a bridge work with.
#[derive(Clone, Copy)]
struct Link<'a> {
    /// What crosses from and to this host.
    plan: &'a Plan,
    placement: &'a Placement,
    scenario: &'a Scenario,
    /// The run's name (the Zenoh keys').
    run: &'a RunPrefix,
    /// This host's iceoryx2 prefix.
    prefix: &'a RunPrefix,
    session: &'a zenoh::Session,
    counters: &'a Arc<Counters>,
    /// The newest state sent to each robot (for the closed-loop cycle).
    sent: &'a SentStates,
    /// Set when the bridge is to stop.
    stop: &'a AtomicBool,
    /// Set when a host came back: the last frames go again.
    resend: &'a AtomicBool,
    /// Every host's key, by placement index.
    keys: &'a [seal::HostKey],
    /// The newest state tick this host knows.
    progress: &'a Progress,
    /// Real-time mode.
    realtime: bool,
    /// Robots whose routes start afresh (they died, or came back): a gap in their
    /// ticks is no loss. Set by the control messages either thread sees.
    fresh_start: &'a Mutex<Vec<u32>>,
    /// Where [`FORWARDED_MARK`] goes, and whether it is there.
    mark: &'a Mark,
}

/// [`FORWARDED_MARK`] of this bridge's run folder.
struct Mark {
    path: Option<std::path::PathBuf>,
    done: AtomicBool,
}

impl Mark {
    /// Leaves the mark, once.
    fn set(&self) {
        if !self.done.swap(true, Ordering::SeqCst) {
            if let Some(p) = &self.path {
                let _ = std::fs::OpenOptions::new()
                    .write(true)
                    .create(true)
                    .truncate(false)
                    .custom_flags(nix::fcntl::OFlag::O_NOFOLLOW.bits())
                    .open(p);
            }
        }
    }
}

impl Link<'_> {
    /// This host's key.
    fn own_key(&self) -> &seal::HostKey {
        &self.keys[self.plan.host]
    }
}

/// One outbound route: where its samples are taken and where its frames go.
struct OutRoute {
    route: Route,
    port: RoutePort<Taking>,
    zenoh: zenoh::pubsub::Publisher<'static>,
    /// The route's Zenoh key (what the seal covers).
    key: String,
}

impl OutRoute {
    /// States and commands are taken first and sent last (see [`outbound_loop`]).
    fn goes_last(&self) -> bool {
        matches!(self.port, RoutePort::State(_) | RoutePort::Cmd(_))
    }

    /// Every sample waiting, as a frame stamped `now`, to `frame`; a ready call if
    /// its event id is among `ids`. A state's tick and time go to `sent`.
    fn take(
        &self,
        now: u64,
        ids: &[usize],
        link: &Link<'_>,
        mut frame: impl FnMut(Vec<u8>),
    ) -> Result<(), IpcError> {
        let id = self.route.robot();
        let progress = link.progress;
        match &self.port {
            RoutePort::State(s) => s.drain(|p| {
                if let Ok(mut sent) = link.sent.lock() {
                    sent[id as usize] = (p.tick, now);
                }
                progress.saw(p.tick);
                frame(wire::encode(&p, id, now));
            })?,
            RoutePort::Cmd(s) => s.drain(|p| {
                // a robot here answered the state of this tick
                progress.saw(p.tick);
                frame(wire::encode(&p, id, now))
            })?,
            // read in place: the frame is the message's own length
            RoutePort::Peer(s) => s.drain_peers(|p| frame(wire::encode_peer(&p, id, now)))?,
            RoutePort::Telemetry(s) => {
                s.drain_in_place(|head, links| frame(wire::encode_telemetry(head, links, id, now)))?
            }
            RoutePort::Control(s) => s.drain(|p| {
                note_fresh_start(link, &p);
                frame(wire::encode(&p, 0, now))
            })?,
            RoutePort::Ready => {
                if ids.contains(&event_ids::ready(id)) {
                    frame(wire::encode_empty(wire::Kind::Ready, id, now));
                }
                0
            }
        };
        Ok(())
    }
}

/// A robot that died or came back starts its routes afresh.
fn note_fresh_start(link: &Link<'_>, m: &ControlMessage) {
    use shared_types::messages::ControlKind;
    if matches!(
        m.kind(),
        Ok(ControlKind::RobotGone) | Ok(ControlKind::RobotBack)
    ) {
        if let Ok(mut v) = link.fresh_start.lock() {
            v.push(m.robot);
        }
    }
}

/// The main thread's side: its routes, and the events it blocks on.
struct Outbound {
    routes: Vec<OutRoute>,
    /// The copies of the routes' frames for the run's viewers.
    view: crate::hosts::view::ViewCopy,
    /// Robots after publishing, the supervisor after a control message.
    cmd_event: Listen,
    /// On the plant's host: the plant after publishing the states.
    tick_event: Option<Listen>,
}

impl Outbound {
    fn open(link: &Link<'_>, ctx: &RunContext, t: &Transport) -> Result<Self, BridgeError> {
        let mut routes = Vec::new();
        for &route in &link.plan.outbound {
            // Lockstep: lossless (the plant waits for every command). Real time: a frame
            // that cannot be queued within half a tick is dropped — a stale state or peer
            // message is worth less than the next, and a put that blocked on a cut link
            // would hold up everything else (Zenoh even delays the lease's verdict then).
            // Control messages are never dropped.
            let lossless = !ctx.realtime || matches!(route, Route::Control);
            routes.push(OutRoute {
                route,
                port: RoutePort::open(route, t, &ctx.prefix, link.scenario)?,
                zenoh: publisher(link.session, route.key(link.run), lossless)?,
                key: route.key(link.run),
            });
        }
        let states_go_out = link
            .plan
            .outbound
            .iter()
            .any(|r| matches!(r, Route::State(_)));
        let member_keys: Vec<String> = routes.iter().map(|r| r.key.clone()).collect();
        Ok(Self {
            view: crate::hosts::view::ViewCopy::open(link.session, link.run, &member_keys)?,
            routes,
            cmd_event: t.listener(&services::cmd_event(&ctx.prefix))?,
            tick_event: if states_go_out {
                Some(t.listener(&services::tick_event(&ctx.prefix))?)
            } else {
                None
            },
        })
    }

    /// Takes every pending notification and what they announce: the frames to send,
    /// sealed with this host's key, by route, states and commands last.
    fn collect(&self, link: &Link<'_>) -> Result<Vec<(usize, Vec<u8>)>, IpcError> {
        let own = link.own_key();
        let mut ids = Vec::new();
        self.cmd_event.take_ids(|id| ids.push(id))?;
        if let Some(l) = &self.tick_event {
            l.clear()?;
        }
        // States and commands are taken first and sent last: every peer message
        // published before them is then taken and sent before them.
        let now = transport::monotonic_ns();
        let mut late = Vec::new();
        for (k, r) in self
            .routes
            .iter()
            .enumerate()
            .filter(|(_, r)| r.goes_last())
        {
            r.take(now, &ids, link, |bytes| {
                late.push((k, own.seal(&r.key, bytes)))
            })?;
        }
        let mut frames = Vec::new();
        for (k, r) in self
            .routes
            .iter()
            .enumerate()
            .filter(|(_, r)| !r.goes_last())
        {
            r.take(now, &ids, link, |bytes| {
                frames.push((k, own.seal(&r.key, bytes)))
            })?;
        }
        frames.append(&mut late);
        Ok(frames)
    }

    /// Sends `frames` and keeps each route's last one in `last_sent`; after a host
    /// came back (`resend`), every route's last frame goes again first (but control's:
    /// a control message is never lost, and never repeated).
    fn send(
        &self,
        frames: Vec<(usize, Vec<u8>)>,
        resend: bool,
        last_sent: &mut [Option<Vec<u8>>],
        counters: &Counters,
    ) {
        if resend {
            for (r, bytes) in self.routes.iter().zip(last_sent.iter()) {
                if let Some(b) = bytes.as_ref().filter(|_| r.route != Route::Control) {
                    put(&r.zenoh, b.clone(), counters);
                }
            }
        }
        for (k, bytes) in frames {
            put(&self.routes[k].zenoh, bytes.clone(), counters);
            self.view.offer(k, &bytes);
            last_sent[k] = Some(bytes);
        }
    }
}

/// The main thread: everything published here that another host needs → Zenoh.
///
/// It blocks on a WaitSet over the cmd event (robots after publishing, the supervisor
/// after a control message) and, on the plant's host, the tick event. Order is kept
/// where it matters for a lockstep run: robot j publishes its peer message of tick k
/// before its command, and the plant publishes state k + 1 only after every command
/// of tick k, so states are taken first and sent last — every peer message a state
/// was published after is then taken and sent before it, and a remote robot has its
/// neighbours' messages of tick k before its state of tick k + 1, as on one host.
fn outbound_loop(link: &Link<'_>, ctx: &RunContext, t: &Transport) -> Result<(), BridgeError> {
    use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
    let out = Outbound::open(link, ctx, t)?;
    let waitset_error = |e: String| IpcError::Port {
        what: "wait",
        service: out.cmd_event.service().to_owned(),
        detail: e,
    };
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
        .create::<transport::Ipc>()
        .map_err(|e| waitset_error(format!("{e:?}")))?;
    let _cmd_guard = waitset
        .attach_notification(out.cmd_event.inner())
        .map_err(|e| waitset_error(format!("{e:?}")))?;
    let _tick_guard = match &out.tick_event {
        Some(l) => Some(
            waitset
                .attach_notification(l.inner())
                .map_err(|e| waitset_error(format!("{e:?}")))?,
        ),
        None => None,
    };
    let mut last_check = Instant::now();
    // per route, the last frame sent: sent again when a host comes back, so a frame lost
    // with a closed session cannot stall a lockstep run (receivers drop duplicates)
    let mut last_sent: Vec<Option<Vec<u8>>> = vec![None; out.routes.len()];
    loop {
        // one more pass after a stop, so what was published before it still goes out
        let stopping = link.stop.load(Ordering::SeqCst) || t.termination_requested();
        if stopping {
            tracing::debug!("outbound: stopping, one more pass");
        }
        if !stopping {
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, WAIT_SLICE)
                .map_err(|e| waitset_error(format!("{e:?}")))?;
        }
        let frames = out.collect(link)?;
        if !frames.is_empty() {
            link.mark.set();
        }
        let resend = link.resend.swap(false, Ordering::SeqCst);
        out.send(frames, resend, &mut last_sent, link.counters);
        if stopping {
            if out.view.dropped() > 0 {
                tracing::info!(
                    "bridge of host {}: {} copies of frames for the viewers dropped (the viewers' thread was behind)",
                    link.placement.hosts[link.plan.host].name,
                    out.view.dropped()
                );
            }
            return Ok(());
        }
        if last_check.elapsed() >= WAIT_TIMEOUT {
            last_check = Instant::now();
            if !ctx.supervisor_alive() {
                return Err(BridgeError::ParentGone(link.plan.host.to_string()));
            }
        }
    }
}

/// Latency percentiles, µs.
struct Percentiles(hdrhistogram::Histogram<u64>);

impl Percentiles {
    fn new() -> Self {
        Self(hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid bounds"))
    }
    fn record_ns(&mut self, ns: u64) {
        let _ = self.0.record((ns / 1000).clamp(1, 60_000_000));
    }
    fn p(&self, q: f64) -> f64 {
        if self.0.is_empty() {
            0.0
        } else {
            self.0.value_at_quantile(q) as f64
        }
    }
}

/// The bridge's counters as it reports them: its own, and on the first host every
/// other host's (to the supervisor, `bridge/status`); the others send theirs to the
/// first host.
struct Report {
    /// First host: to the supervisor.
    status: Option<Pub<BridgeStatus>>,
    /// Other hosts: to the first.
    stats: Option<zenoh::pubsub::Publisher<'static>>,
    /// Every host of the placement (at most [`MAX_HOSTS`]).
    hosts: [BridgeHostStatus; MAX_HOSTS],
    /// One-way latency of the peer messages received.
    oneway: Percentiles,
    /// Closed-loop cycle through the bridges (plant's host).
    cycle: Percentiles,
    next: Instant,
}

impl Report {
    fn open(link: &Link<'_>, t: &Transport) -> Result<Self, BridgeError> {
        let host = link.plan.host;
        let first = host == 0;
        let mut hosts = [BridgeHostStatus::default(); MAX_HOSTS];
        hosts[host].up = 1;
        Ok(Self {
            status: if first {
                Some(t.publisher(&services::bridge_status(link.prefix), Qos::STATUS)?)
            } else {
                None
            },
            stats: if first {
                None
            } else {
                let key = keys::stats(link.run, &link.placement.hosts[host].name);
                Some(publisher(link.session, key, false)?)
            },
            hosts,
            oneway: Percentiles::new(),
            cycle: Percentiles::new(),
            next: Instant::now(),
        })
    }

    /// Takes the hosts that came and went and the other hosts' counters; returns
    /// whether anything changed (one host's change per report: a quick down-and-up
    /// is two reports).
    fn take_events(&mut self, link: &Link<'_>, events: &mpsc::Receiver<Inbound>) -> bool {
        let me = link.plan.host;
        let mut changed = false;
        while let Ok(event) = events.try_recv() {
            match event {
                Inbound::Stats(k, bytes) => match link.keys[k]
                    .open(
                        &keys::stats(link.run, &link.placement.hosts[k].name),
                        &bytes,
                    )
                    .map(|b| wire::decode::<BridgeHostStatus>(b, 0))
                {
                    Some(Ok((_, s))) if k != me => {
                        let h = &mut self.hosts[k];
                        *h = BridgeHostStatus {
                            up: h.up,
                            downs: h.downs,
                            ..s
                        };
                        changed = true;
                    }
                    _ => {
                        link.counters.rejected.fetch_add(1, Ordering::Relaxed);
                    }
                },
                Inbound::Host(k, up) => {
                    let h = &mut self.hosts[k];
                    if k != me && (h.up == 1) != up {
                        h.up = u32::from(up);
                        if up && h.downs > 0 {
                            // back: what was in flight when its session closed is lost
                            link.resend.store(true, Ordering::SeqCst);
                        } else if !up {
                            h.downs += 1;
                        }
                        return true;
                    }
                }
                Inbound::Frame(..) | Inbound::Wake => {}
            }
        }
        changed
    }

    /// How long the `in` thread may wait for a frame before the next report is due.
    fn wait(&self) -> Duration {
        self.next
            .saturating_duration_since(Instant::now())
            .min(WAIT_SLICE)
    }

    fn due(&self) -> bool {
        Instant::now() >= self.next
    }

    /// Sends the counters now.
    fn send(&mut self, link: &Link<'_>) -> Result<(), IpcError> {
        self.next = Instant::now() + STATUS_PERIOD;
        let c = link.counters;
        let own = BridgeHostStatus {
            up: 1,
            downs: 0,
            frames_in: c.frames_in.load(Ordering::Relaxed),
            frames_out: c.frames_out.load(Ordering::Relaxed),
            rejected: c.rejected.load(Ordering::Relaxed),
            stale: c.stale.load(Ordering::Relaxed),
            lost: c.lost.load(Ordering::Relaxed),
            oneway_p50_us: self.oneway.p(0.5),
            oneway_p99_us: self.oneway.p(0.99),
            cycle_p50_us: self.cycle.p(0.5),
            cycle_p99_us: self.cycle.p(0.99),
        };
        self.hosts[link.plan.host] = own;
        if let Some(p) = &self.status {
            p.send(BridgeStatus {
                hosts: link.placement.hosts.len().min(MAX_HOSTS) as u32,
                reserved: 0,
                entries: self.hosts,
            })?;
        }
        if let Some(z) = &self.stats {
            let key = keys::stats(link.run, &link.placement.hosts[link.plan.host].name);
            let _ = z
                .put(link.own_key().seal(&key, wire::encode(&own, 0, 0)))
                .wait();
        }
        Ok(())
    }
}

/// One inbound route: its port here, and the newest tick it forwarded.
struct InRoute {
    route: Route,
    port: RoutePort<Giving>,
    last_tick: Option<u64>,
    /// The route's Zenoh key (what the seal covers).
    key: String,
    /// The host whose seal the route's frames must carry ([`Route::owner`]).
    owner: usize,
}

/// The `in` thread's side: its routes, the events it wakes receivers with, its report.
struct InboundSide<'a> {
    link: &'a Link<'a>,
    routes: Vec<InRoute>,
    /// Robots wait on it for their state.
    tick: Notify,
    /// The plant waits on it for commands, ready calls and control.
    cmd_event: Notify,
    report: Report,
    /// Frames dropped so far, by [`Delivery::class`].
    said: [u64; 3],
    /// Frames held back until they are due ([`TEST_DELAY_ENV`]; else none).
    held: std::collections::VecDeque<(Instant, usize, Vec<u8>)>,
    /// How long every frame is held back (tests only: zero).
    delay: Duration,
}

/// Tests only: every frame this bridge takes from Zenoh is held back this many ms
/// (at most 1000) before it goes in — a slow link where `tc netem` is not available.
pub const TEST_DELAY_ENV: &str = "FORMATION_BRIDGE_TEST_DELAY_MS";

/// The test-only delay of [`TEST_DELAY_ENV`] (zero when unset).
fn test_delay() -> Result<Duration, BridgeError> {
    match std::env::var(TEST_DELAY_ENV) {
        Err(_) => Ok(Duration::ZERO),
        Ok(v) => match v.trim().parse::<u64>() {
            Ok(ms) if ms <= 1000 => Ok(Duration::from_millis(ms)),
            _ => Err(BridgeError::Placement(format!(
                "{TEST_DELAY_ENV}={v:?}: a number of milliseconds, at most 1000"
            ))),
        },
    }
}

impl<'a> InboundSide<'a> {
    fn open(link: &'a Link<'a>, t: &Transport) -> Result<Self, BridgeError> {
        let mut routes = Vec::new();
        for &route in &link.plan.inbound {
            routes.push(InRoute {
                route,
                port: RoutePort::open(route, t, link.prefix, link.scenario)?,
                last_tick: None,
                key: route.key(link.run),
                owner: route.owner(link.placement),
            });
        }
        Ok(Self {
            link,
            routes,
            tick: t.notifier(&services::tick_event(link.prefix))?,
            cmd_event: t.notifier(&services::cmd_event(link.prefix))?,
            report: Report::open(link, t)?,
            said: [0; 3],
            held: std::collections::VecDeque::new(),
            delay: test_delay()?,
        })
    }

    /// Until the frames' channel closes, or after a stop once what is queued went in
    /// and a last report went out.
    fn run(
        &mut self,
        frames: &mpsc::Receiver<Inbound>,
        events: &mpsc::Receiver<Inbound>,
    ) -> Result<(), BridgeError> {
        loop {
            // on the way out: what is queued still goes in, and a last report follows
            let last = self.link.stop.load(Ordering::SeqCst);
            let changed = self.report.take_events(self.link, events);
            let now = Instant::now();
            let wait = if last {
                Duration::ZERO
            } else {
                let due = self
                    .held
                    .front()
                    .map(|(at, ..)| at.saturating_duration_since(now));
                self.report.wait().min(due.unwrap_or(Duration::MAX))
            };
            let frame = match frames.recv_timeout(wait) {
                Ok(Inbound::Frame(k, bytes)) => Some((k, bytes)),
                Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let got = frame.is_some();
            if let Some((k, bytes)) = frame {
                self.held.push_back((Instant::now() + self.delay, k, bytes));
            }
            // (the test-only delay: what is due; without it, the frame just taken)
            while let Some((at, ..)) = self.held.front() {
                if !last && *at > Instant::now() {
                    break;
                }
                if let Some((_, k, bytes)) = self.held.pop_front() {
                    self.take_frame(k, &bytes)?;
                }
            }
            if got && last {
                // drain the queue before the last report
                continue;
            }
            if changed || last || self.report.due() {
                self.report.send(self.link)?;
            }
            if last {
                return Ok(());
            }
        }
    }

    /// Delivers one frame of inbound route `k` and counts it: in, stale or rejected
    /// (the first few rejections, then one in a thousand, are said on stderr: a flood
    /// stays readable). A frame is taken only as sealed by the route's owner, and
    /// with a tick within this host's progress window.
    fn take_frame(&mut self, k: usize, sealed: &[u8]) -> Result<(), IpcError> {
        let counters = self.link.counters;
        if let Ok(mut robots) = self.link.fresh_start.lock() {
            for id in robots.drain(..) {
                for r in self.routes.iter_mut().filter(|r| r.route.robot() == id) {
                    r.last_tick = None;
                }
            }
        }
        if counters.lost.load(Ordering::SeqCst) > 0 {
            // lockstep after a loss: nothing more goes in (the run stalls and ends
            // with exit 1 rather than go on different from the run on one host)
            counters.stale.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        let r = &mut self.routes[k];
        let now = transport::monotonic_ns();
        let mut d = Delivering {
            tick: &self.tick,
            cmd_event: &self.cmd_event,
            now,
            oneway: &mut self.report.oneway,
            cycle: &mut self.report.cycle,
            sent: self.link.sent,
            ticks: self.link.scenario.ticks(),
            window: Window::of(
                self.link.progress,
                self.link.realtime,
                self.link.scenario.dt_s,
                now,
            ),
            progress: self.link.progress,
            lockstep: !self.link.realtime,
        };
        let delivered = match self.link.keys[r.owner].open(&r.key, sealed) {
            Some(bytes) => r.port.deliver(r.route, &mut r.last_tick, bytes, &mut d),
            None => Err(Delivery::Forged(
                self.link.placement.hosts[r.owner].name.clone(),
            )),
        };
        if let Some(m) = matches!(r.route, Route::Control)
            .then(|| self.link.keys[r.owner].open(&r.key, sealed))
            .flatten()
            .and_then(|b| wire::decode::<ControlMessage>(b, 0).ok())
        {
            note_fresh_start(self.link, &m.1);
        }
        match delivered {
            Ok(true) => {
                self.link.mark.set();
                counters.frames_in.fetch_add(1, Ordering::Relaxed)
            }
            Err(Delivery::Lost { from, to }) => {
                counters.lost.fetch_add(to - from + 1, Ordering::SeqCst);
                tracing::error!(
                    "{}: ticks {from}..={to} never came (lost in flight); this lockstep run cannot stay equal to the run on one host and is stopped here",
                    r.key
                );
                0
            }
            Ok(false) => counters.stale.fetch_add(1, Ordering::Relaxed),
            Err(Delivery::Ipc(e)) => return Err(e),
            Err(why) => {
                let n = counters.rejected.fetch_add(1, Ordering::Relaxed);
                // each reason its own few lines: a flood of one hides no other
                let seen = &mut self.said[why.class()];
                *seen += 1;
                if *seen <= 5 || seen.is_multiple_of(1000) {
                    tracing::warn!("dropped frame {} on {}: {why}", n + 1, r.key);
                }
                n
            }
        };
        Ok(())
    }
}

/// The `in` thread: Zenoh → checked → iceoryx2.
fn inbound_loop(
    link: &Link<'_>,
    frames: mpsc::Receiver<Inbound>,
    events: mpsc::Receiver<Inbound>,
) -> Result<(), BridgeError> {
    let t = Transport::join(link.prefix, "bridge-in", false)?;
    let result = match InboundSide::open(link, &t) {
        Ok(mut side) => side.run(&frames, &events),
        Err(e) => Err(e),
    };
    transport::leave(t, link.prefix, None);
    result
}

/// Why a frame was not delivered.
#[derive(Debug, thiserror::Error)]
enum Delivery {
    /// Invalid ([`wire`]'s checks).
    #[error("{0}")]
    Rejected(wire::Reject),
    /// Not sealed by its route's owner, host `String`.
    #[error("not sealed by host {0}, which owns this route (forged, or of another run)")]
    Forged(String),
    /// Lockstep: the ticks `from..=to` of its route never came.
    #[error("ticks {from}..={to} lost")]
    Lost {
        /// The first missing tick.
        from: u64,
        /// The last.
        to: u64,
    },
    /// Its tick is beyond this host's progress window.
    #[error("tick {tick} is beyond this host's progress (at most {bound} now)")]
    Ahead {
        /// The frame's tick.
        tick: u64,
        /// The largest tick taken now.
        bound: u64,
    },
    /// iceoryx2 failed.
    #[error(transparent)]
    Ipc(IpcError),
}

impl Delivery {
    /// 0: invalid, 1: forged, 2: ahead (and iceoryx2's, which are not counted).
    fn class(&self) -> usize {
        match self {
            Delivery::Rejected(_) | Delivery::Ipc(_) | Delivery::Lost { .. } => 0,
            Delivery::Forged(_) => 1,
            Delivery::Ahead { .. } => 2,
        }
    }
}

impl From<IpcError> for Delivery {
    fn from(e: IpcError) -> Self {
        Delivery::Ipc(e)
    }
}

impl From<wire::Reject> for Delivery {
    fn from(e: wire::Reject) -> Self {
        Delivery::Rejected(e)
    }
}

/// What delivering a frame into this host's domain needs besides the frame.
struct Delivering<'a> {
    tick: &'a Notify,
    cmd_event: &'a Notify,
    /// When the frame came, CLOCK_MONOTONIC ns.
    now: u64,
    oneway: &'a mut Percentiles,
    cycle: &'a mut Percentiles,
    sent: &'a SentStates,
    /// The run's length: a frame for a tick past it is refused.
    ticks: u64,
    /// How far this host's progress is: a frame for a tick beyond it is refused.
    window: Window,
    /// The states taken in move it.
    progress: &'a Progress,
    /// Lockstep: every route of a running robot carries every tick, so a tick skipped
    /// is a frame lost.
    lockstep: bool,
}

impl Delivering<'_> {
    /// Whether tick `k` is news on a route whose newest forwarded tick is `last` (then
    /// it is the newest). A tick outside the run is refused (one forged frame with a
    /// huge tick would otherwise make every genuine one look stale); a tick the route
    /// already forwarded (a duplicate, or overtaken) is not news.
    fn fresh(&self, route: Route, last: &mut Option<u64>, k: u64) -> Result<bool, Delivery> {
        if k >= self.ticks {
            return Err(Delivery::Rejected(wire::Reject::Field("tick")));
        }
        // nor a tick far ahead of this host's own progress: a frame for a future tick
        // would be taken for the robot's last, or make the genuine ones look stale
        if let Some(bound) = self.window.bound(route.lead()) {
            if k > bound {
                return Err(Delivery::Ahead { tick: k, bound });
            }
        }
        if last.is_some_and(|l| k <= l) {
            return Ok(false);
        }
        if let Some(l) = *last {
            if self.lockstep && k > l + 1 {
                return Err(Delivery::Lost {
                    from: l + 1,
                    to: k - 1,
                });
            }
        }
        *last = Some(k);
        Ok(true)
    }

    /// The closed-loop cycle of robot `id`'s command for `tick`: from the state of that
    /// tick sent to it.
    fn time_cycle(&mut self, id: u32, tick: u64) {
        if let Ok(sent) = self.sent.lock() {
            let (k, at) = sent[id as usize];
            if k == tick && self.now > at {
                self.cycle.record_ns(self.now - at);
            }
        }
    }
}

impl RoutePort<Giving> {
    /// Checks one frame of `route` (whose newest forwarded tick is `last`) and
    /// publishes it, waking who waits for it; Ok(false): valid but stale (dropped).
    fn deliver(
        &self,
        route: Route,
        last: &mut Option<u64>,
        bytes: &[u8],
        d: &mut Delivering<'_>,
    ) -> Result<bool, Delivery> {
        let id = route.robot();
        match self {
            RoutePort::State(p) => {
                let (_, s) = wire::decode::<PlantState>(bytes, id)?;
                if !d.fresh(route, last, s.tick)? {
                    return Ok(false);
                }
                d.progress.saw(s.tick);
                p.send(s)?;
                d.tick.notify(event_ids::TICK)?;
            }
            RoutePort::Cmd(p) => {
                let (_, c) = wire::decode::<VelocityCommand>(bytes, id)?;
                if !d.fresh(route, last, c.tick)? {
                    return Ok(false);
                }
                d.time_cycle(id, c.tick);
                p.send(c)?;
                d.cmd_event.notify(event_ids::cmd(id))?;
            }
            RoutePort::Peer(p) => {
                let (h, m) = wire::decode_peer(bytes, id)?;
                // more entries than robot j can have (its neighbours, the group's
                // errors) fit no sample of this host's service of it
                if m.entries.len() > p.max_len() {
                    return Err(Delivery::Rejected(wire::Reject::Size(bytes.len())));
                }
                if !d.fresh(route, last, m.header.tick)? {
                    return Ok(false);
                }
                if h.sent_ns > 0 && d.now > h.sent_ns {
                    d.oneway.record_ns(d.now - h.sent_ns);
                }
                p.send_peer(&m.view())?;
            }
            RoutePort::Telemetry(p) => {
                let (_, m) = wire::decode_telemetry(bytes, id)?;
                // more links than robot i hears fit no sample of this host's service
                if m.links.len() > p.max_len() {
                    return Err(Delivery::Rejected(wire::Reject::Size(bytes.len())));
                }
                if !d.fresh(route, last, m.head.tick)? {
                    return Ok(false);
                }
                p.send_telemetry(&m)?;
            }
            RoutePort::Control(p) => {
                let (_, m) = wire::decode::<ControlMessage>(bytes, 0)?;
                p.send(m)?;
                d.cmd_event.notify(event_ids::CONTROL)?;
            }
            RoutePort::Ready => {
                let (h, _) = wire::open(bytes, wire::Kind::Ready, 0)?;
                if h.sender != id {
                    return Err(Delivery::Rejected(wire::Reject::Sender(h.sender)));
                }
                d.cmd_event.notify(event_ids::ready(id))?;
            }
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hosts::lab_across_two_hosts;

    #[test]
    fn each_service_crosses_once_each_way() {
        let s = lab_across_two_hosts();
        let p = s.placement.clone().unwrap();
        let a = Plan::new(&s, &p, 0);
        let b = Plan::new(&s, &p, 1);
        // what one host sends is exactly what the other takes
        let mut a_out = a.outbound.clone();
        let mut b_in = b.inbound.clone();
        let key = |r: &Route| format!("{r:?}");
        a_out.sort_by_key(key);
        b_in.sort_by_key(key);
        assert_eq!(a_out, b_in);
        let mut b_out = b.outbound.clone();
        let mut a_in = a.inbound.clone();
        b_out.sort_by_key(key);
        a_in.sort_by_key(key);
        assert_eq!(b_out, a_in);
        // the plant's host sends robot 3 its state and takes its command; robots 1-2's
        // own commands never leave host a
        assert!(a.outbound.contains(&Route::State(3)));
        assert!(a.inbound.contains(&Route::Cmd(3)));
        assert!(!a.outbound.contains(&Route::Cmd(1)));
        assert!(a.outbound.contains(&Route::Peer(1)) && a.inbound.contains(&Route::Peer(3)));
        assert!(b.inbound.contains(&Route::Control));
    }

    #[test]
    fn routes_are_owned_by_the_host_their_placement_gives_them() {
        let s = lab_across_two_hosts();
        let p = s.placement.clone().unwrap();
        assert_eq!(Route::State(3).owner(&p), 0);
        assert_eq!(Route::Control.owner(&p), 0);
        for r in [
            Route::Cmd(3),
            Route::Peer(3),
            Route::Telemetry(3),
            Route::Ready(3),
        ] {
            assert_eq!(r.owner(&p), 1, "{r:?}");
        }
        assert_eq!(Route::Peer(1).owner(&p), 0);
    }

    #[test]
    fn a_tick_far_beyond_the_receivers_progress_is_refused() {
        let progress = Progress::new();
        // nothing known yet (a bridge just started): only the run's length bounds
        assert_eq!(Window::of(&progress, false, 0.01, 0).bound(1), None);
        progress.saw(500);
        progress.saw(499); // never backwards
        let lockstep = Window::of(&progress, false, 0.01, u64::MAX / 2);
        // lockstep: the next state, and a peer message overtaking its state, pass …
        assert_eq!(lockstep.bound(Route::State(3).lead()), Some(503));
        assert_eq!(lockstep.bound(Route::Cmd(3).lead()), Some(502));
        // … however long the run has been waiting for this host
        let at = progress.get().unwrap().1;
        let later = Window::of(&progress, false, 0.01, at + 60_000_000_000);
        assert_eq!(later.bound(0), Some(502));
        // real time: the run goes on with the wall clock (3 s cut: 300 ticks more)
        let cut = Window::of(&progress, true, 0.01, at + 3_000_000_000);
        assert_eq!(cut.bound(1), Some(500 + 1 + 300 + REALTIME_SLACK));
        assert_eq!(
            Window::of(&progress, true, 0.01, at).bound(0),
            Some(500 + REALTIME_SLACK)
        );
    }

    #[test]
    fn a_chain_sends_peer_messages_only_where_a_neighbour_is() {
        let mut s = lab_across_two_hosts();
        s.topology = shared_types::scenario::Topology::Chain;
        let p = s.placement.clone().unwrap();
        // chain 1-2-3: robot 1's messages are needed on host a only
        let a = Plan::new(&s, &p, 0);
        assert!(!a.outbound.contains(&Route::Peer(1)));
        assert!(a.outbound.contains(&Route::Peer(2)));
    }
}
