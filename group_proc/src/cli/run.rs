//! `group_proc run`: one scenario, its metrics printed as a table or JSON.

use super::{interrupt_flag, print_report, CliError};
use crate::reporting::summary;
use crate::running::request::{Overrides, DEFAULT_MAX_RESTARTS, DEFAULT_SPIN_US};
use crate::running::scenarios;
use crate::running::supervisor::{Progress, RestartPolicy, DEFAULT_STALL_TIMEOUT};
use crate::running::{self, RunRequest};
use clap::Args;
use shared_types::log::Verbosity;
use shared_types::scenario::ControlMode;
use shared_types::transport::{WaitStrategy, Waiter};
use std::path::PathBuf;
use std::time::Duration;

/// Options of `run`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// An embedded scenario's name (see `group_proc scenarios`) or a scenario file.
    #[arg(long, default_value = scenarios::DEFAULT)]
    pub scenario: String,
    /// Which layers of control run [default: the scenario's; `full` for the shipped ones].
    #[arg(long, value_enum)]
    pub control: Option<ControlMode>,
    /// Run the plant and every robot in this one process, without IPC (same results to
    /// the bit).
    #[arg(long)]
    pub in_process: bool,
    /// Print the summary as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write into this folder: timeseries.csv (one row per tick, as the run goes),
    /// run.mcap (every signal, for Foxglove; `group_proc replay` re-runs it),
    /// summary.json, the resolved scenario.toml and the SVG figures (paths, errors,
    /// commands, clock sync). One run at a time: a folder another run writes into is
    /// refused, and one holding a finished run's results needs --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Serve the run's channels (those of run.mcap) live over the Foxglove WebSocket
    /// protocol on ADDR [default: 127.0.0.1:8765; port 0: any free port, printed], for
    /// Foxglove's "Open connection". Lockstep is shown at display rate (30 Hz of wall
    /// time), real time at full rate.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::recording::live::DEFAULT_ADDR)]
    pub foxglove: Option<std::net::SocketAddr>,
    /// With --foxglove: hold the run until clients have subscribed to every channel
    /// (for scripted clients; Foxglove subscribes only to what its panels show).
    #[arg(long, requires = "foxglove")]
    pub foxglove_wait: bool,
    /// Replace the results of an earlier run in the --out folder.
    #[arg(long, requires = "out")]
    pub force: bool,
    /// Stop the run after this much simulated time, s [default: the scenario's
    /// duration; paper-circle 94.25].
    #[arg(long, allow_negative_numbers = true)]
    pub until_s: Option<f64>,
    /// Formation feedback gain κ, m⁻¹; 0 switches it off, 20 is a good value
    /// [default: the scenario's; 0 in the shipped ones but saturation's `kappa` variant].
    #[arg(long, allow_negative_numbers = true)]
    pub kappa: Option<f64>,
    /// Online adaptation of every robot's model σ̂ (model.md §10), `on` or `off`, in place
    /// of the scenario's `[gains] adaptation` and every robot's own [default: the
    /// scenario's].
    #[arg(long, value_name = "on|off", value_parser = clap::builder::BoolishValueParser::new())]
    pub adaptation: Option<bool>,
    /// Switch clock synchronization off: every robot runs on its own hardware clock.
    #[arg(long)]
    pub no_sync: bool,
    /// Switch delay compensation in the estimator off.
    #[arg(long)]
    pub no_compensation: bool,
    /// Seed of the link model's random streams (loss, jitter); 0..=9223372036854775807
    /// (the resolved scenario is written as TOML, whose integers are 64-bit signed)
    /// [default: the scenario's; 1 in the shipped ones].
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// When a robot process dies unplanned: go on without it, or start a fresh one.
    #[arg(long, value_enum, default_value_t = RestartPolicy::Never)]
    pub restart_policy: RestartPolicy,
    /// How many times `on-failure` restarts one robot.
    #[arg(long, default_value_t = DEFAULT_MAX_RESTARTS)]
    pub max_restarts: u32,
    /// Progress on stderr: `auto` (a line that updates, on a terminal), `lines` (a line
    /// `tick K of N` as rows are recorded), `off`.
    #[arg(long, value_enum, default_value_t = Progress::Auto)]
    pub progress: Progress,
    /// Real-time mode: the plant runs at 1/dt on the wall clock, robots on arrival of
    /// their state, commands apply when they arrive (model.md §13).
    #[arg(long)]
    pub realtime: bool,
    /// The tick, s; real time: 0.01 = 100 Hz, down to 0.001 = 1 kHz [default: the
    /// scenario's; 0.01 in the shipped ones].
    #[arg(long, allow_negative_numbers = true)]
    pub dt_s: Option<f64>,
    /// How every process waits for its next message: block on the event; poll for a
    /// bounded budget (--spin-us), then block; or poll (dedicated cores only). Every
    /// wait keeps its timeout.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Block)]
    pub wait: WaitStrategy,
    /// The spin budget of `--wait spin-then-block`, µs.
    #[arg(long, default_value_t = DEFAULT_SPIN_US)]
    pub spin_us: u64,
    /// After this long without a new row, say what the run waits for (which process,
    /// its pid and state), again every as long, and record a `stall` event, s.
    #[arg(long, default_value_t = DEFAULT_STALL_TIMEOUT.as_secs_f64(),
          value_parser = positive_seconds)]
    pub stall_timeout_s: f64,
    /// The run's iceoryx2 service prefix (1-40 of a-z, 0-9, _; not one a live run uses):
    /// every service is `<prefix>/…`, to find with `iox2` [default: a fresh one].
    #[arg(long)]
    pub prefix: Option<String>,
    /// How the links of a run across hosts (a scenario with [placement]) are secured.
    #[command(flatten)]
    pub links: super::hosts::LinkArgs,
}

/// A duration in seconds: finite, > 0 and at most a day.
fn positive_seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if s.is_finite() && s > 0.0 && s <= 86_400.0 {
        Ok(s)
    } else {
        Err(format!("{text} s: give a number of seconds in (0, 86400]"))
    }
}

impl RunArgs {
    /// The run these flags ask for.
    pub fn request(&self) -> RunRequest {
        RunRequest {
            scenario: self.scenario.clone(),
            overrides: Overrides {
                control: self.control,
                until_s: self.until_s,
                kappa: self.kappa,
                adaptation: self.adaptation,
                seed: self.seed,
                dt_s: self.dt_s,
                no_sync: self.no_sync,
                no_compensation: self.no_compensation,
            },
            in_process: self.in_process,
            out: self.out.clone(),
            force: self.force,
            realtime: self.realtime,
            // the updating line would interleave with the JSON a script reads
            progress: match self.progress {
                Progress::Auto if self.json => Progress::Off,
                Progress::Auto if shared_types::log::verbosity() == Verbosity::Quiet => {
                    Progress::Off
                }
                p => p,
            },
            restart_policy: self.restart_policy,
            max_restarts: self.max_restarts,
            waiter: Waiter {
                strategy: self.wait,
                spin: Duration::from_micros(self.spin_us),
            },
            stall_timeout: Duration::from_secs_f64(self.stall_timeout_s),
            prefix: self.prefix.clone(),
            foxglove: self.foxglove,
            foxglove_wait: self.foxglove_wait,
            security: self.links.security(),
        }
    }
}

/// `group_proc run`.
pub fn main(args: &RunArgs) -> Result<u8, CliError> {
    let outcome = running::run(&args.request(), interrupt_flag())?;
    print_report(args.json, &outcome.summary, summary::table);
    if outcome.summary.lost_rows > 0 {
        tracing::error!(
            "{} rows were lost (the recorder fell behind the real-time plant); the record is incomplete",
            outcome.summary.lost_rows
        );
    }
    Ok(outcome.exit_code())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        run: RunArgs,
    }

    #[test]
    fn the_flags_defaults_are_the_requests_defaults() {
        let flags = Wrap::parse_from(["run"]).run.request();
        let quiet = RunRequest::quiet(scenarios::DEFAULT);
        assert_eq!(flags.scenario, quiet.scenario);
        assert_eq!(flags.overrides, quiet.overrides);
        assert_eq!(flags.waiter, quiet.waiter);
        assert_eq!(flags.max_restarts, quiet.max_restarts);
        assert_eq!(flags.restart_policy, quiet.restart_policy);
        assert_eq!(flags.stall_timeout, quiet.stall_timeout);
        assert_eq!(flags.progress, Progress::Auto);
    }

    #[test]
    fn json_silences_the_updating_line_but_not_asked_for_lines() {
        let json = Wrap::parse_from(["run", "--json"]).run.request();
        assert_eq!(json.progress, Progress::Off);
        let lines = Wrap::parse_from(["run", "--json", "--progress", "lines"])
            .run
            .request();
        assert_eq!(lines.progress, Progress::Lines);
    }
}
