//! `group_proc paper`: the paper's experiments and ours, side by side.

use super::{print_report, CliError};
use crate::reporting::paper;
use clap::Args;
use std::path::PathBuf;

/// Options of `paper`.
#[derive(Args, Debug, Clone)]
pub struct PaperArgs {
    /// Print the run summaries as a JSON array instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write each run's files and figures into DIR/<scenario>--<variant>/.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `group_proc paper`.
pub fn main(args: &PaperArgs) -> Result<u8, CliError> {
    // one line per run, on a terminal or not (a CI log shows where it is)
    let quiet = shared_types::log::verbosity() == shared_types::log::Verbosity::Quiet;
    let all = paper::run_all(args.out.as_deref(), |line| {
        if !quiet {
            eprintln!("{line}");
        }
    })?;
    print_report(args.json, &all, |a| paper::table(a));
    Ok(0)
}
