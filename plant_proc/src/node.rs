//! The plant process: [`Plant`] wired to iceoryx2, and the clock of a lockstep run
//! (model.md §13). The only module of this crate that talks to the transport.
//!
//! Ports: publishes `state/i` for every robot and `telemetry/plant`; subscribes `cmd/i`
//! and `control`; notifies the tick event and the supervisor event; listens on the cmd
//! event. Tick k: publish every state k and the telemetry, notify the tick, block on the
//! cmd event until every live robot's command k is in, integrate, repeat. Every wait
//! has a timeout after which the plant checks that the robots it waits for, and the
//! supervisor, are still alive: a slow process is waited for, a dead one is reported.
//! On one host the tick event and the robots' command notifications are the run's
//! wake-up words instead ([`shared_types::lockstep`]): one broadcast wake for the
//! tick, one wake of the plant when the last command is in.

use crate::plant::{Lifecycle, Plant, PlantError};
pub use shared_types::child::Outcome;
use shared_types::child::RunContext;
use shared_types::lockstep::Words;
use shared_types::messages::{
    ControlKind, ControlMessage, PlantHeader, PlantState, PlantTelemetry, RecordAck,
    VelocityCommand,
};
use shared_types::scenario::Scenario;
use shared_types::services::{self, event_ids, node_names, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, PlantRecordPub, Pub, Qos, Sub, Transport, Waiter, WhenFull,
    WAIT_SLICE, WAIT_TIMEOUT,
};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// How long the robots have to start up and say they are ready.
pub const STARTUP_LIMIT: Duration = Duration::from_secs(60);

/// The plant runs at most this many ticks ahead of the rows the supervisor has
/// recorded: in lockstep it waits (the record is lossless: every telemetry buffer holds
/// twice this, `Qos::TELEMETRY`); in real time it drops the record of a tick past the
/// window rather than wait, and the recorder counts the row as lost.
pub const RECORD_WINDOW: u64 = 1024;

/// Real time: a plant this far behind its deadline (stopped, or starved of the CPU)
/// re-anchors its deadlines to now instead of running the overdue ticks back to back on
/// stale commands; the ticks it skipped count as deadline misses.
pub fn stall_gap(dt: Duration) -> Duration {
    (dt * 5).max(Duration::from_millis(50))
}

/// Real time: how long the plant waits at the end for the last rows to be recorded.
const LAST_ROWS_LIMIT: Duration = Duration::from_secs(2);

/// What ends the plant with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The scenario cannot be simulated.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// The transport failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A robot never said it was ready.
    #[error("robot {0} did not start within {STARTUP_LIMIT:?}")]
    NeverReady(u32),
    /// The supervisor never answered the plant's `Joined`.
    #[error("the supervisor did not answer within {STARTUP_LIMIT:?}")]
    NoHello,
    /// The supervisor that started this process is gone.
    #[error("the supervisor is gone")]
    SupervisorGone,
}

/// One robot's ports; each knows its service's name for the errors it reports.
struct RobotPorts {
    id: u32,
    state: Pub<PlantState>,
    cmd: Sub<VelocityCommand>,
}

/// The plant's ports.
struct Ports {
    robots: Vec<RobotPorts>,
    /// The plant's records, in shared memory sized to the run's robot ids.
    telemetry: PlantRecordPub,
    tick: Notify,
    cmd_event: Listen,
    supervisor: Notify,
    control: Sub<ControlMessage>,
    ack: Sub<RecordAck>,
    /// On one host: the run's wake-up words (the tick, the plant's doorbell), in place
    /// of the tick event and the robots' command notifications.
    words: Option<Words>,
}

impl Ports {
    fn open(
        t: &Transport,
        prefix: &RunPrefix,
        plant: &Plant,
        realtime: bool,
    ) -> Result<Self, IpcError> {
        let mut robots = Vec::new();
        for id in plant.robot_ids() {
            robots.push(RobotPorts {
                id,
                state: t.publisher(&services::state(prefix, id), Qos::STATE)?,
                cmd: t.subscriber(&services::cmd(prefix, id), Qos::CMD)?,
            });
        }
        let telemetry = services::plant_telemetry(prefix);
        Ok(Self {
            robots,
            ack: t.subscriber(&services::record_ack(prefix), Qos::ACK)?,
            // lockstep waits for room (it never has to: see RECORD_WINDOW); real time
            // never waits
            telemetry: t.sliced_publisher(
                &telemetry,
                Qos::TELEMETRY,
                plant.record_len(),
                if realtime {
                    WhenFull::Drop
                } else {
                    WhenFull::Wait
                },
            )?,
            tick: t.notifier(&services::tick_event(prefix))?,
            cmd_event: t.listener(&services::cmd_event(prefix))?,
            supervisor: t.notifier(&services::supervisor_event(prefix))?,
            control: t.subscriber(&services::control(prefix), Qos::CONTROL)?,
            words: transport::open_words(prefix)?,
        })
    }
}

/// When to look at the peers: once a [`WAIT_TIMEOUT`] of waiting, however busy the
/// event is. (A stop or a signal is looked for after every wait slice.)
struct Watch(Instant);

impl Watch {
    fn due(&mut self) -> bool {
        if self.0.elapsed() >= WAIT_TIMEOUT {
            self.0 = Instant::now();
            true
        } else {
            false
        }
    }
}

/// The closed-loop cycle latency: state k published → robot i's command k taken.
struct Latency {
    histogram: hdrhistogram::Histogram<u64>,
    tick: u64,
    published: Instant,
    published_ns: u64,
    /// p50, p99, max as last refreshed, µs.
    percentiles: [f64; 3],
}

impl Latency {
    fn new() -> Self {
        Self {
            // 1 µs .. 60 s at 3 significant figures
            histogram: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3)
                .expect("valid histogram bounds"),
            tick: 0,
            published: Instant::now(),
            published_ns: 0,
            percentiles: [0.0; 3],
        }
    }

    fn published(&mut self, tick: u64) {
        self.tick = tick;
        self.published = Instant::now();
        self.published_ns = transport::monotonic_ns();
    }

    /// A fresh command for the tick just published came in: timed from the publication
    /// to the robot's send stamp when it has one (real time reads commands only at the
    /// deadline), else to now.
    fn command(&mut self, tick: u64, sent_ns: u64) {
        if tick == self.tick {
            let us = if sent_ns > self.published_ns {
                (sent_ns - self.published_ns) / 1000
            } else {
                self.published.elapsed().as_micros() as u64
            };
            let _ = self.histogram.record(us.clamp(1, 60_000_000));
        }
    }

    fn refresh(&mut self) {
        if !self.histogram.is_empty() {
            self.percentiles = [
                self.histogram.value_at_quantile(0.5) as f64,
                self.histogram.value_at_quantile(0.99) as f64,
                self.histogram.max() as f64,
            ];
        }
    }

    fn fill(&self, t: &mut PlantHeader) {
        [t.cycle_p50_us, t.cycle_p99_us, t.cycle_max_us] = self.percentiles;
    }
}

/// Takes every command waiting, timing the fresh ones; refused ones are counted by the
/// plant.
fn take_commands(
    ports: &Ports,
    plant: &mut Plant,
    latency: &mut Latency,
    realtime: bool,
) -> Result<(), IpcError> {
    for r in &ports.robots {
        r.cmd.drain(|c| {
            let fresh = !plant.has_command(c.robot);
            if plant.command_on(r.id, &c).is_ok() && fresh {
                latency.command(c.tick, if realtime { c.sent_ns } else { 0 });
            }
        })?;
    }
    Ok(())
}

/// What the plant has heard from the robots and the supervisor between ticks.
#[derive(Debug, Default)]
struct Heard {
    /// Robots whose current process said it is ready.
    ready: BTreeSet<u32>,
    /// Robots the supervisor restarted after an unplanned death, to take back once ready.
    back: BTreeSet<u32>,
    /// Robots whose process died (the supervisor said so) and was not restarted: not
    /// waited for, at start-up or ever.
    dead: BTreeSet<u32>,
    /// The last barrier the supervisor released.
    released: Option<u64>,
    /// The supervisor answered our `Joined`: every control message it sent before is
    /// here (see [`ControlKind::Hello`]).
    hello: bool,
    /// The supervisor asked everyone to stop.
    stop: bool,
    /// Rows the supervisor has recorded.
    acked: u64,
    /// The `acked` at which the supervisor was last asked to drain (asked once per ack).
    hinted: Option<u64>,
    /// Ticks whose record was sent and not yet acknowledged, oldest first.
    in_flight: std::collections::VecDeque<u64>,
    /// The doorbell's news count last looked at (the cmd event is read when it moves).
    news: u32,
    /// Robots that said they are ready since this tick's states went out. A robot says
    /// so only until its first state comes: one that says it while the plant waits for
    /// its command did not get that state, which then goes again (seen once, under a
    /// loaded test run: a restarted robot that never had its first state, and a
    /// lockstep run that stalled for good).
    asked: BTreeSet<u32>,
}

impl Heard {
    /// Blocks on the cmd event (robots' commands and ready calls, the supervisor's
    /// control messages) for at most `timeout`; takes what arrived. Control first, so a
    /// death reported before a restart is applied before the new process's ready call.
    fn wake(
        &mut self,
        ports: &Ports,
        plant: &mut Plant,
        waiter: &Waiter,
        timeout: Duration,
    ) -> Result<bool, IpcError> {
        let mut ids = Vec::new();
        let commands = || ports.robots.iter().any(|r| r.cmd.may_have_samples());
        let woke = match &ports.words {
            // the doorbell: one futex wait at most; the cmd event (a system call) is
            // read only when someone announced news on it
            Some(w) => {
                let seen = w.bell().load(std::sync::atomic::Ordering::Acquire);
                let news = self.news;
                let woke =
                    waiter.wait_word(w.bell(), seen, timeout, || commands() || w.news() != news);
                if w.news() != self.news {
                    self.news = w.news();
                    ports.cmd_event.take_ids(|id| ids.push(id))?;
                }
                woke
            }
            None => waiter.wait(&ports.cmd_event, timeout, commands, |id| ids.push(id))?,
        };
        self.take_acks(ports)?;
        // Control is looked at on every wake, notified or not: what the supervisor said
        // before this subscriber existed arrives later through the control service's
        // history, with no notification (a look at an empty subscriber is a read of
        // shared memory, no system call)
        ports.control.drain(|m| match m.kind() {
            Ok(ControlKind::Stop) => self.stop = true,
            Ok(ControlKind::RobotGone) => {
                tracing::debug!("robot {}'s process died: not waited for", m.robot);
                plant.set_gone(m.robot, true);
                self.ready.remove(&m.robot);
                self.back.remove(&m.robot);
                self.dead.insert(m.robot);
            }
            // the old process died and a fresh one is starting (one message, so a
            // death before the first tick never lets the plant start without it)
            Ok(ControlKind::RobotBack) => {
                tracing::debug!(
                    "robot {}'s process died and a fresh one starts: taken back once ready",
                    m.robot
                );
                self.dead.remove(&m.robot);
                self.take_back_once_ready(plant, m.robot);
            }
            Ok(ControlKind::Release) => self.released = Some(m.tick),
            Ok(ControlKind::Hello) => self.hello = true,
            Err(code) => tracing::warn!("ignored a control message of unknown kind {code}"),
        })?;
        for id in ids.into_iter().filter_map(event_ids::ready_robot) {
            if self.ready.insert(id) {
                tracing::debug!("robot {id} is ready");
            }
            self.asked.insert(id);
        }
        Ok(woke)
    }

    /// Robot `id`'s current process is gone: not waited for, and the first process of
    /// it that says it is ready takes part from the next tick.
    fn take_back_once_ready(&mut self, plant: &mut Plant, id: u32) {
        plant.set_gone(id, true);
        self.ready.remove(&id);
        self.back.insert(id);
    }

    /// Takes the supervisor's newest acknowledgement of recorded rows (no waiting).
    fn take_acks(&mut self, ports: &Ports) -> Result<(), IpcError> {
        ports.ack.drain(|a| self.acked = self.acked.max(a.rows))?;
        while self.in_flight.front().is_some_and(|&k| k < self.acked) {
            self.in_flight.pop_front();
        }
        Ok(())
    }

    /// Asks the supervisor to drain and acknowledge now, once per acknowledgement.
    fn hint(&mut self, ports: &Ports) -> Result<(), IpcError> {
        if self.hinted != Some(self.acked) {
            self.hinted = Some(self.acked);
            ports.supervisor.notify(event_ids::PROGRESS)?;
        }
        Ok(())
    }
}

/// Runs the plant of `scenario` in the run `ctx` to the scenario's last tick.
pub fn run(scenario: &Scenario, ctx: &RunContext) -> Result<Outcome, NodeError> {
    let mut plant = Plant::new(scenario)?;
    let t = Transport::join(&ctx.prefix, node_names::PLANT, true)?;
    let outcome = run_ticks(scenario, &t, ctx, &mut plant);
    transport::leave(t, &ctx.prefix, ctx.run_dir.as_deref());
    outcome
}

/// The plant process on the transport: its ports, what it heard, and the clock.
struct Node<'a> {
    t: &'a Transport,
    ctx: &'a RunContext,
    ports: Ports,
    heard: Heard,
    /// Robots on other hosts live in other iceoryx2 domains: their liveness is not ours
    /// to check (their host agents report deaths to the supervisor).
    remote: BTreeSet<u32>,
    /// Real time: the wall clock's deadlines.
    clock: Deadlines,
    latency: Latency,
    /// Real time: deadlines missed so far.
    misses: u64,
    /// The record of the tick, refilled every tick.
    record: PlantTelemetry,
}

impl<'a> Node<'a> {
    fn open(
        scenario: &Scenario,
        t: &'a Transport,
        ctx: &'a RunContext,
        plant: &Plant,
    ) -> Result<Self, IpcError> {
        let remote = match &scenario.placement {
            Some(p) => plant
                .robot_ids()
                .filter(|&id| p.host_of(id).is_some_and(|h| h != 0))
                .collect(),
            None => BTreeSet::new(),
        };
        Ok(Self {
            t,
            ctx,
            ports: Ports::open(t, &ctx.prefix, plant, ctx.realtime)?,
            heard: Heard::default(),
            remote,
            clock: Deadlines::new(Duration::from_secs_f64(scenario.dt_s)),
            latency: Latency::new(),
            misses: 0,
            record: PlantTelemetry::default(),
        })
    }

    /// Blocks on the cmd event for at most `timeout` and takes what came ([`Heard::wake`]).
    fn wake(&mut self, plant: &mut Plant, timeout: Duration) -> Result<bool, IpcError> {
        self.heard
            .wake(&self.ports, plant, &self.ctx.waiter, timeout)
    }

    /// Checked after every wait slice: whether to stop (a stop or a signal); once a wait
    /// timeout: the supervisor, and whether the robots in `missing` still exist. One
    /// whose process is not there is dropped from the barrier and taken back once a
    /// process of it says it is ready: the supervisor's word on its fate (gone, or
    /// restarted) may come later, and a fresh process may be one that has not yet made
    /// its node.
    fn check(
        &mut self,
        plant: &mut Plant,
        watch: &mut Watch,
        missing: &[u32],
    ) -> Result<bool, NodeError> {
        if self.heard.stop || self.t.termination_requested() {
            return Ok(true);
        }
        if !watch.due() {
            return Ok(false);
        }
        if !self.ctx.supervisor_alive() {
            return Err(NodeError::SupervisorGone);
        }
        let local: Vec<u32> = missing
            .iter()
            .copied()
            .filter(|id| !self.remote.contains(id))
            .collect();
        if !local.is_empty() {
            let alive = self.t.alive_nodes();
            for id in local {
                if !alive.contains(&node_names::robot(id)) {
                    tracing::debug!(
                        "robot {id}'s process is gone: not waited for, taken back once ready"
                    );
                    self.heard.take_back_once_ready(plant, id);
                }
            }
        }
        Ok(false)
    }

    /// Start-up, and every restart: a robot says it is ready once all its ports exist.
    /// A robot whose process died before (the supervisor says so) is not waited for. At
    /// start-up the supervisor's hello is waited for too, asked for again every
    /// [`WAIT_SLICE`]: only then is every death it reported known, so that a ready call
    /// is not taken for a process that is gone. Returns whether a stop came meanwhile.
    fn await_ready(
        &mut self,
        plant: &mut Plant,
        ids: &[u32],
        startup: bool,
    ) -> Result<bool, NodeError> {
        let started = Instant::now();
        let mut watch = Watch(Instant::now());
        let mut asked: Option<Instant> = None;
        loop {
            let missing = ids
                .iter()
                .copied()
                .find(|id| !self.heard.ready.contains(id) && !self.heard.dead.contains(id));
            let hello = self.heard.hello || !startup;
            if missing.is_none() && hello {
                break;
            }
            if !hello && asked.is_none_or(|t| t.elapsed() >= WAIT_SLICE) {
                self.ports.supervisor.notify(event_ids::JOINED)?;
                asked = Some(Instant::now());
            }
            self.wake(plant, WAIT_SLICE)?;
            if self.check(plant, &mut watch, &[])? {
                return Ok(true);
            }
            if started.elapsed() > STARTUP_LIMIT {
                return Err(match missing {
                    Some(id) => NodeError::NeverReady(id),
                    None => NodeError::NoHello,
                });
            }
        }
        Ok(false)
    }

    /// Real time, before tick k: every command of the last tick is in (or its deadline
    /// passed): sleeps to this tick's deadline — a plain timed sleep, which keeps to the
    /// microsecond where an event wait with a timeout can overshoot by milliseconds —
    /// then takes what came. Returns whether to stop.
    fn await_deadline(&mut self, plant: &mut Plant, k: u64) -> Result<bool, NodeError> {
        self.misses += self.clock.resync(k);
        if let Some(left) = self.clock.at(k).checked_duration_since(Instant::now()) {
            std::thread::sleep(left);
        }
        self.wake(plant, Duration::ZERO)?;
        take_commands(&self.ports, plant, &mut self.latency, true)?;
        Ok(self.heard.stop || self.t.termination_requested())
    }

    /// The start of tick k: the kills and restarts due now, then every live robot's
    /// state, and the tick event. Returns whether the states went out late (real time:
    /// past half a tick after the deadline).
    fn publish_states(&mut self, plant: &mut Plant, k: u64) -> Result<bool, IpcError> {
        for change in plant.begin_tick() {
            if let Lifecycle::Kill(id) = change {
                self.heard.ready.remove(&id);
            }
        }
        for id in self.heard.back.clone() {
            if self.heard.ready.contains(&id) {
                tracing::debug!("robot {id}'s fresh process takes part from tick {k}");
                plant.admit(id);
                self.heard.back.remove(&id);
            }
        }
        // what was asked for so far, these states answer
        self.heard.asked.clear();
        let live = |id: u32| !plant.is_gone(id) && plant.state_of(id).is_some();
        if let Some(w) = &self.ports.words {
            // before the states: a robot may complete the tick as soon as it has one
            let robots = self.ports.robots.iter().filter(|r| live(r.id)).count();
            w.expect(robots as u32);
        }
        for r in &self.ports.robots {
            if plant.is_gone(r.id) {
                continue;
            }
            if let Some(s) = plant.state_of(r.id) {
                r.state.send(s)?;
            }
        }
        match &self.ports.words {
            Some(w) => w.publish_tick(),
            None => self.ports.tick.notify(event_ids::TICK)?,
        }
        self.latency.published(k);
        Ok(self.ctx.realtime && Instant::now() > self.clock.at(k) + self.clock.dt / 2)
    }

    /// Lockstep: every live robot's command k; real time: what comes by the next
    /// deadline (a late tick, or one with a command missing, is a deadline miss).
    /// Returns whether to stop.
    fn collect_commands(
        &mut self,
        plant: &mut Plant,
        k: u64,
        late: bool,
    ) -> Result<bool, NodeError> {
        let realtime = self.ctx.realtime;
        let mut watch = Watch(Instant::now());
        loop {
            take_commands(&self.ports, plant, &mut self.latency, realtime)?;
            let missing: Vec<u32> = plant
                .robot_ids()
                .filter(|&id| !plant.is_gone(id) && !plant.has_command(id))
                .collect();
            let left = self.clock.at(k + 1).checked_duration_since(Instant::now());
            if missing.is_empty() || (realtime && left.is_none()) {
                if realtime && (late || !missing.is_empty()) {
                    self.misses += 1;
                }
                return Ok(false);
            }
            if self.heard.stop {
                return Ok(true);
            }
            match left {
                // Real time: robots do not notify their commands; sleep to the deadline,
                // then take them all. A plain sleep keeps to the microsecond; an event
                // wait's timeout is a socket timeout, counted in kernel ticks (4 ms here).
                Some(left) if realtime => {
                    std::thread::sleep(left.min(WAIT_SLICE));
                    self.wake(plant, Duration::ZERO)?;
                }
                _ => {
                    self.wake(plant, WAIT_SLICE)?;
                }
            }
            if self.check(plant, &mut watch, &missing)? {
                return Ok(true);
            }
            self.answer_asked(plant, &missing)?;
        }
    }

    /// Sends its state again to every robot in `missing` that said it is ready after
    /// this tick's states went out (it never had its state; a robot takes each tick's
    /// state once, so a copy that crossed its own is ignored).
    fn answer_asked(&mut self, plant: &Plant, missing: &[u32]) -> Result<(), IpcError> {
        for id in std::mem::take(&mut self.heard.asked) {
            let port = self.ports.robots.iter().find(|r| r.id == id);
            if let (true, Some(r), Some(s)) = (missing.contains(&id), port, plant.state_of(id)) {
                tracing::debug!(
                    "robot {id} is still waiting for its state of tick {}: sent again",
                    s.tick
                );
                r.state.send(s)?;
            }
        }
        Ok(())
    }

    /// Tick k's record for the supervisor, within the record's window: the last tick's
    /// record always goes (real time waits for room for it); in lockstep every record
    /// does. Returns whether to stop.
    fn record(&mut self, plant: &mut Plant, k: u64, last: bool) -> Result<bool, NodeError> {
        plant.telemetry_into(&mut self.record);
        let head = &mut self.record.head;
        head.deadline_misses = self.misses;
        head.stalls = self.clock.stalls;
        head.published_ns = shared_types::transport::monotonic_ns();
        // percentiles walk the histogram: refreshed now and then, and on the last tick
        if k.is_multiple_of(128) || last {
            self.latency.refresh();
        }
        self.latency.fill(head);
        if self.make_room(plant, last || !self.ctx.realtime)? {
            return Ok(true);
        }
        if self.heard.in_flight.len() < RECORD_WINDOW as usize {
            self.ports.telemetry.send_record(&self.record)?;
            self.heard.in_flight.push_back(k);
        }
        Ok(false)
    }

    /// The supervisor's barrier after tick k, if one is due: kills at k, restarts at
    /// k + 1 — waits for the release, then for the restarted robots. Returns whether to
    /// stop.
    fn barrier(&mut self, plant: &mut Plant, k: u64) -> Result<bool, NodeError> {
        if !plant.barrier_after(k) {
            return Ok(false);
        }
        tracing::debug!("at a barrier: waiting for the supervisor");
        self.ports.supervisor.notify(event_ids::BARRIER)?;
        let mut watch = Watch(Instant::now());
        while self.heard.released != Some(k) {
            self.wake(plant, WAIT_SLICE)?;
            if self.check(plant, &mut watch, &[])? {
                return Ok(true);
            }
        }
        let restarts: Vec<u32> = plant
            .lifecycle_at(k + 1)
            .filter_map(|l| match l {
                Lifecycle::Restart(id) => Some(id),
                Lifecycle::Kill(_) => None,
            })
            .collect();
        self.await_ready(plant, &restarts, false)
    }

    /// Room in the record's window for the next record: records sent and not yet
    /// acknowledged stay under [`RECORD_WINDOW`]. Past half the window the supervisor is
    /// asked to drain now; with the window full the plant waits for it if `wait`
    /// (lockstep), else the record is dropped (real time: the recorder counts the row
    /// lost). Returns whether a stop came meanwhile.
    fn make_room(&mut self, plant: &mut Plant, wait: bool) -> Result<bool, NodeError> {
        let half = RECORD_WINDOW as usize / 2;
        if self.heard.in_flight.len() < half {
            return Ok(false);
        }
        self.heard.take_acks(&self.ports)?;
        let mut watch = Watch(Instant::now());
        while self.heard.in_flight.len() >= half {
            self.heard.hint(&self.ports)?;
            if self.heard.in_flight.len() < RECORD_WINDOW as usize || !wait {
                break;
            }
            self.wake(plant, WAIT_SLICE)?;
            if self.check(plant, &mut watch, &[])? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// After the last tick: waits until the supervisor has recorded every row (real
    /// time: for at most [`LAST_ROWS_LIMIT`]).
    fn await_last_rows(&mut self, plant: &mut Plant, ticks: u64) -> Result<Outcome, NodeError> {
        let started = Instant::now();
        let mut watch = Watch(Instant::now());
        self.heard.take_acks(&self.ports)?;
        while self.heard.acked < ticks {
            if self.ctx.realtime && started.elapsed() > LAST_ROWS_LIMIT {
                break;
            }
            self.heard.hint(&self.ports)?;
            self.wake(plant, WAIT_SLICE)?;
            if self.check(plant, &mut watch, &[])? {
                return Ok(Outcome::Stopped);
            }
        }
        Ok(Outcome::Finished)
    }
}

fn run_ticks(
    scenario: &Scenario,
    t: &Transport,
    ctx: &RunContext,
    plant: &mut Plant,
) -> Result<Outcome, NodeError> {
    let mut node = Node::open(scenario, t, ctx, plant)?;
    let all: Vec<u32> = plant.robot_ids().collect();
    if node.await_ready(plant, &all, true)? {
        return Ok(Outcome::Stopped);
    }
    node.ports.supervisor.notify(event_ids::STARTED)?;
    tracing::debug!("every robot is ready: ticking");

    // the clock: lockstep waits for every command; real time keeps the wall clock's
    // deadlines, start + k·dt, and applies what has come when a deadline passes
    if ctx.realtime {
        plant.accept_late_commands();
    }
    node.clock = Deadlines::new(node.clock.dt);
    for _ in 0..scenario.ticks() {
        let k = plant.tick();
        if ctx.realtime && node.await_deadline(plant, k)? {
            return Ok(Outcome::Stopped);
        }
        let late = node.publish_states(plant, k)?;
        if node.collect_commands(plant, k, late)? {
            return Ok(Outcome::Stopped);
        }
        let last = k + 1 == scenario.ticks();
        if node.record(plant, k, last)? || node.barrier(plant, k)? {
            return Ok(Outcome::Stopped);
        }
        plant.advance();
    }
    node.ports.supervisor.notify(event_ids::DONE)?;
    // nobody leaves before the last row is recorded: a process gone before the
    // supervisor took its samples would take them along
    node.await_last_rows(plant, scenario.ticks())
}

/// The wall-clock deadlines of a real-time run: tick k is due at `epoch + k·dt`, and the
/// epoch moves on after a stall.
struct Deadlines {
    epoch: Instant,
    dt: Duration,
    /// Times the deadlines were re-anchored.
    stalls: u32,
}

impl Deadlines {
    fn new(dt: Duration) -> Self {
        Self {
            epoch: Instant::now(),
            dt,
            stalls: 0,
        }
    }

    fn at(&self, k: u64) -> Instant {
        self.epoch + self.dt.mul_f64(k as f64)
    }

    /// Before tick k: if the plant is more than [`stall_gap`] behind, tick k is due now
    /// (the ticks in between are not run back to back on stale commands: simulated time
    /// waited with the plant). Returns the deadlines skipped, which count as misses.
    fn resync(&mut self, k: u64) -> u64 {
        let now = Instant::now();
        let Some(behind) = now.checked_duration_since(self.at(k)) else {
            return 0;
        };
        if behind <= stall_gap(self.dt) {
            return 0;
        }
        self.epoch += behind;
        self.stalls += 1;
        (behind.as_secs_f64() / self.dt.as_secs_f64()) as u64
    }
}
