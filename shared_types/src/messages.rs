//! The payloads of the formation runtime (model.md §13, §16).
//!
//! Every payload is a `#[repr(C)]` struct of plain numbers, so it can live in iceoryx2
//! shared memory unchanged. Each has a stable `type_name`, so processes built
//! separately still agree on it. Boolean facts travel as bits of a `flags` word. All are
//! fixed-size but the peer message, a [`PeerHeader`] and a slice of [`PeerEntry`]s as
//! long as what its sender knows (model.md §13).

use crate::MAX_ROBOTS;
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// `PlantState::flags`: the base limited the last linear command (|u_v| > v_max).
pub const LIMITED_LINEAR: u32 = 1 << 0;
/// `PlantState::flags`: the base limited the last angular command (|u_ω| > ω_max).
pub const LIMITED_ANGULAR: u32 = 1 << 1;
/// `PlantState::flags`: the command watchdog fired; the base is braking to a stop.
pub const WATCHDOG: u32 = 1 << 2;
/// `PlantState::flags`: the robot is gone from the run (killed or dead, not restarted);
/// in [`PlantTelemetry`]: it did not take part in this tick.
pub const GONE: u32 = 1 << 3;
/// In [`PlantTelemetry`] (real time): the robot's command for this tick did not come
/// in time; the plant held its previous one.
pub const NO_COMMAND: u32 = 1 << 4;

/// `VelocityCommand::flags`: the controller's output for this tick was not finite (NaN
/// or infinite, e.g. an unstable gain or a model far from the base); the robot sends
/// u_v = u_ω = 0 instead, so the plant still gets a command it can apply and the run
/// goes on (a refused command would leave the lockstep plant waiting for ever).
pub const COMMAND_INVALID: u32 = 1 << 0;

/// What the plant tells robot i at the start of tick k (service `state/i`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::PlantState")
)]
pub struct PlantState {
    /// Lockstep tick index k; the state is the one at t = k·dt.
    pub tick: u64,
    /// Simulated time k·dt, s.
    pub t_s: f64,
    /// Robot id (1-based).
    pub robot: u32,
    /// Bits: [`LIMITED_LINEAR`], [`LIMITED_ANGULAR`], [`WATCHDOG`], [`GONE`].
    pub flags: u32,
    /// True pose from the pose sensor: x, m.
    pub x: f64,
    /// True pose: y, m.
    pub y: f64,
    /// True pose: heading θ, rad, wrapped to (−π, π].
    pub theta: f64,
    /// Odometry: linear velocity v the wheels turn, m/s.
    pub v: f64,
    /// Odometry: angular velocity ω, rad/s.
    pub omega: f64,
}

/// The velocity command robot i sends to its base for tick k (service `cmd/i`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::VelocityCommand")
)]
pub struct VelocityCommand {
    /// The tick whose state this command answers.
    pub tick: u64,
    /// Robot id (1-based).
    pub robot: u32,
    /// Bits: [`COMMAND_INVALID`].
    pub flags: u32,
    /// Demanded linear velocity u_v, m/s (the base clamps it).
    pub u_v: f64,
    /// Demanded angular velocity u_ω, rad/s (the base clamps it).
    pub u_w: f64,
    /// CLOCK_MONOTONIC when the robot sent it, ns (for the cycle latency; 0: unknown).
    pub sent_ns: u64,
}

/// `PeerHeader::flags`: the sender has started its reference (τ ≥ t_start).
pub const STARTED: u32 = 1 << 0;
/// `PeerHeader::flags`: the sender restarted and is still driving back to its slot.
pub const REJOINING: u32 = 1 << 1;

/// The most entries a peer message can have: an echo per neighbour and an error per
/// robot of the group, each at most [`MAX_ROBOTS`].
pub const MAX_PEER_ENTRIES: usize = 2 * MAX_ROBOTS;

/// The fixed part of what robot j tells its neighbours once a tick (service `peer/j`,
/// model.md §16 step 7): iceoryx2's user header of the sample, whose payload is the
/// slice of [`PeerEntry`]s it counts — `echoes` echoes, then `errors` error entries.
/// Sizing the slice to what the sender knows keeps a message as small as its
/// neighbourhood (and, with formation feedback, its group), not [`MAX_ROBOTS`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::PeerHeader")
)]
pub struct PeerHeader {
    /// The sender's tick index.
    pub tick: u64,
    /// Sender's robot id (1-based).
    pub from: u32,
    /// Bits: [`STARTED`], [`REJOINING`].
    pub flags: u32,
    /// Send stamp in the sender's hardware clock c_j, s.
    pub clock_s: f64,
    /// Send stamp in the sender's synchronized clock τ_j, s.
    pub tau_s: f64,
    /// The sender's clock correction a_j, s.
    pub offset_s: f64,
    /// The sender's estimate ξ_j of the virtual structure (x m, y m, θ rad).
    pub xi: [f64; 3],
    /// Its rate ξ̇_j.
    pub xi_dot: [f64; 3],
    /// The sender's tracking error e_j = r_j − r_jd, global frame, m.
    pub e: [f64; 2],
    /// Virtual time λ_j, s (formation feedback).
    pub lambda_s: f64,
    /// Its rate λ̇_j.
    pub lambda_dot: f64,
    /// How many of the entries are echoes (the first ones).
    pub echoes: u32,
    /// How many are error-table entries (the ones after the echoes).
    pub errors: u32,
}

/// One entry of a peer message's slice: an echo of a neighbour's newest message (model.md
/// §8) or one robot's entry of the group error table (model.md §7, formation feedback).
/// Both kinds are a robot and two numbers, so one type serves both and the header says
/// which entries are which.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::PeerEntry")
)]
pub struct PeerEntry {
    /// The robot the entry is about (1-based): the neighbour echoed, or the robot whose
    /// error it is.
    pub robot: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Echo: the send stamp of that neighbour's newest message, in the neighbour's
    /// hardware clock, s. Error: the synchronized time at which the robot measured it, s.
    pub stamp_s: f64,
    /// Echo: when the sender received that message, in the sender's hardware clock, s.
    /// Error: the robot's tracking error ‖e_q‖, m.
    pub value: f64,
}

/// One neighbour's two-way time-stamp echo (model.md §8), as a receiver keeps it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Echo {
    /// Send stamp of the echoed message, in the echoed robot's hardware clock, s.
    pub sent_clock_s: f64,
    /// When the echoing robot received it, in its own hardware clock, s.
    pub received_clock_s: f64,
}

/// One robot's entry of the group error table (model.md §7, formation feedback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorEntry {
    /// Synchronized time at which the robot measured its error, s.
    pub stamp_s: f64,
    /// The robot's tracking error ‖e_q‖, m.
    pub error_m: f64,
}

impl PeerEntry {
    /// The echo of robot `robot`'s newest message.
    pub fn echo(robot: u32, echo: Echo) -> Self {
        Self {
            robot,
            reserved: 0,
            stamp_s: echo.sent_clock_s,
            value: echo.received_clock_s,
        }
    }

    /// Robot `robot`'s error entry.
    pub fn error(robot: u32, entry: ErrorEntry) -> Self {
        Self {
            robot,
            reserved: 0,
            stamp_s: entry.stamp_s,
            value: entry.error_m,
        }
    }

    /// The entry read as an echo.
    pub fn as_echo(&self) -> Echo {
        Echo {
            sent_clock_s: self.stamp_s,
            received_clock_s: self.value,
        }
    }

    /// The entry read as an error entry.
    pub fn as_error(&self) -> ErrorEntry {
        ErrorEntry {
            stamp_s: self.stamp_s,
            error_m: self.value,
        }
    }
}

/// Why a peer message's slice does not fit its header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PeerShapeError {
    /// The header counts `counted` entries, the slice holds `len`.
    #[error("{len} entries where the header counts {counted}")]
    Length {
        /// Entries in the slice.
        len: usize,
        /// Echoes plus errors of the header.
        counted: u64,
    },
    /// More entries than any group has ([`MAX_PEER_ENTRIES`]).
    #[error("{0} entries, more than any group has")]
    TooLong(usize),
    /// An entry names no robot a group can have, or its reserved field is not zero.
    #[error("an entry about robot {0}: not a robot id")]
    Entry(u32),
}

/// A peer message as it lies in shared memory (or in a frame just read): its header and
/// its entries, borrowed. A receiver reads it in place and keeps only what it needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerView<'a> {
    /// The fixed part.
    pub header: &'a PeerHeader,
    /// The echoes, then the error entries.
    pub entries: &'a [PeerEntry],
}

impl<'a> PeerView<'a> {
    /// Whether the slice is what the header says it is: its length the header's counts
    /// (at most [`MAX_PEER_ENTRIES`]), every entry about a robot id a group can have.
    pub fn check_shape(&self) -> Result<(), PeerShapeError> {
        let len = self.entries.len();
        let counted = u64::from(self.header.echoes) + u64::from(self.header.errors);
        if len > MAX_PEER_ENTRIES {
            return Err(PeerShapeError::TooLong(len));
        }
        if counted != len as u64 {
            return Err(PeerShapeError::Length { len, counted });
        }
        let robots = 1..=MAX_ROBOTS as u32;
        match self
            .entries
            .iter()
            .find(|e| !robots.contains(&e.robot) || e.reserved != 0)
        {
            Some(bad) => Err(PeerShapeError::Entry(bad.robot)),
            None => Ok(()),
        }
    }

    /// The echoes (empty if the shape is wrong: [`PeerView::check_shape`] says why).
    pub fn echoes(&self) -> &'a [PeerEntry] {
        let n = (self.header.echoes as usize).min(self.entries.len());
        &self.entries[..n]
    }

    /// The error entries (empty if the shape is wrong).
    pub fn errors(&self) -> &'a [PeerEntry] {
        let start = (self.header.echoes as usize).min(self.entries.len());
        let n = (self.header.errors as usize).min(self.entries.len() - start);
        &self.entries[start..start + n]
    }

    /// The echo the sender holds of robot `me`'s newest message, if it holds one.
    pub fn echo_of(&self, me: u32) -> Option<Echo> {
        self.echoes()
            .iter()
            .find(|e| e.robot == me)
            .map(PeerEntry::as_echo)
    }

    /// An owned copy.
    pub fn to_message(&self) -> PeerMessage {
        PeerMessage {
            header: *self.header,
            entries: self.entries.to_vec(),
        }
    }
}

/// A peer message a robot builds (model.md §16 step 7): the header and the entries it
/// counts. It travels as a header and a slice ([`PeerView`]), never as this struct.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PeerMessage {
    /// The fixed part; `echoes` and `errors` count the entries.
    pub header: PeerHeader,
    /// The echoes, then the error entries.
    pub entries: Vec<PeerEntry>,
}

impl PeerMessage {
    /// A message from robot `from` with no entries and every number zero (the starting
    /// point for filling one in).
    pub fn empty(from: u32) -> Self {
        Self {
            header: PeerHeader {
                from,
                ..PeerHeader::default()
            },
            entries: Vec::new(),
        }
    }

    /// A message of `header` with these echoes and error entries; the header's counts
    /// are set to them.
    pub fn new(
        header: PeerHeader,
        echoes: impl IntoIterator<Item = PeerEntry>,
        errors: impl IntoIterator<Item = PeerEntry>,
    ) -> Self {
        let mut m = Self::empty(header.from);
        m.refill(header, echoes, errors);
        m
    }

    /// Makes this the message [`PeerMessage::new`] would make, in the room its entries
    /// already have (a robot reuses last tick's).
    pub fn refill(
        &mut self,
        mut header: PeerHeader,
        echoes: impl IntoIterator<Item = PeerEntry>,
        errors: impl IntoIterator<Item = PeerEntry>,
    ) {
        self.entries.clear();
        self.entries.extend(echoes);
        let n_echoes = self.entries.len();
        self.entries.extend(errors);
        header.echoes = n_echoes as u32;
        header.errors = (self.entries.len() - n_echoes) as u32;
        self.header = header;
    }

    /// The message as it travels.
    pub fn view(&self) -> PeerView<'_> {
        PeerView {
            header: &self.header,
            entries: &self.entries,
        }
    }
}

/// A directed link j → i as its receiver i counts it: one entry of a robot's
/// telemetry, one per link the robot hears.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::LinkStats")
)]
pub struct LinkStats {
    /// The sender j.
    pub from: u32,
    /// Messages j sent that reached i's hold queue.
    pub sent: u32,
    /// Of those, how many the link model dropped.
    pub dropped: u32,
    /// Zero.
    pub reserved: u32,
    /// The largest measured age Δt_ij of a delivered message, s.
    pub age_max_s: f64,
}

/// `TelemetryHeader::flags`: the robot has started its reference.
pub const TELEMETRY_STARTED: u32 = 1 << 0;
/// `TelemetryHeader::flags`: this tick's command was [`COMMAND_INVALID`] (the controller
/// yielded a non-finite value; the base got a zero command instead).
pub const TELEMETRY_INVALID_COMMAND: u32 = 1 << 1;

/// The fixed part of what robot i reports to the supervisor every tick (service
/// `telemetry/robot/i`, with a [`LinkStats`] per link it hears as the slice). Used for
/// metrics and logs only, never for control.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::TelemetryHeader")
)]
pub struct TelemetryHeader {
    /// Tick index k.
    pub tick: u64,
    /// Robot id (1-based).
    pub robot: u32,
    /// Bits: [`TELEMETRY_STARTED`], [`TELEMETRY_INVALID_COMMAND`].
    pub flags: u32,
    /// Hardware clock c_i, s.
    pub clock_s: f64,
    /// Synchronized clock τ_i, s.
    pub tau_s: f64,
    /// Virtual time λ_i (reference time), s.
    pub lambda_s: f64,
    /// Reference point handed to L2: x_r, m.
    pub x_ref: f64,
    /// Reference point handed to L2: y_r, m.
    pub y_ref: f64,
    /// Reference heading θ_r, rad.
    pub theta_ref: f64,
    /// Kinematic demand u_kv, m/s.
    pub u_kv: f64,
    /// Kinematic demand u_kω, rad/s.
    pub u_kw: f64,
    /// Command demanded from the base (before its clamp): u_v, m/s.
    pub u_v: f64,
    /// Command demanded from the base: u_ω, rad/s.
    pub u_w: f64,
    /// The robot's estimate ξ_i.
    pub xi: [f64; 3],
    /// Own slot r_id from ξ_i, m.
    pub slot: [f64; 2],
    /// The dynamic controller's model σ̂1 (s), σ̂2 (s), σ̂3, σ̂4 that computed this
    /// tick's command (fixed unless the robot adapts it, model.md §10).
    pub sigma_hat: [f64; 4],
    /// Peer messages this robot refused so far (malformed, unknown sender, future tick).
    pub rejected_messages: u64,
    /// Bit j − 1 set: the link j → i is alive (g_ij = 1).
    pub links_alive: u64,
    /// How many [`LinkStats`] follow (the robot's links, at most [`MAX_ROBOTS`]).
    pub link_entries: u32,
    /// Zero.
    pub reserved: u32,
}

/// What robot i reports to the supervisor every tick: the fixed part and its links.
/// It travels as a header and a slice, sized to the robot's neighbourhood.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotTelemetry {
    /// The fixed part; `link_entries` counts the links.
    pub head: TelemetryHeader,
    /// Per link j → i the robot hears: its counters, in the robot's order of its links.
    pub links: Vec<LinkStats>,
}

impl RobotTelemetry {
    /// An all-zero record of robot `robot` without links (the starting point for
    /// filling one in).
    pub fn empty(robot: u32) -> Self {
        Self {
            head: TelemetryHeader {
                robot,
                ..TelemetryHeader::default()
            },
            links: Vec::new(),
        }
    }

    /// A record of `head` and `links`; the header's count is set to them.
    pub fn new(mut head: TelemetryHeader, links: Vec<LinkStats>) -> Self {
        head.link_entries = links.len() as u32;
        Self { head, links }
    }

    /// The counters of link `from` → this robot, if it has that link.
    pub fn link(&self, from: u32) -> Option<&LinkStats> {
        self.links.iter().find(|l| l.from == from)
    }

    /// Whether the slice is what the header says: as many entries as it counts (at
    /// most [`MAX_ROBOTS`]), each about a robot id a group can have, reserved zero.
    pub fn check_shape(head: &TelemetryHeader, links: &[LinkStats]) -> bool {
        let robots = 1..=MAX_ROBOTS as u32;
        links.len() <= MAX_ROBOTS
            && head.link_entries as usize == links.len()
            && links
                .iter()
                .all(|l| robots.contains(&l.from) && l.reserved == 0)
    }
}

/// One robot's row inside [`PlantTelemetry`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::PlantRobotRecord")
)]
pub struct PlantRobotRecord {
    /// Flags of the robot's [`PlantState`] at this tick.
    pub flags: u32,
    /// How many processes have driven this robot so far: 1 for the first, one more
    /// for every restart (scheduled, or after an unplanned death), so a death and a
    /// restart between two records still shows.
    pub incarnation: u32,
    /// True pose x, m.
    pub x: f64,
    /// True pose y, m.
    pub y: f64,
    /// True heading θ, rad.
    pub theta: f64,
    /// Linear velocity v, m/s.
    pub v: f64,
    /// Angular velocity ω, rad/s.
    pub omega: f64,
}

/// The fixed part of the plant's record of tick k (service `telemetry/plant`, with a
/// [`PlantRobotRecord`] per robot id as the slice).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::PlantHeader")
)]
pub struct PlantHeader {
    /// Tick index k.
    pub tick: u64,
    /// Simulated time k·dt, s.
    pub t_s: f64,
    /// Robots in the run.
    pub robots: u32,
    /// Real time: how often so far the plant found itself far behind its deadlines (it
    /// was stopped or starved) and re-anchored them rather than run the overdue ticks
    /// back to back.
    pub stalls: u32,
    /// Commands the plant refused so far (malformed, unknown robot, wrong tick).
    pub rejected_commands: u64,
    /// Real time: ticks so far that missed their deadline (integrated without a fresh
    /// command from a live robot, or published more than half a tick late).
    pub deadline_misses: u64,
    /// Closed-loop cycle latency so far (state k published → command k in), µs: p50.
    pub cycle_p50_us: f64,
    /// … p99.
    pub cycle_p99_us: f64,
    /// … max.
    pub cycle_max_us: f64,
    /// When the plant took this record, ns on its host's monotonic clock
    /// ([`crate::transport::monotonic_ns`]); 0 in process. Tells the run's tick rate once
    /// running (the supervisor reads records in bursts); never part of the results.
    pub published_ns: u64,
}

/// The plant's record of tick k: every robot's state at t = k·dt, published once the
/// tick's commands are in, so [`GONE`] says exactly which robots took part in tick k.
/// It travels as a header and a slice, as long as the run's largest robot id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlantTelemetry {
    /// The fixed part.
    pub head: PlantHeader,
    /// Entry i − 1 is robot i, up to the run's largest id (ids a run does not have are
    /// all zero).
    pub records: Vec<PlantRobotRecord>,
}

/// What a [`ControlMessage`] asks for; on the wire its `kind` is the code (1..=4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// The run is over: finish the current tick and exit cleanly.
    Stop = 1,
    /// Robot `robot` died (its process is gone): do not wait for it any more.
    RobotGone = 2,
    /// Robot `robot`'s process died and a fresh one was started: do not wait for the
    /// dead one; take the new one back once it is ready.
    RobotBack = 3,
    /// The supervisor releases the barrier of tick `tick`.
    Release = 4,
    /// The supervisor's answer to the plant's `Joined`: every control message sent
    /// before this one is delivered to the plant. A subscriber gets what was sent before
    /// it existed (the service's history) only at the publisher's next send, so without
    /// this a death reported before the plant's subscriber existed could reach it after
    /// the restarted process's ready call, which the plant would then take for the dead
    /// process's: the plant starts no tick before it has this.
    Hello = 5,
}

impl ControlKind {
    /// Every kind, in code order.
    pub const ALL: [ControlKind; 5] = [
        ControlKind::Stop,
        ControlKind::RobotGone,
        ControlKind::RobotBack,
        ControlKind::Release,
        ControlKind::Hello,
    ];

    /// The kind a wire code names, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u32 == code)
    }
}

/// Supervisor → the plant and the robots (service `record/ack`): every row up to (not
/// including) `rows` is recorded. The plant runs at most a window of ticks ahead of it,
/// and nobody leaves the run before the last row is in, so telemetry is never lost.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::RecordAck")
)]
pub struct RecordAck {
    /// Rows recorded so far.
    pub rows: u64,
}

/// Supervisor → every process (service `control`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::ControlMessage")
)]
pub struct ControlMessage {
    /// A [`ControlKind`]'s code (read it with [`ControlMessage::kind`]).
    pub kind: u32,
    /// The robot concerned (1-based), 0 for all.
    pub robot: u32,
    /// The tick it applies from.
    pub tick: u64,
}

impl ControlMessage {
    /// A message of `kind` about `robot` (0: everyone) from tick `tick`.
    pub fn new(kind: ControlKind, robot: u32, tick: u64) -> Self {
        Self {
            kind: kind as u32,
            robot,
            tick,
        }
    }

    /// What the message asks for; `Err(code)` for a code no kind has (a newer sender,
    /// or a corrupt message): the receiver says so rather than ignoring it silently.
    pub fn kind(&self) -> Result<ControlKind, u32> {
        ControlKind::from_code(self.kind).ok_or(self.kind)
    }
}

/// `group_proc bench`: a plant state stamped when it was sent (service `bench/state/i`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::BenchState")
)]
pub struct BenchState {
    /// Sample number.
    pub seq: u64,
    /// CLOCK_MONOTONIC when sent, ns.
    pub sent_ns: u64,
    /// The state itself.
    pub state: PlantState,
}

/// `group_proc bench`: the answer, stamped when the state arrived (service
/// `bench/cmd/i`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::BenchCmd")
)]
pub struct BenchCmd {
    /// The sample number it answers.
    pub seq: u64,
    /// CLOCK_MONOTONIC when the state arrived, ns.
    pub received_ns: u64,
    /// The command the controller computed.
    pub cmd: VelocityCommand,
}

/// One host's bridge as [`BridgeStatus`] reports it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::BridgeHostStatus")
)]
pub struct BridgeHostStatus {
    /// 1 while the first host's bridge hears this host's bridge (its Zenoh liveliness
    /// token is present); always 1 for the first host itself.
    pub up: u32,
    /// How many times the host went down so far.
    pub downs: u32,
    /// Frames this host's bridge took from Zenoh and published into its iceoryx2 domain.
    pub frames_in: u64,
    /// Frames it sent to Zenoh.
    pub frames_out: u64,
    /// Frames it received and dropped as invalid (size, version, type, non-finite
    /// field, unknown or mismatched robot).
    pub rejected: u64,
    /// Valid frames it dropped as stale (a tick it had already forwarded).
    pub stale: u64,
    /// Lockstep: frames it knows were lost in flight (a gap in a route's ticks, or what
    /// its predecessor held when it was started again). Any ends the run with exit 1.
    pub lost: u64,
    /// One-way latency of the peer messages it received, bridge to bridge, µs: p50
    /// (0: none measured; only meaningful where the hosts share one clock).
    pub oneway_p50_us: f64,
    /// … p99.
    pub oneway_p99_us: f64,
    /// Closed-loop cycle through the bridges, µs, as the plant's host measures it: a
    /// state sent to a remote robot → its command for that tick back: p50.
    pub cycle_p50_us: f64,
    /// … p99.
    pub cycle_p99_us: f64,
}

/// The first host's bridge → the supervisor, about every host of the run, once a
/// second and whenever a host goes down or comes back (service `bridge/status`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "ipc",
    derive(ZeroCopySend),
    type_name("formation::BridgeStatus")
)]
pub struct BridgeStatus {
    /// Hosts of the run; entries past it are unused.
    pub hosts: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Entry k is host k of the placement.
    pub entries: [BridgeHostStatus; crate::placement::MAX_HOSTS],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_kinds_round_trip_through_their_codes_and_unknown_codes_are_named() {
        for k in ControlKind::ALL {
            assert_eq!(ControlMessage::new(k, 2, 7).kind(), Ok(k));
        }
        let odd = ControlMessage {
            kind: 77,
            robot: 0,
            tick: 0,
        };
        assert_eq!(odd.kind(), Err(77));
    }
}
