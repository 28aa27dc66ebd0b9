//! `group_proc scenarios`, `validate` and `clean`: the scenarios shipped and given, and
//! what dead runs left.

use super::CliError;
use crate::running::request::{csv_bytes_estimate, human_bytes};
use crate::running::scenarios::{self, LoadError, EMBEDDED};
use crate::running::stale;
use crate::running::RunError;
use clap::Args;
use shared_types::scenario::{Scenario, ScenarioError};

/// Options of `validate`.
#[derive(Args, Debug, Clone)]
pub struct ValidateArgs {
    /// The scenario file (TOML) or an embedded scenario's name.
    pub file: String,
}

/// Options of `clean`.
#[derive(Args, Debug, Clone)]
pub struct CleanArgs {
    /// Only list what would be removed; remove nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// `group_proc scenarios`: each embedded scenario with its description.
pub fn list() -> Result<u8, CliError> {
    for e in EMBEDDED {
        let description = Scenario::from_toml(e.text, e.name)
            .map(|s| s.description)
            .unwrap_or_default();
        println!("{:<16} {description}", e.name);
    }
    Ok(0)
}

/// `group_proc validate`: "ok" and what the run would be, or every problem on its own
/// line (exit code 2).
pub fn validate(args: &ValidateArgs) -> Result<u8, CliError> {
    let file = &args.file;
    match scenarios::load(file) {
        Ok(s) => {
            println!(
                "{file}: ok — {} robots, {} ticks of {} s, control {}; with --out, timeseries.csv takes about {}",
                s.robots.len(),
                s.ticks(),
                s.dt_s,
                s.control,
                human_bytes(csv_bytes_estimate(&s))
            );
            Ok(0)
        }
        Err(LoadError::Invalid(ScenarioError::Invalid {
            source_name,
            problems,
        })) => {
            eprintln!("{source_name}: {} problem(s):", problems.len());
            for p in &problems {
                eprintln!("  - {p}");
            }
            Ok(2)
        }
        Err(e) => Err(RunError::from(e).into()),
    }
}

/// `group_proc clean`: each path removed (or that would be) and a total.
pub fn clean(args: &CleanArgs) -> Result<u8, CliError> {
    let report = stale::clean(args.dry_run);
    let verb = if args.dry_run {
        "would remove"
    } else {
        "removed"
    };
    for p in &report.paths {
        println!("{verb} {}", p.display());
    }
    println!("{}", report.total());
    Ok(0)
}
