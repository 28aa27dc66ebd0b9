//! The plant simulator of the formation runtime: the robots' bases (model.md §3), and the
//! process that runs them over iceoryx2. In lockstep the plant is the clock (model.md §13).
//!
//! * [`model`] — one base: RK4 with zero-order hold, limits
//! * [`plant`] — every base of a run: commands, watchdog, events, one tick at a time
//! * [`node`] — the only module that talks to iceoryx2

pub mod model;
#[cfg(feature = "ipc")]
pub mod node;
pub mod plant;
