//! Who may do what on a run's Zenoh keys: the access control (Zenoh's `access_control`)
//! of every session the runtime opens over TLS.
//!
//! A peer is known by the common name of the certificate it showed ([`super::certs`]):
//! a host's name, or `viewer.<name>`. Everything not granted is refused (and dropped by
//! Zenoh before it reaches the runtime), both ways. What a run grants follows from its
//! `[placement]` ([`Policy::run`]):
//!
//! | who | may publish (put) | may declare |
//! | --- | --- | --- |
//! | the first host (plant, supervisor) | `state/*`, `control`, `agent/*/stop`; launch queries `formation/agent/*` | token `alive/<it>`, `supervisor` |
//! | a robot's host | that robot's `peer/i`, `cmd/i`, `telemetry/i`, `ready/i`; `stats/<it>`, `agent/<it>/status` | token `alive/<it>`, its agent's queryable and replies |
//! | every host | — | subscribers, liveliness subscribers and queries on `formation/**` |
//! | every viewer | — | subscribers on the viewer keys `view/**`; liveliness subscribers and queries on `formation/**` |
//!
//! and a session sends data and declarations to the run's hosts, but to a viewer only
//! the data of the viewer keys and liveliness tokens. A viewer reads a copy of the run's
//! frames ([`super::view`]) that is dropped when it stops reading: the run's own frames,
//! which a lockstep run sends with blocking congestion control, are never queued for a
//! viewer (its subscription to them is refused, and what of them would go to it is
//! dropped on the way out), so a viewer cannot slow the run. An agent, which serves
//! many runs, grants the same for every run ([`Policy::agent`]): only the run CA's
//! supervisors (`members.toml`; the first host given to `group_proc certs`) may ask it
//! to launch, put its stop or hold a run's `supervisor` token; the other hosts and the
//! viewers only watch.

use super::certs::Members;
use serde_json::{json, Value};
use shared_types::placement::Placement;
use shared_types::services::{keys, RunPrefix};

/// Which way a message goes, as seen by the session that checks it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// From the peer to this session.
    Ingress,
    /// From this session to the peer.
    Egress,
}

impl Flow {
    fn name(self) -> &'static str {
        match self {
            Flow::Ingress => "ingress",
            Flow::Egress => "egress",
        }
    }
}

/// A Zenoh message kind access control tells apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// A sample.
    Put,
    /// A deletion.
    Delete,
    /// A subscriber's declaration.
    DeclareSubscriber,
    /// A query (`get`).
    Query,
    /// A queryable's declaration.
    DeclareQueryable,
    /// A reply to a query.
    Reply,
    /// A liveliness token.
    LivelinessToken,
    /// A liveliness subscriber's declaration.
    DeclareLivelinessSubscriber,
    /// A liveliness query.
    LivelinessQuery,
}

impl Message {
    /// Every kind.
    pub const ALL: [Message; 9] = [
        Message::Put,
        Message::Delete,
        Message::DeclareSubscriber,
        Message::Query,
        Message::DeclareQueryable,
        Message::Reply,
        Message::LivelinessToken,
        Message::DeclareLivelinessSubscriber,
        Message::LivelinessQuery,
    ];

    fn name(self) -> &'static str {
        match self {
            Message::Put => "put",
            Message::Delete => "delete",
            Message::DeclareSubscriber => "declare_subscriber",
            Message::Query => "query",
            Message::DeclareQueryable => "declare_queryable",
            Message::Reply => "reply",
            Message::LivelinessToken => "liveliness_token",
            Message::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
            Message::LivelinessQuery => "liveliness_query",
        }
    }
}

/// What the run's hosts may declare: subscribers and liveliness subscribers and
/// queries.
const READ: [Message; 3] = [
    Message::DeclareSubscriber,
    Message::DeclareLivelinessSubscriber,
    Message::LivelinessQuery,
];

/// Every run's viewer keys ([`super::view`]), the only data a viewer reads.
const VIEW_KEYS: &str = "formation/*/view/**";

/// What a viewer may declare on every key: liveliness subscribers and queries (its
/// data subscribers only on the viewer keys).
const WATCH: [Message; 2] = [
    Message::DeclareLivelinessSubscriber,
    Message::LivelinessQuery,
];

/// One permission: certificates `who` may have `messages` on `keys` go `flow`.
#[derive(Debug, Clone, PartialEq)]
struct Grant {
    who: Vec<String>,
    flow: Flow,
    messages: Vec<Message>,
    keys: Vec<String>,
}

/// A session's access control: everything its grants do not allow is refused.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Policy {
    grants: Vec<Grant>,
}

impl Policy {
    fn grant(&mut self, who: &[String], flow: Flow, messages: &[Message], keys: Vec<String>) {
        if !who.is_empty() && !keys.is_empty() {
            self.grants.push(Grant {
                who: who.to_vec(),
                flow,
                messages: messages.to_vec(),
                keys,
            });
        }
    }

    /// What everyone reads and is sent, the same in every session: hosts `hosts` read
    /// every key, the CA's viewers only every run's viewer keys ([`VIEW_KEYS`]) and
    /// every liveliness token.
    fn readers(&mut self, hosts: &[String], members: &Members) {
        let view = VIEW_KEYS.to_owned();
        let viewers = members.viewer_names();
        let all: Vec<String> = hosts.iter().chain(&viewers).cloned().collect();
        let everything = || vec!["formation/**".to_owned()];
        self.grant(hosts, Flow::Ingress, &READ, everything());
        self.grant(
            &viewers,
            Flow::Ingress,
            &[Message::DeclareSubscriber],
            vec![view.clone()],
        );
        self.grant(&all, Flow::Ingress, &WATCH, everything());
        self.grant(hosts, Flow::Egress, &Message::ALL, everything());
        self.grant(&viewers, Flow::Egress, &[Message::Put], vec![view]);
        self.grant(
            &viewers,
            Flow::Egress,
            &[Message::LivelinessToken],
            everything(),
        );
    }

    /// The access control of run `run`'s sessions (bridges, the supervisor's) under
    /// `placement`: each host publishes only what its placement gives it.
    pub fn run(placement: &Placement, members: &Members, run: &RunPrefix) -> Policy {
        let root = keys::run(run);
        let mut p = Policy::default();
        for (k, h) in placement.hosts.iter().enumerate() {
            let me = std::slice::from_ref(&h.name);
            let mut puts = Vec::new();
            let mut tokens = vec![keys::alive(run, &h.name)];
            if k == 0 {
                puts.extend([
                    format!("{root}/state/*"),
                    keys::control(run),
                    format!("{root}/agent/*/stop"),
                ]);
                tokens.push(keys::supervisor(run));
                p.grant(
                    me,
                    Flow::Ingress,
                    &[Message::Query],
                    vec!["formation/agent/*".into()],
                );
            } else {
                puts.extend([keys::stats(run, &h.name), keys::agent_status(run, &h.name)]);
                p.grant(
                    me,
                    Flow::Ingress,
                    &[Message::DeclareQueryable, Message::Reply],
                    vec![keys::agent(&h.name)],
                );
            }
            for &i in &h.robots {
                puts.extend([
                    keys::peer(run, i),
                    keys::cmd(run, i),
                    keys::telemetry(run, i),
                    keys::ready(run, i),
                ]);
            }
            p.grant(me, Flow::Ingress, &[Message::Put], puts);
            p.grant(me, Flow::Ingress, &[Message::LivelinessToken], tokens);
        }
        let hosts: Vec<String> = placement.hosts.iter().map(|h| h.name.clone()).collect();
        p.readers(&hosts, members);
        p
    }

    /// The access control of host `me`'s agent, for every run: the CA's supervisors
    /// may ask it to launch, stop a run and hold a run's supervisor token.
    pub fn agent(me: &str, members: &Members) -> Policy {
        let hosts = &members.hosts;
        let supervisors = &members.supervisors;
        let mut p = Policy::default();
        p.grant(
            supervisors,
            Flow::Ingress,
            &[Message::Query],
            vec![keys::agent(me)],
        );
        p.grant(
            supervisors,
            Flow::Ingress,
            &[Message::Put],
            vec![format!("formation/*/agent/{me}/stop")],
        );
        p.grant(
            supervisors,
            Flow::Ingress,
            &[Message::LivelinessToken],
            vec!["formation/*/supervisor".into()],
        );
        p.readers(hosts, members);
        p
    }

    /// Whether certificate `who` may have `message` on `key` go `flow`: a grant of it
    /// whose key expression includes `key` (as Zenoh decides it).
    pub fn allows(&self, who: &str, flow: Flow, message: Message, key: &str) -> bool {
        let Ok(key) = zenoh::key_expr::KeyExpr::try_from(key) else {
            return false;
        };
        self.grants.iter().any(|g| {
            g.flow == flow
                && g.messages.contains(&message)
                && g.who.iter().any(|w| w == who)
                && g.keys.iter().any(|k| {
                    zenoh::key_expr::KeyExpr::try_from(k.as_str()).is_ok_and(|k| k.includes(&key))
                })
        })
    }

    /// Zenoh's `access_control` section: deny by default, one rule and one policy per
    /// grant, one subject per certificate name.
    pub fn to_json(&self) -> Value {
        let mut names: Vec<&String> = self.grants.iter().flat_map(|g| &g.who).collect();
        names.sort();
        names.dedup();
        let subject = |name: &str| format!("cn:{name}");
        let subjects: Vec<Value> = names
            .iter()
            .map(|n| json!({ "id": subject(n), "cert_common_names": [n] }))
            .collect();
        let rules: Vec<Value> = self
            .grants
            .iter()
            .enumerate()
            .map(|(k, g)| {
                json!({
                    "id": format!("g{k}"),
                    "permission": "allow",
                    "flows": [g.flow.name()],
                    "messages": g.messages.iter().map(|m| m.name()).collect::<Vec<_>>(),
                    "key_exprs": g.keys,
                })
            })
            .collect();
        let policies: Vec<Value> = self
            .grants
            .iter()
            .enumerate()
            .map(|(k, g)| {
                json!({
                    "rules": [format!("g{k}")],
                    "subjects": g.who.iter().map(|w| subject(w)).collect::<Vec<_>>(),
                })
            })
            .collect();
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::placement::Host;

    fn placement() -> Placement {
        let host = |name: &str, port: u16, robots: Vec<u32>| Host {
            name: name.into(),
            bridge: format!("tcp/127.0.0.1:{port}"),
            agent: (port != 1).then(|| format!("tcp/127.0.0.1:{}", port + 100)),
            robots,
        };
        Placement {
            hosts: vec![host("a", 1, vec![1, 2]), host("b", 2, vec![3])],
            lease_ms: 1000,
            agent_wait_s: 15.0,
        }
    }

    fn members() -> Members {
        Members {
            hosts: vec!["a".into(), "b".into(), "c".into()],
            viewers: vec!["lab".into()],
            supervisors: vec!["a".into()],
        }
    }

    #[test]
    fn each_host_publishes_only_what_its_placement_gives_it() {
        let run = RunPrefix::new("fm_1_").expect("run");
        let p = Policy::run(&placement(), &members(), &run);
        let put = |who: &str, key: &str| {
            p.allows(
                who,
                Flow::Ingress,
                Message::Put,
                &format!("formation/fm_1/{key}"),
            )
        };
        assert!(put("a", "state/3") && put("a", "control") && put("a", "agent/b/stop"));
        assert!(put("b", "cmd/3") && put("b", "peer/3") && put("b", "telemetry/3"));
        assert!(put("b", "ready/3") && put("b", "agent/b/status") && put("b", "stats/b"));
        // robot 3's host forges the plant's state, a STOP, robot 1's frames, a's status
        assert!(!put("b", "state/3") && !put("b", "control") && !put("b", "cmd/1"));
        assert!(!put("b", "agent/b/stop") && !put("b", "stats/a"));
        // the plant's host forges robot 3's command
        assert!(!put("a", "cmd/3"));
        // a viewer, and a host of the CA outside the run, publish nothing
        for who in ["viewer.lab", "c"] {
            assert!(!put(who, "state/3") && !put(who, "peer/3") && !put(who, "control"));
        }
        let token = |who: &str, key: &str| {
            p.allows(
                who,
                Flow::Ingress,
                Message::LivelinessToken,
                &format!("formation/fm_1/{key}"),
            )
        };
        assert!(token("a", "supervisor") && token("b", "alive/b"));
        assert!(!token("b", "supervisor") && !token("b", "alive/a"));
        assert!(!token("viewer.lab", "alive/b"));
    }

    #[test]
    fn the_runs_hosts_and_viewers_read_and_no_one_else() {
        let run = RunPrefix::new("fm_1_").expect("run");
        let p = Policy::run(&placement(), &members(), &run);
        let sub = |who: &str| {
            p.allows(
                who,
                Flow::Ingress,
                Message::DeclareSubscriber,
                "formation/**",
            )
        };
        assert!(sub("a") && sub("b"));
        assert!(!sub("c") && !sub("viewer.other"));
        let sent = |who: &str, m: Message| p.allows(who, Flow::Egress, m, "formation/fm_1/state/3");
        assert!(sent("b", Message::Put) && sent("b", Message::DeclareSubscriber));
        assert!(!sent("viewer.lab", Message::DeclareSubscriber) && !sent("c", Message::Put));
    }

    #[test]
    fn a_viewer_reads_the_viewer_keys_only_and_is_sent_nothing_else() {
        let run = RunPrefix::new("fm_1_").expect("run");
        let p = Policy::run(&placement(), &members(), &run);
        let sub =
            |key: &str| p.allows("viewer.lab", Flow::Ingress, Message::DeclareSubscriber, key);
        // the run's own keys, blocking in lockstep, are its members' alone
        for key in [
            "formation/**",
            "formation/fm_1/**",
            "formation/fm_1/state/3",
            "formation/*/*/*",
        ] {
            assert!(!sub(key), "{key}");
        }
        assert!(sub("formation/fm_1/view/**") && sub("formation/fm_1/view/state/3"));
        assert!(sub("formation/*/view/**"));
        let sent = |key: &str| p.allows("viewer.lab", Flow::Egress, Message::Put, key);
        assert!(sent("formation/fm_1/view/state/3") && sent("formation/fm_1/view/peer/1"));
        assert!(!sent("formation/fm_1/state/3") && !sent("formation/fm_1/peer/1"));
        // it still watches the hosts come and go
        assert!(p.allows(
            "viewer.lab",
            Flow::Ingress,
            Message::DeclareLivelinessSubscriber,
            "formation/fm_1/alive/*"
        ));
        assert!(p.allows(
            "viewer.lab",
            Flow::Egress,
            Message::LivelinessToken,
            "formation/fm_1/alive/b"
        ));
        // an agent's session sends a viewer no run's frames either
        let agent = Policy::agent("b", &members());
        assert!(!agent.allows(
            "viewer.lab",
            Flow::Ingress,
            Message::DeclareSubscriber,
            "formation/**"
        ));
        assert!(!agent.allows(
            "viewer.lab",
            Flow::Egress,
            Message::Put,
            "formation/fm_1/agent/b/status"
        ));
        assert!(agent.allows(
            "viewer.lab",
            Flow::Ingress,
            Message::DeclareSubscriber,
            "formation/fm_1/view/**"
        ));
    }

    #[test]
    fn an_agent_takes_launches_and_stops_from_its_supervisors_only() {
        let p = Policy::agent("b", &members());
        let may = |who: &str, m: Message, key: &str| p.allows(who, Flow::Ingress, m, key);
        assert!(may("a", Message::Query, "formation/agent/b"));
        // a host that is no supervisor, and a viewer, launch nothing and stop nothing
        assert!(!may("c", Message::Query, "formation/agent/b"));
        assert!(!may("b", Message::Put, "formation/fm_9/agent/b/stop"));
        assert!(!may("viewer.lab", Message::Query, "formation/agent/b"));
        assert!(may("a", Message::Put, "formation/fm_9/agent/b/stop"));
        assert!(!may(
            "viewer.lab",
            Message::Put,
            "formation/fm_9/agent/b/stop"
        ));
        assert!(!may("a", Message::Put, "formation/fm_9/agent/c/stop"));
        assert!(may(
            "a",
            Message::LivelinessToken,
            "formation/fm_9/supervisor"
        ));
        assert!(!may(
            "viewer.lab",
            Message::LivelinessToken,
            "formation/fm_9/supervisor"
        ));
    }

    #[test]
    fn the_policy_is_one_zenoh_accepts() {
        let run = RunPrefix::new("fm_1_").expect("run");
        for p in [
            Policy::run(&placement(), &members(), &run),
            Policy::agent("b", &members()),
        ] {
            let mut c = zenoh::Config::default();
            c.insert_json5("access_control", &p.to_json().to_string())
                .expect("zenoh takes the access control");
        }
    }
}
