//! `group_proc`: the supervisor of a formation run. See `group_proc --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = group_proc::cli::Cli::parse();
    if cli.command.only_prints() {
        // a closed stdout (`group_proc scenarios | head`) ends the process quietly, as
        // it does for other command-line tools, instead of a panic in println!. Not for
        // the commands that hold sockets (a run's Zenoh sessions, a bridge, an agent):
        // a peer that closes its end must be an error there, never the process's death
        // (Rust's runtime ignores SIGPIPE for them, as it does by default).
        // SAFETY: restoring a signal's default disposition, before any thread exists.
        unsafe {
            let _ = nix::sys::signal::signal(
                nix::sys::signal::Signal::SIGPIPE,
                nix::sys::signal::SigHandler::SigDfl,
            );
        }
    }
    shared_types::transport::quiet_logs();
    ExitCode::from(group_proc::cli::main(cli))
}
