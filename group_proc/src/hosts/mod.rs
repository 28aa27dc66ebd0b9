//! Runs across hosts.
//!
//! * [`acl`] — who may publish and read which keys (Zenoh's access control)
//! * [`bridge`] — `group_proc bridge`: a host's iceoryx2 domain ↔ Zenoh
//! * [`certs`] — `group_proc certs`: the run CA, the hosts' and viewers' certificates
//! * [`host`] — `group_proc host`: the agent that starts a host's part of a run
//! * [`net`] — the Zenoh sessions and the supervisor ↔ agent messages
//! * [`remote`] — the supervisor's side of the other hosts
//! * [`seal`] — frames sealed by the host that owns their route
//! * [`view`] — the copy of a run's frames for the readers outside it (viewers)
//! * [`netns`] — two hosts on one machine, for tests and benchmarks

pub mod acl;
pub mod bridge;
pub mod certs;
pub mod host;
pub mod net;
pub mod netns;
pub mod remote;
pub mod seal;
pub mod view;
