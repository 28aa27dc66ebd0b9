//! The bench messages on a socket: the same bytes, field by field, as the iceoryx2
//! payloads (80 bytes a state, 56 a command; the bridge's field encoding, without its
//! frame header), so every transport carries the same size.

use shared_types::messages::{BenchCmd, BenchState};
use shared_types::wire;

/// Bytes of an encoded [`BenchState`].
pub const STATE_BYTES: usize = 80;
/// Bytes of an encoded [`BenchCmd`] (48 of fields and the command's send stamp).
pub const CMD_BYTES: usize = 56;
/// The `seq` of a hello (peer → driver) and of a stop (driver → peer).
pub const CONTROL_SEQ: u64 = u64::MAX;

/// Encodes a state.
pub fn encode_state(m: &BenchState) -> Vec<u8> {
    wire::to_bytes(m)
}

/// Decodes a state; `None` unless exactly [`STATE_BYTES`].
pub fn decode_state(b: &[u8]) -> Option<BenchState> {
    wire::from_bytes(b)
}

/// Encodes a command.
pub fn encode_cmd(m: &BenchCmd) -> Vec<u8> {
    wire::to_bytes(m)
}

/// Decodes a command; `None` unless exactly [`CMD_BYTES`].
pub fn decode_cmd(b: &[u8]) -> Option<BenchCmd> {
    wire::from_bytes(b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::messages::{PlantState, VelocityCommand};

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
                flags: 0,
                u_v: 0.2,
                u_w: -0.4,
                sent_ns: 99,
            },
        };
        assert_eq!(decode_cmd(&encode_cmd(&c)), Some(c));
        assert_eq!(decode_cmd(&[0u8; 3]), None);
    }
}
