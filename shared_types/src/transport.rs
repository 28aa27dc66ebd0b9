//! The iceoryx2 plumbing every process of a run shares.
//!
//! One run = one iceoryx2 `global.prefix` (its [`RunPrefix`]), so its files in `/dev/shm`
//! and in the iceoryx2 root folder are recognisable and never meet another run's.
//! Each service kind has one set of QoS settings, defined here, so that whichever
//! process creates a service, the others can open it.
//!
//! iceoryx2 cannot block on a subscriber, so every data service that someone waits for
//! is paired with an event service (`services::*_event`): the sender notifies after it
//! sends, the receiver blocks on its listener with a timeout.

use crate::messages::{
    LinkStats, PeerEntry, PeerHeader, PeerView, PlantHeader, PlantRobotRecord, PlantTelemetry,
    RobotTelemetry, TelemetryHeader,
};
use crate::services::RunPrefix;
use crate::MAX_ROBOTS;
use core::fmt::Debug;
use core::time::Duration;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::BackpressureAction;
use iceoryx2::prelude::*;

/// The iceoryx2 service flavour of the runtime: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;
/// What a payload must be to live in shared memory.
pub use iceoryx2::prelude::ZeroCopySend;
/// A publisher of payload `T`, named.
pub type Pub<T> = Port<Publisher<Ipc, T, ()>>;
/// A subscriber of payload `T`, named.
pub type Sub<T> = Port<Subscriber<Ipc, T, ()>>;
/// A publisher of header `H` and a slice of `E`, named.
pub type SlicePub<H, E> = Port<Publisher<Ipc, [E], H>>;
/// A subscriber of header `H` and a slice of `E`, named.
pub type SliceSub<H, E> = Port<Subscriber<Ipc, [E], H>>;
/// How many peer messages a subscriber holds per publisher ([`Qos::peer`]); past that the
/// oldest goes. A lockstep robot reads a neighbour's service to the end at least every
/// `PEER_BUFFER / 4` ticks, so a second publisher on it may send up to four samples a
/// tick and every one is still read (and, if malformed, refused and counted).
pub const PEER_BUFFER: usize = 16;

/// Robot j's peer messages, sent: a [`PeerHeader`] and its [`PeerEntry`]s.
pub type PeerPub = SlicePub<PeerHeader, PeerEntry>;
/// A neighbour's peer messages, received.
pub type PeerSub = SliceSub<PeerHeader, PeerEntry>;
/// Robot i's telemetry, sent: a [`TelemetryHeader`] and a [`LinkStats`] per link.
pub type TelemetryPub = SlicePub<TelemetryHeader, LinkStats>;
/// Robot i's telemetry, received.
pub type TelemetrySub = SliceSub<TelemetryHeader, LinkStats>;
/// The plant's record of a tick, sent: a [`PlantHeader`] and a [`PlantRobotRecord`] per
/// robot id.
pub type PlantRecordPub = SlicePub<PlantHeader, PlantRobotRecord>;
/// The plant's record of a tick, received.
pub type PlantRecordSub = SliceSub<PlantHeader, PlantRobotRecord>;
/// An event notifier, named.
pub type Notify = Port<Notifier<Ipc>>;
/// An event listener, named.
pub type Listen = Port<Listener<Ipc>>;

/// An iceoryx2 port that knows the name of its service, so that every error it reports
/// says where it happened (nobody keeps the name beside the port).
#[derive(Debug)]
pub struct Port<P> {
    port: P,
    service: String,
}

impl<P> Port<P> {
    fn new(port: P, service: &str) -> Self {
        Self {
            port,
            service: service.to_owned(),
        }
    }

    /// The name of the port's service.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// The iceoryx2 port itself (to attach a listener to a WaitSet, say).
    pub fn inner(&self) -> &P {
        &self.port
    }

    fn error(&self, what: &'static str, detail: impl Debug) -> IpcError {
        IpcError::Port {
            what,
            service: self.service.clone(),
            detail: format!("{detail:?}"),
        }
    }
}

/// Something iceoryx2 refused.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The node could not be created: is `/dev/shm` writable, is the prefix valid?
    #[error("cannot create the iceoryx2 node {node:?}: {detail}")]
    Node {
        /// The node's name.
        node: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A service could not be opened or created, or a port on it: usually a limit of
    /// the service (too many nodes or ports) or another run's leftovers.
    #[error("iceoryx2 service {service:?}: {detail}")]
    Service {
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// Sending, receiving or waiting failed on an open port.
    #[error("iceoryx2 {what} on {service:?}: {detail}")]
    Port {
        /// send, receive, notify or wait.
        what: &'static str,
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The run's iceoryx2 configuration file could not be written: check the folder.
    #[error("cannot write the iceoryx2 configuration {path}: {detail}")]
    ConfigFile {
        /// The file.
        path: String,
        /// Why.
        detail: String,
    },
}

/// QoS of one kind of publish/subscribe service.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    /// Samples a subscriber can hold per publisher.
    pub buffer: usize,
    /// Overwrite the oldest sample when a subscriber is full (else the publisher waits).
    pub overflow: bool,
    /// Publishers at once (a restarted process needs a slot while the dead one is cleaned).
    pub publishers: usize,
    /// Subscribers at once.
    pub subscribers: usize,
    /// Samples a subscriber that joins late still gets (at most `buffer`).
    pub history: usize,
}

/// Slots for processes that died and whose ports are not yet cleaned up.
const SPARE: usize = 8;

impl Qos {
    /// Plant → one robot, one sample a tick, read at once.
    pub const STATE: Qos = Qos {
        buffer: 4,
        overflow: true,
        publishers: 2,
        subscribers: 4,
        history: 0,
    };
    /// Robot → plant, one sample a tick.
    pub const CMD: Qos = Qos {
        buffer: 4,
        overflow: true,
        publishers: 4,
        subscribers: 2,
        history: 0,
    };
    /// Robot → its neighbours; the receiver reads it every tick, to the end at least
    /// every few ([`PEER_BUFFER`]). Per-publisher buffers, so a foreign publisher cannot
    /// push the real sender's samples out. Sized to the group's largest number of
    /// neighbours (every process of a run computes the same from the scenario): a
    /// publisher visits every subscriber slot on each send.
    pub const fn peer(max_neighbours: usize) -> Qos {
        Qos {
            buffer: PEER_BUFFER,
            overflow: true,
            publishers: 4,
            subscribers: max_neighbours + SPARE,
            history: 0,
        }
    }
    /// Process → supervisor. Never dropped: when the supervisor lags by this many ticks
    /// the publisher waits (bounded, see [`Transport::publisher`]).
    pub const TELEMETRY: Qos = Qos {
        buffer: 2048,
        overflow: false,
        publishers: 4,
        subscribers: 2,
        history: 0,
    };
    /// Supervisor → plant and robots: rows recorded; only the newest counts.
    pub const ACK: Qos = Qos {
        buffer: 2,
        overflow: true,
        publishers: 2,
        subscribers: MAX_ROBOTS + SPARE + 4,
        history: 0,
    };
    /// A bridge → the supervisor, once a second or on a change; the newest counts.
    pub const STATUS: Qos = Qos {
        buffer: 16,
        overflow: true,
        publishers: 2,
        subscribers: 2,
        history: 0,
    };
    /// Supervisor → everyone, rare. With a history: a death the supervisor reports
    /// before the plant has opened its ports (a robot killed in its first
    /// milliseconds) still reaches the plant.
    pub const CONTROL: Qos = Qos {
        buffer: 64,
        overflow: false,
        publishers: 2,
        subscribers: MAX_ROBOTS + SPARE + 4,
        history: 32,
    };
}

/// How long any wait blocks before the process checks that its peers are alive
/// (model.md §16: a slow process on a loaded machine is waited for, a dead one is noticed).
pub const WAIT_TIMEOUT: Duration = Duration::from_secs(1);

/// A blocking wait returns at least this often, so that a stop or a signal (SIGTERM
/// from a dying supervisor) is acted on within it; the peers' liveness is checked only
/// once a [`WAIT_TIMEOUT`]. (iceoryx2's wait resumes after a signal, so a waiting
/// process notices one only when its wait returns.)
pub const WAIT_SLICE: Duration = Duration::from_millis(100);

/// How long a publisher waits for a full, non-overflowing subscriber before it gives up:
/// a supervisor this far behind is stuck or dead.
pub const BACKPRESSURE_LIMIT: Duration = Duration::from_secs(10);

/// How many connections to publishers that left a subscriber keeps until it has read
/// what they sent (iceoryx2's `subscriber_expired_connection_buffer`, by default 128).
/// Every subscriber allocates room for that many connections of ~3.6 kB each when it is
/// made: 470 kB a subscriber, which for a complete graph of 64 (63 peer subscribers
/// per robot, 64 command subscribers in the plant) was 30 of a robot's 42 MB. A service
/// here has at most a few publishers, and a publisher leaves only with its process (a
/// kill or a death, then a restart), so a handful of them is plenty.
pub const EXPIRED_CONNECTIONS: usize = 8;

/// The iceoryx2 configuration of a run: the default one with the run's prefix, no
/// search for dead nodes on every service open, and room for [`EXPIRED_CONNECTIONS`].
///
/// iceoryx2 by default looks at every node attached to a service each time the service
/// is opened, reading each one's details file (TOML) and its lock: a complete graph of
/// 64 opens ~4,500 peer services with up to 64 nodes each, and that search was ~7 s of
/// its ~9 s start-up. Dead nodes are still cleaned up: by every node's creation (a
/// restarted robot's included, iceoryx2's `cleanup_dead_nodes_on_creation`) and by the
/// supervisor after it reaps a child and before it restarts one.
pub fn config(prefix: &RunPrefix) -> Result<Config, IpcError> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(prefix.as_str().as_bytes()).map_err(|e| IpcError::Node {
        node: String::new(),
        detail: format!("prefix {prefix:?} is not a valid file name: {e:?}"),
    })?;
    cfg.global.service.cleanup_dead_nodes_on_open = false;
    cfg.defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_CONNECTIONS;
    let root = Path::new(ICEORYX2_ROOT.as_bytes()).map_err(|e| IpcError::Node {
        node: String::new(),
        detail: format!("{ICEORYX2_ROOT} is not a valid path: {e:?}"),
    })?;
    cfg.global.set_root_path(&root);
    Ok(cfg)
}

/// Where `iox2` (iceoryx2's command-line tool) looks for its configuration, relative to
/// the folder it runs in: `cd DIR && iox2 service list` sees the run whose
/// [`config_toml`] is written there.
pub const CONFIG_FILE: &str = "config/iceoryx2.toml";

/// The iceoryx2 configuration of a run ([`config`]) as the TOML file iceoryx2 reads
/// (`Config::from_file`, and `iox2` from [`CONFIG_FILE`]).
pub fn config_toml(prefix: &RunPrefix) -> Result<String, IpcError> {
    let cfg = config(prefix)?;
    toml::to_string(&cfg).map_err(|e| IpcError::ConfigFile {
        path: CONFIG_FILE.to_owned(),
        detail: e.to_string(),
    })
}

/// Writes the run's iceoryx2 configuration into `dir`/[`CONFIG_FILE`]; returns its path.
pub fn write_config(
    dir: &std::path::Path,
    prefix: &RunPrefix,
) -> Result<std::path::PathBuf, IpcError> {
    let path = dir.join(CONFIG_FILE);
    let io = |e: std::io::Error| IpcError::ConfigFile {
        path: path.display().to_string(),
        detail: e.to_string(),
    };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    std::fs::write(&path, config_toml(prefix)?).map_err(io)?;
    Ok(path)
}

/// A publish/subscribe service builder with a [`Qos`] applied (one list of settings for
/// the fixed and the sliced payloads, whose builders are different types).
macro_rules! with_qos {
    ($builder:expr, $qos:expr) => {
        $builder
            .max_publishers($qos.publishers)
            .max_subscribers($qos.subscribers)
            .max_nodes(MAX_ROBOTS + 2 * SPARE)
            .subscriber_max_buffer_size($qos.buffer)
            .history_size($qos.history)
            .enable_safe_overflow($qos.overflow)
    };
}

/// A service kept open (see [`Transport::hold_service`]); dropping it lets it go.
pub struct ServiceHandle(#[allow(dead_code)] Box<dyn std::any::Any>);

impl Debug for ServiceHandle {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("ServiceHandle")
    }
}

/// One process's connection to a run.
#[derive(Debug)]
pub struct Transport {
    node: Node<Ipc>,
    config: Config,
    handles_signals: bool,
    prefix: String,
}

/// Set by SIGTERM and SIGINT once [`Transport::join`] handles them, never cleared.
static TERMINATION: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> =
    std::sync::OnceLock::new();

/// Makes SIGTERM and SIGINT set [`TERMINATION`] instead of ending the process.
///
/// Not iceoryx2's own handling (`SignalHandlingMode::HandleTerminationRequests`): it
/// records only the last signal, and whoever reads that record clears it — a WaitSet's
/// wait reads it, and so does iceoryx2 when it zeroes new shared memory — so the bridge,
/// which waits on a WaitSet and then asked iceoryx2, could miss its SIGTERM
/// (`tests/termination.rs`). iceoryx2 installs its recorder on its first use of
/// signals, replacing whatever was there; it is made to do that first here, so ours,
/// registered after it, stays.
fn handle_termination_signals() -> Result<(), IpcError> {
    if TERMINATION.get().is_some() {
        return Ok(());
    }
    let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, std::sync::Arc::clone(&flag)).map_err(|e| {
            IpcError::Node {
                node: String::new(),
                detail: format!("cannot handle signal {signal}: {e}"),
            }
        })?;
    }
    let _ = TERMINATION.set(flag);
    Ok(())
}

impl Transport {
    /// Joins the run `prefix` as node `name`. With `handle_signals` SIGINT and SIGTERM
    /// no longer end the process but are reported by [`Transport::termination_requested`]
    /// (those held back since start-up arrive now); the supervisor passes `false` and
    /// handles Ctrl-C itself.
    pub fn join(prefix: &RunPrefix, name: &str, handle_signals: bool) -> Result<Self, IpcError> {
        let config = config(prefix)?;
        let err = |detail: String| IpcError::Node {
            node: name.to_owned(),
            detail,
        };
        let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| err(format!("{e:?}")))?;
        if handle_signals {
            handle_termination_signals()?;
            crate::child::release_termination_signals();
        }
        Ok(Self {
            node,
            config,
            handles_signals: handle_signals,
            prefix: prefix.as_str().to_owned(),
        })
    }

    /// The node, for liveness checks.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The run's iceoryx2 configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// True once SIGINT or SIGTERM arrived (only with `handle_signals`). An atomic load,
    /// cheap enough for every tick.
    pub fn termination_requested(&self) -> bool {
        self.handles_signals
            && TERMINATION
                .get()
                .is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed))
    }

    fn service_name(name: &str) -> Result<ServiceName, IpcError> {
        ServiceName::new(name).map_err(|e| IpcError::Service {
            service: name.to_owned(),
            detail: format!("not a valid service name: {e:?}"),
        })
    }

    fn pubsub<T: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, IpcError>
    {
        let builder = self
            .node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<T>();
        with_qos!(builder, qos)
            .open_or_create()
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("{e:?}"),
            })
    }

    /// Like [`Transport::pubsub`], for a service of header `H` and a slice of `E`.
    fn sliced<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [E], H>,
        IpcError,
    > {
        let builder = self
            .node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<[E]>()
            .user_header::<H>();
        with_qos!(builder, qos)
            .open_or_create()
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("{e:?}"),
            })
    }

    /// Creates (or opens) publish/subscribe service `name` and keeps it for as long as
    /// the returned handle lives. The supervisor creates every service of a run this way
    /// before any child starts: a child killed while it created a service would leave
    /// it half made, and everyone who opens it after would fail (`HangsInCreation`).
    pub fn hold_service<T: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<ServiceHandle, IpcError> {
        Ok(ServiceHandle(Box::new(self.pubsub::<T>(name, qos)?)))
    }

    /// Like [`Transport::hold_service`], for a service of header `H` and a slice of `E`.
    pub fn hold_sliced_service<
        H: Debug + ZeroCopySend + 'static,
        E: Debug + ZeroCopySend + 'static,
    >(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<ServiceHandle, IpcError> {
        Ok(ServiceHandle(Box::new(self.sliced::<H, E>(name, qos)?)))
    }

    /// Like [`Transport::hold_service`], for event service `name`.
    pub fn hold_event(&self, name: &str) -> Result<ServiceHandle, IpcError> {
        Ok(ServiceHandle(Box::new(self.event(name)?)))
    }

    /// A publisher on `name`. On a non-overflowing service a full subscriber makes `send`
    /// wait (iceoryx2's adaptive wait: spin briefly, then sleep) for at most
    /// [`BACKPRESSURE_LIMIT`], then fail.
    pub fn publisher<T: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<Pub<T>, IpcError> {
        self.publisher_with(name, qos, WhenFull::Wait)
    }

    /// A publisher that never waits: on a non-overflowing service a sample a full
    /// subscriber cannot take is dropped for that subscriber (real-time telemetry: the
    /// recorder counts what it never got, the control loop is never held up).
    pub fn publisher_dropping<T: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<Pub<T>, IpcError> {
        self.publisher_with(name, qos, WhenFull::Drop)
    }

    fn publisher_with<T: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
        when_full: WhenFull,
    ) -> Result<Pub<T>, IpcError> {
        let service = self.pubsub::<T>(name, qos)?;
        backpressure(service.publisher_builder(), qos, when_full)
            .create()
            .map(|p| Port::new(p, name))
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("publisher: {e:?}"),
            })
    }

    /// A subscriber on `name`.
    pub fn subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<Sub<T>, IpcError> {
        self.pubsub::<T>(name, qos)?
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map(|p| Port::new(p, name))
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("subscriber: {e:?}"),
            })
    }

    /// A publisher of header `H` and slices of at most `max_len` entries on `name`: its
    /// shared memory is sized to `max_len`, so a sender's memory grows with what it
    /// sends, not with [`MAX_ROBOTS`]. On a service that does not overwrite, a full
    /// subscriber makes `send` wait as [`Transport::publisher`]'s does, or miss the
    /// sample as [`Transport::publisher_dropping`]'s does (`when_full`).
    pub fn sliced_publisher<
        H: Debug + ZeroCopySend + 'static,
        E: Debug + ZeroCopySend + 'static,
    >(
        &self,
        name: &str,
        qos: Qos,
        max_len: usize,
        when_full: WhenFull,
    ) -> Result<SlicePub<H, E>, IpcError> {
        let service = self.sliced::<H, E>(name, qos)?;
        backpressure(service.publisher_builder(), qos, when_full)
            // iceoryx2 cannot loan an empty slice's worth of memory for none at all
            .initial_max_slice_len(max_len.max(1))
            .create()
            .map(|p| Port::new(p, name))
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("publisher: {e:?}"),
            })
    }

    /// A subscriber of header `H` and slices of `E` on `name`.
    pub fn sliced_subscriber<
        H: Debug + ZeroCopySend + 'static,
        E: Debug + ZeroCopySend + 'static,
    >(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<SliceSub<H, E>, IpcError> {
        self.sliced::<H, E>(name, qos)?
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map(|p| Port::new(p, name))
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("subscriber: {e:?}"),
            })
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, IpcError> {
        self.node
            .service_builder(&Self::service_name(name)?)
            .event()
            .max_nodes(MAX_ROBOTS + 2 * SPARE)
            .max_listeners(MAX_ROBOTS + SPARE + 4)
            .max_notifiers(MAX_ROBOTS + SPARE + 4)
            .event_id_max_value(255)
            .open_or_create()
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("{e:?}"),
            })
    }

    /// A notifier on event service `name`.
    pub fn notifier(&self, name: &str) -> Result<Notify, IpcError> {
        self.event(name)?
            .notifier_builder()
            .create()
            .map(|p| Port::new(p, name))
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("notifier: {e:?}"),
            })
    }

    /// A listener on event service `name`.
    pub fn listener(&self, name: &str) -> Result<Listen, IpcError> {
        self.event(name)?
            .listener_builder()
            .create()
            .map(|p| Port::new(p, name))
            .map_err(|e| IpcError::Service {
                service: name.to_owned(),
                detail: format!("listener: {e:?}"),
            })
    }

    /// Whether a node named `name` of this run is alive.
    pub fn node_alive(&self, name: &str) -> bool {
        self.alive_nodes().iter().any(|n| n == name)
    }

    /// The names of this run's live nodes. One listing reads every node's details file,
    /// so a process asking about many nodes asks once.
    pub fn alive_nodes(&self) -> Vec<String> {
        let mut alive = Vec::new();
        let _ = Node::<Ipc>::list(&self.config, |state| {
            if let NodeState::Alive(view) = &state {
                if !process_of_lives(view) {
                    return CallbackProgression::Continue;
                }
                if let Some(d) = view.details() {
                    alive.push(d.name().as_str().to_owned());
                }
            }
            CallbackProgression::Continue
        });
        alive
    }

    /// Removes the resources of every dead node of this run; returns how many it removed.
    pub fn cleanup_dead_nodes(&self) -> usize {
        remove_unsized_segments(
            std::path::Path::new(SHM_ROOT),
            &self.prefix,
            UNSIZED_RECHECK,
        );
        let state = self.node.try_cleanup_dead_nodes();
        state.cleanups as usize
    }
}

/// What a publisher on a service that does not overwrite does when a subscriber's
/// buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WhenFull {
    /// Waits (iceoryx2's adaptive wait: spin briefly, then sleep) for at most
    /// [`BACKPRESSURE_LIMIT`], then fails.
    Wait,
    /// Goes on: that subscriber misses the sample.
    Drop,
}

/// A publisher builder with room for two loans and, on a service that does not
/// overwrite, `when_full`.
fn backpressure<'f, P, H>(
    builder: iceoryx2::service::port_factory::publisher::PortFactoryPublisher<'f, Ipc, P, H>,
    qos: Qos,
    when_full: WhenFull,
) -> iceoryx2::service::port_factory::publisher::PortFactoryPublisher<'f, Ipc, P, H>
where
    P: iceoryx2::prelude::IceoryxSend + Debug + ?Sized,
    H: Debug + ZeroCopySend,
{
    let builder = builder.max_loaned_samples(2);
    if qos.overflow {
        builder
    } else if when_full == WhenFull::Drop {
        builder.backpressure_strategy(BackpressureStrategy::DiscardData)
    } else {
        builder
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(|info: &iceoryx2::port::BackpressureInfo| {
                if info.elapsed_time < BACKPRESSURE_LIMIT {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Pub<T> {
    /// Sends `value`.
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        let sample = self.port.loan_uninit().map_err(|e| self.error("loan", e))?;
        sample
            .write_payload(value)
            .send()
            .map(|_| ())
            .map_err(|e| self.error("send", e))
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Sub<T> {
    /// Takes every sample waiting, oldest first, and hands each to `f`; returns how
    /// many there were.
    pub fn drain(&self, mut f: impl FnMut(T)) -> Result<usize, IpcError> {
        let mut n = 0;
        loop {
            match self.port.receive() {
                Ok(Some(sample)) => {
                    f(*sample.payload());
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(self.error("receive", e)),
            }
        }
    }

    /// Whether a sample may be waiting (a failed look says yes: the next drain will
    /// report the failure).
    pub fn may_have_samples(&self) -> bool {
        self.port.has_samples().unwrap_or(true)
    }
}

impl<
        H: Debug + ZeroCopySend + Copy + Default + 'static,
        E: Debug + ZeroCopySend + Copy + 'static,
    > SlicePub<H, E>
{
    /// The most entries one sample can hold.
    pub fn max_len(&self) -> usize {
        self.port.initial_max_slice_len()
    }

    /// Sends `header` with `entries` (at most [`SlicePub::max_len`] of them).
    pub fn send(&self, header: &H, entries: &[E]) -> Result<(), IpcError> {
        let mut sample = self
            .port
            .loan_slice_uninit(entries.len())
            .map_err(|e| self.error("loan", e))?;
        *sample.user_header_mut() = *header;
        sample
            .write_from_slice(entries)
            .send()
            .map(|_| ())
            .map_err(|e| self.error("send", e))
    }
}

impl PeerPub {
    /// Sends a peer message.
    pub fn send_peer(&self, msg: &PeerView<'_>) -> Result<(), IpcError> {
        self.send(msg.header, msg.entries)
    }
}

impl TelemetryPub {
    /// Sends a robot's telemetry: its header and its links.
    pub fn send_telemetry(&self, t: &RobotTelemetry) -> Result<(), IpcError> {
        self.send(&t.head, &t.links)
    }
}

impl PlantRecordPub {
    /// Sends the plant's record of a tick: its header and its robots' records.
    pub fn send_record(&self, t: &PlantTelemetry) -> Result<(), IpcError> {
        self.send(&t.head, &t.records)
    }
}

impl<H: Debug + ZeroCopySend + 'static, E: Debug + ZeroCopySend + 'static> SliceSub<H, E> {
    /// Takes every sample waiting, oldest first, and hands each to `f` where it lies in
    /// shared memory (header and entries borrowed: nothing is copied out unless `f`
    /// copies it); returns how many there were.
    pub fn drain_in_place(&self, mut f: impl FnMut(&H, &[E])) -> Result<usize, IpcError> {
        self.take_in_place_until(|header, entries| {
            f(header, entries);
            false
        })
    }

    /// Like [`SliceSub::drain_in_place`], but stops after the sample for which `f` says
    /// it is what the caller waited for; what comes after it stays for the next look.
    /// (A subscriber reads its publishers in a fixed order, each time from the first: a
    /// look that stops at every sample of one publisher would never reach the next. `f`
    /// should stop only at the one sample a look is for.)
    pub fn take_in_place_until(
        &self,
        mut f: impl FnMut(&H, &[E]) -> bool,
    ) -> Result<usize, IpcError> {
        let mut n = 0;
        loop {
            match self.port.receive() {
                Ok(Some(sample)) => {
                    n += 1;
                    if f(sample.user_header(), sample.payload()) {
                        return Ok(n);
                    }
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(self.error("receive", e)),
            }
        }
    }
}

impl PeerSub {
    /// Like [`SliceSub::drain_in_place`], each sample as a peer message.
    pub fn drain_peers(&self, mut f: impl FnMut(PeerView<'_>)) -> Result<usize, IpcError> {
        self.drain_in_place(|header, entries| f(PeerView { header, entries }))
    }

    /// Like [`SliceSub::take_in_place_until`], each sample as a peer message.
    pub fn take_peers_until(
        &self,
        mut f: impl FnMut(PeerView<'_>) -> bool,
    ) -> Result<usize, IpcError> {
        self.take_in_place_until(|header, entries| f(PeerView { header, entries }))
    }
}

impl Notify {
    /// Notifies the listeners with event id `id`.
    pub fn notify(&self, id: usize) -> Result<(), IpcError> {
        self.port
            .notify_with_custom_event_id(EventId::new(id))
            .map(|_| ())
            .map_err(|e| self.error("notify", e))
    }
}

impl Listen {
    /// Blocks until a notification arrives or `timeout` passes; consumes every pending
    /// notification. Returns whether any arrived.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        self.wait_ids(timeout, |_| {})
    }

    /// Like [`Port::wait`], handing every event id received to `on_id`.
    pub fn wait_ids(
        &self,
        timeout: Duration,
        mut on_id: impl FnMut(usize),
    ) -> Result<bool, IpcError> {
        // Zero: look without waiting. Otherwise iceoryx2's timed wait, which first looks at
        // the listener's notification state and only then blocks on its socket. (Blocking
        // in poll(2) on that socket directly loses wake-ups: a notifier that finds the state
        // still "notified" sends no byte, so the socket stays empty with an event pending.)
        // Its timeout is the socket's SO_RCVTIMEO, counted in kernel ticks (4 ms here), and
        // waits under a tick came back only with the next event: at least a millisecond is
        // asked for; deadlines are kept with plain sleeps, never with these waits.
        let outcome = if timeout.is_zero() {
            self.port.try_wait(|ev| on_id(ev.id.as_value()))
        } else {
            let timeout = timeout.max(Duration::from_millis(1));
            self.port.timed_wait(|ev| on_id(ev.id.as_value()), timeout)
        };
        match outcome {
            Ok(n) => Ok(n > 0),
            // a signal (SIGTERM from a dying parent, say) ends the wait early: the caller
            // checks `termination_requested` as after a timeout
            Err(ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(self.error("wait", e)),
        }
    }

    /// Takes the pending notifications without blocking, handing each id to `on_id`;
    /// returns whether there were any.
    pub fn take_ids(&self, mut on_id: impl FnMut(usize)) -> Result<bool, IpcError> {
        self.port
            .try_wait(|ev| on_id(ev.id.as_value()))
            .map(|n| n > 0)
            .map_err(|e| self.error("wait", e))
    }

    /// Consumes pending notifications without blocking.
    pub fn clear(&self) -> Result<(), IpcError> {
        self.take_ids(|_| {}).map(|_| ())
    }
}

/// How a process waits for its next message (`--wait`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Block on the event at once (the default: no CPU while waiting).
    #[default]
    Block,
    /// Poll the data for a bounded budget, then block: the wake-up of a blocked process
    /// costs tens of µs; a short spin catches a reply that is about to come.
    SpinThenBlock,
    /// Poll the data in shared memory until it comes (or the timeout), with a look at
    /// the events that carry none every [`POLL_LOOK`]: for dedicated cores only.
    Poll,
}

impl WaitStrategy {
    /// The name on the command line.
    pub fn as_str(&self) -> &'static str {
        match self {
            WaitStrategy::Block => "block",
            WaitStrategy::SpinThenBlock => "spin-then-block",
            WaitStrategy::Poll => "poll",
        }
    }
}

/// How often `--wait poll` looks at a listener for events that carry no data (a robot's
/// ready call, say) while it polls: those wait at most this long, or to the end of the
/// wait; every other turn of the poll reads shared memory only.
pub const POLL_LOOK: Duration = Duration::from_millis(50);

/// A wait strategy with its spin budget.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Waiter {
    /// How to wait.
    pub strategy: WaitStrategy,
    /// The spin budget of `spin-then-block`.
    pub spin: Duration,
}

impl Default for Waiter {
    fn default() -> Self {
        Self {
            strategy: WaitStrategy::Block,
            spin: Duration::from_micros(30),
        }
    }
}

impl Waiter {
    /// Waits at most `timeout` for `ready()` (data is there) or a notification on
    /// `listener`; event ids that arrive go to `on_id`. Returns whether anything came.
    /// Every strategy keeps the timeout, so a dead peer is noticed.
    pub fn wait(
        &self,
        listener: &Listen,
        timeout: Duration,
        mut ready: impl FnMut() -> bool,
        mut on_id: impl FnMut(usize),
    ) -> Result<bool, IpcError> {
        let budget = match self.strategy {
            WaitStrategy::Block => Duration::ZERO,
            WaitStrategy::SpinThenBlock => self.spin.min(timeout),
            WaitStrategy::Poll => timeout,
        };
        if !budget.is_zero() {
            // how often the spin looks for events that carry no data (ready calls): the
            // look is system calls (iceoryx2's try_wait reads the event's socket), so a
            // poll makes it rarely — between looks it reads shared memory only (`ready`,
            // and the clock, which the vDSO reads without a system call)
            let look_every = match self.strategy {
                WaitStrategy::Poll => POLL_LOOK,
                _ => Duration::from_millis(1),
            };
            let start = std::time::Instant::now();
            let mut looked = start;
            while start.elapsed() < budget {
                // data: go at once — the notifications that came with it are left for the
                // next blocking wait (one early return) or the periodic look below; a
                // system call here would sit between the data and the one waiting for it
                if ready() {
                    return Ok(true);
                }
                if looked.elapsed() >= look_every {
                    looked = std::time::Instant::now();
                    if listener.take_ids(&mut on_id)? {
                        return Ok(true);
                    }
                }
                std::hint::spin_loop();
            }
            if self.strategy == WaitStrategy::Poll {
                return listener.take_ids(on_id);
            }
        }
        listener.wait_ids(timeout, on_id)
    }

    /// Waits at most `timeout` for `word` to leave `seen` or for `ready()` (a run's
    /// wake-up words, [`crate::lockstep`]): `block` sleeps in one futex wait,
    /// `spin-then-block` polls for the spin budget first, `poll` reads shared memory
    /// only, to the timeout. Returns whether anything came.
    pub fn wait_word(
        &self,
        word: &std::sync::atomic::AtomicU32,
        seen: u32,
        timeout: Duration,
        ready: impl FnMut() -> bool,
    ) -> bool {
        let spin = match self.strategy {
            WaitStrategy::Block => None,
            WaitStrategy::SpinThenBlock => Some(self.spin),
            WaitStrategy::Poll => Some(timeout),
        };
        crate::lockstep::wait_word(word, seen, timeout, spin, ready)
    }
}

/// The run's wake-up words ([`crate::lockstep`]) if it has them (runs on one host do:
/// the supervisor makes them before any child starts).
pub fn open_words(prefix: &RunPrefix) -> Result<Option<crate::lockstep::Words>, IpcError> {
    crate::lockstep::Words::open(prefix).map_err(|e| IpcError::Service {
        service: crate::lockstep::path(prefix).display().to_string(),
        detail: e.to_string(),
    })
}

/// Makes run `prefix`'s wake-up words (the supervisor, before any child starts); they
/// are removed when the handle is dropped.
pub fn create_words(prefix: &RunPrefix) -> Result<crate::lockstep::Words, IpcError> {
    crate::lockstep::Words::create(prefix).map_err(|e| IpcError::Service {
        service: crate::lockstep::path(prefix).display().to_string(),
        detail: e.to_string(),
    })
}

/// Leaves a run: removes the resources of the run's dead nodes (a killed supervisor's,
/// say), drops this process's node, and if no node of the run is alive any more — this
/// process was the last one out — removes every file of the run's prefix, and the run's
/// folder `run_dir` (the supervisor's, where the scenario file is) if it is named for
/// the run.
pub fn leave(t: Transport, prefix: &RunPrefix, run_dir: Option<&std::path::Path>) {
    t.cleanup_dead_nodes();
    let config = t.config.clone();
    drop(t);
    let mut anyone = false;
    let _ = Node::<Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = &state {
            anyone |= process_of_lives(view);
        }
        CallbackProgression::Continue
    });
    if !anyone {
        remove_run_files(prefix);
        if let Some(dir) = run_dir {
            let named = dir
                .file_name()
                .is_some_and(|n| n.to_string_lossy() == format!("formation-{prefix}"));
            if named {
                let _ = std::fs::remove_dir_all(dir);
            }
        }
    }
}

/// How long a segment that has no size yet is watched before it is taken for a dead
/// creator's: a live one sizes its segment microseconds after making it.
pub const UNSIZED_RECHECK: Duration = Duration::from_millis(20);

/// Removes the shared-memory segments of run `prefix` in `shm` that have no size, name a
/// port of a process that is gone, and still have no size `recheck` later; returns them.
/// A process killed between making a segment and sizing it leaves one (zero bytes,
/// write-only), and iceoryx2 0.10 waits for such a segment without end when it opens it
/// (`posix_shared_memory` retries a zero-size mapping with no timeout): its cleanup of the
/// dead node never returned. Seen: robot 3 killed while it connected to its peers held
/// the supervisor and robot 2, as it left, for good. A segment of live processes only is
/// never touched, however long its creator takes. Called before every cleanup of dead
/// nodes.
pub fn remove_unsized_segments(
    shm: &std::path::Path,
    prefix: &str,
    recheck: Duration,
) -> Vec<std::path::PathBuf> {
    let unsized_now = || -> Vec<std::path::PathBuf> {
        let Ok(entries) = std::fs::read_dir(shm) else {
            return Vec::new();
        };
        entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
            .filter(|e| {
                e.metadata()
                    .is_ok_and(|m| m.file_type().is_file() && m.len() == 0)
            })
            // (last: it reads /proc, and only the few unsized segments need it)
            .filter(|e| names_a_dead_process(&e.file_name().to_string_lossy()))
            .map(|e| e.path())
            .collect()
    };
    let first = unsized_now();
    if first.is_empty() {
        return first;
    }
    std::thread::sleep(recheck);
    let still = unsized_now();
    first
        .into_iter()
        .filter(|p| still.contains(p))
        .filter(|p| std::fs::remove_file(p).is_ok())
        .collect()
}

/// Whether the process that made the node of `view` still lives. iceoryx2 calls a node
/// alive while its monitor's lock is held, and a killed process holds it until its last
/// thread is gone: its children are told of its death (PR_SET_PDEATHSIG) when the thread
/// that started them ends, and may look while another of its threads still tears down.
/// A supervisor killed that way left all its run's files once: each child, leaving,
/// saw its node "alive", and none thought itself the last. So a process whose main thread
/// is a zombie (or that is gone) counts as dead; one whose state cannot be read, alive.
fn process_of_lives(view: &iceoryx2::node::AliveNodeView<Ipc>) -> bool {
    view.id()
        .pid::<Ipc>()
        .map_or(true, |pid| pid_lives(pid.value()))
}

/// [`crate::child::process_lives`] for a pid as iceoryx2 gives it.
fn pid_lives(pid: i32) -> bool {
    crate::child::process_lives(u32::try_from(pid).unwrap_or(0))
}

/// Whether segment `name` belongs to a port of a process that is gone: iceoryx2 names a
/// port's segments by the ports' ids (`…_<id>_<id>.connection`, `…_<id>.data`), and an
/// id carries the process that made it.
fn names_a_dead_process(name: &str) -> bool {
    use iceoryx2_bb_posix::unique_system_id::UniqueSystemId;
    let stem = name.rsplit_once('.').map_or(name, |(stem, _)| stem);
    stem.rsplit('_')
        .map_while(|token| token.parse::<u128>().ok())
        // (a port id has its pid above the low 64 bits; a small number is no id)
        .filter(|&id| id > u128::from(u64::MAX))
        .any(|id| !pid_lives(UniqueSystemId::from(id).pid().value()))
}

/// Where a run's shared memory lives: iceoryx2's segments, our lockstep words, and
/// (under [`ICEORYX2_ROOT`]) iceoryx2's other files.
pub const SHM_ROOT: &str = "/dev/shm";

/// Where iceoryx2 keeps its node and service files: on the tmpfs of [`SHM_ROOT`], not in
/// iceoryx2's default `/tmp/iceoryx2`. Every port of every process makes a file there,
/// and on this kind of machine `/tmp` is ext4, whose inode allocation after many runs'
/// deletions made file creation a quarter of a complete graph's start-up.
pub const ICEORYX2_ROOT: &str = "/dev/shm/iceoryx2";

fn walk_run_files(dir: &std::path::Path, prefix: &str, out: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if e.file_name().to_string_lossy().starts_with(prefix) {
            out.push(path);
        } else if e.file_type().is_ok_and(|t| t.is_dir()) {
            walk_run_files(&path, prefix, out);
        }
    }
}

/// Every file and folder named with the run's prefix under `/dev/shm` (the iceoryx2
/// root folder included).
pub fn run_files(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    walk_run_files(std::path::Path::new(SHM_ROOT), prefix, &mut out);
    out
}

/// Removes every file and folder of [`run_files`], and the node folders nobody owns
/// ([`remove_orphan_node_folders`]); returns how many it removed.
pub fn remove_run_files(prefix: &RunPrefix) -> usize {
    let files = run_files(prefix.as_str())
        .iter()
        .filter(|p| remove_path(p))
        .count();
    let nodes = std::path::Path::new(ICEORYX2_ROOT).join("nodes");
    files + remove_orphan_node_folders(&nodes, ORPHAN_NODE_FOLDER_AGE).len()
}

/// How long an empty node folder without a node must have been unchanged before it is
/// taken for an orphan: a node makes its folder and its files within microseconds.
pub const ORPHAN_NODE_FOLDER_AGE: std::time::Duration = std::time::Duration::from_secs(1);

/// The node folders in `nodes` (iceoryx2's `<root>/nodes`) that no node owns: empty,
/// unchanged for `min_age`, and with no node's monitor file beside them. A process
/// killed while iceoryx2 made its node leaves one — named by the node's id alone,
/// without the run's prefix, so no run's cleanup finds it by name.
pub fn orphan_node_folders(
    nodes: &std::path::Path,
    min_age: std::time::Duration,
) -> Vec<std::path::PathBuf> {
    let Ok(entries) = std::fs::read_dir(nodes) else {
        return Vec::new();
    };
    let (mut folders, mut monitors) = (Vec::new(), Vec::new());
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            folders.push((name, e.path()));
        } else if let Some(stem) = name.strip_suffix(".node_monitor") {
            monitors.push(stem.to_owned());
        }
    }
    // a node's monitor is `<prefix><id>.node_monitor`, and every prefix ends in '_'
    let owned = |id: &str| {
        monitors
            .iter()
            .any(|m| m == id || m.strip_suffix(id).is_some_and(|p| p.ends_with('_')))
    };
    let unchanged_for = |path: &std::path::Path| {
        std::fs::symlink_metadata(path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
    };
    let empty = |path: &std::path::Path| {
        std::fs::read_dir(path).is_ok_and(|mut entries| entries.next().is_none())
    };
    folders
        .into_iter()
        .filter(|(id, path)| {
            !owned(id) && empty(path) && unchanged_for(path).is_some_and(|age| age >= min_age)
        })
        .map(|(_, path)| path)
        .collect()
}

/// Removes [`orphan_node_folders`]; returns what it removed (`rmdir` takes only an
/// empty folder, so one that a node fills meanwhile stays).
pub fn remove_orphan_node_folders(
    nodes: &std::path::Path,
    min_age: std::time::Duration,
) -> Vec<std::path::PathBuf> {
    orphan_node_folders(nodes, min_age)
        .into_iter()
        .filter(|path| std::fs::remove_dir(path).is_ok())
        .collect()
}

/// Removes a file, or a folder with what it holds; a link is removed, never followed.
/// Returns whether something was removed.
pub fn remove_path(path: &std::path::Path) -> bool {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(path).is_ok(),
        Ok(_) => std::fs::remove_file(path).is_ok(),
        Err(_) => false,
    }
}

/// CLOCK_MONOTONIC, ns: one clock for every process of this machine.
pub fn monotonic_ns() -> u64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
        .unwrap_or(0)
}

/// Keeps iceoryx2 to errors on stderr (`IOX2_LOG_LEVEL` overrides), so a run's output
/// is the runtime's own.
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_look_that_stops_leaves_the_rest_for_the_next_and_a_drain_reads_every_publisher() {
        use crate::messages::PeerMessage;
        quiet_logs();
        let prefix = RunPrefix::unique();
        let t = Transport::join(&prefix, "look", false).unwrap();
        let service = crate::services::peer(&prefix, 2);
        let sub = t
            .sliced_subscriber::<PeerHeader, PeerEntry>(&service, Qos::peer(1))
            .unwrap();
        let (first, second) = (
            t.sliced_publisher(&service, Qos::peer(1), 1, WhenFull::Wait)
                .unwrap(),
            t.sliced_publisher(&service, Qos::peer(1), 1, WhenFull::Wait)
                .unwrap(),
        );
        let send = |p: &PeerPub, tick: u64| {
            let mut m = PeerMessage::empty(2);
            m.header.tick = tick;
            p.send_peer(&m.view()).unwrap();
        };
        for tick in [4, 5, 6] {
            send(&first, tick);
        }
        send(&second, 9);
        let mut seen = Vec::new();
        let took = sub
            .take_peers_until(|m| {
                seen.push(m.header.tick);
                m.header.tick >= 5
            })
            .unwrap();
        assert_eq!((took, seen.as_slice()), (2, &[4, 5][..]));
        // the next look starts where this one stopped; a drain reaches the other
        // publisher, whose sample a look stopping at each sample would never reach
        seen.clear();
        sub.take_peers_until(|m| {
            seen.push(m.header.tick);
            true
        })
        .unwrap();
        assert_eq!(seen, [6]);
        seen.clear();
        assert_eq!(sub.drain_peers(|m| seen.push(m.header.tick)).unwrap(), 1);
        assert_eq!(seen, [9]);
        assert_eq!(sub.take_peers_until(|_| true).unwrap(), 0);
        drop((sub, first, second));
        leave(t, &prefix, None);
        remove_run_files(&prefix);
    }

    #[test]
    fn only_a_runs_segments_without_a_size_are_removed() {
        use iceoryx2_bb_posix::unique_system_id::UniqueSystemId;
        let shm =
            std::env::temp_dir().join(format!("formation-test-unsized-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&shm);
        std::fs::create_dir_all(&shm).expect("scratch folder");
        // a port id of this process, and one whose process is gone (pid 0x7fffffff)
        let mine = UniqueSystemId::new().expect("id").value();
        let gone = {
            let id = UniqueSystemId::from(mine);
            let shift = (0..4)
                .map(|k| k * 32)
                .find(|&k| (mine >> k) as u32 == id.pid().value() as u32)
                .expect("the pid is one of the id's words");
            (mine & !(0xffff_ffffu128 << shift)) | (0x7fff_ffffu128 << shift)
        };
        assert_eq!(UniqueSystemId::from(gone).pid().value(), 0x7fff_ffff);
        let segment = |run: &str, ids: &[u128], bytes: &[u8]| {
            let ids: Vec<String> = ids.iter().map(u128::to_string).collect();
            let p = shm.join(format!("{run}b9fc73e5c1_{}.connection", ids.join("_")));
            std::fs::write(&p, bytes).expect("segment");
            p
        };
        let corpse = segment("fm_1_0_", &[mine, gone], b"");
        let sized = segment("fm_1_0_", &[gone, gone], b"0123");
        let live = segment("fm_1_0_", &[mine, mine], b"");
        let other_run = segment("fm_2_0_", &[gone, mine], b"");
        assert_eq!(
            remove_unsized_segments(&shm, "fm_1_0_", Duration::ZERO),
            vec![corpse.clone()]
        );
        assert!(!corpse.exists() && sized.exists() && live.exists() && other_run.exists());
        assert!(remove_unsized_segments(&shm, "fm_1_0_", Duration::ZERO).is_empty());
        std::fs::remove_dir_all(&shm).expect("remove scratch");
    }

    #[test]
    fn only_empty_node_folders_that_no_node_owns_are_removed() {
        let nodes =
            std::env::temp_dir().join(format!("formation-test-nodes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&nodes);
        std::fs::create_dir_all(&nodes).expect("scratch folder");
        let folder = |id: &str| {
            let p = nodes.join(id);
            std::fs::create_dir(&p).expect("node folder");
            p
        };
        let orphan = folder("111");
        let owned = folder("222");
        let full = folder("333");
        std::fs::write(nodes.join("fm_1_0_222.node_monitor"), b"").expect("monitor");
        // a monitor whose id merely ends like another's owns nothing but its own
        std::fs::write(nodes.join("fm_1_0_4111.node_monitor"), b"").expect("monitor");
        std::fs::write(full.join("fm_1_0_x.service_tag"), b"").expect("tag");

        assert!(
            remove_orphan_node_folders(&nodes, Duration::from_secs(3600)).is_empty(),
            "a folder younger than the age is nobody's orphan yet"
        );
        assert_eq!(
            orphan_node_folders(&nodes, Duration::ZERO),
            vec![orphan.clone()]
        );
        assert!(orphan.exists(), "listing removes nothing");
        assert_eq!(
            remove_orphan_node_folders(&nodes, Duration::ZERO),
            vec![orphan.clone()]
        );
        assert!(!orphan.exists() && owned.exists() && full.exists());
        std::fs::remove_dir_all(&nodes).expect("remove scratch");
    }
}
