//! `group_proc`: the supervisor of a formation run. See `group_proc --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    // a closed stdout (`group_proc scenarios | head`) ends the process quietly, as it
    // does for other command-line tools, instead of a panic in println!
    // SAFETY: restoring a signal's default disposition, before any thread exists.
    unsafe {
        let _ = nix::sys::signal::signal(
            nix::sys::signal::Signal::SIGPIPE,
            nix::sys::signal::SigHandler::SigDfl,
        );
    }
    shared_types::transport::quiet_logs();
    let cli = group_proc::cli::Cli::parse();
    ExitCode::from(group_proc::cli::main(cli))
}
