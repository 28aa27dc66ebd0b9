//! The Zenoh side of runs across hosts: one configuration for every session the
//! runtime opens (bridges, host agents, the supervisor), and the messages between the
//! supervisor and the agents.
//!
//! Sessions are Zenoh peers joined by explicit endpoints: no multicast and no gossip
//! scouting, so a run meets exactly the hosts its scenario names. A peer silent for the
//! placement's lease (default 1 s) is taken for gone and its session closed; sessions to
//! `connect` endpoints are retried every 0.2–1 s until they come back.
//!
//! Every link is mutual TLS ([`Links::Tls`]): each end shows a certificate of the run CA
//! (`group_proc certs`), a peer without one cannot connect, and the session's access
//! control ([`super::acl`]) allows each certificate only what its placement gives it.
//! Plain TCP ([`Links::Insecure`]) only when asked for with `--insecure`.

use serde::{Deserialize, Serialize};
use zenoh::Wait;

/// A Zenoh session could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A configuration value was refused.
    #[error("zenoh configuration {key}: {detail}")]
    Config {
        /// The configuration key.
        key: &'static str,
        /// Zenoh's reason.
        detail: String,
    },
    /// The session did not open (an endpoint that cannot be listened on, say).
    #[error("cannot open a zenoh session (listen {listen:?}, connect {connect:?}): {detail}")]
    Open {
        /// Listen endpoints.
        listen: Vec<String>,
        /// Connect endpoints.
        connect: Vec<String>,
        /// Zenoh's reason.
        detail: String,
    },
    /// A run across hosts was asked for with neither certificates nor `--insecure`.
    #[error("the links of a run across hosts are mutual TLS: give --certs DIR (make one with `group_proc certs DIR --hosts a,b`), or --insecure for plain TCP that anyone on the network can read and forge")]
    NoCertificates,
    /// The certificates folder is unusable.
    #[error(transparent)]
    Certs(#[from] super::certs::CertError),
    /// A path Zenoh's configuration cannot hold.
    #[error("{0}: a certificate path must be UTF-8")]
    Path(std::path::PathBuf),
    /// Declaring or using a key failed.
    #[error("zenoh {what} {key}: {detail}")]
    Key {
        /// What was done.
        what: &'static str,
        /// The key.
        key: String,
        /// Zenoh's reason.
        detail: String,
    },
}

/// How a process's links are secured, as its command line says (`--certs DIR`,
/// `--insecure`, or neither).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum Security {
    /// Neither: fine for a run on one host, refused for a run across hosts.
    #[default]
    Unset,
    /// `--insecure`: plain TCP.
    Insecure,
    /// `--certs DIR`: mutual TLS with the certificates of folder DIR.
    Certs(std::path::PathBuf),
}

/// What every run across hosts on plain TCP says, on every run.
pub const INSECURE_WARNING: &str = "--insecure: this run's links are plain TCP, without authentication or encryption; anyone who reaches its ports can read every frame, forge states, commands and stops, and launch runs on the agents";

impl Security {
    /// The links of host (or viewer) `me`: its identity from the certificates folder,
    /// or plain TCP; [`NetError::NoCertificates`] when neither was asked for.
    pub fn links(&self, me: &str) -> Result<Links, NetError> {
        match self {
            Security::Unset => Err(NetError::NoCertificates),
            Security::Insecure => Ok(Links::Insecure),
            Security::Certs(dir) => {
                Ok(Links::Tls(Box::new(super::certs::Identity::load(dir, me)?)))
            }
        }
    }

    /// The flags that give a child process (a bridge) the same security.
    pub fn to_args(&self) -> Vec<String> {
        match self {
            Security::Unset => vec![],
            Security::Insecure => vec!["--insecure".into()],
            Security::Certs(dir) => vec!["--certs".into(), dir.display().to_string()],
        }
    }
}

/// How a session's links are made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Links {
    /// Plain TCP (`--insecure`).
    Insecure,
    /// Mutual TLS as this identity: its certificate shown, the peer's required and
    /// checked against the run CA.
    Tls(Box<super::certs::Identity>),
}

impl Links {
    /// `endpoint` (`tcp/<address>:<port>` or `tls/…`, as a placement names it) in the
    /// protocol of these links.
    pub fn endpoint(&self, endpoint: &str) -> String {
        let rest = endpoint
            .strip_prefix("tcp/")
            .or_else(|| endpoint.strip_prefix("tls/"))
            .unwrap_or(endpoint);
        match self {
            Links::Insecure => format!("tcp/{rest}"),
            Links::Tls(_) => format!("tls/{rest}"),
        }
    }

    /// The TLS settings of Zenoh's configuration (none for plain TCP).
    fn settings(&self) -> Result<Vec<(&'static str, String)>, NetError> {
        let Links::Tls(id) = self else {
            return Ok(vec![]);
        };
        let path = |p: &std::path::Path| {
            p.to_str()
                .map(|s| serde_json::Value::from(s).to_string())
                .ok_or_else(|| NetError::Path(p.to_path_buf()))
        };
        Ok(vec![
            ("transport/link/tls/root_ca_certificate", path(&id.ca)?),
            ("transport/link/tls/listen_certificate", path(&id.cert)?),
            ("transport/link/tls/listen_private_key", path(&id.key)?),
            ("transport/link/tls/connect_certificate", path(&id.cert)?),
            ("transport/link/tls/connect_private_key", path(&id.key)?),
            // a peer without a certificate of the run CA cannot connect
            ("transport/link/tls/enable_mtls", "true".into()),
            // the certificates name hosts, not addresses: who a peer is comes from its
            // certificate's common name, which the access control binds
            ("transport/link/tls/verify_name_on_connect", "false".into()),
            ("transport/link/tls/close_link_on_expiration", "true".into()),
        ])
    }
}

/// Opens a peer session listening on `listen` and connecting to `connect` (placement
/// endpoints, put into the protocol of `links`), with access control `acl` (over TLS).
pub fn open(
    listen: &[String],
    connect: &[String],
    lease_ms: u64,
    links: &Links,
    acl: Option<&super::acl::Policy>,
) -> Result<zenoh::Session, NetError> {
    // RUST_LOG=zenoh=debug shows Zenoh's own view (connections, retries) through this
    // process's log (shared_types::log); silent otherwise
    let mut c = zenoh::Config::default();
    let listen: Vec<String> = listen.iter().map(|e| links.endpoint(e)).collect();
    let connect: Vec<String> = connect.iter().map(|e| links.endpoint(e)).collect();
    let (listen, connect) = (&listen[..], &connect[..]);
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let settings: [(&'static str, String); 12] = [
        ("mode", "\"peer\"".into()),
        ("listen/endpoints", json(listen)),
        ("connect/endpoints", json(connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("transport/link/tx/lease", lease_ms.to_string()),
        // a keep-alive every lease / 10; the interval is also how long a closing link
        // may take to write out what it still queues (Zenoh's drain): a peer that
        // stopped reading costs a session's close that much
        ("transport/link/tx/keep_alive", "10".into()),
        // keep trying to reach the other hosts, whenever a link drops
        ("connect/timeout_ms", "-1".into()),
        ("connect/exit_on_failure", "false".into()),
        // a tick's burst (a state per remote robot, 3 KB peer messages) must not find
        // the queue full: 16 batches (Zenoh's default 2 dropped about one frame in 500
        // on an idle loopback link), and a droppable frame may wait half a 100 Hz tick
        ("transport/link/tx/queue/size/data", "16".into()),
        (
            "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
            "5000".into(),
        ),
        (
            "connect/retry",
            "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2.0 }".into(),
        ),
    ];
    let mut settings = settings.to_vec();
    settings.extend(links.settings()?);
    if let (Links::Tls(_), Some(acl)) = (links, acl) {
        settings.push(("access_control", acl.to_json().to_string()));
    }
    for (key, value) in settings {
        c.insert_json5(key, &value).map_err(|e| NetError::Config {
            key,
            detail: e.to_string(),
        })?;
    }
    zenoh::open(c).wait().map_err(|e| NetError::Open {
        listen: listen.to_vec(),
        connect: connect.to_vec(),
        detail: e.to_string(),
    })
}

/// Supervisor → agent: start this host's part of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LaunchRequest {
    /// The run's prefix (each host adds its own suffix).
    pub run: String,
    /// The host the agent is asked to be.
    pub host: String,
    /// The resolved scenario, TOML.
    pub scenario: String,
    /// `--wait` of every process (an unknown name fails the request's parse).
    pub wait: shared_types::transport::WaitStrategy,
    /// `--spin-us`.
    pub spin_us: u64,
    /// Real-time mode.
    pub realtime: bool,
    /// The run key, 64 hex digits ([`crate::hosts::seal`]): what the host's bridge
    /// seals its frames with and checks the others' against (a request without one is
    /// refused).
    #[serde(default)]
    pub key: String,
}

/// How long closing a session may take at most. A peer that stopped reading (a
/// SIGSTOPped viewer) costs a close a keep-alive interval (Zenoh's drain of the link's
/// queue) and 20 ms (the TLS link's flush, `vendor/zenoh-link-tls`) — 120 ms at the
/// default lease — where Zenoh's own bound is 10 s; this is the bound for the rest.
/// A session is closed only when its process's part of the run is over, so nothing
/// that matters to the run is still queued; the peers notice the rest by the lease.
pub const CLOSE_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(300);

/// Closes `session`, waiting at most [`CLOSE_TIMEOUT`] (Zenoh's own close timeout is not
/// public API): a close still under way then goes on in its thread until the process
/// exits.
pub fn close(session: &zenoh::Session) {
    use zenoh::Wait;
    let (done, closed) = std::sync::mpsc::channel();
    let session = session.clone();
    let spawned = std::thread::Builder::new()
        .name("zenoh-close".into())
        .spawn(move || {
            let _ = done.send(session.close().wait());
        });
    if spawned.is_ok() && closed.recv_timeout(CLOSE_TIMEOUT).is_err() {
        tracing::debug!("the Zenoh session did not close within {CLOSE_TIMEOUT:?}; leaving it");
    }
}

/// The longest launch request an agent reads, bytes (a scenario is a few KB).
pub const MAX_REQUEST_BYTES: usize = 256 * 1024;

/// The largest `spin_us` an agent accepts, µs: a tenth of a 100 Hz tick. A budget
/// beyond it only burns the host's cores (a spin that long is a poll).
pub const MAX_SPIN_US: u64 = 1000;

/// Why an agent refuses a launch request; the requester is told, the agent serves on.
#[derive(Debug, thiserror::Error)]
pub enum LaunchRefusal {
    /// The request is larger than [`MAX_REQUEST_BYTES`].
    #[error("the request is {0} bytes; an agent reads at most {MAX_REQUEST_BYTES}")]
    TooLarge(usize),
    /// The request is not a launch request's JSON.
    #[error("not a launch request: {0}")]
    Malformed(String),
    /// The run name cannot name this host's files and keys.
    #[error("run name {name:?}: {why}")]
    RunName {
        /// The name, cut to 60 characters.
        name: String,
        /// What is wrong with it.
        why: String,
    },
    /// The request is for another host.
    #[error("the request is for host {asked:?}, this agent is {me:?}")]
    OtherHost {
        /// The host asked for.
        asked: String,
        /// This agent's name.
        me: String,
    },
    /// The spin budget is beyond [`MAX_SPIN_US`].
    #[error("spin_us {0} µs is beyond the agent's bound of {MAX_SPIN_US} µs")]
    Spin(u64),
    /// `poll` would pin more robot processes than the host has cores.
    #[error("wait = poll with {robots} robots on a host of {cores} cores would pin every core; use block or spin-then-block")]
    PollOversubscribed {
        /// Robots on this host.
        robots: usize,
        /// Cores of this host.
        cores: usize,
    },
    /// The scenario does not parse or validate, or gives this host no robots.
    #[error("scenario: {0}")]
    Scenario(String),
    /// The run key is missing or malformed.
    #[error("run key: {0}")]
    Key(String),
}

impl LaunchRefusal {
    /// A run-name refusal, with the name cut to 60 characters for the message.
    fn run_name(name: &str, why: impl std::fmt::Display) -> Self {
        LaunchRefusal::RunName {
            name: name.chars().take(60).collect(),
            why: why.to_string(),
        }
    }
}

/// A launch request whose every field was checked against agent `me`.
#[derive(Debug, Clone)]
pub struct CheckedLaunch {
    /// The request.
    pub request: LaunchRequest,
    /// Its run.
    pub run: shared_types::services::RunPrefix,
    /// This host's prefix in it.
    pub prefix: shared_types::services::RunPrefix,
    /// The robots this host runs (its own in the scenario's `[placement]`, no other).
    pub robots: Vec<u32>,
    /// Those robots and their neighbours: the robots whose services this host has.
    pub with_neighbours: Vec<u32>,
    /// The scenario's largest neighbourhood (the peer services' size).
    pub max_neighbours: usize,
    /// The run key.
    pub key: crate::hosts::seal::RunKey,
    /// The supervisor's host (the placement's first): its key seals the stop.
    pub supervisor_host: String,
}

impl LaunchRequest {
    /// Decodes and checks a launch request field by field for agent `me` on a host of
    /// `cores` cores: its size, its run name (a valid prefix with every host's suffix),
    /// its host, its spin budget, its wait strategy against the host's cores, its
    /// scenario (parsed and validated, with this host in its `[placement]` after the
    /// first and robots of its own), its run key.
    pub fn check(bytes: &[u8], me: &str, cores: usize) -> Result<CheckedLaunch, LaunchRefusal> {
        use shared_types::placement::{try_host_prefix, MAX_RUN_LEN};
        use shared_types::services::RunPrefix;
        if bytes.len() > MAX_REQUEST_BYTES {
            return Err(LaunchRefusal::TooLarge(bytes.len()));
        }
        let request: LaunchRequest =
            serde_json::from_slice(bytes).map_err(|e| LaunchRefusal::Malformed(e.to_string()))?;
        let name = &request.run;
        if name.chars().count() > MAX_RUN_LEN {
            return Err(LaunchRefusal::run_name(
                name,
                format!(
                    "{} characters; a run name has at most {MAX_RUN_LEN}",
                    name.chars().count()
                ),
            ));
        }
        let run = RunPrefix::new(name).map_err(|e| LaunchRefusal::run_name(name, e))?;
        if request.host != me {
            return Err(LaunchRefusal::OtherHost {
                asked: request.host.chars().take(60).collect(),
                me: me.to_owned(),
            });
        }
        if request.spin_us > MAX_SPIN_US {
            return Err(LaunchRefusal::Spin(request.spin_us));
        }
        let scenario =
            shared_types::scenario::Scenario::from_toml(&request.scenario, "<launch request>")
                .map_err(|e| LaunchRefusal::Scenario(e.to_string()))?;
        let placement = scenario
            .placement
            .as_ref()
            .ok_or_else(|| LaunchRefusal::Scenario("it has no [placement]".into()))?;
        let index = placement.index_of(me).filter(|&k| k > 0).ok_or_else(|| {
            LaunchRefusal::Scenario(format!(
                "its [placement] has no host {me:?} after the first"
            ))
        })?;
        let robots = placement.hosts[index].robots.clone();
        if robots.is_empty() {
            return Err(LaunchRefusal::Scenario(format!(
                "its [placement] gives host {me:?} no robots"
            )));
        }
        if request.wait == shared_types::transport::WaitStrategy::Poll && robots.len() > cores {
            return Err(LaunchRefusal::PollOversubscribed {
                robots: robots.len(),
                cores,
            });
        }
        let prefix = try_host_prefix(&run, index).map_err(|e| LaunchRefusal::run_name(name, e))?;
        let key = crate::hosts::seal::RunKey::from_hex(&request.key).map_err(LaunchRefusal::Key)?;
        let mut with_neighbours = robots.clone();
        for &id in &robots {
            with_neighbours.extend(scenario.neighbours(id));
        }
        with_neighbours.sort_unstable();
        with_neighbours.dedup();
        Ok(CheckedLaunch {
            request,
            run,
            prefix,
            max_neighbours: scenario.max_neighbours(),
            robots,
            with_neighbours,
            key,
            supervisor_host: placement.first().name.clone(),
        })
    }
}

/// Agent → supervisor: what became of the run's processes on its host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum AgentStatus {
    /// The host's bridge and robots are started.
    Started,
    /// A robot process ended.
    RobotExited {
        /// Which robot.
        robot: u32,
        /// Whether it ended well (ran to the end, or was stopped).
        success: bool,
        /// Whether it ran its last tick (exit 0).
        finished: bool,
        /// How it ended, as the OS says.
        status: String,
    },
    /// Every process of the run on this host has ended and its shared memory is gone.
    Done,
}

/// Puts `value` as JSON on `key`.
pub fn put_json<T: Serialize>(
    session: &zenoh::Session,
    key: &str,
    value: &T,
) -> Result<(), NetError> {
    let bytes = serde_json::to_vec(value).map_err(|e| NetError::Key {
        what: "encode for",
        key: key.to_owned(),
        detail: e.to_string(),
    })?;
    session.put(key, bytes).wait().map_err(|e| NetError::Key {
        what: "put",
        key: key.to_owned(),
        detail: e.to_string(),
    })
}

/// Calls `on_payload` with every payload put on `key` (until the subscriber is dropped).
pub fn subscribe(
    session: &zenoh::Session,
    key: String,
    on_payload: impl Fn(Vec<u8>) + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>, NetError> {
    session
        .declare_subscriber(key.clone())
        .callback(move |s| on_payload(s.payload().to_bytes().into_owned()))
        .wait()
        .map_err(|e| NetError::Key {
            what: "declare subscriber",
            key,
            detail: e.to_string(),
        })
}

/// Calls `on_change(key, alive)` whenever a liveliness token matching `key` appears or
/// goes (the ones present now included).
pub fn watch(
    session: &zenoh::Session,
    key: String,
    on_change: impl Fn(&str, bool) + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>, NetError> {
    session
        .liveliness()
        .declare_subscriber(key.clone())
        .history(true)
        .callback(move |s| {
            on_change(
                s.key_expr().as_str(),
                s.kind() == zenoh::sample::SampleKind::Put,
            )
        })
        .wait()
        .map_err(|e| NetError::Key {
            what: "declare liveliness subscriber",
            key,
            detail: e.to_string(),
        })
}

/// A liveliness token on `key`: present while it is held and the session is heard.
pub fn token(
    session: &zenoh::Session,
    key: String,
) -> Result<zenoh::liveliness::LivelinessToken, NetError> {
    session
        .liveliness()
        .declare_token(key.clone())
        .wait()
        .map_err(|e| NetError::Key {
            what: "declare liveliness token",
            key,
            detail: e.to_string(),
        })
}
