//! `group_proc host` (the agent a host runs) and `group_proc bridge` (started by the
//! supervisor and the agents).

use super::{interrupt_flag, CliError};
use crate::hosts::{bridge, host};
use clap::Args;
use shared_types::child::ChildArgs;
use shared_types::services::RunPrefix;
use std::time::Duration;

/// Options of `host`.
#[derive(Args, Debug, Clone)]
pub struct HostArgs {
    /// This host's name in the scenario's [placement].
    #[arg(long)]
    pub name: String,
    /// The Zenoh endpoint to listen on: the host's `agent` in [placement],
    /// e.g. tcp/10.0.0.2:7446.
    #[arg(long)]
    pub listen: String,
    /// Serve one run, then exit.
    #[arg(long)]
    pub once: bool,
    /// Stop a run's processes when its supervisor has not been heard for this long,
    /// s (it died, or the link to it is down for good).
    #[arg(long, default_value_t = 30.0, value_parser = orphan_seconds)]
    pub orphan_timeout_s: f64,
    /// Write the agent's log and its runs' bridge and robot logs into this folder.
    #[arg(long)]
    pub log_dir: Option<std::path::PathBuf>,
}

/// A timeout in seconds a `Duration` holds: finite and > 0.
fn orphan_seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text.parse().map_err(|e| format!("{e}"))?;
    match Duration::try_from_secs_f64(s) {
        Ok(d) if !d.is_zero() => Ok(s),
        _ => Err(format!("{text} s: give a positive number of seconds")),
    }
}

/// Options of `bridge`.
#[derive(Args, Debug, Clone)]
pub struct BridgeArgs {
    /// The run's common arguments.
    #[command(flatten)]
    pub child: ChildArgs,
    /// The run's prefix (the Zenoh keys' `<run>`).
    #[arg(long)]
    pub run: String,
}

/// `group_proc host`: serves launch requests until interrupted (or once).
pub fn agent(args: HostArgs) -> Result<u8, CliError> {
    host::serve(&host::AgentOptions {
        name: args.name,
        listen: args.listen,
        once: args.once,
        interrupt: interrupt_flag(),
        orphan_timeout: Duration::from_secs_f64(args.orphan_timeout_s),
        log_dir: args.log_dir,
    })
    .map_err(|e| CliError::Runtime(e.to_string()))
}

/// `group_proc bridge`: one host's bridge, to the end of its run.
pub fn bridge(args: &BridgeArgs) -> Result<u8, CliError> {
    shared_types::transport::quiet_logs();
    let (scenario, ctx) = args
        .child
        .load()
        .map_err(|e| CliError::Usage(e.to_string()))?;
    let run = RunPrefix::new(&args.run).map_err(|e| CliError::Usage(e.to_string()))?;
    bridge::run(&scenario, &ctx, &run)
        .map(|_| 0)
        .map_err(|e| CliError::Runtime(format!("bridge: {e}")))
}
