//! The supervisor of the formation runtime.
//!
//! * [`scenarios`] — embedded scenarios, loading and resolving
//! * [`engine`] — the in-process lockstep engine
//! * [`record`] — rows of `timeseries.csv`
//! * [`metrics`] — SPEC §11

pub mod engine;
pub mod metrics;
pub mod record;
pub mod scenarios;
