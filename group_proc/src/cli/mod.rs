//! The command line of `group_proc`, one module per subcommand. Each module turns its
//! flags into the library's own types (a [`RunRequest`](crate::running::RunRequest), bench
//! options, agent options) and prints the result; nothing outside `cli` depends on it.

mod bench;
mod hosts;
mod logs;
mod paper;
mod replay;
mod run;
mod scenarios;

use crate::running::RunError;
use clap::{CommandFactory, Parser, Subcommand};

pub use run::RunArgs;

/// What `--help` ends with: the exit codes every subcommand shares.
const EXIT_CODES: &str = "\
Exit codes: 0 done · 1 the run failed (a process died, rows were lost, a host was lost) · \
2 bad input (scenario, flags, an unusable --out) · 130 interrupted (Ctrl-C).";

/// Decentralized formation control of a mobile-robot group (Siwek 2024): one process per
/// robot, a plant simulator and this supervisor, over iceoryx2 shared memory.
///
/// Start with `group_proc run` (the paper's circle experiment) or `group_proc paper`
/// (every experiment of the paper beside ours).
#[derive(Parser, Debug)]
#[command(version, propagate_version = true, after_help = EXIT_CODES)]
#[command(arg_required_else_help = true)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
    /// Say more on stderr: -v every process's start and stop and what the supervisor
    /// does, -vv everything; lines in full (UTC time, level, process, robot). `RUST_LOG`
    /// adds filter directives (e.g. `robot_proc=trace,zenoh=debug`).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// Say nothing on stderr but errors (the report on stdout stays).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a scenario (default: the paper's circle run) and print its metrics.
    #[command(after_help = EXIT_CODES)]
    Run(RunArgs),
    /// Run the paper's experiments and ours, every variant as a multi-process run, and
    /// print our figures beside the paper's.
    Paper(paper::PaperArgs),
    /// Re-run a recording (`run --out DIR` writes DIR/run.mcap) in lockstep and report
    /// whether every recorded state is reproduced bit for bit (a real-time recording:
    /// the lockstep figures and the largest deviation). An altered or damaged file is
    /// refused with the reason (exit code 2); a lockstep recording not reproduced exits 1.
    Replay(replay::ReplayArgs),
    /// List the embedded scenarios.
    Scenarios,
    /// Check a scenario file and explain every problem in it (exit code 2 if any).
    Validate(scenarios::ValidateArgs),
    /// Measure latency (one-way and closed-loop cycle) over iceoryx2, UDP, Unix sockets and
    /// in process, for every wait strategy and group size, plus lockstep throughput and
    /// the CPU of a real-time run, each also as a fraction of its floor (the bare
    /// shared-memory barrier of as many processes) — a benchmark, not a test; see
    /// BENCHMARKS.md.
    Bench(bench::BenchArgs),
    /// Run this host's part of runs across hosts: wait on a Zenoh endpoint for a
    /// supervisor's launch request, start this host's bridge and robots, report back.
    /// Start it on every host of a scenario's [placement] but the first.
    Host(hosts::HostArgs),
    /// Make a run's certificates: a run CA, and for each host (and read-only viewer) a
    /// certificate it signed, with its key, in a new private folder.
    ///
    /// Runs across hosts use them with `--certs DIR` (`run` on the first host, `host` on
    /// the others): every Zenoh link is mutual TLS, a peer without a certificate of this
    /// CA cannot connect, and each certificate may publish only the keys its host's
    /// placement gives it; a viewer may only subscribe. Prints each file written.
    Certs(hosts::CertsArgs),
    /// Remove what runs whose processes all died left in /dev/shm (iceoryx2's /dev/shm/iceoryx2 included) and the
    /// temp folder.
    ///
    /// A run killed whole (`kill -9` of every process, or of the supervisor as it starts)
    /// leaves its iceoryx2 files and its run folder formation-fm_* behind; every `run`
    /// removes such leftovers as it starts, `clean` on demand. A run is left alone while
    /// its supervisor holds its folder's lock, the process that named it or any process
    /// with its --prefix is alive, or any of its iceoryx2 nodes is. Prints each path
    /// removed (or, with --dry-run, that would be) and a total; exit code 0.
    Clean(scenarios::CleanArgs),
    /// Print a completion script for a shell (e.g. `group_proc completions bash >
    /// ~/.local/share/bash-completion/completions/group_proc`).
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
    /// One robot process of `bench` (started by it, not by hand).
    #[command(hide = true)]
    BenchPeer(bench::BenchPeerArgs),
    /// One robot process of `bench`'s floor (started by it, not by hand).
    #[command(hide = true)]
    BenchFloor(bench::BenchFloorArgs),
    /// One host's bridge between its iceoryx2 domain and Zenoh (started by the
    /// supervisor and by `group_proc host`, not by hand).
    #[command(hide = true)]
    Bridge(hosts::BridgeArgs),
    /// A run's guard: removes the run's files if its supervisor dies before it could
    /// (started by the supervisor, not by hand).
    #[command(hide = true)]
    Guard,
}

impl Command {
    /// Whether the command only reads files and prints (no run, no socket): a closed
    /// stdout may end it as SIGPIPE ends other command-line tools.
    pub fn only_prints(&self) -> bool {
        matches!(
            self,
            Command::Scenarios
                | Command::Validate(_)
                | Command::Certs(_)
                | Command::Clean(_)
                | Command::Completions { .. }
        )
    }
}

/// What ends a command with an error, and with which exit code.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// A run (of `run`, `paper` or `bench`) failed: its own exit code.
    #[error(transparent)]
    Run(#[from] RunError),
    /// Flags that do not go together, or name nothing: exit code 2.
    #[error("{0}")]
    Usage(String),
    /// A bridge or host agent failed while running: exit code 1.
    #[error("{0}")]
    Runtime(String),
    /// The benchmark failed: exit code 1.
    #[error("bench: {0}")]
    Bench(String),
}

impl CliError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Run(e) => e.exit_code(),
            CliError::Usage(_) => 2,
            CliError::Runtime(_) | CliError::Bench(_) => 1,
        }
    }
}

/// Prints `report` as JSON, or as the table `table` makes of it.
fn print_report<T: serde::Serialize + ?Sized>(
    json: bool,
    report: &T,
    table: impl FnOnce(&T) -> String,
) {
    use std::io::Write;
    let text = if json {
        serde_json::to_string_pretty(report).unwrap_or_default() + "\n"
    } else {
        table(report)
    };
    // a closed stdout (`group_proc run | head -3`) loses the report, nothing else: the
    // run is over and cleaned up by now (print! would panic)
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes()).and_then(|()| out.flush());
}

/// A flag set by Ctrl-C (SIGINT) and SIGTERM, for commands that end cleanly on them.
fn interrupt_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let interrupt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = interrupt.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst));
    interrupt
}

/// Runs the command line; returns the exit code.
pub fn main(cli: Cli) -> u8 {
    logs::init(&cli);
    let result = match cli.command {
        Command::Run(args) => run::main(&args),
        Command::Paper(args) => paper::main(&args),
        Command::Replay(args) => Ok(replay::main(&args)),
        Command::Scenarios => scenarios::list(),
        Command::Validate(args) => scenarios::validate(&args),
        Command::Clean(args) => scenarios::clean(&args),
        Command::Bench(args) => bench::main(args),
        Command::BenchPeer(args) => bench::peer(&args),
        Command::BenchFloor(args) => bench::floor_peer(&args),
        Command::Host(args) => hosts::agent(args),
        Command::Certs(args) => hosts::make_certs(&args),
        Command::Bridge(args) => hosts::bridge(&args),
        Command::Guard => Ok(crate::running::guard::serve()),
        Command::Completions { shell } => {
            let mut cmd = Cli::command();
            clap_complete::generate(shell, &mut cmd, "group_proc", &mut std::io::stdout());
            Ok(0)
        }
    };
    let code = match result {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("{e}");
            e.exit_code()
        }
    };
    tracing::debug!("exiting with code {code}");
    code
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn only_commands_without_sockets_die_of_a_closed_pipe() {
        let parse = |args: &[&str]| {
            Cli::try_parse_from(std::iter::once("group_proc").chain(args.iter().copied()))
                .unwrap()
                .command
        };
        for args in [&["scenarios"][..], &["validate", "x.toml"], &["clean"]] {
            assert!(parse(args).only_prints(), "{args:?}");
        }
        // a bridge killed by SIGPIPE when its peer closed a socket ended a run across
        // hosts; a run, an agent and the benchmark hold sockets too
        for args in [
            &["run"][..],
            &[
                "bridge",
                "--scenario",
                "s.toml",
                "--prefix",
                "p",
                "--run",
                "r",
            ],
            &["host", "--name", "b", "--listen", "tcp/127.0.0.1:1"],
            &["bench"],
        ] {
            assert!(!parse(args).only_prints(), "{args:?}");
        }
    }

    #[test]
    fn negative_numbers_reach_validation_instead_of_the_parser() {
        let cli = Cli::try_parse_from(["group_proc", "run", "--kappa", "-3"]).unwrap();
        let Command::Run(args) = cli.command else {
            panic!("not run")
        };
        let e = args.request().scenario().unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains("kappa"), "{e}");
    }

    #[test]
    fn a_bare_group_proc_shows_help_instead_of_starting_a_run() {
        let e = Cli::try_parse_from(["group_proc"]).unwrap_err();
        assert_eq!(
            e.kind(),
            clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
        );
    }

    #[test]
    fn help_states_the_exit_codes_and_the_defaults() {
        let help = Cli::command()
            .find_subcommand_mut("run")
            .unwrap()
            .render_long_help()
            .to_string();
        for needle in ["Exit codes", "130", "default: the scenario's", "SVG"] {
            assert!(help.contains(needle), "{needle:?} missing from:\n{help}");
        }
    }

    #[test]
    fn the_bench_peer_takes_typed_values() {
        let e = Cli::try_parse_from([
            "group_proc",
            "bench-peer",
            "--transport",
            "carrier-pigeon",
            "--wait",
            "block",
            "--spin-us",
            "1",
            "--robot",
            "1",
            "--robots",
            "1",
            "--endpoint",
            "x",
            "--dir",
            "/tmp",
        ])
        .unwrap_err();
        assert_eq!(e.kind(), clap::error::ErrorKind::InvalidValue);
    }
}
