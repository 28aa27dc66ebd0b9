//! The transports the latency benchmark compares, each with both ends: the driver (the
//! plant's role: N robots) and a peer (one robot). iceoryx2 goes through the runtime's
//! own transport module; UDP on loopback and Unix datagram sockets are what a user would
//! otherwise pick. Every end waits with the same three strategies.
//!
//! iceoryx2's data is woken two ways: `iceoryx2` as the runtime does on one host (the
//! run's tick word and doorbell in shared memory, `shared_types::lockstep`), and
//! `iceoryx2-events` with iceoryx2's own event service (a Unix datagram per notified
//! listener) — the path the runtime took before, measured beside it.

use super::wire::{self, CMD_BYTES, STATE_BYTES};
use shared_types::lockstep::Words;
use shared_types::messages::{BenchCmd, BenchState};
use shared_types::services::{self, RunPrefix};
use shared_types::transport::{
    self, IpcError, Listen, Notify, Pub, Qos, Sub, Transport, WaitStrategy, Waiter,
};
use std::io;
use std::net::UdpSocket;
use std::os::fd::{AsRawFd, RawFd};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Which transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// iceoryx2 publish/subscribe, woken through words in shared memory (as a run is).
    Iceoryx2,
    /// iceoryx2 publish/subscribe + iceoryx2's event service.
    Iceoryx2Events,
    /// UDP on 127.0.0.1.
    Udp,
    /// Unix datagram sockets.
    Uds,
}

impl Kind {
    /// The name in tables and on the command line.
    pub fn as_str(&self) -> &'static str {
        match self {
            Kind::Iceoryx2 => "iceoryx2",
            Kind::Iceoryx2Events => "iceoryx2-events",
            Kind::Udp => "udp",
            Kind::Uds => "uds",
        }
    }
}

/// A benchmark transport failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// iceoryx2 refused.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A socket failed.
    #[error("socket: {0}")]
    Io(#[from] io::Error),
}

pub use shared_types::transport::monotonic_ns as now_ns;

/// Receives one datagram from `fd` with the wait strategy, within `timeout` (the socket
/// has a read timeout of its own set, so a blocking receive returns now and then).
fn socket_recv(
    fd: RawFd,
    buf: &mut [u8],
    waiter: &Waiter,
    timeout: Duration,
) -> io::Result<Option<usize>> {
    use nix::sys::socket::{recv, MsgFlags};
    let start = Instant::now();
    let spin = match waiter.strategy {
        WaitStrategy::Block => Duration::ZERO,
        WaitStrategy::SpinThenBlock => waiter.spin,
        WaitStrategy::Poll => timeout,
    };
    while start.elapsed() < timeout {
        let flags = if start.elapsed() < spin {
            MsgFlags::MSG_DONTWAIT
        } else {
            MsgFlags::empty()
        };
        match recv(fd, buf, flags) {
            Ok(n) => return Ok(Some(n)),
            Err(nix::errno::Errno::EAGAIN) | Err(nix::errno::Errno::EINTR) => {
                if flags.contains(MsgFlags::MSG_DONTWAIT) {
                    std::hint::spin_loop();
                }
            }
            Err(e) => return Err(io::Error::from(e)),
        }
    }
    Ok(None)
}

/// A socket end of either kind (UDP or Unix datagram).
pub enum Socket {
    /// UDP on loopback.
    Udp(UdpSocket),
    /// A Unix datagram socket.
    Uds(UnixDatagram),
}

impl Socket {
    fn fd(&self) -> RawFd {
        match self {
            Socket::Udp(s) => s.as_raw_fd(),
            Socket::Uds(s) => s.as_raw_fd(),
        }
    }
}

/// How an iceoryx2 end wakes the other (the event ports boxed: they are large).
pub enum Wake {
    /// The tick word (driver → robots, one broadcast wake) and the doorbell (robots →
    /// driver).
    Words(Words),
    /// iceoryx2 events: the driver notifies `event/state`, the robots `event/cmd`
    /// (boxed: iceoryx2's ports are kilobytes, the words a pointer).
    Events {
        /// Tells the other side.
        notify: Box<Notify>,
        /// Woken by the other side.
        listen: Box<Listen>,
    },
}

impl Wake {
    fn open(
        t: &Transport,
        prefix: &RunPrefix,
        kind: Kind,
        driver: bool,
    ) -> Result<Self, LinkError> {
        let (out, into) = if driver {
            (
                services::bench_state_event(prefix),
                services::bench_cmd_event(prefix),
            )
        } else {
            (
                services::bench_cmd_event(prefix),
                services::bench_state_event(prefix),
            )
        };
        Ok(match kind {
            Kind::Iceoryx2Events => Wake::Events {
                notify: Box::new(t.notifier(&out)?),
                listen: Box::new(t.listener(&into)?),
            },
            _ if driver => Wake::Words(transport::create_words(prefix)?),
            _ => Wake::Words(
                transport::open_words(prefix)?
                    .ok_or_else(|| io::Error::other(format!("no wake-up words for {prefix}")))?,
            ),
        })
    }

    /// Driver: the states are out (`poll`: the robots look at the data, no wake).
    fn states_out(&self, waiter: &Waiter) -> Result<(), LinkError> {
        match self {
            Wake::Words(w) if waiter.strategy == WaitStrategy::Poll => {
                w.tick().fetch_add(1, std::sync::atomic::Ordering::Release);
            }
            Wake::Words(w) => w.publish_tick(),
            Wake::Events { .. } if waiter.strategy == WaitStrategy::Poll => {}
            Wake::Events { notify, .. } => notify.notify(0)?,
        }
        Ok(())
    }

    /// Robot: its answer is out (one wake of the driver per answer, as a socket's).
    fn answer_out(&self, waiter: &Waiter) -> Result<(), LinkError> {
        match self {
            Wake::Words(w) if waiter.strategy == WaitStrategy::Poll => {
                w.bell().fetch_add(1, std::sync::atomic::Ordering::Release);
            }
            Wake::Words(w) => w.ring(),
            Wake::Events { .. } if waiter.strategy == WaitStrategy::Poll => {}
            Wake::Events { notify, .. } => notify.notify(0)?,
        }
        Ok(())
    }

    /// Waits for the other side at most `timeout` (or until `ready()`); the driver
    /// waits on the doorbell, a robot on the tick word.
    fn wait(
        &self,
        waiter: &Waiter,
        driver: bool,
        timeout: Duration,
        ready: impl FnMut() -> bool,
    ) -> Result<(), LinkError> {
        match self {
            Wake::Words(w) => {
                let word = if driver { w.bell() } else { w.tick() };
                let seen = word.load(std::sync::atomic::Ordering::Acquire);
                waiter.wait_word(word, seen, timeout, ready);
            }
            Wake::Events { listen, .. } => {
                waiter.wait(listen, timeout, ready, |_| {})?;
            }
        }
        Ok(())
    }
}

/// The driver's end: sends states to N robots, receives their commands. (One exists
/// per measurement, so the iceoryx2 variant's size does not matter.)
#[allow(clippy::large_enum_variant)]
pub enum Driver {
    /// Over iceoryx2.
    Iceoryx2 {
        /// Kept alive for the ports.
        _transport: Transport,
        /// Per robot: state publisher, command subscriber.
        robots: Vec<(Pub<BenchState>, Sub<BenchCmd>)>,
        /// Wakes the robots, and is woken by their answers.
        wake: Wake,
        /// Answers taken but not yet handed out.
        ready: Vec<BenchCmd>,
    },
    /// Over a socket; the peers' addresses are learned from their hellos.
    Socket {
        /// The driver's socket.
        socket: Socket,
        /// Per robot (index id − 1): where it listens.
        udp_peers: Vec<Option<std::net::SocketAddr>>,
        /// Per robot: its socket path.
        uds_peers: Vec<Option<PathBuf>>,
    },
}

impl Driver {
    /// Opens the driver's end for `n` robots; `dir` holds the Unix sockets.
    pub fn open(
        kind: Kind,
        n: u32,
        prefix: &RunPrefix,
        dir: &Path,
    ) -> Result<(Self, String), LinkError> {
        match kind {
            Kind::Iceoryx2 | Kind::Iceoryx2Events => {
                let t = Transport::join(prefix, "bench-driver", false)?;
                let mut robots = Vec::new();
                for id in 1..=n {
                    robots.push((
                        t.publisher(&services::bench_state(prefix, id), Qos::STATE)?,
                        t.subscriber(&services::bench_cmd(prefix, id), Qos::CMD)?,
                    ));
                }
                let d = Driver::Iceoryx2 {
                    wake: Wake::open(&t, prefix, kind, true)?,
                    _transport: t,
                    robots,
                    ready: Vec::new(),
                };
                Ok((d, prefix.to_string()))
            }
            Kind::Udp => {
                let s = UdpSocket::bind("127.0.0.1:0")?;
                s.set_read_timeout(Some(transport::WAIT_SLICE))?;
                let endpoint = s.local_addr()?.to_string();
                let d = Driver::Socket {
                    socket: Socket::Udp(s),
                    udp_peers: vec![None; n as usize],
                    uds_peers: Vec::new(),
                };
                Ok((d, endpoint))
            }
            Kind::Uds => {
                let path = dir.join("driver.sock");
                let s = UnixDatagram::bind(&path)?;
                s.set_read_timeout(Some(transport::WAIT_SLICE))?;
                let d = Driver::Socket {
                    socket: Socket::Uds(s),
                    udp_peers: Vec::new(),
                    uds_peers: vec![None; n as usize],
                };
                Ok((d, path.display().to_string()))
            }
        }
    }

    /// Waits until every one of the `n` robots said hello (socket peers tell where
    /// they listen; iceoryx2 peers have their ports).
    pub fn await_peers(&mut self, n: u32, deadline: Duration) -> Result<bool, LinkError> {
        let start = Instant::now();
        let mut heard = vec![false; n as usize];
        while heard.iter().any(|h| !h) {
            if start.elapsed() > deadline {
                return Ok(false);
            }
            match self {
                Driver::Iceoryx2 { robots, wake, .. } => {
                    wake.wait(&Waiter::default(), true, transport::WAIT_SLICE, || {
                        robots.iter().any(|(_, s)| s.may_have_samples())
                    })?;
                    for (i, (_, sub)) in robots.iter().enumerate() {
                        sub.drain(|c| {
                            if c.seq == wire::CONTROL_SEQ {
                                heard[i] = true;
                            }
                        })?;
                    }
                }
                Driver::Socket {
                    socket,
                    udp_peers,
                    uds_peers,
                } => {
                    let mut buf = [0u8; 512];
                    let got = match socket {
                        Socket::Udp(s) => match s.recv_from(&mut buf) {
                            Ok((len, from)) => Some((len, Some(from), None)),
                            Err(_) => None,
                        },
                        Socket::Uds(s) => match s.recv_from(&mut buf) {
                            Ok((len, from)) => {
                                Some((len, None, from.as_pathname().map(Path::to_path_buf)))
                            }
                            Err(_) => None,
                        },
                    };
                    if let Some((len, udp, uds)) = got {
                        if let Some(c) =
                            wire::decode_cmd(&buf[..len]).filter(|c| c.seq == wire::CONTROL_SEQ)
                        {
                            let i = c.cmd.robot as usize - 1;
                            if i < heard.len() {
                                heard[i] = true;
                                if let Some(a) = udp {
                                    udp_peers[i] = Some(a);
                                }
                                if let Some(p) = uds {
                                    uds_peers[i] = Some(p);
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok(true)
    }

    /// Sends every robot `1..=n` the state `make(id)` builds (stamped as it is sent),
    /// and tells them; returns what was sent. iceoryx2: the notification follows the data
    /// (a robot woken by it must find the data; notifying first, to keep the system call
    /// off a spinning robot's path, loses wake-ups when the machine is loaded: a robot
    /// that wakes early and spins out its budget blocks again until its timeout); `poll`
    /// does not notify (the robots look at the data itself).
    pub fn send_all(
        &mut self,
        waiter: &Waiter,
        n: u32,
        mut make: impl FnMut(u32) -> BenchState,
    ) -> Result<Vec<BenchState>, LinkError> {
        let mut sent = Vec::with_capacity(n as usize);
        match self {
            Driver::Iceoryx2 { robots, wake, .. } => {
                for (id, (publisher, _)) in (1..=n).zip(robots.iter()) {
                    let m = make(id);
                    publisher.send(m)?;
                    sent.push(m);
                }
                wake.states_out(waiter)?;
            }
            Driver::Socket {
                socket,
                udp_peers,
                uds_peers,
            } => {
                for id in 1..=n {
                    let i = id as usize - 1;
                    let m = make(id);
                    let bytes = wire::encode_state(&m);
                    match socket {
                        Socket::Udp(u) => {
                            if let Some(a) = udp_peers[i] {
                                u.send_to(&bytes, a)?;
                            }
                        }
                        Socket::Uds(u) => {
                            if let Some(p) = &uds_peers[i] {
                                u.send_to(&bytes, p)?;
                            }
                        }
                    }
                    sent.push(m);
                }
            }
        }
        Ok(sent)
    }

    /// Receives one command, waiting with `waiter` for at most `timeout`.
    pub fn recv(
        &mut self,
        waiter: &Waiter,
        timeout: Duration,
    ) -> Result<Option<BenchCmd>, LinkError> {
        match self {
            Driver::Iceoryx2 {
                robots,
                wake,
                ready,
                ..
            } => {
                let start = Instant::now();
                loop {
                    if let Some(c) = ready.pop() {
                        return Ok(Some(c));
                    }
                    for (_, sub) in robots.iter() {
                        sub.drain(|c| ready.push(c))?;
                    }
                    if !ready.is_empty() {
                        continue;
                    }
                    let left = timeout.saturating_sub(start.elapsed());
                    if left.is_zero() {
                        return Ok(None);
                    }
                    wake.wait(waiter, true, left.min(transport::WAIT_SLICE), || {
                        robots.iter().any(|(_, s)| s.may_have_samples())
                    })?;
                }
            }
            Driver::Socket { socket, .. } => {
                let mut buf = [0u8; CMD_BYTES + 16];
                Ok(socket_recv(socket.fd(), &mut buf, waiter, timeout)?
                    .and_then(|n| wire::decode_cmd(&buf[..n])))
            }
        }
    }

    /// Tells every robot to stop.
    pub fn stop(&mut self, n: u32) -> Result<(), LinkError> {
        let stop = |id| BenchState {
            seq: wire::CONTROL_SEQ,
            sent_ns: 0,
            state: super::idle_state(id),
        };
        self.send_all(&Waiter::default(), n, stop).map(|_| ())
    }
}

/// A robot's end: receives its states, answers with its commands. (One per process.)
#[allow(clippy::large_enum_variant)]
pub enum Peer {
    /// Over iceoryx2.
    Iceoryx2 {
        /// Kept alive for the ports.
        _transport: Transport,
        /// Its states.
        state: Sub<BenchState>,
        /// Its commands.
        cmd: Pub<BenchCmd>,
        /// Woken when a state is out; wakes the driver when an answer is.
        wake: Wake,
    },
    /// Over a socket.
    Socket {
        /// The robot's socket.
        socket: Socket,
        /// Where the driver listens.
        udp_driver: Option<std::net::SocketAddr>,
        /// Where the driver listens.
        uds_driver: Option<PathBuf>,
    },
}

impl Peer {
    /// Opens robot `id`'s end towards the driver at `endpoint`, and says hello.
    pub fn open(kind: Kind, id: u32, endpoint: &str, dir: &Path) -> Result<Self, LinkError> {
        let hello = BenchCmd {
            seq: wire::CONTROL_SEQ,
            received_ns: 0,
            cmd: shared_types::messages::VelocityCommand {
                tick: 0,
                robot: id,
                flags: 0,
                u_v: 0.0,
                u_w: 0.0,
                sent_ns: 0,
            },
        };
        let peer = match kind {
            Kind::Iceoryx2 | Kind::Iceoryx2Events => {
                let prefix =
                    RunPrefix::new(endpoint).map_err(|e| io::Error::other(e.to_string()))?;
                let t = Transport::join(&prefix, &format!("bench-robot-{id}"), true)?;
                Peer::Iceoryx2 {
                    state: t.subscriber(&services::bench_state(&prefix, id), Qos::STATE)?,
                    wake: Wake::open(&t, &prefix, kind, false)?,
                    cmd: t.publisher(&services::bench_cmd(&prefix, id), Qos::CMD)?,
                    _transport: t,
                }
            }
            Kind::Udp => {
                let s = UdpSocket::bind("127.0.0.1:0")?;
                s.set_read_timeout(Some(transport::WAIT_SLICE))?;
                Peer::Socket {
                    socket: Socket::Udp(s),
                    udp_driver: Some(
                        endpoint
                            .parse()
                            .map_err(|e| io::Error::other(format!("{e}")))?,
                    ),
                    uds_driver: None,
                }
            }
            Kind::Uds => {
                let s = UnixDatagram::bind(dir.join(format!("peer-{id}.sock")))?;
                s.set_read_timeout(Some(transport::WAIT_SLICE))?;
                Peer::Socket {
                    socket: Socket::Uds(s),
                    udp_driver: None,
                    uds_driver: Some(PathBuf::from(endpoint)),
                }
            }
        };
        peer.send(&Waiter::default(), &hello)?;
        Ok(peer)
    }

    /// Sends a command (or the hello): the data, then — unless the driver polls — the
    /// notification that wakes it if it blocks.
    pub fn send(&self, waiter: &Waiter, c: &BenchCmd) -> Result<(), LinkError> {
        match self {
            Peer::Iceoryx2 { cmd, wake, .. } => {
                cmd.send(*c)?;
                wake.answer_out(waiter)?;
            }
            Peer::Socket {
                socket,
                udp_driver,
                uds_driver,
            } => {
                let bytes = wire::encode_cmd(c);
                match socket {
                    Socket::Udp(u) => {
                        if let Some(a) = udp_driver {
                            u.send_to(&bytes, a)?;
                        }
                    }
                    Socket::Uds(u) => {
                        if let Some(p) = uds_driver {
                            u.send_to(&bytes, p)?;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Receives the next state, waiting with `waiter` for at most `timeout`.
    pub fn recv(
        &self,
        waiter: &Waiter,
        timeout: Duration,
    ) -> Result<Option<BenchState>, LinkError> {
        match self {
            Peer::Iceoryx2 { state, wake, .. } => {
                let start = Instant::now();
                loop {
                    let mut got = None;
                    state.drain(|s| got = Some(s))?;
                    if got.is_some() {
                        return Ok(got);
                    }
                    let left = timeout.saturating_sub(start.elapsed());
                    if left.is_zero() {
                        return Ok(None);
                    }
                    wake.wait(waiter, false, left.min(transport::WAIT_SLICE), || {
                        state.may_have_samples()
                    })?;
                }
            }
            Peer::Socket { socket, .. } => {
                let mut buf = [0u8; STATE_BYTES + 16];
                Ok(socket_recv(socket.fd(), &mut buf, waiter, timeout)?
                    .and_then(|n| wire::decode_state(&buf[..n])))
            }
        }
    }
}
