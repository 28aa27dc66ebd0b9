//! The plant process: [`Plant`] wired to iceoryx2, and the clock of a lockstep run
//! (SPEC §13). The only module of this crate that talks to the transport.
//!
//! Ports: publishes `state/i` for every robot and `telemetry/plant`; subscribes `cmd/i`
//! and `control`; notifies the tick event and the supervisor event; listens on the cmd
//! event. Tick k: publish every state k and the telemetry, notify the tick, block on the
//! cmd event until every live robot's command k is in, integrate, repeat. Every wait
//! has a timeout after which the plant checks that the robots it waits for, and the
//! supervisor, are still alive: a slow process is waited for, a dead one is reported.

use crate::plant::{Plant, PlantError};
use shared_types::messages::{
    control_kind, ControlMessage, PlantState, PlantTelemetry, VelocityCommand,
};
use shared_types::scenario::Scenario;
use shared_types::services::{self, event_ids, node_names, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, Pub, Qos, Sub, Transport, WAIT_TIMEOUT,
};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// How long the robots have to start up and say they are ready.
pub const STARTUP_LIMIT: Duration = Duration::from_secs(60);

/// How the plant process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Every tick ran.
    Finished,
    /// The supervisor asked it to stop, or a signal did.
    Stopped,
}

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
    /// A robot's process is gone while the plant waited for its command.
    #[error("robot {robot} is gone at tick {tick}")]
    RobotGone {
        /// Which robot.
        robot: u32,
        /// The tick the plant was waiting on.
        tick: u64,
    },
    /// The supervisor that started this process is gone.
    #[error("the supervisor is gone")]
    SupervisorGone,
}

struct RobotPorts {
    id: u32,
    state: Pub<PlantState>,
    state_name: String,
    cmd: Sub<VelocityCommand>,
    cmd_name: String,
}

struct Ports {
    robots: Vec<RobotPorts>,
    telemetry: Pub<PlantTelemetry>,
    telemetry_name: String,
    tick: Notify,
    tick_name: String,
    cmd_event: Listen,
    cmd_event_name: String,
    supervisor: Notify,
    supervisor_name: String,
    control: Sub<ControlMessage>,
    control_name: String,
}

impl Ports {
    fn open(t: &Transport, prefix: &RunPrefix, plant: &Plant) -> Result<Self, IpcError> {
        let mut robots = Vec::new();
        for id in plant.robot_ids() {
            let state_name = services::state(prefix, id);
            let cmd_name = services::cmd(prefix, id);
            robots.push(RobotPorts {
                id,
                state: t.publisher(&state_name, Qos::STATE)?,
                cmd: t.subscriber(&cmd_name, Qos::CMD)?,
                state_name,
                cmd_name,
            });
        }
        let telemetry_name = services::plant_telemetry(prefix);
        let tick_name = services::tick_event(prefix);
        let cmd_event_name = services::cmd_event(prefix);
        let supervisor_name = services::supervisor_event(prefix);
        let control_name = services::control(prefix);
        Ok(Self {
            robots,
            telemetry: t.publisher(&telemetry_name, Qos::TELEMETRY)?,
            tick: t.notifier(&tick_name)?,
            cmd_event: t.listener(&cmd_event_name)?,
            supervisor: t.notifier(&supervisor_name)?,
            control: t.subscriber(&control_name, Qos::CONTROL)?,
            telemetry_name,
            tick_name,
            cmd_event_name,
            supervisor_name,
            control_name,
        })
    }

    fn stop_requested(&self) -> Result<bool, IpcError> {
        let mut stop = false;
        transport::drain(&self.control, &self.control_name, |m| {
            stop |= m.kind == control_kind::STOP;
        })?;
        Ok(stop)
    }
}

/// Runs the plant of `scenario` in the run `prefix` to the scenario's last tick.
pub fn run(
    scenario: &Scenario,
    prefix: &RunPrefix,
    supervisor_pid: Option<u32>,
) -> Result<Outcome, NodeError> {
    let mut plant = Plant::new(scenario)?;
    let t = Transport::join(prefix, node_names::PLANT, true)?;
    let ports = Ports::open(&t, prefix, &plant)?;
    let supervisor_alive =
        || supervisor_pid.is_none_or(|pid| std::os::unix::process::parent_id() == pid);

    // Start-up: every robot says it is ready once all its ports exist.
    let mut waiting: BTreeSet<u32> = plant.robot_ids().collect();
    let started = Instant::now();
    while !waiting.is_empty() {
        transport::wait_ids(
            &ports.cmd_event,
            WAIT_TIMEOUT,
            &ports.cmd_event_name,
            |id| {
                if let Some(robot) = event_ids::ready_robot(id) {
                    waiting.remove(&robot);
                }
            },
        )?;
        if ports.stop_requested()? || t.termination_requested() {
            return Ok(Outcome::Stopped);
        }
        if !supervisor_alive() {
            return Err(NodeError::SupervisorGone);
        }
        if started.elapsed() > STARTUP_LIMIT {
            let first = waiting.iter().next().copied().unwrap_or(0);
            return Err(NodeError::NeverReady(first));
        }
    }

    for _ in 0..scenario.ticks() {
        let k = plant.tick();
        for r in &ports.robots {
            if let Some(s) = plant.state_of(r.id) {
                transport::send(&r.state, s, &r.state_name)?;
            }
        }
        transport::send(&ports.telemetry, plant.telemetry(), &ports.telemetry_name)?;
        transport::notify(&ports.tick, event_ids::TICK, &ports.tick_name)?;

        let mut last_seen = Instant::now();
        loop {
            for r in &ports.robots {
                transport::drain(&r.cmd, &r.cmd_name, |c| {
                    // refused commands are counted by the plant
                    let _ = plant.command(&c);
                })?;
            }
            let missing: Vec<u32> = plant
                .robot_ids()
                .filter(|&id| !plant.is_gone(id) && !plant.has_command(id))
                .collect();
            if missing.is_empty() {
                break;
            }
            if transport::wait(&ports.cmd_event, WAIT_TIMEOUT, &ports.cmd_event_name)? {
                last_seen = Instant::now();
                continue;
            }
            if last_seen.elapsed() < WAIT_TIMEOUT {
                continue;
            }
            last_seen = Instant::now();
            if ports.stop_requested()? || t.termination_requested() {
                return Ok(Outcome::Stopped);
            }
            if !supervisor_alive() {
                return Err(NodeError::SupervisorGone);
            }
            for id in missing {
                if !t.node_alive(&node_names::robot(id)) {
                    return Err(NodeError::RobotGone { robot: id, tick: k });
                }
            }
        }
        plant.advance();
    }
    transport::notify(&ports.supervisor, event_ids::DONE, &ports.supervisor_name)?;
    Ok(Outcome::Finished)
}
