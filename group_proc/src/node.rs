//! The supervisor's iceoryx2 ports. The only module of this crate that talks to the
//! transport.
//!
//! The supervisor subscribes every process's telemetry (created before any child starts,
//! so nothing is published before it listens), publishes `control`, and listens on the
//! supervisor event. It never takes part in control: telemetry is for the record only.

use crate::record::TelemetrySink;
use shared_types::messages::{control_kind, ControlMessage, PlantTelemetry, RobotTelemetry};
use shared_types::services::{self, node_names, RunPrefix};
use shared_types::transport::{self, IpcError, Listen, Pub, Qos, Sub, Transport};
use std::time::Duration;

/// The supervisor's side of a run.
pub struct SupervisorNode {
    transport: Transport,
    plant: Sub<PlantTelemetry>,
    plant_name: String,
    robots: Vec<(String, Sub<RobotTelemetry>)>,
    control: Pub<ControlMessage>,
    control_name: String,
    wake: Listen,
    wake_name: String,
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
    /// Joins run `prefix` and opens every port for the robots `ids`.
    pub fn open(prefix: &RunPrefix, ids: &[u32]) -> Result<Self, IpcError> {
        let transport = Transport::join(prefix, node_names::SUPERVISOR, false)?;
        let plant_name = services::plant_telemetry(prefix);
        let control_name = services::control(prefix);
        let wake_name = services::supervisor_event(prefix);
        let mut robots = Vec::new();
        for &id in ids {
            let name = services::robot_telemetry(prefix, id);
            let sub = transport.subscriber(&name, Qos::TELEMETRY)?;
            robots.push((name, sub));
        }
        Ok(Self {
            plant: transport.subscriber(&plant_name, Qos::TELEMETRY)?,
            control: transport.publisher(&control_name, Qos::CONTROL)?,
            wake: transport.listener(&wake_name)?,
            transport,
            plant_name,
            robots,
            control_name,
            wake_name,
        })
    }

    /// Hands every waiting telemetry sample to `sink`; returns how many there were.
    pub fn drain(&self, sink: &mut impl TelemetrySink) -> Result<usize, DrainError> {
        let mut io: std::io::Result<()> = Ok(());
        let mut n = transport::drain(&self.plant, &self.plant_name, |t| {
            if io.is_ok() {
                io = sink.plant(&t);
            }
        })?;
        for (name, sub) in &self.robots {
            n += transport::drain(sub, name, |t| {
                if io.is_ok() {
                    io = sink.robot(&t);
                }
            })?;
        }
        io?;
        Ok(n)
    }

    /// Blocks until a process notifies the supervisor or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        transport::wait(&self.wake, timeout, &self.wake_name)
    }

    /// Tells every process to stop after its current tick.
    pub fn stop_all(&self) -> Result<(), IpcError> {
        let msg = ControlMessage {
            kind: control_kind::STOP,
            robot: 0,
            tick: 0,
        };
        transport::send(&self.control, msg, &self.control_name)
    }

    /// Removes the resources of the run's dead nodes (killed children).
    pub fn cleanup_dead_nodes(&self) -> usize {
        self.transport.cleanup_dead_nodes()
    }
}
