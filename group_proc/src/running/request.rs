//! What to run and how, apart from any command line: `group_proc run` builds a
//! [`RunRequest`] from its flags, `paper` and `bench` build theirs in code, and [`run`]
//! carries any of them out — multi-process or in process, with or without an `--out`
//! folder.

use super::engine;
use super::record::Recorder;
use super::scenarios::{self, LoadError};
use super::stale::{self, OutError, OutLock};
use super::supervisor::{self, Ending, ProcessOptions, Progress, RestartPolicy, SupervisorError};
use crate::reporting::plot::{self, PlotError};
use crate::reporting::summary::{self, RunFacts, Summary};
use shared_types::scenario::{ControlMode, Scenario, ScenarioError};
use shared_types::transport::{WaitStrategy, Waiter};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// `--max-restarts` unless asked otherwise.
pub const DEFAULT_MAX_RESTARTS: u32 = 3;
/// The spin budget of `spin-then-block` unless asked otherwise, µs.
pub const DEFAULT_SPIN_US: u64 = 30;

/// Changes a run makes to its scenario (each `None`/`false` leaves the scenario's own).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// Which layers of control run.
    pub control: Option<ControlMode>,
    /// Stop after this much simulated time, s (events past it are dropped).
    pub until_s: Option<f64>,
    /// The formation feedback gain κ, m⁻¹.
    pub kappa: Option<f64>,
    /// Adaptation of σ̂ on or off for every robot (their own settings replaced).
    pub adaptation: Option<bool>,
    /// The link model's seed.
    pub seed: Option<u64>,
    /// The tick, s.
    pub dt_s: Option<f64>,
    /// Switch clock synchronization off.
    pub no_sync: bool,
    /// Switch the estimator's delay compensation off.
    pub no_compensation: bool,
}

impl Overrides {
    /// Applies these changes to `s`.
    pub fn apply(&self, s: &mut Scenario) {
        if let Some(c) = self.control {
            s.control = c;
        }
        if let Some(until) = self.until_s {
            // a shortened run never reaches the events past its end
            s.duration_s = Some(until);
            s.events.retain(|e| e.t_s() < until);
        }
        if let Some(kappa) = self.kappa {
            s.gains.kappa = kappa;
        }
        if let Some(on) = self.adaptation {
            s.gains.adaptation = on;
            s.robots.iter_mut().for_each(|r| r.adaptation = None);
        }
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        if let Some(dt) = self.dt_s {
            s.dt_s = dt;
        }
        s.sync.enabled &= !self.no_sync;
        s.links.compensation &= !self.no_compensation;
    }
}

/// One run: the scenario, its changes, where its results go and how its processes run.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// An embedded scenario's name or a scenario file.
    pub scenario: String,
    /// Changes to the scenario.
    pub overrides: Overrides,
    /// The plant and every robot in this one process, without IPC.
    pub in_process: bool,
    /// The folder for timeseries.csv, summary.json, scenario.toml and the figures.
    pub out: Option<PathBuf>,
    /// Replace an earlier run's results in `out`.
    pub force: bool,
    /// The plant paced by the wall clock (model.md §13).
    pub realtime: bool,
    /// Progress on stderr.
    pub progress: Progress,
    /// What happens when a robot process dies unplanned.
    pub restart_policy: RestartPolicy,
    /// Restarts per robot under `on-failure`.
    pub max_restarts: u32,
    /// How every process waits for its messages.
    pub waiter: Waiter,
    /// How long without a new row before the run says what it waits for.
    pub stall_timeout: Duration,
    /// The run's service prefix (`--prefix`, checked by [`super::prefix::claim`]);
    /// without it a fresh one.
    pub prefix: Option<String>,
    /// Serve the run live over the Foxglove WebSocket protocol on this address.
    pub foxglove: Option<std::net::SocketAddr>,
    /// Hold the run until every live channel has a subscriber.
    pub foxglove_wait: bool,
    /// How the links of a run across hosts are secured (`--certs`, `--insecure`).
    pub security: crate::hosts::net::Security,
}

impl RunRequest {
    /// A quiet multi-process lockstep run of `scenario` as it is: what `paper` and
    /// `bench` start from.
    pub fn quiet(scenario: impl Into<String>) -> Self {
        Self {
            scenario: scenario.into(),
            overrides: Overrides::default(),
            in_process: false,
            out: None,
            force: false,
            realtime: false,
            progress: Progress::Off,
            restart_policy: RestartPolicy::Never,
            max_restarts: DEFAULT_MAX_RESTARTS,
            waiter: Waiter {
                strategy: WaitStrategy::Block,
                spin: Duration::from_micros(DEFAULT_SPIN_US),
            },
            stall_timeout: supervisor::DEFAULT_STALL_TIMEOUT,
            prefix: None,
            foxglove: None,
            foxglove_wait: false,
            security: crate::hosts::net::Security::Unset,
        }
    }

    /// The scenario with the overrides applied, validated.
    pub fn scenario(&self) -> Result<Scenario, RunError> {
        self.resolved().map(|(s, _)| s)
    }

    /// The scenario as it runs, and whether the overrides stop it before its own end.
    fn resolved(&self) -> Result<(Scenario, bool), RunError> {
        let mut s = scenarios::load(&self.scenario)?;
        let own_end = s.ticks() as f64 * s.dt_s;
        self.overrides.apply(&mut s);
        let problems = s.validate();
        if !problems.is_empty() {
            return Err(ScenarioError::Invalid {
                source_name: self.scenario.clone(),
                problems,
            }
            .into());
        }
        let shortened = (s.ticks() as f64 * s.dt_s) < own_end - 0.5 * s.dt_s;
        Ok((s, shortened))
    }
}

/// What ends a run with an error, and with which exit code.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scenario cannot be loaded: bad input, exit code 2.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The scenario is not valid: bad input, exit code 2.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// Options that do not go together: exit code 2.
    #[error("{0}")]
    Usage(String),
    /// The run failed: exit code 1.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    /// The in-process run failed: exit code 1.
    #[error(transparent)]
    Engine(#[from] engine::EngineError),
    /// The machine's limits (open files) refuse the run: exit code 1.
    #[error("{0}")]
    Limits(String),
    /// `--prefix` cannot be used (bad characters, reserved, in use): exit code 2.
    #[error(transparent)]
    Prefix(#[from] super::prefix::PrefixError),
    /// A figure could not be drawn: exit code 1.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The --out folder is another run's (busy, or its results without --force): exit
    /// code 2.
    #[error(transparent)]
    Out(#[from] OutError),
    /// `--out` names no usable folder (a file, no permission): bad input, exit code 2.
    #[error("--out {path}: {reason}")]
    OutDir {
        /// The folder given.
        path: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// The recording or the live view cannot start: exit code 2 for a live view that
    /// cannot serve (the port is taken), 1 for a recording that cannot be written.
    #[error(transparent)]
    Recording(#[from] crate::recording::OutputError),
    /// Writing an output failed: exit code 1.
    #[error("cannot write {path}: {source}")]
    Output {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Errors of the OS that mean "you may not write there": bad input, not a failed run.
fn refused(e: &std::io::Error) -> bool {
    let refused = [nix::libc::EACCES, nix::libc::EPERM, nix::libc::EROFS];
    e.raw_os_error().is_some_and(|c| refused.contains(&c))
}

impl RunError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            RunError::Load(_)
            | RunError::Scenario(_)
            | RunError::Usage(_)
            | RunError::Prefix(_)
            | RunError::OutDir { .. }
            | RunError::Recording(crate::recording::OutputError::Live(_)) => 2,
            // a folder we may not write into is bad input too
            RunError::Out(OutError::Io { source, .. }) if !refused(source) => 1,
            RunError::Out(_) => 2,
            _ => 1,
        }
    }
}

/// The outcome of a run.
pub struct RunOutcome {
    /// The summary.
    pub summary: Summary,
    /// How it ended.
    pub ending: Ending,
}

impl RunOutcome {
    /// The exit code `run` gives this outcome: 0 only when the run completed with every
    /// row recorded.
    pub fn exit_code(&self) -> u8 {
        match self.ending {
            Ending::Completed if self.summary.lost_rows > 0 => 1,
            Ending::Completed => 0,
            Ending::Interrupted => 130,
            Ending::PlantDied(_) | Ending::HostLost => 1,
        }
    }
}

/// Runs past this many ticks say, before they start, how long they are and how much
/// disk their record takes.
pub const LONG_RUN_TICKS: u64 = 1_000_000;

/// About how many bytes `timeseries.csv` of `s` takes: measured ≈ 17 bytes a value
/// (Rust's shortest round-trip form of an f64 and its comma), one value for the time,
/// thirteen per robot (nine, then its four σ̂) and one per pair.
pub fn csv_bytes_estimate(s: &Scenario) -> u64 {
    let n = s.robots.len() as u64;
    let values = 1 + 13 * n + n * n.saturating_sub(1) / 2;
    s.ticks().saturating_mul(17 * values)
}

/// A byte count for people: "3.4 GB".
pub fn human_bytes(bytes: u64) -> String {
    let b = bytes as f64;
    match bytes {
        0..=9_999 => format!("{bytes} B"),
        10_000..=9_999_999 => format!("{:.0} kB", b / 1e3),
        10_000_000..=999_999_999 => format!("{:.0} MB", b / 1e6),
        _ => format!("{:.1} GB", b / 1e9),
    }
}

/// Runs `request` without printing its results; `interrupt` (Ctrl-C) ends it early.
///
/// Over 80 lines: it is the run's life in order — scenario, `--out` lock and files,
/// recorder and its sinks (CSV, MCAP, live view), the run itself, figures, summary —
/// and each step hands the next what it made; the steps that stand alone
/// ([`prepare_out_dir`], `run_processes`, [`say_if_long`]) are functions of their own.
pub fn run(request: &RunRequest, interrupt: Arc<AtomicBool>) -> Result<RunOutcome, RunError> {
    let (s, shortened) = request.resolved()?;
    if request.realtime && request.in_process {
        return Err(RunError::Usage(
            "--realtime paces the plant process by the wall clock; it cannot run --in-process"
                .to_owned(),
        ));
    }
    if request.prefix.is_some() && request.in_process {
        return Err(RunError::Usage(
            "--prefix names the services of a multi-process run; --in-process has none".to_owned(),
        ));
    }
    say_if_long(&s, request.out.is_some());
    // held until the run's last file is written
    let scenario_toml = s.to_toml()?;
    let provenance = crate::recording::provenance::Provenance::now(&scenario_toml);
    let _out_lock = match &request.out {
        Some(dir) => Some(prepare_out_dir(dir, &scenario_toml, request.force)?),
        None => None,
    };
    if let Some(dir) = &request.out {
        open_run_log(dir);
    }
    super::limits::ensure_descriptors(&s, request.in_process)?;
    let csv = request.out.as_ref().map(|d| d.join("timeseries.csv"));
    // the file errors name (without --out the recorder writes none)
    let csv_path = csv
        .clone()
        .unwrap_or_else(|| PathBuf::from("timeseries.csv"));
    let mut recorder = Recorder::new(&s, csv.as_deref()).map_err(output_error(&csv_path))?;
    if request.out.is_some() {
        recorder = recorder.with_trace();
    }
    if request.realtime && !request.in_process {
        recorder = recorder.closing_late_rows();
    }
    let outputs = crate::recording::Outputs {
        out: request.out.as_deref(),
        foxglove: request.foxglove,
        foxglove_wait: request.foxglove_wait,
        realtime: request.realtime,
        in_process: request.in_process,
    };
    recorder = crate::recording::attach(
        recorder,
        &s,
        &scenario_toml,
        &provenance,
        &outputs,
        &interrupt,
    )?;
    let started = Instant::now();
    let (ending, prefix) = if request.in_process {
        engine::run(&s, None, &mut recorder).map_err(|e| match e {
            // the recorder writes only the CSV: name it (a full disk, say)
            engine::EngineError::Record(source) => output_error(&csv_path)(source),
            e => e.into(),
        })?;
        (Ending::Completed, String::new())
    } else {
        run_processes(&s, request, interrupt, &mut recorder, &csv_path)?
    };
    let wall = started.elapsed().as_secs_f64();
    tracing::debug!("run ended: {ending:?} after {wall:.3} s wall");
    let (recorded, sinks) = recorder.finish_rows().map_err(output_error(&csv_path))?;
    let owed = unrecorded_end(ending, s.ticks(), recorded.rows, recorded.lost_rows);
    let lost_rows = recorded.lost_rows + owed;
    let facts = RunFacts {
        in_process: request.in_process,
        realtime: request.realtime,
        ticks: recorded.rows,
        lost_rows,
        incomplete_rows: recorded.incomplete_rows,
        wall_time_s: wall,
        startup_s: recorded
            .first_row_at
            .map(|first| first.saturating_duration_since(started).as_secs_f64()),
        running_ticks_per_s: recorded.running_ticks_per_s,
        ending,
        service_prefix: prefix,
        shortened,
        provenance,
    };
    let events = recorded.figures.events.clone();
    let summary = Summary::new(&s, facts, recorded.figures);
    if let (Some(dir), Some(trace)) = (&request.out, &recorded.trace) {
        let label = format!("{} · {}", s.name, summary::variant(&s));
        plot::write_all(dir, &label, &s, trace, &events)?;
    }
    let summary_json = serde_json::to_string_pretty(&summary).unwrap_or_default() + "\n";
    if let Some(dir) = &request.out {
        let file = dir.join("summary.json");
        std::fs::write(&file, &summary_json).map_err(output_error(&file))?;
    }
    // run.mcap ends with summary.json attached; the live view stops serving
    let mcap = request.out.as_ref().map(|d| d.join("run.mcap"));
    for sink in sinks {
        sink.finish(Some(&summary_json)).map_err(output_error(
            mcap.as_deref().unwrap_or(Path::new("run.mcap")),
        ))?;
    }
    Ok(RunOutcome { summary, ending })
}

/// The rows a run that completed owes after its last recorded one, of `ticks`, with
/// `rows` written and `lost` lost (the recorder counts only the gaps before a row it
/// wrote): none, unless the supervisor took a run whose rows stopped coming for complete.
/// A last line of defence, so that such a run reports them lost (and exits 1) rather
/// than "completed" with exit 0; a run that ended otherwise says so and owes nothing.
fn unrecorded_end(ending: Ending, ticks: u64, rows: u64, lost: u64) -> u64 {
    if ending != Ending::Completed {
        return 0;
    }
    let owed = ticks.saturating_sub(rows + lost);
    if owed > 0 {
        tracing::error!(
            "the run ended with {owed} of its {ticks} rows never recorded: counted as lost"
        );
    }
    owed
}

/// The multi-process part of [`run`]: dead runs' leftovers removed, then the processes
/// supervised to the end. Returns how the run ended and its service prefix.
fn run_processes(
    s: &Scenario,
    request: &RunRequest,
    interrupt: Arc<AtomicBool>,
    recorder: &mut Recorder,
    csv_path: &Path,
) -> Result<(Ending, String), RunError> {
    let prefix = match &request.prefix {
        Some(p) => {
            let (prefix, removed) = super::prefix::claim(p)?;
            if removed > 0 {
                tracing::info!(
                    "removed {removed} files and folders a dead run of prefix {prefix} left"
                );
            }
            Some(prefix)
        }
        None => None,
    };
    let opts = ProcessOptions {
        interrupt,
        progress: request.progress,
        restart_policy: request.restart_policy,
        max_restarts: request.max_restarts,
        waiter: request.waiter,
        realtime: request.realtime,
        stall_timeout: request.stall_timeout,
        prefix,
        out: request.out.clone(),
        security: request.security.clone(),
    };
    let cleaned = stale::clean(false);
    if !cleaned.paths.is_empty() {
        tracing::info!(
            "removed {} files and folders ({:.1} MB) left by {} dead run(s)",
            cleaned.paths.len(),
            cleaned.bytes as f64 / 1e6,
            cleaned.runs.len()
        );
    }
    // before anything of the run exists; dismissed when the supervisor is done with it
    let _guard = super::guard::Guard::start();
    let done = supervisor::run_processes(s, recorder, &opts).map_err(|e| match e {
        SupervisorError::Drain(super::node::DrainError::Record(source)) => {
            output_error(csv_path)(source)
        }
        e => e.into(),
    })?;
    Ok((done.ending, done.prefix.to_string()))
}

/// A line before a run longer than [`LONG_RUN_TICKS`]: how long, and (with an `--out`
/// folder) how much disk its record takes.
fn say_if_long(s: &Scenario, writes_csv: bool) {
    if s.ticks() <= LONG_RUN_TICKS {
        return;
    }
    let size = if writes_csv {
        format!(
            "; timeseries.csv will take about {}",
            human_bytes(csv_bytes_estimate(s))
        )
    } else {
        String::new()
    };
    tracing::info!(
        "a long run: {} ticks ({:.0} s simulated){size}",
        s.ticks(),
        s.ticks() as f64 * s.dt_s,
    );
}

/// Opens the supervisor's log file in `out`'s `logs/` for this run, and says there what
/// runs; a log that cannot be opened is a warning (the run goes on without it).
fn open_run_log(out: &Path) {
    use shared_types::log::{self, Identity};
    match log::open_file(&log::dir_in(out), &Identity::process("group_proc")) {
        Ok(_) => tracing::debug!(
            "{} {}: {}",
            env!("CARGO_PKG_NAME"),
            env!("CARGO_PKG_VERSION"),
            std::env::args().collect::<Vec<_>>().join(" ")
        ),
        Err(e) => tracing::warn!("{e}"),
    }
}

/// A failed write of `path`, as an error of the run.
fn output_error(path: &Path) -> impl Fn(std::io::Error) -> RunError {
    let path = path.display().to_string();
    move |source| RunError::Output {
        path: path.clone(),
        source,
    }
}

/// Takes `--out` DIR for this run: makes the folder if it is missing, locks it against
/// other runs (released when the lock is dropped) and writes the resolved scenario into
/// it. A DIR that is a file, or that cannot be created or written for want of
/// permission, is bad input (exit 2, the path named); any other failure (a full disk)
/// is a failed run (exit 1).
fn prepare_out_dir(dir: &Path, scenario_toml: &str, force: bool) -> Result<OutLock, RunError> {
    let bad = |reason: String| RunError::OutDir {
        path: dir.display().to_string(),
        reason,
    };
    if dir.exists() && !dir.is_dir() {
        return Err(bad("exists and is not a folder".to_owned()));
    }
    std::fs::create_dir_all(dir).map_err(|e| bad(format!("cannot create the folder: {e}")))?;
    let lock = OutLock::acquire(dir, force)?;
    let file = dir.join("scenario.toml");
    std::fs::write(&file, scenario_toml).map_err(|source| {
        if refused(&source) {
            bad(format!("cannot write into the folder: {source}"))
        } else {
            output_error(&file)(source)
        }
    })?;
    Ok(lock)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_change_only_what_they_name() {
        let base = scenarios::load(scenarios::DEFAULT).unwrap();
        let mut s = base.clone();
        Overrides::default().apply(&mut s);
        assert_eq!(s.to_toml().unwrap(), base.to_toml().unwrap());
        let mut s = base.clone();
        Overrides {
            kappa: Some(7.0),
            until_s: Some(3.0),
            no_sync: true,
            ..Overrides::default()
        }
        .apply(&mut s);
        assert_eq!(s.gains.kappa, 7.0);
        assert_eq!(s.duration_s, Some(3.0));
        assert!(!s.sync.enabled);
        assert!(s.events.iter().all(|e| e.t_s() < 3.0));
        assert_eq!(s.links.compensation, base.links.compensation);
    }

    #[test]
    fn an_invalid_override_is_bad_input_naming_the_scenario() {
        let mut r = RunRequest::quiet(scenarios::DEFAULT);
        r.overrides.dt_s = Some(-1.0);
        let e = r.scenario().unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains(scenarios::DEFAULT), "{e}");
    }

    #[test]
    fn a_completed_run_owes_the_rows_that_never_came_and_an_ended_one_nothing() {
        assert_eq!(unrecorded_end(Ending::Completed, 100, 100, 0), 0);
        assert_eq!(unrecorded_end(Ending::Completed, 100, 90, 4), 6);
        assert_eq!(unrecorded_end(Ending::Completed, 6000, 0, 0), 6000);
        assert_eq!(unrecorded_end(Ending::PlantDied(0), 6000, 0, 0), 0);
        assert_eq!(unrecorded_end(Ending::Interrupted, 100, 3, 0), 0);
        assert_eq!(unrecorded_end(Ending::HostLost, 100, 3, 0), 0);
    }

    #[test]
    fn byte_counts_read_as_people_write_them() {
        assert_eq!(human_bytes(999), "999 B");
        assert_eq!(human_bytes(45_000), "45 kB");
        assert_eq!(human_bytes(3_400_000_000), "3.4 GB");
    }
}
