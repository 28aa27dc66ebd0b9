//! A run, from its request to its last row.
//!
//! * [`request`] — what to run and how: the scenario and its overrides, the run's options
//! * [`scenarios`] — embedded scenarios, loading and resolving
//! * [`supervisor`] — spawning, watching, reaping and cleaning up the processes of a run
//! * [`procs`] — the process table: spawn, reap, stop with a grace, restart
//! * [`node`] — the supervisor's iceoryx2 ports
//! * [`engine`] — the in-process lockstep engine
//! * [`record`] — rows of `timeseries.csv`
//! * [`limits`] — the file descriptors a run needs
//! * [`stale`] — run folders and their locks, dead runs' leftovers, `--out` locks
//! * [`prefix`] — a `--prefix` chosen by the user, checked and claimed

pub mod engine;
pub mod guard;
pub mod heartbeat;
pub mod limits;
pub mod node;
pub mod prefix;
pub mod procs;
pub mod record;
pub mod request;
pub mod scenarios;
pub mod stale;
pub mod supervisor;

pub use request::{run, RunError, RunOutcome, RunRequest};
