//! Frames sealed by the host that owns their route.
//!
//! Zenoh says nothing reliable about who published a sample: a sample's source info,
//! its attachment and its key are whatever the publisher chose, and without access
//! control any peer that reaches a bridge may put on any key. So every frame of a run
//! across hosts carries a tag that only a member of the run can make, and a receiver
//! takes a frame only when the tag is the one of the host whose placement owns the
//! route — the plant's host for states and control, robot i's host for its commands,
//! peer messages, telemetry and ready calls — over the frame and the key it came on.
//!
//! * The supervisor draws a fresh 32-byte run key per run (`/dev/urandom`), writes it
//!   into its private run folder ([`KEY_FILE`], 0600) for its bridge, and gives it to
//!   each agent in the launch request; the agent writes it into its own run folder.
//! * Host h's key is HMAC-SHA256(run key, "formation host\0" h); a frame's tag is the
//!   first [`TAG_LEN`] bytes of HMAC-SHA256(host key, key expression, 0, frame),
//!   appended to the frame.
//!
//! What it does not do: every member host holds the run key, so one member host can
//! still seal as another (the access control of the Zenoh links keeps a host's
//! certificate to its own keys); and the run key travels in the launch request, which
//! is confidential only over TLS. A foreign peer — one that reads every frame, even —
//! cannot make a frame a bridge or an agent takes.

use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::Path;

/// The run key's file in a run folder.
pub const KEY_FILE: &str = "run.key";

/// Bytes of a frame's tag.
pub const TAG_LEN: usize = 16;

/// HMAC-SHA256 of the concatenation of `parts` under `key` (at most 64 bytes).
fn hmac(key: &[u8; 32], parts: &[&[u8]]) -> [u8; 32] {
    let mut block = [0u8; 64];
    block[..32].copy_from_slice(key);
    let pad = |b: u8| block.map(|k| k ^ b);
    let mut inner = Sha256::new();
    inner.update(pad(0x36));
    for p in parts {
        inner.update(p);
    }
    let mut outer = Sha256::new();
    outer.update(pad(0x5c));
    outer.update(inner.finalize());
    outer.finalize().into()
}

/// A run's secret, shared by its members only.
#[derive(Clone, PartialEq, Eq)]
pub struct RunKey([u8; 32]);

impl std::fmt::Debug for RunKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RunKey(…)")
    }
}

impl RunKey {
    /// A fresh key from the system's random source.
    pub fn generate() -> std::io::Result<RunKey> {
        let mut k = [0u8; 32];
        std::fs::File::open("/dev/urandom")?.read_exact(&mut k)?;
        Ok(RunKey(k))
    }

    /// The key as 64 hex digits.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// A key from 64 hex digits.
    pub fn from_hex(s: &str) -> Result<RunKey, String> {
        let s = s.trim();
        if s.len() != 64 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!(
                "a run key is 64 hex digits, not {} characters",
                s.chars().count()
            ));
        }
        let mut k = [0u8; 32];
        for (i, byte) in k.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
        }
        Ok(RunKey(k))
    }

    /// The key of run folder `dir` ([`KEY_FILE`]).
    pub fn read(dir: &Path) -> Result<RunKey, String> {
        let file = dir.join(KEY_FILE);
        let text = std::fs::read_to_string(&file)
            .map_err(|e| format!("cannot read the run key {}: {e}", file.display()))?;
        RunKey::from_hex(&text).map_err(|e| format!("{}: {e}", file.display()))
    }

    /// Host `name`'s key in this run.
    pub fn host(&self, name: &str) -> HostKey {
        HostKey(hmac(&self.0, &[b"formation host\0", name.as_bytes()]))
    }
}

/// One host's key in a run: it seals what the host owns.
#[derive(Clone, PartialEq, Eq)]
pub struct HostKey([u8; 32]);

impl std::fmt::Debug for HostKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("HostKey(…)")
    }
}

impl HostKey {
    fn tag(&self, key_expr: &str, frame: &[u8]) -> [u8; 32] {
        hmac(&self.0, &[key_expr.as_bytes(), &[0], frame])
    }

    /// `frame` with its tag for key expression `key_expr`.
    pub fn seal(&self, key_expr: &str, mut frame: Vec<u8>) -> Vec<u8> {
        let tag = self.tag(key_expr, &frame);
        frame.extend_from_slice(&tag[..TAG_LEN]);
        frame
    }

    /// The frame inside `sealed` if its tag is this host's for `key_expr`; None for a
    /// frame sealed by another key (forged, another host's, another run's), on another
    /// key, altered, or too short to carry a tag.
    pub fn open<'a>(&self, key_expr: &str, sealed: &'a [u8]) -> Option<&'a [u8]> {
        let n = sealed.len().checked_sub(TAG_LEN)?;
        let (frame, tag) = sealed.split_at(n);
        let want = self.tag(key_expr, frame);
        // constant time: a forger learns nothing from how long a refusal takes
        let diff = want[..TAG_LEN]
            .iter()
            .zip(tag)
            .fold(0u8, |d, (a, b)| d | (a ^ b));
        (diff == 0).then_some(frame)
    }
}

/// Puts `bytes` on `key` sealed with `host`'s key.
pub fn put(
    session: &zenoh::Session,
    key: &str,
    host: &HostKey,
    bytes: Vec<u8>,
) -> Result<(), crate::hosts::net::NetError> {
    use zenoh::Wait;
    session
        .put(key, host.seal(key, bytes))
        .wait()
        .map_err(|e| crate::hosts::net::NetError::Key {
            what: "put",
            key: key.to_owned(),
            detail: e.to_string(),
        })
}

/// Puts `value` as JSON on `key`, sealed with `host`'s key.
pub fn put_json<T: serde::Serialize>(
    session: &zenoh::Session,
    key: &str,
    host: &HostKey,
    value: &T,
) -> Result<(), crate::hosts::net::NetError> {
    let bytes = serde_json::to_vec(value).map_err(|e| crate::hosts::net::NetError::Key {
        what: "encode for",
        key: key.to_owned(),
        detail: e.to_string(),
    })?;
    put(session, key, host, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hmac_is_rfc_4231_case_1() {
        // RFC 4231 test case 1 with a 32-byte key: 20 bytes of 0x0b padded with zeros
        // is the same HMAC key as the 20-byte one (keys are zero-padded to the block)
        let mut key = [0u8; 32];
        key[..20].fill(0x0b);
        let mac = hmac(&key, &[b"Hi ", b"There"]);
        let hex: String = mac.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            hex,
            "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"
        );
    }

    #[test]
    fn only_the_owners_seal_on_its_key_opens() {
        let run = RunKey::generate().unwrap();
        let a = run.host("a");
        let b = run.host("b");
        let sealed = a.seal("formation/r/state/3", vec![1, 2, 3]);
        assert_eq!(sealed.len(), 3 + TAG_LEN);
        assert_eq!(
            a.open("formation/r/state/3", &sealed),
            Some(&[1u8, 2, 3][..])
        );
        // another host's key, another key expression, another run, one bit changed
        assert_eq!(b.open("formation/r/state/3", &sealed), None);
        assert_eq!(a.open("formation/r/state/2", &sealed), None);
        let other = RunKey::generate().unwrap().host("a");
        assert_eq!(other.open("formation/r/state/3", &sealed), None);
        let mut flipped = sealed.clone();
        flipped[1] ^= 1;
        assert_eq!(a.open("formation/r/state/3", &flipped), None);
        assert_eq!(a.open("formation/r/state/3", &sealed[..TAG_LEN - 1]), None);
        // an unsealed frame is refused, even one the length of a tag
        assert_eq!(a.open("formation/r/state/3", &[0u8; TAG_LEN]), None);
    }

    #[test]
    fn keys_round_trip_through_hex_and_bad_ones_are_refused() {
        let k = RunKey::generate().unwrap();
        assert_eq!(RunKey::from_hex(&k.to_hex()).unwrap(), k);
        assert_eq!(format!("{k:?}"), "RunKey(…)");
        for bad in ["", "00", &"g".repeat(64), &"0".repeat(65), &"é".repeat(32)] {
            assert!(RunKey::from_hex(bad).is_err(), "{bad:?}");
        }
    }
}
