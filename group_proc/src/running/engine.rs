//! The in-process lockstep engine: the plant and every robot of a scenario in one
//! process, no IPC (`run --in-process`).
//!
//! It drives the same [`Plant`] and [`Robot`] code as the processes do, in the same
//! order, handing each robot its neighbours' messages of tick k − 1 at tick k (over
//! iceoryx2 a robot may already see some of tick k; both are held until they are due,
//! so the result is the same to the bit). Scheduled kills and restarts follow the
//! processes' barrier protocol: a killed robot takes no part from its kill tick on; a
//! restarted one is a fresh [`Robot`] that hears only what is sent from its first tick.

use crate::running::record::TelemetrySink;
use plant_proc::plant::{Lifecycle, Plant, PlantError};
use robot_proc::robot::{Robot, RobotError};
use shared_types::messages::PeerMessage;
use shared_types::scenario::Scenario;

/// What can stop an in-process run.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The plant could not be built.
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// A robot could not be built.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// Writing the telemetry failed (disk full?).
    #[error("cannot record telemetry: {0}")]
    Record(#[from] std::io::Error),
}

/// Runs `scenario` to its end (or `ticks` ticks if given), feeding `sink`.
pub fn run(
    scenario: &Scenario,
    ticks: Option<u64>,
    sink: &mut impl TelemetrySink,
) -> Result<u64, EngineError> {
    let mut plant = Plant::new(scenario)?;
    let ids = scenario.robot_ids();
    let mut robots: Vec<Option<Robot>> = ids
        .iter()
        .map(|&id| Robot::new(scenario, id).map(Some))
        .collect::<Result<Vec<_>, _>>()?;
    let hears: Vec<Vec<u32>> = ids.iter().map(|&id| scenario.neighbours(id)).collect();
    let mut outbox: Vec<PeerMessage> = Vec::new();
    let ticks = ticks.unwrap_or_else(|| scenario.ticks());
    for k in 0..ticks {
        let mut fresh = Vec::new();
        for change in plant.begin_tick() {
            match change {
                Lifecycle::Kill(id) => {
                    if let Some(i) = ids.iter().position(|&r| r == id) {
                        robots[i] = None;
                    }
                }
                Lifecycle::Restart(id) => {
                    if let Some(i) = ids.iter().position(|&r| r == id) {
                        robots[i] = Some(Robot::new(scenario, id)?);
                        fresh.push(id);
                    }
                }
            }
        }
        for (robot, hears) in robots.iter_mut().zip(&hears) {
            let Some(robot) = robot.as_mut().filter(|r| !fresh.contains(&r.id())) else {
                continue;
            };
            for msg in outbox.iter().filter(|m| hears.contains(&m.header.from)) {
                // the inbox counts what it refuses; the engine only sends valid messages
                let _ = robot.accept(msg.view(), k);
            }
        }
        outbox.clear();
        for robot in robots.iter_mut().flatten() {
            let Some(state) = plant.state_of(robot.id()) else {
                continue;
            };
            let mut out = robot.step(&state);
            let _ = plant.command(&out.cmd);
            sink.robot(&out.telemetry)?;
            outbox.extend(out.peer.take());
            robot.recycle(out);
        }
        sink.plant(&plant.telemetry())?;
        plant.advance();
    }
    Ok(ticks)
}
