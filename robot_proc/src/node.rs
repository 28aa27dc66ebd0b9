//! The robot process: [`Robot`] wired to iceoryx2. The only module of this crate that
//! talks to the transport.
//!
//! Ports (model.md §13): subscribes `state/i`, `peer/j` of every neighbour j and `control`;
//! publishes `cmd/i`, `peer/i` and `telemetry/robot/i`; listens on the tick event and
//! notifies the cmd event. Lockstep tick k: block on the tick event until state k is
//! there, take the neighbours' messages, step, publish peer k, telemetry k, then cmd k
//! (so a neighbour's message of tick k is in place before the plant can start k + 1).
//! Every wait has a timeout after which the process checks that the plant, and the
//! supervisor that started it, are still alive.

use crate::robot::{Robot, RobotError};
pub use shared_types::child::Outcome;
use shared_types::child::RunContext;
use shared_types::messages::{
    ControlKind, ControlMessage, PeerMessage, PlantState, RecordAck, RobotTelemetry,
    VelocityCommand,
};
use shared_types::scenario::Scenario;
use shared_types::services::{self, event_ids, node_names, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, Pub, Qos, Sub, Transport, WAIT_SLICE, WAIT_TIMEOUT,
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

struct Ports {
    name_state: String,
    state: Sub<PlantState>,
    cmd: Pub<VelocityCommand>,
    name_cmd: String,
    peer: Pub<PeerMessage>,
    name_peer: String,
    neighbours: Vec<(u32, String, Sub<PeerMessage>)>,
    telemetry: Pub<RobotTelemetry>,
    name_telemetry: String,
    control: Sub<ControlMessage>,
    name_control: String,
    tick: Listen,
    name_tick: String,
    cmd_event: Notify,
    name_cmd_event: String,
    ack: Sub<RecordAck>,
    name_ack: String,
}

impl Ports {
    fn open(
        t: &Transport,
        prefix: &RunPrefix,
        scenario: &Scenario,
        id: u32,
        realtime: bool,
    ) -> Result<Self, IpcError> {
        let name_state = services::state(prefix, id);
        let name_peer = services::peer(prefix, id);
        let name_cmd = services::cmd(prefix, id);
        let name_telemetry = services::robot_telemetry(prefix, id);
        let name_control = services::control(prefix);
        let name_tick = services::tick_event(prefix);
        let name_cmd_event = services::cmd_event(prefix);
        let name_ack = services::record_ack(prefix);
        let qos = Qos::peer(scenario.max_neighbours());
        let mut neighbours = Vec::new();
        for j in scenario.neighbours(id) {
            let name = services::peer(prefix, j);
            let sub = t.subscriber::<PeerMessage>(&name, qos)?;
            neighbours.push((j, name, sub));
        }
        Ok(Self {
            state: t.subscriber(&name_state, Qos::STATE)?,
            peer: t.publisher(&name_peer, qos)?,
            // real time: a supervisor that lags never holds the robot up (the recorder
            // counts what it missed); lockstep never fills the buffer (the plant's
            // record window)
            telemetry: if realtime {
                t.publisher_dropping(&name_telemetry, Qos::TELEMETRY)?
            } else {
                t.publisher(&name_telemetry, Qos::TELEMETRY)?
            },
            ack: t.subscriber(&name_ack, Qos::ACK)?,
            control: t.subscriber(&name_control, Qos::CONTROL)?,
            tick: t.listener(&name_tick)?,
            cmd_event: t.notifier(&name_cmd_event)?,
            // the command publisher last: once it exists, every other port does
            cmd: t.publisher(&name_cmd, Qos::CMD)?,
            neighbours,
            name_state,
            name_cmd,
            name_peer,
            name_telemetry,
            name_control,
            name_tick,
            name_cmd_event,
            name_ack,
        })
    }

    /// Whether the supervisor asked everyone to stop.
    fn stop_requested(&self) -> Result<bool, IpcError> {
        let mut stop = false;
        transport::drain(&self.control, &self.name_control, |m| {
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

fn run_ticks(
    scenario: &Scenario,
    t: &Transport,
    ctx: &RunContext,
    robot: &mut Robot,
) -> Result<Outcome, NodeError> {
    let id = robot.id();
    let ports = Ports::open(t, &ctx.prefix, scenario, id, ctx.realtime)?;
    let last_tick = scenario.ticks().saturating_sub(1);
    let supervisor_alive = || ctx.supervisor_alive();
    // On a host without the plant its node is in another iceoryx2 domain: the bridge and
    // the host agent stand for it (the agent stops this process when the run ends).
    let plant_here = ctx.plant_here(scenario);
    // Across hosts the bridge forwards what this robot publishes when woken by the cmd
    // event, so the event is owed in real time too.
    let notify_cmd = !ctx.realtime || scenario.placement.is_some();

    // Until the plant sends our first state it may not have heard that we are ready:
    // say it again on every short wait (a notification without a listener is lost).
    let mut first = true;
    let mut last_check = Instant::now();
    loop {
        if t.termination_requested() {
            return Ok(Outcome::Stopped);
        }
        if first {
            transport::notify(
                &ports.cmd_event,
                event_ids::ready(id),
                &ports.name_cmd_event,
            )?;
        }
        let mut state: Option<PlantState> = None;
        transport::drain(&ports.state, &ports.name_state, |s| state = Some(s))?;
        let Some(state) = state else {
            if ports.stop_requested()? {
                return Ok(Outcome::Stopped);
            }
            let timeout = if first {
                Duration::from_millis(20)
            } else {
                WAIT_SLICE
            };
            ctx.waiter.wait(
                &ports.tick,
                timeout,
                &ports.name_tick,
                || ports.state.has_samples().unwrap_or(true),
                |_| {},
            )?;
            if last_check.elapsed() >= WAIT_TIMEOUT {
                last_check = Instant::now();
                if !supervisor_alive() {
                    return Err(NodeError::SupervisorGone(id));
                }
                if plant_here && !t.node_alive(node_names::PLANT) {
                    return Err(NodeError::PlantGone(id));
                }
            }
            continue;
        };
        first = false;
        // a state is news from the plant: the peers need a look only after a silence
        last_check = Instant::now();
        let k = state.tick;
        for (_, name, sub) in &ports.neighbours {
            transport::drain(sub, name, |m| {
                // refused messages are counted by the robot's inbox
                let _ = robot.accept(m, k);
            })?;
        }
        let out = robot.step(&state);
        if let Some(peer) = out.peer {
            transport::send(&ports.peer, peer, &ports.name_peer)?;
        }
        transport::send(&ports.telemetry, out.telemetry, &ports.name_telemetry)?;
        let cmd = VelocityCommand {
            sent_ns: transport::monotonic_ns(),
            ..out.cmd
        };
        transport::send(&ports.cmd, cmd, &ports.name_cmd)?;
        // in lockstep the plant waits for this; in real time it takes what has come at
        // its deadline, so no wake-up is owed (but to a bridge)
        if notify_cmd {
            transport::notify(&ports.cmd_event, event_ids::cmd(id), &ports.name_cmd_event)?;
        }
        if k >= last_tick {
            return await_last_rows(&ports, t, ctx, scenario.ticks(), plant_here, id);
        }
    }
}

/// After the last tick: stays until the supervisor has recorded every row (its samples
/// would go with this process otherwise) — bounded by the supervisor's life, a stop, and
/// in real time by two seconds. A robot on a host without the plant leaves at once (its
/// telemetry crosses through the bridge, which the host agent keeps until the end).
fn await_last_rows(
    ports: &Ports,
    t: &Transport,
    ctx: &RunContext,
    ticks: u64,
    plant_here: bool,
    id: u32,
) -> Result<Outcome, NodeError> {
    if !plant_here {
        return Ok(Outcome::Finished);
    }
    let started = Instant::now();
    let mut last_check = Instant::now();
    let mut acked = 0;
    loop {
        transport::drain(&ports.ack, &ports.name_ack, |a| acked = acked.max(a.rows))?;
        // a signal now is still one (the supervisor reports the process ended by it);
        // a stop request or the end of the wait is the run's normal end
        if t.termination_requested() {
            return Ok(Outcome::Stopped);
        }
        if acked >= ticks
            || ports.stop_requested()?
            || (ctx.realtime && started.elapsed() > Duration::from_secs(2))
        {
            return Ok(Outcome::Finished);
        }
        transport::wait(&ports.tick, WAIT_SLICE, &ports.name_tick)?;
        if last_check.elapsed() >= WAIT_TIMEOUT {
            last_check = Instant::now();
            if !ctx.supervisor_alive() {
                return Err(NodeError::SupervisorGone(id));
            }
        }
    }
}
