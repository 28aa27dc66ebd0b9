//! The supervisor of the formation runtime.
//!
//! * [`bench`] — latency and throughput, iceoryx2 against sockets and in process
//! * [`cli`] — the command line (`run`, `scenarios`, `validate`)
//! * [`scenarios`] — embedded scenarios, loading and resolving
//! * [`supervisor`] — spawning, watching, reaping and cleaning up the processes of a run
//! * [`procs`] — the process table: spawn, reap, stop with a grace, restart
//! * [`engine`] — the in-process lockstep engine
//! * [`record`] — rows of `timeseries.csv`
//! * [`channels`] — the channels of `run.mcap` and the live view, and the messages of a row
//! * [`mcap_record`] — `run.mcap`
//! * [`live`] — `run --foxglove`: the same channels over the Foxglove WebSocket protocol
//! * [`replay`] — `group_proc replay`: re-run a recording and compare it to the bit
//! * [`provenance`] — version, commit, command line, time, machine, scenario hash
//! * [`metrics`] — model.md §11
//! * [`paper`] — the paper's experiments side by side with ours
//! * [`plot`] — the SVG figures of a run
//! * [`summary`] — the JSON contract and the printed table
//! * [`node`] — the supervisor's iceoryx2 ports
//! * [`bridge`] — `group_proc bridge`: a host's iceoryx2 domain ↔ Zenoh
//! * [`host`] — `group_proc host`: the agent that starts a host's part of a run
//! * [`net`] — the Zenoh sessions and the supervisor ↔ agent messages
//! * [`netns`] — two hosts on one machine, for tests and benchmarks
//! * [`remote`] — the supervisor's side of the other hosts
//! * [`stale`] — run folders and their locks, dead runs' leftovers, `--out` locks

pub mod bench;
pub mod bridge;
pub mod channels;
pub mod cli;
pub mod engine;
pub mod host;
pub mod limits;
pub mod live;
pub mod mcap_record;
pub mod metrics;
pub mod net;
pub mod netns;
pub mod node;
pub mod paper;
pub mod plot;
pub mod procs;
pub mod provenance;
pub mod record;
pub mod remote;
pub mod replay;
pub mod scenarios;
pub mod stale;
pub mod summary;
pub mod supervisor;
