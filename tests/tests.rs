//! The integration tests, one module per area. Multi-process tests spawn the real
//! binaries (built once per test run by `integration::bin_dir`).

mod adaptation;
mod bench;
mod chaos;
mod errors;
mod experiments;
mod faults;
mod fidelity;
mod hostile;
mod hosts;
mod inspect;
mod lossless;
mod messages_doc;
mod model_doc;
mod processes;
mod stale;
mod validation;
