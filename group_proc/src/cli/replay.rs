//! `group_proc replay DIR/run.mcap`: check a recording, re-run it, compare.

use clap::Args;
use std::path::PathBuf;

/// Options of `replay`.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// The recording, DIR/run.mcap.
    pub file: PathBuf,
}

/// `group_proc replay`: prints the report; the exit code (0 reproduced, 1 not, 2
/// refused).
pub fn main(args: &ReplayArgs) -> u8 {
    crate::recording::replay::main(&args.file)
}
