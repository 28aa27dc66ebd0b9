//! Which process a `group_proc` command logs as, and where ([`shared_types::log`]).

use crate::cli::{Cli, Command};
use shared_types::log::{self, Identity, Verbosity};

/// Sets up the log of the command `cli` runs: the supervisor and every other command as
/// `group_proc`, the host agent as `host <name>` (its file in `--log-dir`), a bridge as
/// `bridge <host>` with what its supervisor passed. `run --out DIR` opens its file
/// later ([`open_run_log`]), once DIR is checked.
pub fn init(cli: &Cli) {
    let verbosity = Verbosity::from_flags(cli.verbose, cli.quiet);
    let result = match &cli.command {
        Some(Command::Bridge { child, .. }) => {
            let host = child.host.clone().unwrap_or_default();
            child.init_log(Identity::of_host("bridge", &host));
            Ok(None)
        }
        Some(Command::Host { name, log_dir, .. }) => log::init(
            Identity::of_host("host", name),
            verbosity,
            log_dir.as_deref(),
        ),
        _ => log::init(Identity::process("group_proc"), verbosity, None),
    };
    if let Err(e) = result {
        tracing::warn!("{e}");
    }
    tracing::debug!("started");
}

/// Opens the supervisor's log file in `out`'s `logs/` for one run.
pub fn open_run_log(out: &std::path::Path) -> Result<std::path::PathBuf, log::LogError> {
    let path = log::open_file(&log::dir_in(out), &Identity::process("group_proc"))?;
    tracing::debug!(
        "{} {}: {}",
        env!("CARGO_PKG_NAME"),
        env!("CARGO_PKG_VERSION"),
        std::env::args().collect::<Vec<_>>().join(" ")
    );
    Ok(path)
}
