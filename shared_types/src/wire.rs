//! The bridge's frames: how a payload crosses from one host's iceoryx2 domain to
//! another's over Zenoh.
//!
//! A frame is a 24-byte header — magic `FMZB`, format version, message type, two zero
//! bytes, payload length, the robot the payload belongs to (the state's receiver, the
//! command's, peer message's or telemetry's sender; 0 for control messages and bridge
//! counters), the sending bridge's CLOCK_MONOTONIC — and the payload, every field
//! written little-endian in declaration order (the payload's `#[repr(C)]` layout on a
//! little-endian machine, without padding, so a payload is as long as its struct). A
//! received frame is decoded field by field, never copied in as raw memory, and then
//! checked: size, magic, version, type against the key, the robot against the key's
//! (the bridge listens only on keys of the scenario's robots) and the payload's own,
//! every float finite (but in the telemetry of a robot that reports its controller
//! diverged), flags and reserved fields in range; the bridge adds the tick's
//! range. A frame that fails any check is dropped and counted by the bridge.

use crate::messages::{
    BenchCmd, BenchState, BridgeHostStatus, ControlMessage, Echo, ErrorEntry, LinkStats,
    PeerMessage, PlantState, RobotTelemetry, VelocityCommand,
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
    /// [`PeerMessage`], robot → neighbours.
    Peer = 3,
    /// [`RobotTelemetry`], robot → supervisor.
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

/// A payload's fields, little-endian, in declaration order: exactly as many bytes as
/// the `#[repr(C)]` struct (it has no padding).
pub trait Fields: Sized {
    /// Appends the fields.
    fn put(&self, w: &mut Writer);
    /// Reads the fields back (the length was checked before).
    fn get(r: &mut Reader<'_>) -> Self;
}

/// The fields of `value` alone, without a frame header (the benchmark's sockets carry
/// exactly the payload, as iceoryx2 does).
pub fn to_bytes<F: Fields>(value: &F) -> Vec<u8> {
    let mut w = Writer(Vec::with_capacity(std::mem::size_of::<F>()));
    value.put(&mut w);
    w.0
}

/// Reads what [`to_bytes`] wrote; `None` unless exactly the payload's size.
pub fn from_bytes<F: Fields>(bytes: &[u8]) -> Option<F> {
    (bytes.len() == std::mem::size_of::<F>()).then(|| F::get(&mut Reader { bytes, at: 0 }))
}

/// A payload that can travel in a frame.
pub trait Payload: Fields {
    /// Its message type.
    const KIND: Kind;
    /// The robot the payload says it is about (0: none).
    fn robot(&self) -> u32;
    /// Checks the values: finite floats, fields in range.
    fn check(&self) -> Result<(), Reject>;
}

/// Builds a frame's bytes.
#[derive(Debug, Default)]
pub struct Writer(Vec<u8>);

impl Writer {
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        v.iter().for_each(|x| self.f64(*x));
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
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        std::array::from_fn(|_| self.f64())
    }
}

fn finite(name: &'static str, values: &[f64]) -> Result<(), Reject> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Reject::Field(name))
    }
}

fn flag(name: &'static str, v: u32) -> Result<(), Reject> {
    if v <= 1 {
        Ok(())
    } else {
        Err(Reject::Field(name))
    }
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
    payload.put(&mut w);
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
    w.u32(len);
    w.u32(sender);
    w.u64(sent_ns);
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
    let declared = r.u32() as usize;
    let sender = r.u32();
    let sent_ns = r.u64();
    if declared != len || bytes.len() != HEADER_LEN + len {
        return Err(Reject::Size(bytes.len()));
    }
    Ok((Header { sender, sent_ns }, &bytes[HEADER_LEN..]))
}

/// Decodes and checks a frame that should carry a `P` about robot `robot` (0: not
/// about a robot) — the robot its key names.
pub fn decode<P: Payload>(bytes: &[u8], robot: u32) -> Result<(Header, P), Reject> {
    let (h, body) = open(bytes, P::KIND, std::mem::size_of::<P>())?;
    let p = P::get(&mut Reader { bytes: body, at: 0 });
    if h.sender != robot || p.robot() != robot {
        return Err(Reject::Sender(h.sender));
    }
    p.check()?;
    Ok((h, p))
}

impl Fields for PlantState {
    fn put(&self, w: &mut Writer) {
        w.u64(self.tick);
        w.f64(self.t_s);
        w.u32(self.robot);
        w.u32(self.flags);
        w.f64s(&[self.x, self.y, self.theta, self.v, self.omega]);
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            tick: r.u64(),
            t_s: r.f64(),
            robot: r.u32(),
            flags: r.u32(),
            x: r.f64(),
            y: r.f64(),
            theta: r.f64(),
            v: r.f64(),
            omega: r.f64(),
        }
    }
}

impl Payload for PlantState {
    const KIND: Kind = Kind::State;
    fn robot(&self) -> u32 {
        self.robot
    }
    fn check(&self) -> Result<(), Reject> {
        finite(
            "state",
            &[self.t_s, self.x, self.y, self.theta, self.v, self.omega],
        )?;
        if self.t_s < 0.0 || self.flags >= 1 << 5 {
            return Err(Reject::Field("state time or flags"));
        }
        Ok(())
    }
}

impl Fields for VelocityCommand {
    fn put(&self, w: &mut Writer) {
        w.u64(self.tick);
        w.u32(self.robot);
        w.u32(self.flags);
        w.f64s(&[self.u_v, self.u_w]);
        w.u64(self.sent_ns);
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            tick: r.u64(),
            robot: r.u32(),
            flags: r.u32(),
            u_v: r.f64(),
            u_w: r.f64(),
            sent_ns: r.u64(),
        }
    }
}

impl Payload for VelocityCommand {
    const KIND: Kind = Kind::Cmd;
    fn robot(&self) -> u32 {
        self.robot
    }
    fn check(&self) -> Result<(), Reject> {
        finite("command", &[self.u_v, self.u_w])?;
        if self.flags & !crate::messages::COMMAND_INVALID != 0 {
            return Err(Reject::Field("command flags"));
        }
        Ok(())
    }
}

impl Fields for PeerMessage {
    fn put(&self, w: &mut Writer) {
        w.u64(self.tick);
        w.u32(self.from);
        w.u32(self.flags);
        w.f64s(&[self.clock_s, self.tau_s, self.offset_s]);
        w.f64s(&self.xi);
        w.f64s(&self.xi_dot);
        w.f64s(&self.e);
        w.f64s(&[self.lambda_s, self.lambda_dot]);
        for e in &self.echoes {
            w.u32(e.valid);
            w.u32(e.reserved);
            w.f64s(&[e.sent_clock_s, e.received_clock_s]);
        }
        for e in &self.errors {
            w.u32(e.valid);
            w.u32(e.reserved);
            w.f64s(&[e.stamp_s, e.error_m]);
        }
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            tick: r.u64(),
            from: r.u32(),
            flags: r.u32(),
            clock_s: r.f64(),
            tau_s: r.f64(),
            offset_s: r.f64(),
            xi: r.f64s(),
            xi_dot: r.f64s(),
            e: r.f64s(),
            lambda_s: r.f64(),
            lambda_dot: r.f64(),
            echoes: std::array::from_fn(|_| Echo {
                valid: r.u32(),
                reserved: r.u32(),
                sent_clock_s: r.f64(),
                received_clock_s: r.f64(),
            }),
            errors: std::array::from_fn(|_| ErrorEntry {
                valid: r.u32(),
                reserved: r.u32(),
                stamp_s: r.f64(),
                error_m: r.f64(),
            }),
        }
    }
}

impl Payload for PeerMessage {
    const KIND: Kind = Kind::Peer;
    fn robot(&self) -> u32 {
        self.from
    }
    fn check(&self) -> Result<(), Reject> {
        finite(
            "peer message",
            &[
                self.clock_s,
                self.tau_s,
                self.offset_s,
                self.lambda_s,
                self.lambda_dot,
            ],
        )?;
        finite("peer message xi", &self.xi)?;
        finite("peer message xi_dot", &self.xi_dot)?;
        finite("peer message e", &self.e)?;
        if self.flags >= 1 << 2 {
            return Err(Reject::Field("peer message flags"));
        }
        for e in &self.echoes {
            flag("echo valid", e.valid)?;
            if e.reserved != 0 {
                return Err(Reject::Field("echo reserved"));
            }
            finite("echo", &[e.sent_clock_s, e.received_clock_s])?;
        }
        for e in &self.errors {
            flag("error entry valid", e.valid)?;
            if e.reserved != 0 {
                return Err(Reject::Field("error entry reserved"));
            }
            finite("error entry", &[e.stamp_s, e.error_m])?;
        }
        Ok(())
    }
}

impl Fields for RobotTelemetry {
    fn put(&self, w: &mut Writer) {
        w.u64(self.tick);
        w.u32(self.robot);
        w.u32(self.flags);
        w.f64s(&[
            self.clock_s,
            self.tau_s,
            self.lambda_s,
            self.x_ref,
            self.y_ref,
            self.theta_ref,
            self.u_kv,
            self.u_kw,
            self.u_v,
            self.u_w,
        ]);
        w.f64s(&self.xi);
        w.f64s(&self.slot);
        w.u64(self.rejected_messages);
        w.u64(self.links_alive);
        for l in &self.links {
            w.u32(l.sent);
            w.u32(l.dropped);
            w.f64(l.age_max_s);
        }
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            tick: r.u64(),
            robot: r.u32(),
            flags: r.u32(),
            clock_s: r.f64(),
            tau_s: r.f64(),
            lambda_s: r.f64(),
            x_ref: r.f64(),
            y_ref: r.f64(),
            theta_ref: r.f64(),
            u_kv: r.f64(),
            u_kw: r.f64(),
            u_v: r.f64(),
            u_w: r.f64(),
            xi: r.f64s(),
            slot: r.f64s(),
            rejected_messages: r.u64(),
            links_alive: r.u64(),
            links: std::array::from_fn(|_| LinkStats {
                sent: r.u32(),
                dropped: r.u32(),
                age_max_s: r.f64(),
            }),
        }
    }
}

impl Payload for RobotTelemetry {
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
        finite(
            "telemetry",
            &[
                self.clock_s,
                self.tau_s,
                self.lambda_s,
                self.x_ref,
                self.y_ref,
                self.theta_ref,
                self.u_kv,
                self.u_kw,
                self.u_v,
                self.u_w,
            ],
        )?;
        finite("telemetry xi", &self.xi)?;
        finite("telemetry slot", &self.slot)?;
        if self.links.iter().all(|l| l.age_max_s.is_finite()) {
            Ok(())
        } else {
            Err(Reject::Field("telemetry link age"))
        }
    }
}

impl Fields for ControlMessage {
    fn put(&self, w: &mut Writer) {
        w.u32(self.kind);
        w.u32(self.robot);
        w.u64(self.tick);
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            kind: r.u32(),
            robot: r.u32(),
            tick: r.u64(),
        }
    }
}

impl Payload for ControlMessage {
    const KIND: Kind = Kind::Control;
    /// Control messages come from the supervisor, not from a robot.
    fn robot(&self) -> u32 {
        0
    }
    fn check(&self) -> Result<(), Reject> {
        if self.kind().is_ok() && self.robot as usize <= MAX_ROBOTS {
            Ok(())
        } else {
            Err(Reject::Field("control kind or robot"))
        }
    }
}

impl Fields for BridgeHostStatus {
    fn put(&self, w: &mut Writer) {
        w.u32(self.up);
        w.u32(self.downs);
        w.u64(self.frames_in);
        w.u64(self.frames_out);
        w.u64(self.rejected);
        w.u64(self.stale);
        w.f64s(&[
            self.oneway_p50_us,
            self.oneway_p99_us,
            self.cycle_p50_us,
            self.cycle_p99_us,
        ]);
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            up: r.u32(),
            downs: r.u32(),
            frames_in: r.u64(),
            frames_out: r.u64(),
            rejected: r.u64(),
            stale: r.u64(),
            oneway_p50_us: r.f64(),
            oneway_p99_us: r.f64(),
            cycle_p50_us: r.f64(),
            cycle_p99_us: r.f64(),
        }
    }
}

impl Payload for BridgeHostStatus {
    const KIND: Kind = Kind::Stats;
    fn robot(&self) -> u32 {
        0
    }
    fn check(&self) -> Result<(), Reject> {
        flag("bridge stats up", self.up)?;
        finite(
            "bridge stats",
            &[
                self.oneway_p50_us,
                self.oneway_p99_us,
                self.cycle_p50_us,
                self.cycle_p99_us,
            ],
        )
    }
}

impl Fields for BenchState {
    fn put(&self, w: &mut Writer) {
        w.u64(self.seq);
        w.u64(self.sent_ns);
        self.state.put(w);
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            seq: r.u64(),
            sent_ns: r.u64(),
            state: PlantState::get(r),
        }
    }
}

impl Fields for BenchCmd {
    fn put(&self, w: &mut Writer) {
        w.u64(self.seq);
        w.u64(self.received_ns);
        self.cmd.put(w);
    }
    fn get(r: &mut Reader<'_>) -> Self {
        Self {
            seq: r.u64(),
            received_ns: r.u64(),
            cmd: VelocityCommand::get(r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peer() -> PeerMessage {
        let mut m = PeerMessage::empty(3);
        m.tick = 77;
        m.xi = [1.0, -2.0, 0.5];
        m.echoes[1] = Echo {
            valid: 1,
            reserved: 0,
            sent_clock_s: 4.5,
            received_clock_s: 4.6,
        };
        m.errors[2].error_m = 0.001;
        m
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
    fn every_payload_round_trips() {
        round_trip(peer(), 3);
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
        let good = encode(&peer(), 3, 0);
        let mut nan = peer();
        nan.xi[1] = f64::NAN;
        let cases: Vec<(Vec<u8>, u32, &str)> = vec![
            (good[..10].to_vec(), 3, "wrong size"),
            (good[..good.len() - 1].to_vec(), 3, "wrong size"),
            ([b"XXXX".as_slice(), &good[4..]].concat(), 3, "magic"),
            ([&good[..4], &[2u8], &good[5..]].concat(), 3, "version 2"),
            ([&good[..5], &[2u8], &good[6..]].concat(), 3, "type 2"),
            (good.clone(), 2, "sender 3"),
            (encode(&nan, 3, 0), 3, "not a valid value"),
        ];
        for (bytes, robot, why) in cases {
            let err = decode::<PeerMessage>(&bytes, robot).expect_err(why);
            assert!(err.to_string().contains(why), "{err} should say {why:?}");
        }
    }

    #[test]
    fn only_a_robot_that_reports_its_divergence_may_send_non_finite_telemetry() {
        let mut t = RobotTelemetry {
            tick: 3,
            robot: 2,
            flags: 0,
            clock_s: 0.03,
            tau_s: 0.03,
            lambda_s: 0.03,
            x_ref: f64::NAN,
            y_ref: 0.0,
            theta_ref: 0.0,
            u_kv: 0.0,
            u_kw: 0.0,
            u_v: 0.0,
            u_w: 0.0,
            xi: [f64::NAN; 3],
            slot: [0.0; 2],
            rejected_messages: 0,
            links_alive: 0,
            links: [LinkStats::default(); crate::MAX_ROBOTS],
        };
        assert!(decode::<RobotTelemetry>(&encode(&t, 2, 0), 2).is_err());
        t.flags = crate::messages::TELEMETRY_INVALID_COMMAND;
        let (_, back) = decode::<RobotTelemetry>(&encode(&t, 2, 0), 2).expect("decodes");
        assert!(back.x_ref.is_nan() && back.flags == t.flags);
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
        m.from = 2;
        let bytes = encode(&m, 3, 0);
        assert!(matches!(
            decode::<PeerMessage>(&bytes, 3),
            Err(Reject::Sender(3))
        ));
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
            assert!(decode::<PeerMessage>(&bytes, 3).is_err());
            assert!(decode::<PlantState>(&bytes, 3).is_err());
        }
        // behind a valid header, random fields: whatever decodes is within its ranges
        let good = encode(&peer(), 3, 0);
        let mut decoded = 0;
        for _ in 0..2000 {
            let mut bytes = good.clone();
            for _ in 0..(next() % 8 + 1) {
                let at = HEADER_LEN + (next() as usize) % (bytes.len() - HEADER_LEN);
                bytes[at] = next() as u8;
            }
            if let Ok((_, m)) = decode::<PeerMessage>(&bytes, 3) {
                decoded += 1;
                assert_eq!(m.from, 3);
                assert!(m.xi.iter().chain(&m.e).all(|v| v.is_finite()));
                assert!(m.echoes.iter().all(|e| e.valid <= 1 && e.reserved == 0));
            }
        }
        // most single-byte damage lands in a float's mantissa: still a valid message
        assert!(decoded > 0);
    }
}
