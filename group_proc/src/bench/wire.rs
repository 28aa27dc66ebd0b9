//! The bench messages on a socket: the same bytes, field by field, as the iceoryx2
//! payloads (80 bytes a state, 48 a command), so every transport carries the same size.

use shared_types::messages::{BenchCmd, BenchState, PlantState, VelocityCommand};

/// Bytes of an encoded [`BenchState`].
pub const STATE_BYTES: usize = 80;
/// Bytes of an encoded [`BenchCmd`] (48 of fields and the command's send stamp).
pub const CMD_BYTES: usize = 56;
/// The `seq` of a hello (peer → driver) and of a stop (driver → peer).
pub const CONTROL_SEQ: u64 = u64::MAX;

struct Writer<'a>(&'a mut [u8], usize);

impl Writer<'_> {
    fn u64(&mut self, v: u64) {
        self.0[self.1..self.1 + 8].copy_from_slice(&v.to_le_bytes());
        self.1 += 8;
    }
    fn u32(&mut self, v: u32) {
        self.0[self.1..self.1 + 4].copy_from_slice(&v.to_le_bytes());
        self.1 += 4;
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
}

struct Reader<'a>(&'a [u8], usize);

impl Reader<'_> {
    fn u64(&mut self) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.0[self.1..self.1 + 8]);
        self.1 += 8;
        u64::from_le_bytes(b)
    }
    fn u32(&mut self) -> u32 {
        let mut b = [0u8; 4];
        b.copy_from_slice(&self.0[self.1..self.1 + 4]);
        self.1 += 4;
        u32::from_le_bytes(b)
    }
    fn f64(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
}

/// Encodes a state.
pub fn encode_state(m: &BenchState) -> [u8; STATE_BYTES] {
    let mut buf = [0u8; STATE_BYTES];
    let mut w = Writer(&mut buf, 0);
    w.u64(m.seq);
    w.u64(m.sent_ns);
    let s = &m.state;
    w.u64(s.tick);
    w.f64(s.t_s);
    w.u32(s.robot);
    w.u32(s.flags);
    for v in [s.x, s.y, s.theta, s.v, s.omega] {
        w.f64(v);
    }
    buf
}

/// Decodes a state; `None` unless exactly [`STATE_BYTES`].
pub fn decode_state(b: &[u8]) -> Option<BenchState> {
    if b.len() != STATE_BYTES {
        return None;
    }
    let mut r = Reader(b, 0);
    Some(BenchState {
        seq: r.u64(),
        sent_ns: r.u64(),
        state: PlantState {
            tick: r.u64(),
            t_s: r.f64(),
            robot: r.u32(),
            flags: r.u32(),
            x: r.f64(),
            y: r.f64(),
            theta: r.f64(),
            v: r.f64(),
            omega: r.f64(),
        },
    })
}

/// Encodes a command.
pub fn encode_cmd(m: &BenchCmd) -> [u8; CMD_BYTES] {
    let mut buf = [0u8; CMD_BYTES];
    let mut w = Writer(&mut buf, 0);
    w.u64(m.seq);
    w.u64(m.received_ns);
    w.u64(m.cmd.tick);
    w.u32(m.cmd.robot);
    w.u32(m.cmd.reserved);
    w.f64(m.cmd.u_v);
    w.f64(m.cmd.u_w);
    w.u64(m.cmd.sent_ns);
    buf
}

/// Decodes a command; `None` unless exactly [`CMD_BYTES`].
pub fn decode_cmd(b: &[u8]) -> Option<BenchCmd> {
    if b.len() != CMD_BYTES {
        return None;
    }
    let mut r = Reader(b, 0);
    Some(BenchCmd {
        seq: r.u64(),
        received_ns: r.u64(),
        cmd: VelocityCommand {
            tick: r.u64(),
            robot: r.u32(),
            reserved: r.u32(),
            u_v: r.f64(),
            u_w: r.f64(),
            sent_ns: r.u64(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_survive_the_wire_and_keep_the_payload_sizes() {
        assert_eq!(STATE_BYTES, std::mem::size_of::<BenchState>());
        assert_eq!(CMD_BYTES, std::mem::size_of::<BenchCmd>());
        let s = BenchState {
            seq: 7,
            sent_ns: 123,
            state: PlantState {
                tick: 9,
                t_s: 0.09,
                robot: 2,
                flags: 1,
                x: 1.5,
                y: -2.0,
                theta: 0.3,
                v: 0.1,
                omega: -0.01,
            },
        };
        assert_eq!(decode_state(&encode_state(&s)), Some(s));
        let c = BenchCmd {
            seq: 7,
            received_ns: 456,
            cmd: VelocityCommand {
                tick: 9,
                robot: 2,
                reserved: 0,
                u_v: 0.2,
                u_w: -0.4,
                sent_ns: 99,
            },
        };
        assert_eq!(decode_cmd(&encode_cmd(&c)), Some(c));
        assert_eq!(decode_cmd(&[0u8; 3]), None);
    }
}
