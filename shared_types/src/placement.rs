//! Which host runs which process (scenario section `[placement]`), for runs that span
//! several computers joined by the Zenoh bridge (`group_proc bridge`).
//!
//! The first host listed runs the supervisor, the plant and that host's bridge; every
//! other host runs a `group_proc host` agent, started there by the user, which starts
//! that host's bridge and robot processes when the supervisor asks. Each host keeps its
//! own iceoryx2 domain (its own service prefix, see [`try_host_prefix`]); only the bridges
//! connect them, over Zenoh (TCP endpoints, no multicast scouting).

use crate::services::{InvalidPrefix, RunPrefix};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// The most hosts a run may span.
pub const MAX_HOSTS: usize = 8;

/// The `[placement]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Placement {
    /// The hosts; the first one runs the supervisor and the plant.
    pub hosts: Vec<Host>,
    /// Zenoh link lease, ms: a peer silent this long is taken for gone (its link is
    /// down), and its session closed; it reconnects by itself when it is heard again.
    /// Default 1000.
    #[serde(default = "default_lease_ms")]
    pub lease_ms: u64,
    /// How long the supervisor keeps asking each host's agent to start its part before
    /// it gives up, s: room for agents that come up after `run` starts (a script that
    /// starts them all at once) or for slow links. Default 15.
    #[serde(default = "default_agent_wait_s")]
    pub agent_wait_s: f64,
}

fn default_lease_ms() -> u64 {
    1000
}

fn default_agent_wait_s() -> f64 {
    15.0
}

/// The range of [`Placement::agent_wait_s`], s.
pub const AGENT_WAIT_S: std::ops::RangeInclusive<f64> = 1.0..=600.0;

/// One host of a [`Placement`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    /// Name: 1–16 characters of a–z, 0–9 and `-`.
    pub name: String,
    /// The Zenoh endpoint this host's bridge listens on, e.g. `tcp/10.0.0.2:7447`.
    pub bridge: String,
    /// The endpoint of this host's `group_proc host` agent (every host but the first),
    /// e.g. `tcp/10.0.0.2:7446`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<String>,
    /// The robots this host runs.
    #[serde(default)]
    pub robots: Vec<u32>,
}

fn valid_name(name: &str) -> bool {
    (1..=16).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

/// A Zenoh endpoint `tcp/<host>:<port>` or `tls/<host>:<port>`: an address and a port.
/// Either way the link is mutual TLS, or plain TCP with `--insecure`.
fn valid_endpoint(e: &str) -> bool {
    e.strip_prefix("tcp/")
        .or_else(|| e.strip_prefix("tls/"))
        .and_then(|rest| rest.rsplit_once(':'))
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0))
}

impl Placement {
    /// The host that runs the supervisor and the plant.
    pub fn first(&self) -> &Host {
        &self.hosts[0]
    }

    /// Host `name`'s index.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.hosts.iter().position(|h| h.name == name)
    }

    /// The index of the host that runs robot `id`.
    pub fn host_of(&self, id: u32) -> Option<usize> {
        self.hosts.iter().position(|h| h.robots.contains(&id))
    }

    /// Every problem, one line each; `ids` are the scenario's robots.
    pub fn validate(&self, ids: &BTreeSet<u32>, check: &mut impl FnMut(bool, String)) {
        check(
            (2..=MAX_HOSTS).contains(&self.hosts.len()),
            format!(
                "placement.hosts: {} given, a placement has 2..={MAX_HOSTS} hosts",
                self.hosts.len()
            ),
        );
        check(
            (100..=60_000).contains(&self.lease_ms),
            format!(
                "placement.lease_ms = {}: must be within 100..=60000 ms",
                self.lease_ms
            ),
        );
        check(
            AGENT_WAIT_S.contains(&self.agent_wait_s),
            format!(
                "placement.agent_wait_s = {}: must be within {}..={} s",
                self.agent_wait_s,
                AGENT_WAIT_S.start(),
                AGENT_WAIT_S.end()
            ),
        );
        let mut names = BTreeSet::new();
        let mut endpoints = BTreeSet::new();
        let mut placed = BTreeSet::new();
        for (k, h) in self.hosts.iter().enumerate() {
            check(
                valid_name(&h.name),
                format!(
                    "placement.hosts[{k}].name = {:?}: use 1-16 characters of a-z, 0-9 and -",
                    h.name
                ),
            );
            check(
                names.insert(h.name.as_str()),
                format!("placement.hosts[{k}].name = {:?}: named twice", h.name),
            );
            let mut endpoint = |field: &str, e: &str| {
                check(
                    valid_endpoint(e),
                    format!(
                        "placement.hosts[{k}].{field} = {e:?}: must be an endpoint tcp/<address>:<port> (or tls/…)"
                    ),
                );
                check(
                    endpoints.insert(e.to_owned()),
                    format!("placement.hosts[{k}].{field} = {e:?}: endpoint used twice"),
                );
            };
            endpoint("bridge", &h.bridge);
            match (&h.agent, k) {
                (Some(a), 0) => check(
                    false,
                    format!(
                        "placement.hosts[0].agent = {a:?}: the first host runs the supervisor, it has no agent"
                    ),
                ),
                (Some(a), _) => endpoint("agent", a),
                (None, 0) => {}
                (None, _) => check(
                    false,
                    format!(
                        "placement.hosts[{k}].agent: missing; where does `group_proc host --name {}` listen?",
                        h.name
                    ),
                ),
            }
            for &id in &h.robots {
                check(
                    ids.contains(&id),
                    format!("placement.hosts[{k}].robots: robot {id} does not exist"),
                );
                check(
                    placed.insert(id),
                    format!("placement.hosts[{k}].robots: robot {id} is placed twice"),
                );
            }
        }
        for id in ids.difference(&placed) {
            check(
                false,
                format!("placement: robot {id} is on no host; add it to a host's robots"),
            );
        }
    }
}

/// The iceoryx2 prefix of host `index` of run `run`: `<run>h<index>_`. No host's prefix
/// is the beginning of another's, so hosts that share `/dev/shm` (network namespaces of
/// one machine) never open, list or remove each other's files. Fails when the suffix
/// makes the prefix too long: a run name of up to [`MAX_RUN_LEN`] characters always
/// leaves room (a launch request from the network can carry any run name).
pub fn try_host_prefix(run: &RunPrefix, index: usize) -> Result<RunPrefix, InvalidPrefix> {
    RunPrefix::new(&format!("{run}h{index}_")).map_err(|InvalidPrefix(prefix)| {
        InvalidPrefix(format!(
            "{prefix} (run name {run} is {} characters; with the host suffix it must stay within 40, so a run name has at most {MAX_RUN_LEN})",
            run.as_str().len()
        ))
    })
}

/// The longest run name whose every host prefix ([`try_host_prefix`], hosts
/// 0..[`MAX_HOSTS`]) is valid: 40 − len("h7_").
pub const MAX_RUN_LEN: usize = 37;

#[cfg(test)]
mod tests {
    use super::*;

    fn two_hosts() -> Placement {
        Placement {
            hosts: vec![
                Host {
                    name: "a".into(),
                    bridge: "tcp/10.0.0.1:7447".into(),
                    agent: None,
                    robots: vec![1, 2],
                },
                Host {
                    name: "b".into(),
                    bridge: "tcp/10.0.0.2:7447".into(),
                    agent: Some("tcp/10.0.0.2:7446".into()),
                    robots: vec![3],
                },
            ],
            lease_ms: 1000,
            agent_wait_s: 15.0,
        }
    }

    fn problems(p: &Placement, ids: &[u32]) -> Vec<String> {
        let ids: BTreeSet<u32> = ids.iter().copied().collect();
        let mut out = Vec::new();
        p.validate(&ids, &mut |ok, m| {
            if !ok {
                out.push(m)
            }
        });
        out
    }

    #[test]
    fn a_sound_placement_passes() {
        let p = two_hosts();
        assert!(problems(&p, &[1, 2, 3]).is_empty());
        assert_eq!(p.host_of(3), Some(1));
        assert_eq!(p.index_of("a"), Some(0));
    }

    #[test]
    fn every_robot_once_and_every_endpoint_sound() {
        let mut p = two_hosts();
        p.hosts[1].robots = vec![2, 9];
        p.hosts[1].agent = Some("udp/1.2.3.4:5".into());
        p.hosts[0].bridge = "tcp/10.0.0.1".into();
        let msgs = problems(&p, &[1, 2, 3]).join("\n");
        for needle in [
            "robot 2 is placed twice",
            "robot 9 does not exist",
            "robot 3 is on no host",
            "agent = \"udp/1.2.3.4:5\"",
            "bridge = \"tcp/10.0.0.1\"",
        ] {
            assert!(msgs.contains(needle), "{needle:?} missing from:\n{msgs}");
        }
    }

    #[test]
    fn the_agent_wait_is_a_finite_time_within_its_range() {
        for bad in [0.5, 601.0, f64::NAN, f64::INFINITY, -3.0] {
            let p = Placement {
                agent_wait_s: bad,
                ..two_hosts()
            };
            let msgs = problems(&p, &[1, 2, 3]).join("\n");
            assert!(msgs.contains("placement.agent_wait_s"), "{bad}: {msgs}");
        }
        for good in [1.0, 15.0, 600.0] {
            let p = Placement {
                agent_wait_s: good,
                ..two_hosts()
            };
            assert!(problems(&p, &[1, 2, 3]).is_empty(), "{good}");
        }
    }

    #[test]
    fn host_prefixes_do_not_nest() {
        let run = RunPrefix::new("fm_1_2_3_").unwrap();
        let a = try_host_prefix(&run, 1).unwrap();
        let b = try_host_prefix(&run, 10).unwrap();
        assert!(!b.as_str().starts_with(a.as_str()));
        assert!(!a.as_str().starts_with(b.as_str()));
    }

    #[test]
    fn a_run_name_too_long_for_the_host_suffix_is_an_error_not_a_panic() {
        let longest = RunPrefix::new(&"r".repeat(MAX_RUN_LEN)).unwrap();
        for index in 0..MAX_HOSTS {
            assert!(try_host_prefix(&longest, index).is_ok(), "host {index}");
        }
        for len in MAX_RUN_LEN + 1..=40 {
            let run = RunPrefix::new(&"r".repeat(len)).unwrap();
            let e = try_host_prefix(&run, 1).unwrap_err().to_string();
            assert!(e.contains(&format!("at most {MAX_RUN_LEN}")), "{e}");
        }
        let unique = RunPrefix::unique();
        assert!(unique.as_str().len() <= MAX_RUN_LEN, "{unique}");
    }
}
