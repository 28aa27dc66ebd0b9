//! What a run tells.
//!
//! * [`metrics`] — model.md §11, computed as rows arrive
//! * [`summary`] — the JSON contract and the printed table
//! * [`plot`] — the SVG figures of a run
//! * [`paper`] — the paper's experiments side by side with ours

pub mod metrics;
pub mod paper;
pub mod plot;
pub mod summary;
