//! `group_proc host` (the agent a host runs), `group_proc certs` (a run's certificates)
//! and `group_proc bridge` (started by the supervisor and the agents).

use super::{interrupt_flag, CliError};
use crate::hosts::net::Security;
use crate::hosts::{bridge, certs, host};
use clap::Args;
use shared_types::child::ChildArgs;
use shared_types::services::RunPrefix;
use std::path::PathBuf;
use std::time::Duration;

/// How the links of a run across hosts are secured: `--certs DIR` or `--insecure`.
#[derive(Args, Debug, Clone, Default)]
pub struct LinkArgs {
    /// Runs across hosts: the run's certificates folder (made by `group_proc certs`;
    /// on each host a copy with ca.crt, members.toml and that host's <host>.crt and
    /// <host>.key). Every link is then mutual TLS: a peer without a certificate of the
    /// same run CA cannot connect, and each host may publish only its placement's keys.
    #[arg(long, value_name = "DIR", conflicts_with = "insecure")]
    pub certs: Option<PathBuf>,
    /// Runs across hosts: plain TCP links, without authentication or encryption —
    /// anyone who reaches the ports can read every frame, forge states, commands and
    /// stops, and launch runs on the agents. Said with a warning on every run.
    #[arg(long)]
    pub insecure: bool,
}

impl LinkArgs {
    /// The security these flags ask for.
    pub fn security(&self) -> Security {
        match (&self.certs, self.insecure) {
            // absolute: the bridges it starts may run elsewhere in the file tree
            (Some(dir), _) => Security::Certs(std::path::absolute(dir).unwrap_or(dir.clone())),
            (None, true) => Security::Insecure,
            (None, false) => Security::Unset,
        }
    }
}

/// Options of `certs`.
#[derive(Args, Debug, Clone)]
pub struct CertsArgs {
    /// The new folder to write into (made 0700; an existing one must be empty and
    /// yours; never followed if it is a symbolic link).
    pub dir: PathBuf,
    /// The run's hosts, as named in its scenario's [placement], comma-separated: one
    /// certificate each, with the host's name as its common name. The first is the
    /// supervisor's (the first of the placement) unless --supervisor says otherwise.
    #[arg(long, value_delimiter = ',', required = true, value_name = "A,B,...")]
    pub hosts: Vec<String>,
    /// A host that may supervise runs — ask agents to launch and stop them — as the
    /// first host of a placement does [default: the first of --hosts]. Repeat for more.
    #[arg(long, value_name = "HOST")]
    pub supervisor: Vec<String>,
    /// A read-only viewer: a certificate (common name viewer.NAME) that may subscribe to
    /// a run's keys but publish nothing and launch nothing. Repeat for more viewers.
    #[arg(long, value_name = "NAME")]
    pub viewer: Vec<String>,
    /// How long the certificates are valid, days (links close when one expires).
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=3650))]
    pub valid_days: u32,
}

/// `group_proc certs`: a run CA and its members' certificates in a new folder.
pub fn make_certs(args: &CertsArgs) -> Result<u8, CliError> {
    let members = certs::Members {
        hosts: args.hosts.clone(),
        viewers: args.viewer.clone(),
        supervisors: if args.supervisor.is_empty() {
            args.hosts.iter().take(1).cloned().collect()
        } else {
            args.supervisor.clone()
        },
    };
    let made = certs::make(&args.dir, &members, args.valid_days)
        .map_err(|e| CliError::Usage(e.to_string()))?;
    for file in &made.files {
        println!("{}", file.display());
    }
    let dir = args.dir.display();
    eprintln!(
        "Copy to each host H (e.g. into ~/formation-certs, kept 0600): {dir}/ca.crt, \
         {dir}/members.toml, {dir}/H.crt and {dir}/H.key; to a viewer V: ca.crt and its \
         viewer.V.crt and .key. Keep {dir}/ca.key here. Then: `group_proc host --name H \
         --listen tcp/ADDR:PORT --certs DIR` on every host but the first, and `group_proc \
         run --scenario FILE --certs DIR` on the first."
    );
    Ok(0)
}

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
    /// Its links' security.
    #[command(flatten)]
    pub links: LinkArgs,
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
    /// Its links' security.
    #[command(flatten)]
    pub links: LinkArgs,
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
        security: args.links.security(),
    })
    .map_err(|e| match e {
        // no --certs nor --insecure, or an unusable certificates folder: bad input
        host::AgentError::Net(
            e @ (crate::hosts::net::NetError::NoCertificates
            | crate::hosts::net::NetError::Certs(_)
            | crate::hosts::net::NetError::Path(_)),
        ) => CliError::Usage(e.to_string()),
        e => CliError::Runtime(e.to_string()),
    })
}

/// `group_proc bridge`: one host's bridge, to the end of its run.
pub fn bridge(args: &BridgeArgs) -> Result<u8, CliError> {
    shared_types::transport::quiet_logs();
    let (scenario, ctx) = args
        .child
        .load()
        .map_err(|e| CliError::Usage(e.to_string()))?;
    let run = RunPrefix::new(&args.run).map_err(|e| CliError::Usage(e.to_string()))?;
    bridge::run(&scenario, &ctx, &run, &args.links.security())
        .map(|_| 0)
        .map_err(|e| CliError::Runtime(format!("bridge: {e}")))
}
