//! The supervisor's iceoryx2 ports. The only module of this crate that talks to the
//! transport.
//!
//! The supervisor subscribes every process's telemetry (created before any child starts,
//! so nothing is published before it listens), publishes `control`, and listens on the
//! supervisor event. It never takes part in control: telemetry is for the record only.

use crate::running::record::TelemetrySink;
use shared_types::messages::{
    BridgeStatus, ControlKind, ControlMessage, LinkStats, PeerEntry, PeerHeader, PlantState,
    PlantTelemetry, RecordAck, RobotTelemetry, TelemetryHeader, VelocityCommand,
};
use shared_types::services::wake::SupervisorWake;
use shared_types::services::{self, event_ids, node_names, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, PlantRecordSub, Pub, Qos, Sub, TelemetrySub, Transport,
};
use std::time::Duration;

/// The supervisor's side of a run.
pub struct SupervisorNode {
    transport: Transport,
    plant: PlantRecordSub,
    /// How many records the plant's carry: the run's largest robot id.
    plant_records: usize,
    robots: Vec<TelemetrySub>,
    control: Pub<ControlMessage>,
    plant_event: Notify,
    wake: Listen,
    bridge: Option<Sub<BridgeStatus>>,
    ack: Pub<RecordAck>,
    tick_event: Notify,
    /// On one host: the run's wake-up words, made here before any child starts (and
    /// removed with this node); the plant's doorbell is rung after every notification
    /// of its event.
    words: Option<shared_types::lockstep::Words>,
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

/// Creates and holds the state, command and peer services of robots `ids` of run
/// `prefix` (see [`Transport::hold_service`]).
fn hold_robot_services(
    t: &Transport,
    prefix: &RunPrefix,
    ids: &[u32],
    max_neighbours: usize,
) -> Result<Vec<transport::ServiceHandle>, IpcError> {
    let mut held = Vec::new();
    for &id in ids {
        held.push(t.hold_service::<PlantState>(&services::state(prefix, id), Qos::STATE)?);
        held.push(t.hold_service::<VelocityCommand>(&services::cmd(prefix, id), Qos::CMD)?);
        held.push(t.hold_sliced_service::<PeerHeader, PeerEntry>(
            &services::peer(prefix, id),
            Qos::peer(max_neighbours),
        )?);
    }
    Ok(held)
}

/// Every service the processes of a host without the supervisor open (its bridge and
/// robots), made and held by the agent that starts them before any of them starts —
/// what [`SupervisorNode::open`] does on the supervisor's host. A process killed while
/// it created a service would leave it half made, and every later open of it in the
/// run, the restarted process's included, would fail (`HangsInCreation`).
pub struct HeldServices {
    // (dropped before the node that holds them)
    _services: Vec<transport::ServiceHandle>,
    _transport: Transport,
}

impl HeldServices {
    /// Joins run `prefix` as the agent and creates the services of robots `ids` (the
    /// host's and their neighbours'), the control and record-ack services and the
    /// run's events.
    pub fn open(prefix: &RunPrefix, ids: &[u32], max_neighbours: usize) -> Result<Self, IpcError> {
        let t = Transport::join(prefix, node_names::AGENT, false)?;
        let mut held = hold_robot_services(&t, prefix, ids, max_neighbours)?;
        for &id in ids {
            held.push(t.hold_sliced_service::<TelemetryHeader, LinkStats>(
                &services::robot_telemetry(prefix, id),
                Qos::TELEMETRY,
            )?);
        }
        held.push(t.hold_service::<ControlMessage>(&services::control(prefix), Qos::CONTROL)?);
        held.push(t.hold_service::<RecordAck>(&services::record_ack(prefix), Qos::ACK)?);
        for event in [
            services::tick_event(prefix),
            services::cmd_event(prefix),
            services::supervisor_event(prefix),
        ] {
            held.push(t.hold_event(&event)?);
        }
        Ok(Self {
            _services: held,
            _transport: t,
        })
    }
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
        let held = hold_robot_services(&transport, prefix, ids, max_neighbours)?;
        let robots = ids
            .iter()
            .map(|&id| {
                transport.sliced_subscriber(&services::robot_telemetry(prefix, id), Qos::TELEMETRY)
            })
            .collect::<Result<_, _>>()?;
        let bridge = if bridge {
            Some(transport.subscriber(&services::bridge_status(prefix), Qos::STATUS)?)
        } else {
            None
        };
        // across hosts every process keeps the iceoryx2 events (the bridges block on them)
        let words = if bridge.is_some() {
            None
        } else {
            Some(transport::create_words(prefix)?)
        };
        Ok(Self {
            words,
            bridge,
            ack: transport.publisher(&services::record_ack(prefix), Qos::ACK)?,
            tick_event: transport.notifier(&services::tick_event(prefix))?,
            _services: held,
            plant: transport
                .sliced_subscriber(&services::plant_telemetry(prefix), Qos::TELEMETRY)?,
            plant_records: ids.iter().max().map_or(0, |&id| id as usize),
            control: transport.publisher(&services::control(prefix), Qos::CONTROL)?,
            plant_event: transport.notifier(&services::cmd_event(prefix))?,
            wake: transport.listener(&services::supervisor_event(prefix))?,
            transport,
            robots,
        })
    }

    /// Hands every waiting telemetry sample to `sink`; returns how many there were.
    /// The robots' first: a robot sends its record of tick k before its command k, and
    /// the plant its record after, so a record that is late in real time is still
    /// there when the plant's record closes the row.
    pub fn drain(&self, sink: &mut impl TelemetrySink) -> Result<usize, DrainError> {
        let mut io: std::io::Result<()> = Ok(());
        let mut n = 0;
        for sub in &self.robots {
            n += sub.drain_in_place(|head, links| {
                // a sample whose slice is not what its header says is not a robot's
                // (every robot sends its links, counted): someone else's, dropped
                if io.is_ok() && RobotTelemetry::check_shape(head, links) {
                    io = sink.robot(&RobotTelemetry {
                        head: *head,
                        links: links.to_vec(),
                    });
                }
            })?;
        }
        n += self.plant.drain_in_place(|head, records| {
            // (the plant's has a record per robot id; one of another length is not)
            if io.is_ok() && records.len() == self.plant_records {
                io = sink.plant(&PlantTelemetry {
                    head: *head,
                    records: records.to_vec(),
                });
            }
        })?;
        if let Some(sub) = &self.bridge {
            n += sub.drain(|s| {
                if io.is_ok() {
                    io = sink.bridge(&s);
                }
            })?;
        }
        io?;
        Ok(n)
    }

    /// Blocks until a process notifies the supervisor or `timeout` passes; returns what
    /// the notifications that arrived mean (ids no [`SupervisorWake`] has are dropped).
    pub fn wait(&self, timeout: Duration) -> Result<Vec<SupervisorWake>, IpcError> {
        let mut woke = Vec::new();
        self.wake
            .wait_ids(timeout, |id| woke.extend(SupervisorWake::from_id(id)))?;
        Ok(woke)
    }

    fn control(&self, kind: ControlKind, robot: u32, tick: u64) -> Result<(), IpcError> {
        self.control.send(ControlMessage::new(kind, robot, tick))?;
        self.plant_event.notify(event_ids::CONTROL)?;
        self.ring_plant();
        Ok(())
    }

    /// Wakes the plant to read its event (on one host, the event alone would not).
    fn ring_plant(&self) {
        if let Some(w) = &self.words {
            w.ring_news();
        }
    }

    /// Tells the plant (and, with `last`, the robots waiting to leave) that `rows` rows
    /// are recorded.
    pub fn acknowledge(&self, rows: u64, last: bool) -> Result<(), IpcError> {
        self.ack.send(RecordAck { rows })?;
        self.plant_event.notify(event_ids::ACK)?;
        self.ring_plant();
        if last {
            self.tick_event.notify(event_ids::ACK)?;
        }
        Ok(())
    }

    /// Connects the control publisher to subscribers that joined since (a plant that
    /// opened its ports after a death was reported gets it from the history now).
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.control.inner().update_connections();
    }

    /// Tells every process to stop after its current tick.
    pub fn stop_all(&self) -> Result<(), IpcError> {
        self.control(ControlKind::Stop, 0, 0)
    }

    /// Answers the plant's `Joined`: what was sent before, its subscriber now has.
    pub fn hello(&self) -> Result<(), IpcError> {
        self.control(ControlKind::Hello, 0, 0)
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
