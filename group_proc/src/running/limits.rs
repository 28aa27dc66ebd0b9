//! The file descriptors a multi-process run needs, checked against RLIMIT_NOFILE
//! before anything starts.
//!
//! Every iceoryx2 port keeps descriptors open (its shared-memory segments, its event
//! socket), so the plant and the supervisor, which hold ports for every robot, need
//! many more than a robot does. Out of descriptors, a port fails to open half way into
//! the start (`PublishSubscribeOpenError(InternalFailure)`) and the run ends with a
//! table of zeros; checked first, the limit is raised when the hard limit allows it
//! (children inherit it), or the run is refused with what to raise it to.
//!
//! The estimate is measured, not derived: the most descriptors `ls /proc/PID/fd` showed
//! for each process during lockstep runs of 3, 16 and 64 robots, ring and complete
//! topologies (n robots, d neighbours each):
//!
//! | run | supervisor | plant | busiest robot |
//! |---|---|---|---|
//! | 3, ring (d = 2) | 39 | 53 | 68 |
//! | 16, ring (d = 2) | 106 | 269 | 100 |
//! | 16, complete (d = 15) | 106 | 269 | 178 |
//! | 64, ring (d = 2) | 346 | 941 | 196 |
//! | 64, complete (d = 63) | 346 | 941 | 562 |
//!
//! The plant grows by about 14 per robot, a robot by about 2 per robot of the group plus
//! 6 per neighbour; the constants below round those up, with a base for the rest.

use super::RunError;
use nix::sys::resource::{getrlimit, setrlimit, Resource};
use shared_types::scenario::Scenario;

/// Descriptors of a process before its per-robot ports: the iceoryx2 node, the control
/// and event services, stdio (measured: about 45 in the plant, 56 in a robot).
pub const BASE: u64 = 64;

/// Per robot of the group in the plant, which holds the state, command and event
/// services of every robot (measured: 14; the supervisor needs fewer, about 5).
pub const PLANT_PER_ROBOT: u64 = 16;

/// Per robot of the group in a robot process (the run's shared services; measured: 2).
pub const ROBOT_PER_ROBOT: u64 = 3;

/// Per neighbour in a robot process (its peer subscriber; measured: 6).
pub const ROBOT_PER_NEIGHBOUR: u64 = 7;

/// How many descriptors the busiest process of a multi-process run of `s` opens, with
/// a margin (RLIMIT_NOFILE is per process, and every child inherits the supervisor's).
pub fn descriptors_needed(s: &Scenario) -> u64 {
    let n = s.robots.len() as u64;
    let plant = BASE + PLANT_PER_ROBOT * n;
    let robot = BASE + ROBOT_PER_ROBOT * n + ROBOT_PER_NEIGHBOUR * s.max_neighbours() as u64;
    plant.max(robot)
}

/// What to do about the descriptor limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The soft limit suffices.
    Enough,
    /// Raise the soft limit to this (the hard limit allows it).
    Raise(u64),
    /// Not even the hard limit suffices.
    Refuse {
        /// What the run needs.
        needed: u64,
        /// The hard limit.
        hard: u64,
    },
}

/// Decides from the limits (`soft`, `hard`) and the need.
pub fn verdict(needed: u64, soft: u64, hard: u64) -> Verdict {
    if needed <= soft {
        Verdict::Enough
    } else if needed <= hard {
        // raise to what is needed, with room to spare, never past the hard limit
        Verdict::Raise(needed.saturating_mul(2).min(hard))
    } else {
        Verdict::Refuse { needed, hard }
    }
}

/// Before a multi-process run of `s`: raises RLIMIT_NOFILE's soft limit if the run needs
/// more and the hard limit allows it; refuses the run (exit 1: the machine's limit, not
/// the input, is wrong) with what to raise it to when it does not. In process, a run
/// opens no ports, so nothing is checked.
pub fn ensure_descriptors(s: &Scenario, in_process: bool) -> Result<(), RunError> {
    if in_process {
        return Ok(());
    }
    let needed = descriptors_needed(s);
    let (soft, hard) = getrlimit(Resource::RLIMIT_NOFILE)
        .map_err(|e| RunError::Limits(format!("cannot read RLIMIT_NOFILE: {e}")))?;
    match verdict(needed, soft, hard) {
        Verdict::Enough => Ok(()),
        Verdict::Raise(to) => setrlimit(Resource::RLIMIT_NOFILE, to, hard).map_err(|e| {
            RunError::Limits(format!(
                "a run of {} robots needs about {needed} file descriptors per process; the limit (RLIMIT_NOFILE) is {soft} and raising it to {to} failed: {e}",
                s.robots.len()
            ))
        }),
        Verdict::Refuse { needed, hard } => Err(RunError::Limits(format!(
            "a run of {} robots needs about {needed} file descriptors per process, but the hard limit (RLIMIT_NOFILE) is {hard} (soft {soft}): raise it to at least {needed} (e.g. `ulimit -Hn {needed}` as root, or LimitNOFILE= in a systemd unit)",
            s.robots.len()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_soft_limit_is_raised_only_as_far_as_the_hard_one() {
        assert_eq!(verdict(100, 256, 1024), Verdict::Enough);
        assert_eq!(verdict(300, 256, 1024), Verdict::Raise(600));
        assert_eq!(verdict(800, 256, 1024), Verdict::Raise(1024));
        assert_eq!(
            verdict(2000, 256, 1024),
            Verdict::Refuse {
                needed: 2000,
                hard: 1024
            }
        );
    }
}
