//! The supervisor's iceoryx2 ports. The only module of this crate that talks to the
//! transport.
//!
//! The supervisor subscribes every process's telemetry (created before any child starts,
//! so nothing is published before it listens), publishes `control`, and listens on the
//! supervisor event. It never takes part in control: telemetry is for the record only.

use crate::running::record::TelemetrySink;
use shared_types::messages::{
    BridgeStatus, ControlKind, ControlMessage, PeerMessage, PlantState, PlantTelemetry, RecordAck,
    RobotTelemetry, VelocityCommand,
};
use shared_types::services::{self, event_ids, node_names, RunPrefix};
use shared_types::transport::{self, IpcError, Listen, Notify, Pub, Qos, Sub, Transport};
use std::time::Duration;

/// The supervisor's side of a run.
pub struct SupervisorNode {
    transport: Transport,
    plant: Sub<PlantTelemetry>,
    plant_name: String,
    robots: Vec<(String, Sub<RobotTelemetry>)>,
    control: Pub<ControlMessage>,
    control_name: String,
    plant_event: Notify,
    plant_event_name: String,
    wake: Listen,
    wake_name: String,
    bridge: Option<(String, Sub<BridgeStatus>)>,
    ack: Pub<RecordAck>,
    ack_name: String,
    tick_event: Notify,
    tick_event_name: String,
    /// Every other service of the run, created here before any child starts.
    _services: Vec<transport::ServiceHandle>,
}

/// Telemetry could not be taken: the transport failed or the record could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DrainError {
    /// The transport failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Writing the record failed.
    #[error("cannot record telemetry: {0}")]
    Record(#[from] std::io::Error),
}

impl SupervisorNode {
    /// Joins run `prefix`, creates every service of the run's robots `ids` (so no
    /// child ever creates one: see [`Transport::hold_service`]) and opens the
    /// supervisor's ports (and the bridge's status across hosts).
    pub fn open(
        prefix: &RunPrefix,
        ids: &[u32],
        max_neighbours: usize,
        bridge: bool,
    ) -> Result<Self, IpcError> {
        let transport = Transport::join(prefix, node_names::SUPERVISOR, false)?;
        let mut held = Vec::new();
        for &id in ids {
            held.push(
                transport.hold_service::<PlantState>(&services::state(prefix, id), Qos::STATE)?,
            );
            held.push(
                transport.hold_service::<VelocityCommand>(&services::cmd(prefix, id), Qos::CMD)?,
            );
            held.push(transport.hold_service::<PeerMessage>(
                &services::peer(prefix, id),
                Qos::peer(max_neighbours),
            )?);
        }
        let plant_name = services::plant_telemetry(prefix);
        let control_name = services::control(prefix);
        let wake_name = services::supervisor_event(prefix);
        let plant_event_name = services::cmd_event(prefix);
        let ack_name = services::record_ack(prefix);
        let tick_event_name = services::tick_event(prefix);
        let mut robots = Vec::new();
        for &id in ids {
            let name = services::robot_telemetry(prefix, id);
            let sub = transport.subscriber(&name, Qos::TELEMETRY)?;
            robots.push((name, sub));
        }
        let bridge = if bridge {
            let name = services::bridge_status(prefix);
            let sub = transport.subscriber(&name, Qos::STATUS)?;
            Some((name, sub))
        } else {
            None
        };
        Ok(Self {
            bridge,
            ack: transport.publisher(&ack_name, Qos::ACK)?,
            ack_name,
            tick_event: transport.notifier(&tick_event_name)?,
            tick_event_name,
            _services: held,
            plant: transport.subscriber(&plant_name, Qos::TELEMETRY)?,
            control: transport.publisher(&control_name, Qos::CONTROL)?,
            plant_event: transport.notifier(&plant_event_name)?,
            wake: transport.listener(&wake_name)?,
            transport,
            plant_name,
            robots,
            control_name,
            plant_event_name,
            wake_name,
        })
    }

    /// Hands every waiting telemetry sample to `sink`; returns how many there were.
    /// The robots' first: a robot sends its record of tick k before its command k, and
    /// the plant its record after, so a record that is late in real time is still
    /// there when the plant's record closes the row.
    pub fn drain(&self, sink: &mut impl TelemetrySink) -> Result<usize, DrainError> {
        let mut io: std::io::Result<()> = Ok(());
        let mut n = 0;
        for (name, sub) in &self.robots {
            n += transport::drain(sub, name, |t| {
                if io.is_ok() {
                    io = sink.robot(&t);
                }
            })?;
        }
        n += transport::drain(&self.plant, &self.plant_name, |t| {
            if io.is_ok() {
                io = sink.plant(&t);
            }
        })?;
        if let Some((name, sub)) = &self.bridge {
            n += transport::drain(sub, name, |s| {
                if io.is_ok() {
                    io = sink.bridge(&s);
                }
            })?;
        }
        io?;
        Ok(n)
    }

    /// Blocks until a process notifies the supervisor or `timeout` passes; returns the
    /// event ids that arrived (`event_ids::DONE`, `BARRIER`).
    pub fn wait(&self, timeout: Duration) -> Result<Vec<usize>, IpcError> {
        let mut ids = Vec::new();
        transport::wait_ids(&self.wake, timeout, &self.wake_name, |id| ids.push(id))?;
        Ok(ids)
    }

    fn control(&self, kind: ControlKind, robot: u32, tick: u64) -> Result<(), IpcError> {
        let msg = ControlMessage::new(kind, robot, tick);
        transport::send(&self.control, msg, &self.control_name)?;
        transport::notify(
            &self.plant_event,
            event_ids::CONTROL,
            &self.plant_event_name,
        )
    }

    /// Tells the plant (and, with `last`, the robots waiting to leave) that `rows` rows
    /// are recorded.
    pub fn acknowledge(&self, rows: u64, last: bool) -> Result<(), IpcError> {
        transport::send(&self.ack, RecordAck { rows }, &self.ack_name)?;
        transport::notify(&self.plant_event, event_ids::ACK, &self.plant_event_name)?;
        if last {
            transport::notify(&self.tick_event, event_ids::ACK, &self.tick_event_name)?;
        }
        Ok(())
    }

    /// Connects the control publisher to subscribers that joined since (a plant that
    /// opened its ports after a death was reported gets it from the history now).
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.control.update_connections();
    }

    /// Tells every process to stop after its current tick.
    pub fn stop_all(&self) -> Result<(), IpcError> {
        self.control(ControlKind::Stop, 0, 0)
    }

    /// Releases the plant from the barrier after tick `tick`.
    pub fn release(&self, tick: u64) -> Result<(), IpcError> {
        self.control(ControlKind::Release, 0, tick)
    }

    /// Tells the plant that robot `robot`'s process died: stop waiting for it.
    pub fn robot_gone(&self, robot: u32) -> Result<(), IpcError> {
        self.control(ControlKind::RobotGone, robot, 0)
    }

    /// Tells the plant that robot `robot`'s process died and a fresh one is starting.
    pub fn robot_back(&self, robot: u32) -> Result<(), IpcError> {
        self.control(ControlKind::RobotBack, robot, 0)
    }

    /// Removes the resources of the run's dead nodes (killed children).
    pub fn cleanup_dead_nodes(&self) -> usize {
        self.transport.cleanup_dead_nodes()
    }
}
