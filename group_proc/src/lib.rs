//! The supervisor of the formation runtime, grouped by what it is for:
//!
//! * [`running`] — a run: its request, the embedded scenarios, the process table and
//!   supervision, the in-process engine, the recorder, run folders and leftovers
//! * [`reporting`] — what a run tells: metrics (model.md §11), the summary and its table,
//!   the SVG figures, the paper's experiments beside ours
//! * [`recording`] — `run.mcap`, the live Foxglove view, provenance and `replay`
//! * [`hosts`] — runs across hosts: the Zenoh bridge, the host agent, the supervisor's
//!   side of the other hosts, network namespaces for tests
//! * [`bench`] — latency and throughput, iceoryx2 against sockets and in process
//! * [`cli`] — the command line, one module per subcommand; nothing else depends on it

pub mod bench;
pub mod cli;
pub mod hosts;
pub mod recording;
pub mod reporting;
pub mod running;
