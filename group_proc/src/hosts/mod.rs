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

/// Tests: paper-lab with robots 1 and 2 on host a and robot 3 on host b (endpoints on
/// loopback, never bound).
#[cfg(test)]
pub(crate) fn lab_across_two_hosts() -> shared_types::scenario::Scenario {
    use shared_types::placement::{Host, Placement};
    let mut s = crate::running::scenarios::load("paper-lab").expect("paper-lab");
    s.placement = Some(Placement {
        hosts: vec![
            Host {
                name: "a".into(),
                bridge: "tcp/127.0.0.1:17447".into(),
                agent: None,
                robots: vec![1, 2],
            },
            Host {
                name: "b".into(),
                bridge: "tcp/127.0.0.1:17448".into(),
                agent: Some("tcp/127.0.0.1:17446".into()),
                robots: vec![3],
            },
        ],
        lease_ms: 1000,
        agent_wait_s: 15.0,
    });
    s
}
