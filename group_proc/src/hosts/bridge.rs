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

use shared_types::child::RunContext;
use shared_types::messages::{
    BridgeHostStatus, BridgeStatus, ControlMessage, PeerMessage, PlantState, RobotTelemetry,
    VelocityCommand,
};
use shared_types::placement::{try_host_prefix, Placement, MAX_HOSTS};
use shared_types::scenario::Scenario;
use shared_types::services::{self, event_ids, keys, RunPrefix};
use shared_types::transport::{
    self, IpcError, Notify, Pub, Qos, Sub, Transport, WAIT_SLICE, WAIT_TIMEOUT,
};
use shared_types::wire;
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
}

/// Per robot: the tick and time (ns) of the last state sent to it, for the cycle.
type SentStates = Arc<Mutex<Vec<(u64, u64)>>>;

/// What the Zenoh callbacks hand to the `in` thread.
enum Inbound {
    /// A frame on inbound route `usize`.
    Frame(usize, Vec<u8>),
    /// Another host's bridge counters (first host only).
    Stats(usize, Vec<u8>),
    /// Host `usize`'s bridge was seen (true) or lost (false).
    Host(usize, bool),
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

/// Runs the bridge of host `host` of run `run` until SIGTERM or its parent's death.
pub fn run(
    scenario: &Scenario,
    ctx: &RunContext,
    run: &RunPrefix,
) -> Result<shared_types::child::Outcome, BridgeError> {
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
    let plan = Plan::new(scenario, &placement, host);
    let me = &placement.hosts[host];
    // every host listens on its own endpoint and connects to the hosts listed before it
    let connect: Vec<String> = placement.hosts[..host]
        .iter()
        .map(|h| h.bridge.clone())
        .collect();
    let session = crate::hosts::net::open(
        std::slice::from_ref(&me.bridge),
        &connect,
        placement.lease_ms,
    )?;

    let t = Transport::join(&ctx.prefix, "bridge", true)?;
    // a bridge that was killed and started again finds its old ports here
    t.cleanup_dead_nodes();
    let counters = Arc::new(Counters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let resend = AtomicBool::new(false);
    let sent: SentStates = Arc::new(Mutex::new(vec![
        (u64::MAX, 0);
        shared_types::MAX_ROBOTS + 1
    ]));

    // Zenoh → the `in` thread
    let (tx, rx) = mpsc::sync_channel::<Inbound>(INBOUND_QUEUE);
    // hosts coming and going, and other hosts' counters: rare, and never dropped
    let (events_tx, events_rx) = mpsc::channel::<Inbound>();
    let session_ref = &session;
    let mut subscribers = Vec::new();
    for (k, route) in plan.inbound.iter().enumerate() {
        let tx = tx.clone();
        let c = counters.clone();
        subscribers.push(crate::hosts::net::subscribe(
            session_ref,
            route.key(run),
            move |b| {
                if tx.try_send(Inbound::Frame(k, b)).is_err() {
                    c.stale.fetch_add(1, Ordering::Relaxed);
                }
            },
        )?);
    }
    if host == 0 {
        for (k, h) in placement.hosts.iter().enumerate().skip(1) {
            let tx = events_tx.clone();
            let key = keys::stats(run, &h.name);
            subscribers.push(crate::hosts::net::subscribe(session_ref, key, move |b| {
                let _ = tx.send(Inbound::Stats(k, b));
            })?);
        }
    }
    let names: Vec<String> = placement.hosts.iter().map(|h| h.name.clone()).collect();
    let alive_key = format!("{}/alive/*", keys::run(run));
    let liveliness = {
        let tx = events_tx;
        crate::hosts::net::watch(session_ref, alive_key, move |key, up| {
            let name = key.rsplit('/').next().unwrap_or("");
            if let Some(k) = names.iter().position(|n| n == name) {
                let _ = tx.send(Inbound::Host(k, up));
            }
        })?
    };
    drop(tx);
    let token = crate::hosts::net::token(session_ref, keys::alive(run, &me.name))?;

    let result = std::thread::scope(|scope| -> Result<(), BridgeError> {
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
        };
        let inbound = scope.spawn(move || {
            let r = inbound_loop(&link, rx, events_rx);
            if r.is_err() {
                link.stop.store(true, Ordering::SeqCst);
            }
            r
        });
        let out = outbound_loop(&link, ctx, &t);
        stop.store(true, Ordering::SeqCst);
        let inbound = inbound.join().unwrap_or_else(|_| {
            Err(BridgeError::Placement(
                "the bridge's inbound thread panicked".into(),
            ))
        });
        out.and(inbound)
    });
    drop(token);
    drop(liveliness);
    drop(subscribers);
    let _ = session.close().wait();
    transport::leave(t, &ctx.prefix, ctx.run_dir.as_deref());
    result.map(|_| shared_types::child::Outcome::Stopped)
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
    let Link {
        plan,
        scenario,
        run,
        session,
        counters,
        sent,
        stop,
        resend,
        ..
    } = *link;
    use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
    let prefix = &ctx.prefix;
    let qos_peer = Qos::peer(scenario.max_neighbours());
    enum Out {
        State(Sub<PlantState>),
        Cmd(Sub<VelocityCommand>),
        Peer(Sub<PeerMessage>),
        Telemetry(Sub<RobotTelemetry>),
        Control(Sub<ControlMessage>),
        Ready,
    }
    let mut routes = Vec::new();
    for route in &plan.outbound {
        let (name, port) = match *route {
            Route::State(i) => {
                let n = services::state(prefix, i);
                let s = t.subscriber(&n, Qos::STATE)?;
                (n, Out::State(s))
            }
            Route::Cmd(i) => {
                let n = services::cmd(prefix, i);
                let s = t.subscriber(&n, Qos::CMD)?;
                (n, Out::Cmd(s))
            }
            Route::Peer(i) => {
                let n = services::peer(prefix, i);
                let s = t.subscriber(&n, qos_peer)?;
                (n, Out::Peer(s))
            }
            Route::Telemetry(i) => {
                let n = services::robot_telemetry(prefix, i);
                let s = t.subscriber(&n, Qos::TELEMETRY)?;
                (n, Out::Telemetry(s))
            }
            Route::Control => {
                let n = services::control(prefix);
                let s = t.subscriber(&n, Qos::CONTROL)?;
                (n, Out::Control(s))
            }
            Route::Ready(_) => (String::new(), Out::Ready),
        };
        // Lockstep: lossless (the plant waits for every command). Real time: a frame
        // that cannot be queued within half a tick is dropped — a stale state or peer
        // message is worth less than the next, and a put that blocked on a cut link
        // would hold up everything else (Zenoh even delays the lease's verdict then).
        // Control messages are never dropped.
        let lossless = !ctx.realtime || matches!(route, Route::Control);
        let z = publisher(session, route.key(run), lossless)?;
        routes.push((*route, name, port, z));
    }
    let cmd_name = services::cmd_event(prefix);
    let cmd_listener = t.listener(&cmd_name)?;
    let tick_name = services::tick_event(prefix);
    let tick_listener = if plan.outbound.iter().any(|r| matches!(r, Route::State(_))) {
        Some(t.listener(&tick_name)?)
    } else {
        None
    };
    let waitset_error = |e: String| IpcError::Port {
        what: "wait",
        service: cmd_name.clone(),
        detail: e,
    };
    let waitset = WaitSetBuilder::new()
        .create::<transport::Ipc>()
        .map_err(|e| waitset_error(format!("{e:?}")))?;
    let _cmd_guard = waitset
        .attach_notification(&cmd_listener)
        .map_err(|e| waitset_error(format!("{e:?}")))?;
    let _tick_guard = match &tick_listener {
        Some(l) => Some(
            waitset
                .attach_notification(l)
                .map_err(|e| waitset_error(format!("{e:?}")))?,
        ),
        None => None,
    };
    let mut last_check = Instant::now();
    // per route, the last frame sent: sent again when a host comes back, so a frame lost
    // with a closed session cannot stall a lockstep run (receivers drop duplicates)
    let mut last_sent: Vec<Option<Vec<u8>>> = vec![None; routes.len()];
    loop {
        // one more pass after a stop, so what was published before it still goes out
        let stopping = stop.load(Ordering::SeqCst) || t.termination_requested();
        if !stopping {
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, WAIT_SLICE)
                .map_err(|e| waitset_error(format!("{e:?}")))?;
        }
        // take every pending notification: what they announce is taken below
        let mut ids = Vec::new();
        cmd_listener
            .try_wait(|ev| ids.push(ev.id.as_value()))
            .map_err(|e| waitset_error(format!("{e:?}")))?;
        if let Some(l) = &tick_listener {
            transport::clear(l, &tick_name)?;
        }
        // States and commands are taken first and sent last: every peer message
        // published before them is then taken and sent before them (see above).
        let now = transport::monotonic_ns();
        let mut frames: Vec<(usize, Vec<u8>)> = Vec::new();
        let mut late: Vec<(usize, Vec<u8>)> = Vec::new();
        for (k, (route, name, port, _)) in routes.iter().enumerate() {
            let id = route.robot();
            match port {
                Out::State(s) => transport::drain(s, name, |p| {
                    if let Ok(mut sent) = sent.lock() {
                        sent[id as usize] = (p.tick, now);
                    }
                    late.push((k, wire::encode(&p, id, now)));
                })?,
                Out::Cmd(s) => transport::drain(s, name, |p| {
                    late.push((k, wire::encode(&p, id, now)));
                })?,
                _ => 0,
            };
        }
        for (k, (route, name, port, _)) in routes.iter().enumerate() {
            let id = route.robot();
            let mut take = |bytes: Vec<u8>| frames.push((k, bytes));
            match port {
                Out::Ready => {
                    if ids.contains(&event_ids::ready(id)) {
                        take(wire::encode_empty(wire::Kind::Ready, id, now));
                    }
                }
                Out::Peer(s) => {
                    transport::drain(s, name, |p| take(wire::encode(&p, id, now)))?;
                }
                Out::Telemetry(s) => {
                    transport::drain(s, name, |p| take(wire::encode(&p, id, now)))?;
                }
                Out::Control(s) => {
                    transport::drain(s, name, |p| take(wire::encode(&p, 0, now)))?;
                }
                Out::State(_) | Out::Cmd(_) => {}
            }
        }
        if resend.swap(false, Ordering::SeqCst) {
            for (k, bytes) in last_sent.iter().enumerate() {
                if let Some(b) = bytes.as_ref().filter(|_| routes[k].0 != Route::Control) {
                    put(&routes[k].3, b.clone(), counters);
                }
            }
        }
        for (k, bytes) in frames.into_iter().chain(late) {
            put(&routes[k].3, bytes.clone(), counters);
            last_sent[k] = Some(bytes);
        }
        if stopping {
            return Ok(());
        }
        if last_check.elapsed() >= WAIT_TIMEOUT {
            last_check = Instant::now();
            if !ctx.supervisor_alive() {
                return Err(BridgeError::ParentGone(plan.host.to_string()));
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

/// The inbound side's iceoryx2 port for one route.
enum In {
    State(Pub<PlantState>),
    Cmd(Pub<VelocityCommand>),
    Peer(Pub<PeerMessage>),
    Telemetry(Pub<RobotTelemetry>),
    Control(Pub<ControlMessage>),
    Ready,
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
    counters: &'a Counters,
    /// The newest state sent to each robot (for the closed-loop cycle).
    sent: &'a SentStates,
    /// Set when the bridge is to stop.
    stop: &'a AtomicBool,
    /// Set when a host came back: the last frames go again.
    resend: &'a AtomicBool,
}

/// The `in` thread: Zenoh → checked → iceoryx2.
fn inbound_loop(
    link: &Link<'_>,
    rx: mpsc::Receiver<Inbound>,
    events: mpsc::Receiver<Inbound>,
) -> Result<(), BridgeError> {
    let Link {
        plan,
        placement,
        scenario,
        run,
        prefix,
        session,
        counters,
        sent,
        stop,
        resend,
    } = *link;
    let t = Transport::join(prefix, "bridge-in", false)?;
    let qos_peer = Qos::peer(scenario.max_neighbours());
    let mut ports = Vec::new();
    for route in &plan.inbound {
        let port = match *route {
            Route::State(i) => In::State(t.publisher(&services::state(prefix, i), Qos::STATE)?),
            Route::Cmd(i) => In::Cmd(t.publisher(&services::cmd(prefix, i), Qos::CMD)?),
            Route::Peer(i) => In::Peer(t.publisher(&services::peer(prefix, i), qos_peer)?),
            Route::Telemetry(i) => {
                In::Telemetry(t.publisher(&services::robot_telemetry(prefix, i), Qos::TELEMETRY)?)
            }
            Route::Control => In::Control(t.publisher(&services::control(prefix), Qos::CONTROL)?),
            Route::Ready(_) => In::Ready,
        };
        ports.push((*route, port, None::<u64>));
    }
    let tick_name = services::tick_event(prefix);
    let tick: Notify = t.notifier(&tick_name)?;
    let cmd_name = services::cmd_event(prefix);
    let cmd_event: Notify = t.notifier(&cmd_name)?;
    let status_name = services::bridge_status(prefix);
    let status_pub: Option<Pub<BridgeStatus>> = if plan.host == 0 {
        Some(t.publisher(&status_name, Qos::STATUS)?)
    } else {
        None
    };
    let stats_key = keys::stats(run, &placement.hosts[plan.host].name);
    let stats_pub = if plan.host == 0 {
        None
    } else {
        Some(publisher(session, stats_key, false)?)
    };
    let n = placement.hosts.len().min(MAX_HOSTS);
    let mut hosts = [BridgeHostStatus::default(); MAX_HOSTS];
    hosts[plan.host].up = 1;
    let mut oneway = Percentiles::new();
    let mut cycle = Percentiles::new();
    let mut next_status = Instant::now();

    let ticks = scenario.ticks();
    let name = &placement.hosts[plan.host].name;
    let result = (|| -> Result<(), BridgeError> {
        loop {
            // on the way out: what is queued still goes in, and a last report follows
            let last = stop.load(Ordering::SeqCst);
            let mut changed = false;
            // hosts coming and going, and their counters
            while let Ok(event) = events.try_recv() {
                match event {
                    Inbound::Stats(k, bytes) => match wire::decode::<BridgeHostStatus>(&bytes, 0) {
                        Ok((_, s)) if k != plan.host => {
                            hosts[k] = BridgeHostStatus {
                                up: hosts[k].up,
                                downs: hosts[k].downs,
                                ..s
                            };
                            changed = true;
                        }
                        _ => {
                            counters.rejected.fetch_add(1, Ordering::Relaxed);
                        }
                    },
                    Inbound::Host(k, up) => {
                        if k != plan.host && (hosts[k].up == 1) != up {
                            hosts[k].up = u32::from(up);
                            if up && hosts[k].downs > 0 {
                                // back: what was in flight when its session closed is lost
                                resend.store(true, Ordering::SeqCst);
                            } else if !up {
                                hosts[k].downs += 1;
                            }
                            changed = true;
                            // one change per report: a quick down-and-up is two reports
                            break;
                        }
                    }
                    Inbound::Frame(..) => {}
                }
            }
            let wait = if last {
                Duration::ZERO
            } else {
                next_status
                    .saturating_duration_since(Instant::now())
                    .min(WAIT_SLICE)
            };
            let frame = match rx.recv_timeout(wait) {
                Ok(Inbound::Frame(k, bytes)) => Some((k, bytes)),
                Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            if let Some((k, bytes)) = &frame {
                let (route, port, last_tick) = &mut ports[*k];
                let now = transport::monotonic_ns();
                let r = deliver(
                    (*route, port, last_tick),
                    bytes,
                    &mut Delivering {
                        prefix,
                        tick: &tick,
                        cmd_event: &cmd_event,
                        now,
                        oneway: &mut oneway,
                        cycle: &mut cycle,
                        sent,
                        ticks,
                    },
                );
                match r {
                    Ok(true) => counters.frames_in.fetch_add(1, Ordering::Relaxed),
                    Ok(false) => counters.stale.fetch_add(1, Ordering::Relaxed),
                    Err(Delivery::Rejected(why)) => {
                        let n = counters.rejected.fetch_add(1, Ordering::Relaxed);
                        // the first few, then one in a thousand: a flood stays readable
                        if n < 5 || n % 1000 == 0 {
                            eprintln!(
                                "bridge {name}: dropped frame {} on {}: {why}",
                                n + 1,
                                route.key(run)
                            );
                        }
                        n
                    }
                    Err(Delivery::Ipc(e)) => return Err(e.into()),
                };
                if last {
                    // drain the queue before the last report
                    continue;
                }
            }
            if changed || last || Instant::now() >= next_status {
                next_status = Instant::now() + STATUS_PERIOD;
                let own = BridgeHostStatus {
                    up: 1,
                    downs: 0,
                    frames_in: counters.frames_in.load(Ordering::Relaxed),
                    frames_out: counters.frames_out.load(Ordering::Relaxed),
                    rejected: counters.rejected.load(Ordering::Relaxed),
                    stale: counters.stale.load(Ordering::Relaxed),
                    oneway_p50_us: oneway.p(0.5),
                    oneway_p99_us: oneway.p(0.99),
                    cycle_p50_us: cycle.p(0.5),
                    cycle_p99_us: cycle.p(0.99),
                };
                hosts[plan.host] = own;
                if let Some(p) = &status_pub {
                    let status = BridgeStatus {
                        hosts: n as u32,
                        reserved: 0,
                        entries: hosts,
                    };
                    transport::send(p, status, &status_name)?;
                }
                if let Some(z) = &stats_pub {
                    let _ = z.put(wire::encode(&own, 0, 0)).wait();
                }
            }
            if last {
                break;
            }
        }
        Ok(())
    })();
    transport::leave(t, prefix, None);
    result
}

enum Delivery {
    Rejected(wire::Reject),
    Ipc(IpcError),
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
    prefix: &'a RunPrefix,
    tick: &'a Notify,
    cmd_event: &'a Notify,
    /// When the frame came, CLOCK_MONOTONIC ns.
    now: u64,
    oneway: &'a mut Percentiles,
    cycle: &'a mut Percentiles,
    sent: &'a SentStates,
    /// The run's length: a frame for a tick past it is refused.
    ticks: u64,
}

/// Checks one frame for `(route, port, the route's last tick)` and publishes it;
/// Ok(false): valid but stale (dropped).
fn deliver(
    (route, port, last): (Route, &In, &mut Option<u64>),
    bytes: &[u8],
    d: &mut Delivering<'_>,
) -> Result<bool, Delivery> {
    let (prefix, tick, cmd_event, now, sent, ticks) =
        (d.prefix, d.tick, d.cmd_event, d.now, d.sent, d.ticks);
    let oneway = &mut *d.oneway;
    let cycle = &mut *d.cycle;
    let id = route.robot();
    // a tick outside the run is refused (one forged frame with a huge tick would
    // otherwise make every genuine one look stale); a tick this route already forwarded
    // (a duplicate, or overtaken) is dropped
    let mut fresh = |k: u64| -> Result<bool, Delivery> {
        if k >= ticks {
            return Err(Delivery::Rejected(wire::Reject::Field("tick")));
        }
        Ok(if last.is_some_and(|l| k <= l) {
            false
        } else {
            *last = Some(k);
            true
        })
    };
    match port {
        In::State(p) => {
            let (_, s) = wire::decode::<PlantState>(bytes, id)?;
            if !fresh(s.tick)? {
                return Ok(false);
            }
            transport::send(p, s, &services::state(prefix, id))?;
            transport::notify(tick, event_ids::TICK, &services::tick_event(prefix))?;
        }
        In::Cmd(p) => {
            let (_, c) = wire::decode::<VelocityCommand>(bytes, id)?;
            if !fresh(c.tick)? {
                return Ok(false);
            }
            if let Ok(sent) = sent.lock() {
                let (k, at) = sent[id as usize];
                if k == c.tick && now > at {
                    cycle.record_ns(now - at);
                }
            }
            transport::send(p, c, &services::cmd(prefix, id))?;
            transport::notify(cmd_event, event_ids::cmd(id), &services::cmd_event(prefix))?;
        }
        In::Peer(p) => {
            let (h, m) = wire::decode::<PeerMessage>(bytes, id)?;
            if !fresh(m.tick)? {
                return Ok(false);
            }
            if h.sent_ns > 0 && now > h.sent_ns {
                oneway.record_ns(now - h.sent_ns);
            }
            transport::send(p, m, &services::peer(prefix, id))?;
        }
        In::Telemetry(p) => {
            let (_, m) = wire::decode::<RobotTelemetry>(bytes, id)?;
            if !fresh(m.tick)? {
                return Ok(false);
            }
            transport::send(p, m, &services::robot_telemetry(prefix, id))?;
        }
        In::Control(p) => {
            let (_, m) = wire::decode::<ControlMessage>(bytes, 0)?;
            transport::send(p, m, &services::control(prefix))?;
            transport::notify(cmd_event, event_ids::CONTROL, &services::cmd_event(prefix))?;
        }
        In::Ready => {
            wire::open(bytes, wire::Kind::Ready, 0)
                .map_err(Delivery::Rejected)
                .and_then(|(h, _)| {
                    if h.sender == id {
                        Ok(())
                    } else {
                        Err(Delivery::Rejected(wire::Reject::Sender(h.sender)))
                    }
                })?;
            transport::notify(
                cmd_event,
                event_ids::ready(id),
                &services::cmd_event(prefix),
            )?;
        }
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab_across_two_hosts() -> Scenario {
        let mut s = crate::running::scenarios::load("paper-lab").expect("paper-lab");
        s.placement = Some(Placement {
            hosts: vec![
                shared_types::placement::Host {
                    name: "a".into(),
                    bridge: "tcp/127.0.0.1:17447".into(),
                    agent: None,
                    robots: vec![1, 2],
                },
                shared_types::placement::Host {
                    name: "b".into(),
                    bridge: "tcp/127.0.0.1:17448".into(),
                    agent: Some("tcp/127.0.0.1:17446".into()),
                    robots: vec![3],
                },
            ],
            lease_ms: 1000,
        });
        s
    }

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
