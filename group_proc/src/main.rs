//! `group_proc`: the supervisor of a formation run. See `group_proc --help`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    shared_types::transport::quiet_logs();
    let cli = group_proc::cli::Cli::parse();
    ExitCode::from(group_proc::cli::main(cli))
}
