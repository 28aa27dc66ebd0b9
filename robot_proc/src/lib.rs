//! One robot of the formation: its whole L1 + L2 stack as pure modules, and the process
//! that runs it over iceoryx2.
//!
//! * [`reference`] — ξ_d(t) (model.md §4)
//! * [`structure`] — slots of the virtual structure (model.md §5)
//! * [`estimator`] — group state estimator with delay compensation (model.md §6)
//! * [`consensus`] — extended consensus as a reference governor, θ_r (model.md §7)
//! * [`feedback`] — formation feedback: a virtual time that slows for laggards (model.md §7)
//! * [`kinematic`], [`dynamic`] — the tracking layer (model.md §9, §10)
//! * [`adaptation`] — online adaptation of the dynamic controller's model σ̂ (model.md §10)
//! * [`timesync`] — clocks and their synchronization (model.md §8)
//! * [`links`] — the receiving side's link model: hold queues, loss, jitter, liveness
//!   (model.md §16)
//! * [`robot`] — one tick of the whole stack in the order of model.md §16
//! * [`node`] — the only module that talks to iceoryx2

pub mod adaptation;
pub mod consensus;
pub mod dynamic;
pub mod estimator;
pub mod feedback;
pub mod kinematic;
pub mod links;
#[cfg(feature = "ipc")]
pub mod node;
pub mod reference;
pub mod robot;
pub mod structure;
pub mod timesync;
