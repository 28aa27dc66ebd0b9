//! Which process a `group_proc` command logs as, and where ([`shared_types::log`]).

use super::{Cli, Command};
use shared_types::log::{self, Identity, Verbosity};

/// Sets up the log of the command `cli` runs: the supervisor and every other command as
/// `group_proc`, the host agent as `host <name>` (its file in `--log-dir`), a bridge as
/// `bridge <host>` with what its supervisor passed. `run --out DIR` opens its file
/// later, once DIR is checked (`running::request`).
pub fn init(cli: &Cli) {
    let verbosity = Verbosity::from_flags(cli.verbose, cli.quiet);
    let result = match &cli.command {
        Command::Bridge(args) => {
            let host = args.child.host.clone().unwrap_or_default();
            args.child.init_log(Identity::of_host("bridge", &host));
            Ok(None)
        }
        Command::Host(args) => log::init(
            Identity::of_host("host", &args.name),
            verbosity,
            args.log_dir.as_deref(),
        ),
        _ => log::init(Identity::process("group_proc"), verbosity, None),
    };
    if let Err(e) = result {
        tracing::warn!("{e}");
    }
    tracing::debug!("started");
}
