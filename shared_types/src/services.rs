//! Service names of one run (model.md §13).
//!
//! Every name starts with the run's prefix, and the same prefix is the iceoryx2
//! `global.prefix` of every node of the run, so two runs on one machine — parallel tests,
//! say — share neither services nor files. Only this module spells service names.

use std::fmt;
use std::sync::atomic::{AtomicU32, Ordering};

/// The per-run prefix: lower-case ASCII letters, digits and `_`, 1–40 characters.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunPrefix(String);

/// A prefix that cannot name iceoryx2 files.
#[derive(Debug, thiserror::Error)]
#[error("invalid run prefix {0:?}: use 1-40 characters of a-z, 0-9 and _")]
pub struct InvalidPrefix(pub String);

impl RunPrefix {
    /// Checks and wraps a prefix.
    pub fn new(prefix: &str) -> Result<Self, InvalidPrefix> {
        let ok = !prefix.is_empty()
            && prefix.len() <= 40
            && prefix
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
        if ok {
            Ok(Self(prefix.to_owned()))
        } else {
            Err(InvalidPrefix(prefix.to_owned()))
        }
    }

    /// A fresh prefix for a new run, `fm_<pid>_<clock>_<count>_`: unique on this machine
    /// (the pid tells processes apart, the clock and a counter tell runs of one process apart).
    pub fn unique() -> Self {
        static RUNS: AtomicU32 = AtomicU32::new(0);
        let micros = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64 & 0xffff_ffff)
            .unwrap_or(0);
        let count = RUNS.fetch_add(1, Ordering::Relaxed);
        Self(format!("fm_{:x}_{micros:x}_{count:x}_", std::process::id()))
    }

    /// The prefix as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RunPrefix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Plant → robot i: [`PlantState`](crate::messages::PlantState).
pub fn state(prefix: &RunPrefix, robot: u32) -> String {
    format!("{prefix}/state/{robot}")
}

/// Robot i → plant: [`VelocityCommand`](crate::messages::VelocityCommand).
pub fn cmd(prefix: &RunPrefix, robot: u32) -> String {
    format!("{prefix}/cmd/{robot}")
}

/// Robot j → its neighbours: [`PeerMessage`](crate::messages::PeerMessage).
pub fn peer(prefix: &RunPrefix, robot: u32) -> String {
    format!("{prefix}/peer/{robot}")
}

/// Robot i → supervisor: [`RobotTelemetry`](crate::messages::RobotTelemetry).
pub fn robot_telemetry(prefix: &RunPrefix, robot: u32) -> String {
    format!("{prefix}/telemetry/robot/{robot}")
}

/// Supervisor → plant and robots: [`RecordAck`](crate::messages::RecordAck).
pub fn record_ack(prefix: &RunPrefix) -> String {
    format!("{prefix}/record/ack")
}

/// Plant → supervisor: [`PlantTelemetry`](crate::messages::PlantTelemetry).
pub fn plant_telemetry(prefix: &RunPrefix) -> String {
    format!("{prefix}/telemetry/plant")
}

/// Supervisor → all: [`ControlMessage`](crate::messages::ControlMessage).
pub fn control(prefix: &RunPrefix) -> String {
    format!("{prefix}/control")
}

/// Event: the plant has published the state of a new tick (robots listen).
pub fn tick_event(prefix: &RunPrefix) -> String {
    format!("{prefix}/event/tick")
}

/// Event: a robot has published its command (the plant listens; id = robot id).
pub fn cmd_event(prefix: &RunPrefix) -> String {
    format!("{prefix}/event/cmd")
}

/// Event: something for the supervisor (telemetry to drain, a barrier reached).
pub fn supervisor_event(prefix: &RunPrefix) -> String {
    format!("{prefix}/event/supervisor")
}

/// The three event services and what each notification on them means. Each service
/// has its own listener and its own ids; [`event_ids`] are the numbers on the wire,
/// these enums what a listener makes of them (an id no variant has is ignored by the
/// listener explicitly).
pub mod wake {
    use crate::MAX_ROBOTS;

    /// On `event/cmd`, which the plant (and a bridge) listens to.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum PlantWake {
        /// Robot i has published its command (id = i, 1..=64).
        Command(u32),
        /// Robot i has created all its ports (id = 64 + i).
        Ready(u32),
        /// The supervisor published a control message (id 200).
        Control,
        /// The supervisor acknowledged recorded rows (id 201).
        Ack,
    }

    impl PlantWake {
        /// The id on the wire.
        pub const fn id(self) -> usize {
            match self {
                PlantWake::Command(i) => i as usize,
                PlantWake::Ready(i) => MAX_ROBOTS + i as usize,
                PlantWake::Control => 200,
                PlantWake::Ack => 201,
            }
        }

        /// What an id means, if anything.
        pub fn from_id(id: usize) -> Option<Self> {
            let robot = |k: usize| (1..=MAX_ROBOTS).contains(&k).then_some(k as u32);
            match id {
                200 => Some(PlantWake::Control),
                201 => Some(PlantWake::Ack),
                _ if id <= MAX_ROBOTS => robot(id).map(PlantWake::Command),
                _ => id
                    .checked_sub(MAX_ROBOTS)
                    .and_then(robot)
                    .map(PlantWake::Ready),
            }
        }
    }

    /// On `event/tick`, which every robot listens to.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum RobotWake {
        /// The plant published a new tick's state (id 0).
        Tick,
        /// The supervisor acknowledged recorded rows (id 201).
        Ack,
    }

    impl RobotWake {
        /// The id on the wire.
        pub const fn id(self) -> usize {
            match self {
                RobotWake::Tick => 0,
                RobotWake::Ack => 201,
            }
        }
    }

    /// On `event/supervisor`, which the supervisor listens to.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum SupervisorWake {
        /// The plant ran the last tick (id 1).
        Done,
        /// The plant waits at a barrier for the supervisor's release (id 2).
        Barrier,
        /// The plant is half a window of ticks ahead of the rows recorded (or waits at
        /// the window's end, or for the last row): drain and acknowledge now (id 3).
        Progress,
        /// Every robot is ready and the plant starts ticking (id 4).
        Started,
        /// The plant's ports exist: it waits for the supervisor's hello (id 5).
        Joined,
    }

    impl SupervisorWake {
        /// Every variant.
        pub const ALL: [SupervisorWake; 5] = [
            SupervisorWake::Done,
            SupervisorWake::Barrier,
            SupervisorWake::Progress,
            SupervisorWake::Started,
            SupervisorWake::Joined,
        ];

        /// The id on the wire.
        pub const fn id(self) -> usize {
            match self {
                SupervisorWake::Done => 1,
                SupervisorWake::Barrier => 2,
                SupervisorWake::Progress => 3,
                SupervisorWake::Started => 4,
                SupervisorWake::Joined => 5,
            }
        }

        /// What an id means, if anything.
        pub fn from_id(id: usize) -> Option<Self> {
            Self::ALL.into_iter().find(|w| w.id() == id)
        }
    }
}

/// The ids the senders notify with, named after what they mean ([`wake`]).
pub mod event_ids {
    use super::wake::{PlantWake, RobotWake, SupervisorWake};

    /// Cmd event: robot i has published its command.
    pub const fn cmd(robot: u32) -> usize {
        PlantWake::Command(robot).id()
    }
    /// Cmd event: robot i has created all its ports.
    pub const fn ready(robot: u32) -> usize {
        PlantWake::Ready(robot).id()
    }
    /// Which robot a ready id names, if it is one.
    pub fn ready_robot(id: usize) -> Option<u32> {
        match PlantWake::from_id(id) {
            Some(PlantWake::Ready(i)) => Some(i),
            _ => None,
        }
    }
    /// Tick event: the plant published a new tick's state.
    pub const TICK: usize = RobotWake::Tick.id();
    /// Supervisor event: the plant ran the last tick.
    pub const DONE: usize = SupervisorWake::Done.id();
    /// Supervisor event: the plant waits at a barrier.
    pub const BARRIER: usize = SupervisorWake::Barrier.id();
    /// Supervisor event: drain and acknowledge now.
    pub const PROGRESS: usize = SupervisorWake::Progress.id();
    /// Supervisor event: the plant starts ticking.
    pub const STARTED: usize = SupervisorWake::Started.id();
    /// Supervisor event: the plant's ports exist; answer with a hello.
    pub const JOINED: usize = SupervisorWake::Joined.id();
    /// Cmd event: a control message for the plant.
    pub const CONTROL: usize = PlantWake::Control.id();
    /// Cmd and tick events: the supervisor acknowledged recorded rows.
    pub const ACK: usize = PlantWake::Ack.id();
    const _: () = assert!(ACK == RobotWake::Ack.id());
}

/// First host's bridge → supervisor: [`BridgeStatus`](crate::messages::BridgeStatus).
pub fn bridge_status(prefix: &RunPrefix) -> String {
    format!("{prefix}/bridge/status")
}

/// Zenoh keys of a run across hosts: `formation/<run>/…`, one per bridged service.
pub mod keys {
    use super::RunPrefix;

    /// Every key of run `run` starts with this.
    pub fn run(run: &RunPrefix) -> String {
        format!("formation/{}", run.as_str().trim_end_matches('_'))
    }
    /// Plant → robot i's host.
    pub fn state(run: &RunPrefix, robot: u32) -> String {
        format!("{}/state/{robot}", self::run(run))
    }
    /// Robot i → the plant's host.
    pub fn cmd(run: &RunPrefix, robot: u32) -> String {
        format!("{}/cmd/{robot}", self::run(run))
    }
    /// Robot i → its neighbours' hosts.
    pub fn peer(run: &RunPrefix, robot: u32) -> String {
        format!("{}/peer/{robot}", self::run(run))
    }
    /// Robot i → the supervisor's host.
    pub fn telemetry(run: &RunPrefix, robot: u32) -> String {
        format!("{}/telemetry/{robot}", self::run(run))
    }
    /// Robot i's process is ready (its ports exist) → the plant's host.
    pub fn ready(run: &RunPrefix, robot: u32) -> String {
        format!("{}/ready/{robot}", self::run(run))
    }
    /// Supervisor → every host.
    pub fn control(run: &RunPrefix) -> String {
        format!("{}/control", self::run(run))
    }
    /// A host's bridge counters → the first host.
    pub fn stats(run: &RunPrefix, host: &str) -> String {
        format!("{}/stats/{host}", self::run(run))
    }
    /// Liveliness token of host `host`'s bridge.
    pub fn alive(run: &RunPrefix, host: &str) -> String {
        format!("{}/alive/{host}", self::run(run))
    }
    /// Liveliness token of the run's supervisor (agents stop their processes without it).
    pub fn supervisor(run: &RunPrefix) -> String {
        format!("{}/supervisor", self::run(run))
    }
    /// Agent `host` → supervisor: its processes' fates (JSON).
    pub fn agent_status(run: &RunPrefix, host: &str) -> String {
        format!("{}/agent/{host}/status", self::run(run))
    }
    /// Supervisor → agent `host`: stop the run's processes.
    pub fn agent_stop(run: &RunPrefix, host: &str) -> String {
        format!("{}/agent/{host}/stop", self::run(run))
    }
    /// Where the run's readers outside it (viewers) read: `<this>/<route>` carries a
    /// copy of the frames of `formation/<run>/<route>`, which only members may read.
    pub fn view(run: &RunPrefix) -> String {
        format!("{}/view", self::run(run))
    }
    /// Where agent `host` takes launch requests (a queryable).
    pub fn agent(host: &str) -> String {
        format!("formation/agent/{host}")
    }
}

/// `group_proc bench`: driver → robot i.
pub fn bench_state(prefix: &RunPrefix, robot: u32) -> String {
    format!("{prefix}/bench/state/{robot}")
}

/// `group_proc bench`: robot i → driver.
pub fn bench_cmd(prefix: &RunPrefix, robot: u32) -> String {
    format!("{prefix}/bench/cmd/{robot}")
}

/// `group_proc bench`: the driver sent a state (robots listen).
pub fn bench_state_event(prefix: &RunPrefix) -> String {
    format!("{prefix}/bench/event/state")
}

/// `group_proc bench`: a robot answered (the driver listens).
pub fn bench_cmd_event(prefix: &RunPrefix) -> String {
    format!("{prefix}/bench/event/cmd")
}

/// Node names, so that liveness checks can tell who is who.
pub mod node_names {
    /// The plant simulator's node.
    pub const PLANT: &str = "plant";
    /// The supervisor's node.
    pub const SUPERVISOR: &str = "supervisor";
    /// The agent's node, on a host without the supervisor (it holds the run's services).
    pub const AGENT: &str = "agent";

    /// Robot i's node.
    pub fn robot(robot: u32) -> String {
        format!("robot-{robot}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_wake_round_trips_through_its_id_and_stray_ids_mean_nothing() {
        use wake::*;
        for i in 1..=crate::MAX_ROBOTS as u32 {
            for w in [PlantWake::Command(i), PlantWake::Ready(i)] {
                assert_eq!(PlantWake::from_id(w.id()), Some(w));
            }
        }
        for w in [PlantWake::Control, PlantWake::Ack] {
            assert_eq!(PlantWake::from_id(w.id()), Some(w));
        }
        for stray in [0, 129, 199, 202, 255] {
            assert_eq!(PlantWake::from_id(stray), None, "{stray}");
        }
        for w in SupervisorWake::ALL {
            assert_eq!(SupervisorWake::from_id(w.id()), Some(w));
        }
        assert_eq!(SupervisorWake::from_id(0), None);
    }

    #[test]
    fn prefixes_are_checked() {
        assert!(RunPrefix::new("fm_1_2_").is_ok());
        assert!(RunPrefix::new("").is_err());
        assert!(RunPrefix::new("Has/Slash").is_err());
        assert!(RunPrefix::new(&"a".repeat(41)).is_err());
    }

    #[test]
    fn unique_prefixes_are_valid_and_differ() {
        let a = RunPrefix::unique();
        let b = RunPrefix::unique();
        assert!(RunPrefix::new(a.as_str()).is_ok());
        assert_ne!(a, b);
    }

    #[test]
    fn names_carry_the_prefix() {
        let p = RunPrefix::new("run_a").unwrap();
        assert_eq!(state(&p, 3), "run_a/state/3");
        assert_eq!(peer(&p, 1), "run_a/peer/1");
        assert_ne!(cmd(&p, 1), cmd(&RunPrefix::new("run_b").unwrap(), 1));
    }
}
