//! The bridge's frames: how a payload crosses from one host's iceoryx2 domain to
//! another's over Zenoh.
//!
//! A frame is a 24-byte header — magic `FMZB`, format version, message type, two zero
//! bytes, payload length, the robot the payload belongs to (the state's receiver, the
//! command's, peer message's or telemetry's sender; 0 for control messages and bridge
//! counters), the sending bridge's CLOCK_MONOTONIC — and the payload, every field
//! written little-endian in declaration order (the payload's `#[repr(C)]` layout on a
//! little-endian machine, without padding, so a payload is as long as its struct; a
//! peer message or a robot's telemetry is its header's fields, then each of the entries
//! it counts). A received frame is decoded field by field, never copied in as raw
//! memory, and then checked: size, magic, version, type against the key, the robot
//! against the key's (the bridge listens only on keys of the scenario's robots) and the
//! payload's own, every float finite (but in the telemetry header of a robot that
//! reports its controller diverged), flags and reserved fields in range, the entries of
//! a peer message or telemetry as many as its header counts; the bridge adds the tick's
//! range and no more entries than the sender's publisher takes. A frame that fails any
//! check is dropped and counted by the bridge.
//!
//! Each payload is described once, as the list of its fields with the rule each must
//! keep ([`Fields`]); writing, reading and checking all walk that list.

use crate::messages::{
    BenchCmd, BenchState, BridgeHostStatus, ControlMessage, LinkStats, PeerEntry, PeerHeader,
    PeerMessage, PeerView, PlantState, RobotTelemetry, TelemetryHeader, VelocityCommand,
};
use crate::MAX_ROBOTS;

/// The first four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"FMZB";
/// The frame format this build writes and reads.
pub const VERSION: u8 = 1;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 24;

/// What a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// [`PlantState`], plant → robot.
    State = 1,
    /// [`VelocityCommand`], robot → plant.
    Cmd = 2,
    /// A peer message ([`PeerHeader`] and its [`PeerEntry`]s), robot → neighbours.
    Peer = 3,
    /// A robot's telemetry ([`TelemetryHeader`] and its [`LinkStats`]), robot →
    /// supervisor.
    Telemetry = 4,
    /// [`ControlMessage`], supervisor → everyone.
    Control = 5,
    /// Robot `sender` is ready (no payload).
    Ready = 6,
    /// [`BridgeHostStatus`], a bridge's counters.
    Stats = 7,
}

impl Kind {
    fn from_byte(b: u8) -> Option<Kind> {
        Some(match b {
            1 => Kind::State,
            2 => Kind::Cmd,
            3 => Kind::Peer,
            4 => Kind::Telemetry,
            5 => Kind::Control,
            6 => Kind::Ready,
            7 => Kind::Stats,
            _ => return None,
        })
    }
}

/// Why a received frame was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Reject {
    /// Shorter than a header, or its length field disagrees with its size.
    #[error("frame of {0} bytes: wrong size")]
    Size(usize),
    /// Not a frame of this runtime.
    #[error("bad magic")]
    Magic,
    /// Another format version.
    #[error("format version {0}, this build reads {VERSION}")]
    Version(u8),
    /// Unknown type, or not the type this key carries.
    #[error("message type {0} where {1:?} was expected")]
    Kind(u8, Kind),
    /// The sender is not a robot of the run, or not the one the key and payload name.
    #[error("sender {0}: not the robot this key and payload belong to")]
    Sender(u32),
    /// A float is NaN or infinite, or a field is out of its range.
    #[error("{0}: not a valid value")]
    Field(&'static str),
}

/// How a field's value is checked once decoded ([`Payload::check`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// Any value (ticks, counters, time stamps; a robot id is checked against the key).
    Any,
    /// A finite float (not NaN, not infinite).
    Finite,
    /// A finite float that is not negative.
    NonNegative,
    /// An integer no larger than this.
    AtMost(u64),
    /// An integer within these bounds, both included.
    Within(u64, u64),
    /// An integer with no bit set but these.
    Bits(u64),
}

impl Rule {
    fn admits_int(self, v: u64) -> bool {
        match self {
            Rule::AtMost(max) => v <= max,
            Rule::Within(lo, hi) => (lo..=hi).contains(&v),
            Rule::Bits(allowed) => v & !allowed == 0,
            Rule::Any | Rule::Finite | Rule::NonNegative => true,
        }
    }

    fn admits_float(self, v: f64) -> bool {
        match self {
            Rule::Any => true,
            Rule::NonNegative => v.is_finite() && v >= 0.0,
            // an integer rule on a float would be a slip in a field list: such a
            // field is held to the float's own rule, finite
            Rule::Finite | Rule::AtMost(_) | Rule::Within(..) | Rule::Bits(_) => v.is_finite(),
        }
    }
}

/// What walks a payload's fields: the writer, the reader and the checks below.
pub trait Visit {
    /// A `u32` field, its name and its rule.
    fn u32(&mut self, name: &'static str, v: &mut u32, rule: Rule);
    /// A `u64` field.
    fn u64(&mut self, name: &'static str, v: &mut u64, rule: Rule);
    /// An `f64` field.
    fn f64(&mut self, name: &'static str, v: &mut f64, rule: Rule);
    /// An array of `f64`, element by element.
    fn f64s(&mut self, name: &'static str, vs: &mut [f64], rule: Rule) {
        for v in vs {
            self.f64(name, v, rule);
        }
    }
}

/// A payload's one description: its fields in declaration order, each with its rule.
/// Encoding, decoding and the checks all walk this list, so a field cannot be written
/// and read differently, or left unchecked. Little-endian in declaration order is the
/// `#[repr(C)]` layout on a little-endian machine (the payloads have no padding), so a
/// payload is as many bytes as its struct.
pub trait Fields: Copy {
    /// The value decoding starts from (every field is then overwritten).
    fn blank() -> Self;
    /// Visits every field, in declaration order.
    fn fields(&mut self, v: &mut impl Visit);
}

/// The fields of `value` alone, without a frame header (the benchmark's sockets carry
/// exactly the payload, as iceoryx2 does).
pub fn to_bytes<F: Fields>(value: &F) -> Vec<u8> {
    let mut w = Writer(Vec::with_capacity(std::mem::size_of::<F>()));
    put(value, &mut w);
    w.0
}

/// Reads what [`to_bytes`] wrote; `None` unless exactly the payload's size.
pub fn from_bytes<F: Fields>(bytes: &[u8]) -> Option<F> {
    (bytes.len() == std::mem::size_of::<F>()).then(|| get(bytes))
}

/// Whether every float of `value` is finite, whatever its fields' rules (a robot
/// refuses a peer message with a NaN that the wire's rules would let through nowhere,
/// and one that never crossed a wire).
pub fn all_finite<F: Fields>(value: &F) -> bool {
    struct AllFinite(bool);
    impl Visit for AllFinite {
        fn u32(&mut self, _: &'static str, _: &mut u32, _: Rule) {}
        fn u64(&mut self, _: &'static str, _: &mut u64, _: Rule) {}
        fn f64(&mut self, _: &'static str, v: &mut f64, _: Rule) {
            self.0 &= v.is_finite();
        }
    }
    let mut walk = AllFinite(true);
    let mut copy = *value;
    copy.fields(&mut walk);
    walk.0
}

/// Checks every field of `value` against its rule; the first that fails is named.
pub fn check_fields<F: Fields>(value: &F) -> Result<(), Reject> {
    struct Check(Result<(), Reject>);
    impl Check {
        fn verdict(&mut self, name: &'static str, ok: bool) {
            if !ok && self.0.is_ok() {
                self.0 = Err(Reject::Field(name));
            }
        }
    }
    impl Visit for Check {
        fn u32(&mut self, name: &'static str, v: &mut u32, rule: Rule) {
            self.verdict(name, rule.admits_int(u64::from(*v)));
        }
        fn u64(&mut self, name: &'static str, v: &mut u64, rule: Rule) {
            self.verdict(name, rule.admits_int(*v));
        }
        fn f64(&mut self, name: &'static str, v: &mut f64, rule: Rule) {
            self.verdict(name, rule.admits_float(*v));
        }
    }
    let mut walk = Check(Ok(()));
    let mut copy = *value;
    copy.fields(&mut walk);
    walk.0
}

/// A payload that can travel in a frame.
pub trait Payload: Fields {
    /// Its message type.
    const KIND: Kind;
    /// The robot the payload says it is about (0: none).
    fn robot(&self) -> u32;
    /// Checks the values: by default every field against its rule.
    fn check(&self) -> Result<(), Reject> {
        check_fields(self)
    }
}

/// Builds a frame's bytes.
#[derive(Debug, Default)]
pub struct Writer(Vec<u8>);

impl Visit for Writer {
    fn u32(&mut self, _: &'static str, v: &mut u32, _: Rule) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, _: &'static str, v: &mut u64, _: Rule) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, _: &'static str, v: &mut f64, _: Rule) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
}

/// Reads a frame's payload; every read is within the length checked beforehand.
#[derive(Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        // the length was checked against the payload's size: never short, but a short
        // read would leave zeros rather than panic
        if let Some(b) = self.bytes.get(self.at..self.at + N) {
            out.copy_from_slice(b);
        }
        self.at += N;
        out
    }
}

impl Visit for Reader<'_> {
    fn u32(&mut self, _: &'static str, v: &mut u32, _: Rule) {
        *v = u32::from_le_bytes(self.take());
    }
    fn u64(&mut self, _: &'static str, v: &mut u64, _: Rule) {
        *v = u64::from_le_bytes(self.take());
    }
    fn f64(&mut self, _: &'static str, v: &mut f64, _: Rule) {
        *v = f64::from_le_bytes(self.take());
    }
}

/// Appends `value`'s fields (the walk needs them mutable: it walks a copy).
fn put<F: Fields>(value: &F, w: &mut Writer) {
    let mut copy = *value;
    copy.fields(w);
}

/// Reads a `F` from `bytes` (of its size, checked by the caller).
fn get<F: Fields>(bytes: &[u8]) -> F {
    let mut value = F::blank();
    value.fields(&mut Reader { bytes, at: 0 });
    value
}

/// `payload` as a frame from `sender`, stamped `sent_ns`.
pub fn encode<P: Payload>(payload: &P, sender: u32, sent_ns: u64) -> Vec<u8> {
    let mut w = Writer(Vec::with_capacity(HEADER_LEN + std::mem::size_of::<P>()));
    header(
        &mut w,
        P::KIND,
        std::mem::size_of::<P>() as u32,
        sender,
        sent_ns,
    );
    put(payload, &mut w);
    w.0
}

/// A frame without payload ([`Kind::Ready`]).
pub fn encode_empty(kind: Kind, sender: u32, sent_ns: u64) -> Vec<u8> {
    let mut w = Writer(Vec::with_capacity(HEADER_LEN));
    header(&mut w, kind, 0, sender, sent_ns);
    w.0
}

fn header(w: &mut Writer, kind: Kind, len: u32, sender: u32, sent_ns: u64) {
    w.0.extend_from_slice(&MAGIC);
    w.0.extend_from_slice(&[VERSION, kind as u8, 0, 0]);
    w.0.extend_from_slice(&len.to_le_bytes());
    w.0.extend_from_slice(&sender.to_le_bytes());
    w.0.extend_from_slice(&sent_ns.to_le_bytes());
}

/// A checked frame header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// The sender robot (0: not a robot).
    pub sender: u32,
    /// The sending bridge's CLOCK_MONOTONIC, ns.
    pub sent_ns: u64,
}

/// Checks a frame's header against the type `kind` its key carries and a payload of
/// `len` bytes; returns the header and the payload's bytes.
pub fn open(bytes: &[u8], kind: Kind, len: usize) -> Result<(Header, &[u8]), Reject> {
    let (h, body) = open_any(bytes, kind)?;
    if body.len() != len {
        return Err(Reject::Size(bytes.len()));
    }
    Ok((h, body))
}

/// Checks a frame's header against the type `kind` its key carries and its length field
/// against its size; returns the header and the payload's bytes, of any length.
fn open_any(bytes: &[u8], kind: Kind) -> Result<(Header, &[u8]), Reject> {
    if bytes.len() < HEADER_LEN {
        return Err(Reject::Size(bytes.len()));
    }
    if bytes[..4] != MAGIC {
        return Err(Reject::Magic);
    }
    if bytes[4] != VERSION {
        return Err(Reject::Version(bytes[4]));
    }
    if Kind::from_byte(bytes[5]) != Some(kind) {
        return Err(Reject::Kind(bytes[5], kind));
    }
    if bytes[6..8] != [0, 0] {
        return Err(Reject::Field("header reserved bytes"));
    }
    let mut r = Reader {
        bytes: &bytes[8..HEADER_LEN],
        at: 0,
    };
    let declared = u32::from_le_bytes(r.take()) as usize;
    let sender = u32::from_le_bytes(r.take());
    let sent_ns = u64::from_le_bytes(r.take());
    if bytes.len() != HEADER_LEN + declared {
        return Err(Reject::Size(bytes.len()));
    }
    Ok((Header { sender, sent_ns }, &bytes[HEADER_LEN..]))
}

/// Decodes and checks a frame that should carry a `P` about robot `robot` (0: not
/// about a robot) — the robot its key names.
pub fn decode<P: Payload>(bytes: &[u8], robot: u32) -> Result<(Header, P), Reject> {
    let (h, body) = open(bytes, P::KIND, std::mem::size_of::<P>())?;
    let p: P = get(body);
    if h.sender != robot || p.robot() != robot {
        return Err(Reject::Sender(h.sender));
    }
    p.check()?;
    Ok((h, p))
}

/// A payload that is a fixed header and a slice of entries whose length the header
/// counts (iceoryx2's user header and slice payload; the peer message): on the wire the
/// header's fields, then every entry's.
pub trait Sliced: Payload {
    /// The slice's element.
    type Entry: Fields;
    /// How many entries the header counts (the header's rules bound it).
    fn entries(&self) -> u64;
}

/// `head` and its `entries` as one frame from `sender`, stamped `sent_ns`.
pub fn encode_sliced<P: Sliced>(
    head: &P,
    entries: &[P::Entry],
    sender: u32,
    sent_ns: u64,
) -> Vec<u8> {
    let len = std::mem::size_of::<P>() + std::mem::size_of_val(entries);
    let mut w = Writer(Vec::with_capacity(HEADER_LEN + len));
    header(&mut w, P::KIND, len as u32, sender, sent_ns);
    put(head, &mut w);
    for e in entries {
        put(e, &mut w);
    }
    w.0
}

/// Decodes and checks a frame that should carry a sliced `P` of robot `robot`: the
/// header's checks, as many entries as it counts (no more, no fewer bytes), each entry
/// against its rules.
pub fn decode_sliced<P: Sliced>(
    bytes: &[u8],
    robot: u32,
) -> Result<(Header, P, Vec<P::Entry>), Reject> {
    let (h, body) = open_any(bytes, P::KIND)?;
    let head_len = std::mem::size_of::<P>();
    let entry_len = std::mem::size_of::<P::Entry>();
    let Some(rest) = body.get(head_len..) else {
        return Err(Reject::Size(bytes.len()));
    };
    if rest.len() % entry_len != 0 {
        return Err(Reject::Size(bytes.len()));
    }
    let p: P = get(&body[..head_len]);
    if h.sender != robot || p.robot() != robot {
        return Err(Reject::Sender(h.sender));
    }
    p.check()?;
    if p.entries() != (rest.len() / entry_len) as u64 {
        return Err(Reject::Size(bytes.len()));
    }
    let entries: Vec<P::Entry> = rest.chunks_exact(entry_len).map(get).collect();
    for e in &entries {
        check_fields(e)?;
    }
    Ok((h, p, entries))
}

impl Fields for PlantState {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u64("state tick", &mut self.tick, Rule::Any);
        v.f64("state time", &mut self.t_s, Rule::NonNegative);
        v.u32("state robot", &mut self.robot, Rule::Any);
        // LIMITED_LINEAR … NO_COMMAND
        v.u32("state flags", &mut self.flags, Rule::AtMost((1 << 5) - 1));
        v.f64("state x", &mut self.x, Rule::Finite);
        v.f64("state y", &mut self.y, Rule::Finite);
        v.f64("state theta", &mut self.theta, Rule::Finite);
        v.f64("state v", &mut self.v, Rule::Finite);
        v.f64("state omega", &mut self.omega, Rule::Finite);
    }
}

impl Payload for PlantState {
    const KIND: Kind = Kind::State;
    fn robot(&self) -> u32 {
        self.robot
    }
}

impl Fields for VelocityCommand {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u64("command tick", &mut self.tick, Rule::Any);
        v.u32("command robot", &mut self.robot, Rule::Any);
        let flags = crate::messages::COMMAND_INVALID as u64;
        v.u32("command flags", &mut self.flags, Rule::Bits(flags));
        v.f64("command u_v", &mut self.u_v, Rule::Finite);
        v.f64("command u_w", &mut self.u_w, Rule::Finite);
        v.u64("command send stamp", &mut self.sent_ns, Rule::Any);
    }
}

impl Payload for VelocityCommand {
    const KIND: Kind = Kind::Cmd;
    fn robot(&self) -> u32 {
        self.robot
    }
}

impl Fields for PeerHeader {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u64("peer message tick", &mut self.tick, Rule::Any);
        v.u32("peer message sender", &mut self.from, Rule::Any);
        // STARTED, REJOINING
        v.u32("peer message flags", &mut self.flags, Rule::AtMost(3));
        v.f64("peer message clock", &mut self.clock_s, Rule::Finite);
        v.f64("peer message tau", &mut self.tau_s, Rule::Finite);
        v.f64("peer message offset", &mut self.offset_s, Rule::Finite);
        v.f64s("peer message xi", &mut self.xi, Rule::Finite);
        v.f64s("peer message xi_dot", &mut self.xi_dot, Rule::Finite);
        v.f64s("peer message e", &mut self.e, Rule::Finite);
        v.f64("peer message lambda", &mut self.lambda_s, Rule::Finite);
        v.f64(
            "peer message lambda_dot",
            &mut self.lambda_dot,
            Rule::Finite,
        );
        let robots = Rule::AtMost(MAX_ROBOTS as u64);
        v.u32("peer message echoes", &mut self.echoes, robots);
        v.u32("peer message errors", &mut self.errors, robots);
    }
}

impl Payload for PeerHeader {
    const KIND: Kind = Kind::Peer;
    fn robot(&self) -> u32 {
        self.from
    }
}

impl Sliced for PeerHeader {
    type Entry = PeerEntry;
    fn entries(&self) -> u64 {
        u64::from(self.echoes) + u64::from(self.errors)
    }
}

impl Fields for PeerEntry {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        let robots = Rule::Within(1, MAX_ROBOTS as u64);
        v.u32("peer entry robot", &mut self.robot, robots);
        v.u32("peer entry reserved", &mut self.reserved, Rule::AtMost(0));
        v.f64("peer entry stamp", &mut self.stamp_s, Rule::Finite);
        v.f64("peer entry value", &mut self.value, Rule::Finite);
    }
}

/// A peer message as a frame from `sender`, stamped `sent_ns`: its header, then its
/// entries.
pub fn encode_peer(msg: &PeerView<'_>, sender: u32, sent_ns: u64) -> Vec<u8> {
    encode_sliced(msg.header, msg.entries, sender, sent_ns)
}

/// Decodes and checks a frame that should carry a peer message of robot `robot`.
pub fn decode_peer(bytes: &[u8], robot: u32) -> Result<(Header, PeerMessage), Reject> {
    let (h, header, entries) = decode_sliced::<PeerHeader>(bytes, robot)?;
    Ok((h, PeerMessage { header, entries }))
}

impl Fields for LinkStats {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        let robots = Rule::Within(1, MAX_ROBOTS as u64);
        v.u32("link sender", &mut self.from, robots);
        v.u32("link sent", &mut self.sent, Rule::Any);
        v.u32("link dropped", &mut self.dropped, Rule::Any);
        v.u32("link reserved", &mut self.reserved, Rule::AtMost(0));
        v.f64("telemetry link age", &mut self.age_max_s, Rule::Finite);
    }
}

impl Fields for TelemetryHeader {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u64("telemetry tick", &mut self.tick, Rule::Any);
        v.u32("telemetry robot", &mut self.robot, Rule::Any);
        v.u32("telemetry flags", &mut self.flags, Rule::Any);
        v.f64("telemetry clock", &mut self.clock_s, Rule::Finite);
        v.f64("telemetry tau", &mut self.tau_s, Rule::Finite);
        v.f64("telemetry lambda", &mut self.lambda_s, Rule::Finite);
        v.f64("telemetry x_ref", &mut self.x_ref, Rule::Finite);
        v.f64("telemetry y_ref", &mut self.y_ref, Rule::Finite);
        v.f64("telemetry theta_ref", &mut self.theta_ref, Rule::Finite);
        v.f64("telemetry u_kv", &mut self.u_kv, Rule::Finite);
        v.f64("telemetry u_kw", &mut self.u_kw, Rule::Finite);
        v.f64("telemetry u_v", &mut self.u_v, Rule::Finite);
        v.f64("telemetry u_w", &mut self.u_w, Rule::Finite);
        v.f64s("telemetry xi", &mut self.xi, Rule::Finite);
        v.f64s("telemetry slot", &mut self.slot, Rule::Finite);
        v.f64s("telemetry sigma_hat", &mut self.sigma_hat, Rule::Finite);
        v.u64("telemetry rejected", &mut self.rejected_messages, Rule::Any);
        v.u64("telemetry links alive", &mut self.links_alive, Rule::Any);
        let robots = Rule::AtMost(MAX_ROBOTS as u64);
        v.u32("telemetry links", &mut self.link_entries, robots);
        v.u32("telemetry reserved", &mut self.reserved, Rule::AtMost(0));
    }
}

impl Payload for TelemetryHeader {
    const KIND: Kind = Kind::Telemetry;
    fn robot(&self) -> u32 {
        self.robot
    }
    fn check(&self) -> Result<(), Reject> {
        // a robot whose controller diverged says so (its command went out as zero) and
        // reports its non-finite values as they are: the supervisor records them, on
        // one host and across hosts alike, rather than waiting for a row that never comes
        if self.flags & crate::messages::TELEMETRY_INVALID_COMMAND != 0 {
            return Ok(());
        }
        check_fields(self)
    }
}

impl Sliced for TelemetryHeader {
    type Entry = LinkStats;
    fn entries(&self) -> u64 {
        u64::from(self.link_entries)
    }
}

/// A robot's telemetry as a frame from `sender`, stamped `sent_ns`: its header, then
/// its links.
pub fn encode_telemetry(
    head: &TelemetryHeader,
    links: &[LinkStats],
    sender: u32,
    sent_ns: u64,
) -> Vec<u8> {
    encode_sliced(head, links, sender, sent_ns)
}

/// Decodes and checks a frame that should carry the telemetry of robot `robot`.
pub fn decode_telemetry(bytes: &[u8], robot: u32) -> Result<(Header, RobotTelemetry), Reject> {
    let (h, head, links) = decode_sliced::<TelemetryHeader>(bytes, robot)?;
    Ok((h, RobotTelemetry { head, links }))
}

impl Fields for ControlMessage {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        // the codes of ControlKind, 1 to the last
        let kinds = crate::messages::ControlKind::ALL.len() as u64;
        v.u32("control kind", &mut self.kind, Rule::Within(1, kinds));
        // 0: every robot
        let robots = Rule::AtMost(MAX_ROBOTS as u64);
        v.u32("control robot", &mut self.robot, robots);
        v.u64("control tick", &mut self.tick, Rule::Any);
    }
}

impl Payload for ControlMessage {
    const KIND: Kind = Kind::Control;
    /// Control messages come from the supervisor, not from a robot.
    fn robot(&self) -> u32 {
        0
    }
}

impl Fields for BridgeHostStatus {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u32("bridge stats up", &mut self.up, Rule::AtMost(1));
        v.u32("bridge stats downs", &mut self.downs, Rule::Any);
        v.u64("bridge stats frames in", &mut self.frames_in, Rule::Any);
        v.u64("bridge stats frames out", &mut self.frames_out, Rule::Any);
        v.u64("bridge stats rejected", &mut self.rejected, Rule::Any);
        v.u64("bridge stats stale", &mut self.stale, Rule::Any);
        v.u64("bridge stats lost", &mut self.lost, Rule::Any);
        v.f64("bridge stats", &mut self.oneway_p50_us, Rule::Finite);
        v.f64("bridge stats", &mut self.oneway_p99_us, Rule::Finite);
        v.f64("bridge stats", &mut self.cycle_p50_us, Rule::Finite);
        v.f64("bridge stats", &mut self.cycle_p99_us, Rule::Finite);
    }
}

impl Payload for BridgeHostStatus {
    const KIND: Kind = Kind::Stats;
    fn robot(&self) -> u32 {
        0
    }
}

impl Fields for BenchState {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u64("bench seq", &mut self.seq, Rule::Any);
        v.u64("bench send stamp", &mut self.sent_ns, Rule::Any);
        self.state.fields(v);
    }
}

impl Fields for BenchCmd {
    fn blank() -> Self {
        Self::default()
    }
    fn fields(&mut self, v: &mut impl Visit) {
        v.u64("bench seq", &mut self.seq, Rule::Any);
        v.u64("bench receive stamp", &mut self.received_ns, Rule::Any);
        self.cmd.fields(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peer() -> PeerMessage {
        let mut head = PeerMessage::empty(3).header;
        head.tick = 77;
        head.xi = [1.0, -2.0, 0.5];
        let echo = crate::messages::Echo {
            sent_clock_s: 4.5,
            received_clock_s: 4.6,
        };
        let error = crate::messages::ErrorEntry {
            stamp_s: 0.7,
            error_m: 0.001,
        };
        PeerMessage::new(
            head,
            [PeerEntry::echo(2, echo), PeerEntry::echo(4, echo)],
            [PeerEntry::error(3, error)],
        )
    }

    #[test]
    fn a_peer_message_round_trips_and_its_frame_grows_with_its_entries() {
        let m = peer();
        let bytes = encode_peer(&m.view(), 3, 42);
        assert_eq!(
            bytes.len(),
            HEADER_LEN + std::mem::size_of::<PeerHeader>() + 3 * std::mem::size_of::<PeerEntry>()
        );
        let (h, back) = decode_peer(&bytes, 3).expect("decodes");
        assert_eq!(back, m);
        assert_eq!(h.sent_ns, 42);
        let bare = PeerMessage::empty(3);
        let bytes = encode_peer(&bare.view(), 3, 0);
        assert_eq!(bytes.len(), HEADER_LEN + std::mem::size_of::<PeerHeader>());
        assert_eq!(decode_peer(&bytes, 3).expect("decodes").1, bare);
    }

    #[test]
    fn a_peer_frame_whose_entries_disagree_with_its_counts_is_refused() {
        let m = peer();
        // one entry more than counted, one fewer, a counted entry cut in half
        let mut more = m.clone();
        more.entries.push(m.entries[0]);
        let mut fewer = m.clone();
        fewer.entries.pop();
        let whole = encode_peer(&m.view(), 3, 0);
        let mut torn = whole[..whole.len() - 8].to_vec();
        let len = (torn.len() - HEADER_LEN) as u32;
        torn[8..12].copy_from_slice(&len.to_le_bytes());
        let mut stranger = m.clone();
        stranger.entries[0].robot = 0;
        let mut lots = m.clone();
        lots.header.echoes = MAX_ROBOTS as u32 + 1;
        for (bytes, why) in [
            (encode_peer(&more.view(), 3, 0), "wrong size"),
            (encode_peer(&fewer.view(), 3, 0), "wrong size"),
            (torn, "wrong size"),
            (encode_peer(&stranger.view(), 3, 0), "peer entry robot"),
            (encode_peer(&lots.view(), 3, 0), "peer message echoes"),
        ] {
            let err = decode_peer(&bytes, 3).expect_err(why);
            assert!(err.to_string().contains(why), "{err} should say {why:?}");
        }
    }

    fn round_trip<P: Payload + PartialEq + std::fmt::Debug>(p: P, robot: u32) {
        let bytes = encode(&p, robot, 42);
        // the encoding is exactly the struct's size: every field, no padding
        assert_eq!(bytes.len(), HEADER_LEN + std::mem::size_of::<P>());
        let (h, back) = decode::<P>(&bytes, robot).expect("decodes");
        assert_eq!(back, p);
        assert_eq!(h.sent_ns, 42);
    }

    #[test]
    fn the_wire_takes_every_control_kind_and_no_other_code() {
        for k in crate::messages::ControlKind::ALL {
            let m = ControlMessage::new(k, 1, 5);
            assert_eq!(decode::<ControlMessage>(&encode(&m, 0, 0), 0).unwrap().1, m);
        }
        let past = crate::messages::ControlKind::ALL.len() as u32 + 1;
        for code in [0, past, 77] {
            let m = ControlMessage {
                kind: code,
                robot: 0,
                tick: 0,
            };
            assert!(
                decode::<ControlMessage>(&encode(&m, 0, 0), 0).is_err(),
                "{code}"
            );
        }
    }

    #[test]
    fn every_payload_round_trips() {
        round_trip(
            PlantState {
                tick: 5,
                t_s: 0.05,
                robot: 2,
                flags: 4,
                x: 1.0,
                y: 2.0,
                theta: 0.1,
                v: 0.2,
                omega: -0.3,
            },
            2,
        );
        round_trip(
            VelocityCommand {
                tick: 9,
                robot: 1,
                flags: 0,
                u_v: 0.1,
                u_w: 0.2,
                sent_ns: 123,
            },
            1,
        );
        round_trip(
            ControlMessage {
                kind: 1,
                robot: 0,
                tick: 0,
            },
            0,
        );
        round_trip(
            BridgeHostStatus {
                up: 1,
                frames_in: 10,
                cycle_p99_us: 800.0,
                ..Default::default()
            },
            0,
        );
    }

    #[test]
    fn damaged_frames_are_refused_with_a_reason() {
        let good = encode_peer(&peer().view(), 3, 0);
        let mut nan = peer();
        nan.header.xi[1] = f64::NAN;
        let cases: Vec<(Vec<u8>, u32, &str)> = vec![
            (good[..10].to_vec(), 3, "wrong size"),
            (good[..good.len() - 1].to_vec(), 3, "wrong size"),
            ([b"XXXX".as_slice(), &good[4..]].concat(), 3, "magic"),
            ([&good[..4], &[2u8], &good[5..]].concat(), 3, "version 2"),
            ([&good[..5], &[2u8], &good[6..]].concat(), 3, "type 2"),
            (good.clone(), 2, "sender 3"),
            (encode_peer(&nan.view(), 3, 0), 3, "not a valid value"),
        ];
        for (bytes, robot, why) in cases {
            let err = decode_peer(&bytes, robot).expect_err(why);
            assert!(err.to_string().contains(why), "{err} should say {why:?}");
        }
    }

    #[test]
    fn a_telemetry_frame_is_as_long_as_its_links_and_carries_only_what_it_counts() {
        let links = [
            LinkStats {
                from: 1,
                sent: 5,
                dropped: 1,
                reserved: 0,
                age_max_s: 0.02,
            },
            LinkStats {
                from: 3,
                sent: 4,
                ..LinkStats::default()
            },
        ];
        let head = TelemetryHeader {
            tick: 7,
            robot: 2,
            ..TelemetryHeader::default()
        };
        let t = RobotTelemetry::new(head, links.to_vec());
        let good = encode_telemetry(&t.head, &t.links, 2, 0);
        let size = std::mem::size_of::<TelemetryHeader>() + 2 * std::mem::size_of::<LinkStats>();
        assert_eq!(good.len(), HEADER_LEN + size);
        assert_eq!(decode_telemetry(&good, 2).expect("decodes").1, t);
        assert!(matches!(decode_telemetry(&good, 3), Err(Reject::Sender(2))));
        // counted three, carries two
        let mut more = t.head;
        more.link_entries = 3;
        let err = decode_telemetry(&encode_telemetry(&more, &links, 2, 0), 2);
        assert!(matches!(err, Err(Reject::Size(_))), "{err:?}");
        // an entry about no robot, or with its reserved field set
        for bad in [
            LinkStats {
                from: 0,
                ..links[0]
            },
            LinkStats {
                from: 65,
                ..links[0]
            },
            LinkStats {
                reserved: 1,
                ..links[0]
            },
        ] {
            let err = decode_telemetry(&encode_telemetry(&t.head, &[links[1], bad], 2, 0), 2);
            assert!(matches!(err, Err(Reject::Field(_))), "{bad:?}: {err:?}");
            assert!(!RobotTelemetry::check_shape(&t.head, &[links[1], bad]));
        }
        assert!(RobotTelemetry::check_shape(&t.head, &links));
        assert!(!RobotTelemetry::check_shape(&more, &links));
    }

    #[test]
    fn only_a_robot_that_reports_its_divergence_may_send_non_finite_telemetry() {
        let mut t = TelemetryHeader {
            tick: 3,
            robot: 2,
            clock_s: 0.03,
            tau_s: 0.03,
            lambda_s: 0.03,
            x_ref: f64::NAN,
            xi: [f64::NAN; 3],
            sigma_hat: [1.0; 4],
            ..TelemetryHeader::default()
        };
        let links = [LinkStats {
            from: 1,
            sent: 3,
            ..LinkStats::default()
        }];
        t.link_entries = 1;
        assert!(decode_telemetry(&encode_telemetry(&t, &links, 2, 0), 2).is_err());
        t.flags = crate::messages::TELEMETRY_INVALID_COMMAND;
        let (_, back) = decode_telemetry(&encode_telemetry(&t, &links, 2, 0), 2).expect("decodes");
        assert!(back.head.x_ref.is_nan() && back.head.flags == t.flags);
        assert_eq!(back.links, links);
        // a command may carry its invalid mark, no other bit
        let mut c = VelocityCommand {
            tick: 3,
            robot: 2,
            flags: crate::messages::COMMAND_INVALID,
            u_v: 0.0,
            u_w: 0.0,
            sent_ns: 0,
        };
        assert!(decode::<VelocityCommand>(&encode(&c, 2, 0), 2).is_ok());
        c.flags = 1 << 1;
        assert!(decode::<VelocityCommand>(&encode(&c, 2, 0), 2).is_err());
    }

    #[test]
    fn a_sender_cannot_speak_for_another_robot() {
        // header says robot 3, payload says robot 2
        let mut m = peer();
        m.header.from = 2;
        let bytes = encode_peer(&m.view(), 3, 0);
        assert!(matches!(decode_peer(&bytes, 3), Err(Reject::Sender(3))));
    }

    #[test]
    fn random_bytes_never_decode_as_a_payload() {
        // a cheap fuzz: a xorshift stream of bytes and lengths
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for _ in 0..2000 {
            let len = (next() % 4000) as usize;
            let bytes: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            assert!(decode_peer(&bytes, 3).is_err());
            assert!(decode::<PlantState>(&bytes, 3).is_err());
        }
        // behind a valid header, random fields: whatever decodes is within its ranges
        let good = encode_peer(&peer().view(), 3, 0);
        let mut decoded = 0;
        for _ in 0..2000 {
            let mut bytes = good.clone();
            for _ in 0..(next() % 8 + 1) {
                let at = HEADER_LEN + (next() as usize) % (bytes.len() - HEADER_LEN);
                bytes[at] = next() as u8;
            }
            if let Ok((_, m)) = decode_peer(&bytes, 3) {
                decoded += 1;
                assert_eq!(m.header.from, 3);
                assert!(m.header.xi.iter().chain(&m.header.e).all(|v| v.is_finite()));
                assert_eq!(m.view().check_shape(), Ok(()));
            }
        }
        // most single-byte damage lands in a float's mantissa: still a valid message
        assert!(decoded > 0);
    }

    /// Sets the `n`-th float of a payload (in field order) to NaN.
    struct Poison {
        n: usize,
        seen: usize,
    }

    impl Visit for Poison {
        fn u32(&mut self, _: &'static str, _: &mut u32, _: Rule) {}
        fn u64(&mut self, _: &'static str, _: &mut u64, _: Rule) {}
        fn f64(&mut self, _: &'static str, v: &mut f64, _: Rule) {
            if self.seen == self.n {
                *v = f64::NAN;
            }
            self.seen += 1;
        }
    }

    /// Every float of `p`, one at a time made NaN: refused by the frame's checks and
    /// seen by `all_finite`. Returns how many floats `p` has.
    fn every_float_is_checked<P: Payload + std::fmt::Debug>(p: P, robot: u32) -> usize {
        let mut n = 0;
        loop {
            let mut bad = p;
            let mut poison = Poison { n, seen: 0 };
            bad.fields(&mut poison);
            if n >= poison.seen {
                return n;
            }
            assert!(!all_finite(&bad), "float {n} of {:?}", P::KIND);
            let err = decode::<P>(&encode(&bad, robot, 0), robot).expect_err("a NaN");
            assert!(matches!(err, Reject::Field(_)), "float {n}: {err}");
            n += 1;
        }
    }

    /// Like [`every_float_is_checked`], over a peer message's header and entries.
    fn every_float_of_a_peer_message_is_checked(m: PeerMessage) -> usize {
        let mut n = 0;
        loop {
            let mut bad = m.clone();
            let mut poison = Poison { n, seen: 0 };
            bad.header.fields(&mut poison);
            for e in &mut bad.entries {
                e.fields(&mut poison);
            }
            if n >= poison.seen {
                return n;
            }
            let err = decode_peer(&encode_peer(&bad.view(), 3, 0), 3).expect_err("a NaN");
            assert!(matches!(err, Reject::Field(_)), "float {n}: {err}");
            n += 1;
        }
    }

    #[test]
    fn every_float_of_every_payload_is_checked() {
        assert_eq!(
            every_float_of_a_peer_message_is_checked(peer()),
            5 + 3 + 3 + 2 + 3 * 2
        );
        assert_eq!(every_float_is_checked(PlantState::default(), 0), 6);
        assert_eq!(every_float_is_checked(VelocityCommand::default(), 0), 2);
        assert_eq!(
            every_float_is_checked(RobotTelemetry::empty(2).head, 2),
            10 + 3 + 2 + 4
        );
        assert_eq!(every_float_is_checked(BridgeHostStatus::default(), 0), 4);
    }
}
