//! Runs across hosts.
//!
//! * [`bridge`] — `group_proc bridge`: a host's iceoryx2 domain ↔ Zenoh
//! * [`host`] — `group_proc host`: the agent that starts a host's part of a run
//! * [`net`] — the Zenoh sessions and the supervisor ↔ agent messages
//! * [`remote`] — the supervisor's side of the other hosts
//! * [`seal`] — frames sealed by the host that owns their route
//! * [`netns`] — two hosts on one machine, for tests and benchmarks

pub mod bridge;
pub mod host;
pub mod net;
pub mod netns;
pub mod remote;
pub mod seal;
