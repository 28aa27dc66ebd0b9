//! The robot process: [`Robot`] wired to iceoryx2. The only module of this crate that
//! talks to the transport.
//!
//! Ports (model.md §13): subscribes `state/i`, `peer/j` of every neighbour j and `control`;
//! publishes `cmd/i`, `peer/i` and `telemetry/robot/i`; listens on the tick event and
//! notifies the cmd event. Lockstep tick k: block on the tick event until state k is
//! there, take the neighbours' messages, step, publish peer k, telemetry k, then cmd k
//! (so a neighbour's message of tick k is in place before the plant can start k + 1).
//! Every wait has a timeout after which the process checks that the plant, and the
//! supervisor that started it, are still alive. On one host the tick event and the
//! command notifications are the run's wake-up words instead ([`shared_types::lockstep`]).

use crate::robot::{Robot, RobotError};
pub use shared_types::child::Outcome;
use shared_types::child::RunContext;
use shared_types::lockstep::Words;
use shared_types::messages::{
    ControlKind, ControlMessage, PeerEntry, PeerHeader, PlantState, RecordAck, VelocityCommand,
};
use shared_types::scenario::Scenario;
use shared_types::services::{self, event_ids, node_names, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, PeerPub, PeerSub, Pub, Qos, Sub, TelemetryPub, Transport,
    WhenFull, WAIT_SLICE, WAIT_TIMEOUT,
};
use std::time::{Duration, Instant};

/// What ends a robot process with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The transport failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The scenario has no such robot.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// The plant's node is gone: nothing will drive this robot any more.
    #[error("robot {0}: the plant process is gone")]
    PlantGone(u32),
    /// The supervisor that started this process is gone.
    #[error("robot {0}: the supervisor is gone")]
    SupervisorGone(u32),
}

/// The robot's ports; each knows its service's name for the errors it reports.
struct Ports {
    state: Sub<PlantState>,
    cmd: Pub<VelocityCommand>,
    /// The robot's peer messages, in shared memory sized to its neighbourhood.
    peer: PeerPub,
    /// Each neighbour's peer messages.
    neighbours: Vec<PeerSub>,
    /// The robot's telemetry, in shared memory sized to the links it hears.
    telemetry: TelemetryPub,
    control: Sub<ControlMessage>,
    tick: Listen,
    cmd_event: Notify,
    ack: Sub<RecordAck>,
    /// On one host: the run's wake-up words (the plant's tick, its doorbell), in place
    /// of the tick event and the command notifications.
    words: Option<Words>,
}

impl Ports {
    fn open(
        t: &Transport,
        prefix: &RunPrefix,
        scenario: &Scenario,
        id: u32,
        realtime: bool,
    ) -> Result<Self, IpcError> {
        let qos = Qos::peer(scenario.max_neighbours());
        let neighbours = scenario
            .neighbours(id)
            .into_iter()
            .map(|j| t.sliced_subscriber::<PeerHeader, PeerEntry>(&services::peer(prefix, j), qos))
            .collect::<Result<_, _>>()?;
        let telemetry = services::robot_telemetry(prefix, id);
        let links = scenario.neighbours(id).len();
        Ok(Self {
            state: t.subscriber(&services::state(prefix, id), Qos::STATE)?,
            peer: t.sliced_publisher(
                &services::peer(prefix, id),
                qos,
                scenario.peer_entries(id),
                WhenFull::Wait,
            )?,
            // real time: a supervisor that lags never holds the robot up (the recorder
            // counts what it missed); lockstep never fills the buffer (the plant's
            // record window)
            telemetry: t.sliced_publisher(
                &telemetry,
                Qos::TELEMETRY,
                links,
                if realtime {
                    WhenFull::Drop
                } else {
                    WhenFull::Wait
                },
            )?,
            ack: t.subscriber(&services::record_ack(prefix), Qos::ACK)?,
            control: t.subscriber(&services::control(prefix), Qos::CONTROL)?,
            words: transport::open_words(prefix)?,
            tick: t.listener(&services::tick_event(prefix))?,
            cmd_event: t.notifier(&services::cmd_event(prefix))?,
            // the command publisher last: once it exists, every other port does
            cmd: t.publisher(&services::cmd(prefix, id), Qos::CMD)?,
            neighbours,
        })
    }

    /// Whether the supervisor asked everyone to stop.
    fn stop_requested(&self) -> Result<bool, IpcError> {
        let mut stop = false;
        self.control.drain(|m| {
            // the other kinds are for the plant
            stop |= m.kind() == Ok(ControlKind::Stop);
        })?;
        Ok(stop)
    }
}

/// Runs robot `id` of `scenario` in the run `ctx` until the scenario's last tick.
pub fn run(scenario: &Scenario, ctx: &RunContext, id: u32) -> Result<Outcome, NodeError> {
    let mut robot = Robot::new(scenario, id)?;
    let t = Transport::join(&ctx.prefix, &node_names::robot(id), true)?;
    let outcome = run_ticks(scenario, &t, ctx, &mut robot);
    transport::leave(t, &ctx.prefix, ctx.run_dir.as_deref());
    outcome
}

/// One robot process on the transport: its ports and what it knows of the run.
struct Node<'a> {
    t: &'a Transport,
    ctx: &'a RunContext,
    ports: Ports,
    id: u32,
    /// On a host without the plant its node is in another iceoryx2 domain: the bridge
    /// and the host agent stand for it (the agent stops this process when the run ends).
    plant_here: bool,
    /// Whether a command is announced on the cmd event: in lockstep the plant waits for
    /// it; across hosts the bridge forwards what this robot publishes when woken by it,
    /// in real time too.
    notify_cmd: bool,
    /// The scenario's last tick.
    last_tick: u64,
}

/// Lockstep: every this many ticks, and at the last, a robot reads each neighbour's
/// samples to the end, whatever it found first (see [`Node::step`]): often enough that
/// a second publisher's samples are read before its buffer overwrites them.
const FULL_LOOK_EVERY: u64 = (transport::PEER_BUFFER / 4) as u64;

impl Node<'_> {
    /// Tells the plant that this process's ports exist.
    fn say_ready(&self) -> Result<(), IpcError> {
        self.ports.cmd_event.notify(event_ids::ready(self.id))?;
        if let Some(w) = &self.ports.words {
            w.ring_news();
        }
        Ok(())
    }

    /// The newest state the plant sent, if one came.
    fn take_state(&self) -> Result<Option<PlantState>, IpcError> {
        let mut state = None;
        self.ports.state.drain(|s| state = Some(s))?;
        Ok(state)
    }

    /// Waits a while for the next state (briefly until the first, which says the plant
    /// heard our ready call); once a [`WAIT_TIMEOUT`] of silence, checks that the
    /// supervisor and the plant are still alive.
    fn wait_for_state(&self, first: bool, last_check: &mut Instant) -> Result<(), NodeError> {
        let timeout = if first {
            Duration::from_millis(20)
        } else {
            WAIT_SLICE
        };
        let state = &self.ports.state;
        match &self.ports.words {
            Some(w) => {
                let seen = w.tick().load(std::sync::atomic::Ordering::Acquire);
                self.ctx
                    .waiter
                    .wait_word(w.tick(), seen, timeout, || state.may_have_samples());
            }
            None => {
                self.ctx.waiter.wait(
                    &self.ports.tick,
                    timeout,
                    || state.may_have_samples(),
                    |_| {},
                )?;
            }
        }
        if last_check.elapsed() >= WAIT_TIMEOUT {
            *last_check = Instant::now();
            if !self.ctx.supervisor_alive() {
                return Err(NodeError::SupervisorGone(self.id));
            }
            if self.plant_here && !self.t.node_alive(node_names::PLANT) {
                return Err(NodeError::PlantGone(self.id));
            }
            // A silence this long with the plant alive: the run is stalled, or the plant
            // has taken this process for gone — a restarted one whose first state went
            // out before the plant heard of the restart, or one whose node it looked
            // for too early. Saying ready again lets the plant take it back; to a plant
            // that waits for it, it is a question the plant answers with the state
            // again, which a robot takes once.
            if !first {
                self.say_ready()?;
            }
        }
        Ok(())
    }

    /// Tick `state.tick`: takes the neighbours' messages, steps, and publishes the peer
    /// message, the telemetry, then the command (so a neighbour's message of tick k is
    /// in place before the plant can start k + 1).
    fn step(&self, robot: &mut Robot, state: &PlantState) -> Result<(), IpcError> {
        let k = state.tick;
        // Lockstep: each neighbour's message of k − 1 is in before the plant starts k,
        // so a look that reaches it (an accepted message of k − 1 or later) has what
        // this tick needs, and one of k that came early waits for the next look. A
        // refused message never ends a look. But a subscriber reads its publishers in a
        // fixed order, each time from the first: samples of a second publisher on the
        // service (someone else's, sent as the neighbour) would wait behind a neighbour
        // that is always a tick ahead, so every FULL_LOOK_EVERY ticks, and at the last
        // one, the look reads to the end. Real time takes whatever is there.
        let full = self.ctx.realtime || k.is_multiple_of(FULL_LOOK_EVERY) || k >= self.last_tick;
        let wanted = k.checked_sub(1).filter(|_| !full);
        for sub in &self.ports.neighbours {
            // read in place; refused messages are counted by the robot's inbox
            sub.take_peers_until(|m| {
                let tick = m.header.tick;
                robot.accept(m, k).is_ok() && wanted.is_some_and(|w| tick >= w)
            })?;
        }
        let out = robot.step(state);
        if let Some(peer) = &out.peer {
            self.ports.peer.send_peer(&peer.view())?;
        }
        self.ports.telemetry.send_telemetry(&out.telemetry)?;
        self.ports.cmd.send(VelocityCommand {
            sent_ns: transport::monotonic_ns(),
            ..out.cmd
        })?;
        robot.recycle(out);
        // in lockstep the plant waits for this; in real time it takes what has come at
        // its deadline, so no wake-up is owed (but to a bridge)
        if self.notify_cmd {
            match &self.ports.words {
                Some(w) => w.command_done(),
                None => self.ports.cmd_event.notify(event_ids::cmd(self.id))?,
            }
        }
        Ok(())
    }
}

fn run_ticks(
    scenario: &Scenario,
    t: &Transport,
    ctx: &RunContext,
    robot: &mut Robot,
) -> Result<Outcome, NodeError> {
    let id = robot.id();
    let node = Node {
        t,
        ctx,
        ports: Ports::open(t, &ctx.prefix, scenario, id, ctx.realtime)?,
        id,
        plant_here: ctx.plant_here(scenario),
        notify_cmd: !ctx.realtime || scenario.placement.is_some(),
        last_tick: scenario.ticks().saturating_sub(1),
    };
    let last_tick = node.last_tick;
    // Until the plant sends our first state it may not have heard that we are ready:
    // say it again on every short wait (a notification without a listener is lost).
    let mut first = true;
    let mut last_check = Instant::now();
    // each tick's state is taken once (the plant sends it again to a robot that still
    // says it is ready, and a copy may cross the first)
    let mut stepped: Option<u64> = None;
    loop {
        if t.termination_requested() {
            return Ok(Outcome::Stopped);
        }
        let Some(state) = node.take_state()? else {
            // (only while no state is there: a call after the state went out would have
            // the plant send it again)
            if first {
                node.say_ready()?;
            }
            if node.ports.stop_requested()? {
                return Ok(Outcome::Stopped);
            }
            node.wait_for_state(first, &mut last_check)?;
            continue;
        };
        first = false;
        // a state is news from the plant: the peers need a look only after a silence
        last_check = Instant::now();
        if stepped.is_some_and(|k| state.tick <= k) {
            continue;
        }
        stepped = Some(state.tick);
        node.step(robot, &state)?;
        if state.tick >= last_tick {
            return await_last_rows(&node, scenario.ticks());
        }
    }
}

/// After the last tick: stays until the supervisor has recorded every row (its samples
/// would go with this process otherwise) — bounded by the supervisor's life, a stop, and
/// in real time by two seconds. A robot on a host without the plant leaves at once (its
/// telemetry crosses through the bridge, which the host agent keeps until the end).
fn await_last_rows(node: &Node<'_>, ticks: u64) -> Result<Outcome, NodeError> {
    let (ports, ctx) = (&node.ports, node.ctx);
    if !node.plant_here {
        return Ok(Outcome::Finished);
    }
    let started = Instant::now();
    let mut last_check = Instant::now();
    let mut acked = 0;
    loop {
        ports.ack.drain(|a| acked = acked.max(a.rows))?;
        // a signal now is still one (the supervisor reports the process ended by it);
        // a stop request or the end of the wait is the run's normal end
        if node.t.termination_requested() {
            return Ok(Outcome::Stopped);
        }
        if acked >= ticks
            || ports.stop_requested()?
            || (ctx.realtime && started.elapsed() > Duration::from_secs(2))
        {
            return Ok(Outcome::Finished);
        }
        ports.tick.wait(WAIT_SLICE)?;
        if last_check.elapsed() >= WAIT_TIMEOUT {
            last_check = Instant::now();
            if !ctx.supervisor_alive() {
                return Err(NodeError::SupervisorGone(node.id));
            }
        }
    }
}
