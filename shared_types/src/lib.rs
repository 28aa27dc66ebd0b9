//! Everything the processes of the formation runtime agree on.
//!
//! * [`messages`] — the `#[repr(C)]` payloads exchanged over iceoryx2 (fixed-size, but
//!   the peer message's slice),
//! * [`services`] — the service names of one run, built from its prefix,
//! * [`geometry`] — angle wrapping and the nalgebra views of the payloads,
//! * [`scenario`] — the TOML scenario format and its resolution into run parameters,
//! * [`transport`] — the iceoryx2 plumbing every process shares (config, ports, waits),
//! * [`lockstep`] — the wake-up path of a run on one host: a tick word and the plant's
//!   doorbell in shared memory ([`shm_words`] holds its `unsafe`),
//! * [`log`] — every process's log: stderr and its file (`tracing`).

#[cfg(feature = "ipc")]
pub mod child;
pub mod geometry;
#[cfg(feature = "ipc")]
pub mod lockstep;
#[cfg(feature = "ipc")]
pub mod log;
pub mod messages;
pub mod placement;
pub mod scenario;
pub mod services;
#[cfg(feature = "ipc")]
pub mod shm_words;
#[cfg(feature = "ipc")]
pub mod transport;
pub mod wire;

/// The largest group a run may have; the per-robot arrays of the telemetry are sized to
/// it (the peer messages are sized to what their sender knows).
pub const MAX_ROBOTS: usize = 64;
