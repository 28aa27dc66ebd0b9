//! The supervisor of the formation runtime.
//!
//! * [`bench`] — latency and throughput, iceoryx2 against sockets and in process
//! * [`cli`] — the command line (`run`, `scenarios`, `validate`)
//! * [`scenarios`] — embedded scenarios, loading and resolving
//! * [`supervisor`] — spawning, watching, reaping and cleaning up the processes of a run
//! * [`engine`] — the in-process lockstep engine
//! * [`record`] — rows of `timeseries.csv`
//! * [`metrics`] — SPEC §11
//! * [`paper`] — the paper's experiments side by side with ours
//! * [`plot`] — the SVG figures of a run
//! * [`summary`] — the JSON contract and the printed table
//! * [`node`] — the only module that talks to iceoryx2

pub mod bench;
pub mod cli;
pub mod engine;
pub mod metrics;
pub mod node;
pub mod paper;
pub mod plot;
pub mod record;
pub mod scenarios;
pub mod summary;
pub mod supervisor;
