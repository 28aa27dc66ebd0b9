//! The command line of `group_proc`: `run`, `paper`, `clean`, `scenarios`, `validate`, …

use crate::engine;
use crate::plot::{self, PlotError};
use crate::record::Recorder;
use crate::scenarios::{self, LoadError, EMBEDDED};
use crate::summary::{self, RunFacts, Summary};
use crate::supervisor::{self, Ending, ProcessOptions, Progress, RestartPolicy, SupervisorError};
use clap::{Args, Parser, Subcommand, ValueEnum};
use shared_types::scenario::{ControlMode, Scenario, ScenarioError};
use shared_types::transport::{WaitStrategy, Waiter};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

/// Decentralized formation control of a mobile-robot group (Siwek 2024): one process per
/// robot, a plant simulator and this supervisor, over iceoryx2 shared memory.
#[derive(Parser, Debug)]
#[command(version, propagate_version = true)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a scenario (default: the paper's circle run) and print its metrics.
    Run(RunArgs),
    /// Run the paper's experiments and ours, every variant as a multi-process run, and
    /// print our figures beside the paper's.
    Paper {
        /// Print the run summaries as a JSON array instead of the table.
        #[arg(long)]
        json: bool,
        /// Write each run's files and figures into DIR/<scenario>--<variant>/.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// List the embedded scenarios.
    Scenarios,
    /// Measure latency (one-way and closed-loop cycle) over iceoryx2, UDP, Unix sockets and
    /// in process, for every wait strategy and group size, plus lockstep throughput and
    /// the CPU of a real-time run (a benchmark, not a test; see BENCHMARKS.md).
    Bench(BenchArgs),
    /// One robot process of `bench` (started by it).
    #[command(hide = true)]
    BenchPeer {
        /// iceoryx2, udp or uds.
        #[arg(long)]
        transport: String,
        /// block, spin-then-block or poll.
        #[arg(long)]
        wait: String,
        /// Spin budget, µs.
        #[arg(long)]
        spin_us: u64,
        /// This robot's id.
        #[arg(long)]
        robot: u32,
        /// Robots in the group.
        #[arg(long)]
        robots: u32,
        /// Where the driver listens.
        #[arg(long)]
        endpoint: String,
        /// The benchmark's folder (Unix sockets).
        #[arg(long)]
        dir: PathBuf,
        /// Exit when this process is no longer our parent.
        #[arg(long)]
        supervisor_pid: Option<u32>,
    },
    /// Run this host's part of runs across hosts: wait on a Zenoh endpoint for a
    /// supervisor's launch request, start this host's bridge and robots, report back.
    /// Start it on every host of a scenario's [placement] but the first.
    Host {
        /// This host's name in the scenario's [placement].
        #[arg(long)]
        name: String,
        /// The Zenoh endpoint to listen on: the host's `agent` in [placement],
        /// e.g. tcp/10.0.0.2:7446.
        #[arg(long)]
        listen: String,
        /// Serve one run, then exit.
        #[arg(long)]
        once: bool,
        /// Stop a run's processes when its supervisor has not been heard for this long,
        /// s (it died, or the link to it is down for good).
        #[arg(long, default_value_t = 30.0)]
        orphan_timeout_s: f64,
    },
    /// One host's bridge between its iceoryx2 domain and Zenoh (started by the
    /// supervisor and by `group_proc host`).
    #[command(hide = true)]
    Bridge {
        /// The run's common arguments.
        #[command(flatten)]
        child: shared_types::child::ChildArgs,
        /// The run's prefix (the Zenoh keys' `<run>`).
        #[arg(long)]
        run: String,
    },
    /// Remove what runs whose processes all died left in /dev/shm, /tmp/iceoryx2 and the
    /// temp folder.
    ///
    /// A run killed whole (`kill -9` of every process, or of the supervisor as it starts)
    /// leaves its iceoryx2 files and its run folder formation-fm_* behind; every `run`
    /// removes such leftovers as it starts, `clean` on demand. A run is left alone while
    /// its supervisor holds its folder's lock, the process that named it or any process
    /// with its --prefix is alive, or any of its iceoryx2 nodes is. Prints each path
    /// removed (or, with --dry-run, that would be) and a total; exit code 0.
    Clean {
        /// Only list what would be removed; remove nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// Re-run a recording (`run --out DIR` writes DIR/run.mcap) in lockstep and report
    /// whether every recorded state is reproduced bit for bit (a real-time recording:
    /// the lockstep figures and the largest deviation). An altered or damaged file is
    /// refused with the reason (exit code 2); a lockstep recording not reproduced exits 1.
    Replay {
        /// The recording, DIR/run.mcap.
        file: PathBuf,
    },
    /// Check a scenario file and explain every problem in it.
    Validate {
        /// The scenario file (TOML) or an embedded scenario's name.
        file: String,
    },
}

/// Options of `bench`.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// A run of under 30 s: N = 1 and 3, 500 samples, short throughput runs.
    #[arg(long)]
    pub quick: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Robot counts, comma-separated (default 1,3,8,16,32; quick 1,3).
    #[arg(long, value_delimiter = ',')]
    pub robots: Option<Vec<u32>>,
    /// Samples per transport, wait strategy and N.
    #[arg(long)]
    pub samples: Option<u32>,
    /// Skip the lockstep-throughput and real-time runs (latency only).
    #[arg(long)]
    pub latency_only: bool,
    /// Simulated seconds of each lockstep-throughput run (default 20; quick 5).
    #[arg(long)]
    pub lockstep_s: Option<f64>,
    /// Seconds of each real-time run of 32 robots (default 10; quick 2; 0 skips them).
    #[arg(long)]
    pub realtime_s: Option<f64>,
    /// The spin budget of spin-then-block, µs.
    #[arg(long, default_value_t = 30)]
    pub spin_us: u64,
    /// Only the cross-host figures: paper-lab in real time across two hosts (network
    /// namespaces when run as root, else loopback) through the Zenoh bridges, beside
    /// the same run on one host, and the bridges' CPU.
    #[arg(long)]
    pub cross_host: bool,
    /// Seconds of each cross-host real-time run.
    #[arg(long, default_value_t = 20.0)]
    pub cross_host_s: f64,
}

/// `--control`: which layers run.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Group layer (estimator + extended consensus) over the tracking layer.
    Full,
    /// The tracking layer alone, on each robot's own clock-based reference.
    TrackingOnly,
    /// Slot velocities through the inverse model, no feedback at all.
    Feedforward,
}

impl From<Control> for ControlMode {
    fn from(c: Control) -> Self {
        match c {
            Control::Full => ControlMode::Full,
            Control::TrackingOnly => ControlMode::TrackingOnly,
            Control::Feedforward => ControlMode::Feedforward,
        }
    }
}

/// Options of `run`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// An embedded scenario's name (see `group_proc scenarios`) or a scenario file.
    #[arg(long, default_value = scenarios::DEFAULT)]
    pub scenario: String,
    /// Which layers of control run; default: the scenario's (`full` for the shipped ones).
    #[arg(long, value_enum)]
    pub control: Option<Control>,
    /// Run the plant and every robot in this one process, without IPC (same results to
    /// the bit).
    #[arg(long)]
    pub in_process: bool,
    /// Print the summary as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write timeseries.csv (one row per tick, as the run goes), summary.json and the
    /// resolved scenario.toml into this folder. One run at a time: a folder another run
    /// writes into is refused, and one holding a finished run's results needs --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Serve the run's channels (those of run.mcap) live over the Foxglove WebSocket
    /// protocol on ADDR (default 127.0.0.1:8765; port 0: any free port, printed), for
    /// Foxglove's "Open connection". Lockstep is shown at display rate (30 Hz of wall
    /// time), real time at full rate.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::live::DEFAULT_ADDR)]
    pub foxglove: Option<std::net::SocketAddr>,
    /// With --foxglove: hold the run until clients have subscribed to every channel
    /// (for scripted clients; Foxglove subscribes only to what its panels show).
    #[arg(long, requires = "foxglove")]
    pub foxglove_wait: bool,
    /// Replace the results of an earlier run in the --out folder.
    #[arg(long, requires = "out")]
    pub force: bool,
    /// Stop the run after this much simulated time, s.
    #[arg(long)]
    pub until_s: Option<f64>,
    /// Formation feedback gain κ, m⁻¹ (0 switches it off; 20 is a good value).
    #[arg(long)]
    pub kappa: Option<f64>,
    /// Switch clock synchronization off: every robot runs on its own hardware clock.
    #[arg(long)]
    pub no_sync: bool,
    /// Switch delay compensation in the estimator off.
    #[arg(long)]
    pub no_compensation: bool,
    /// Seed of the link model's random streams (loss, jitter); 0..=9223372036854775807
    /// (the resolved scenario is written as TOML, whose integers are 64-bit signed).
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// When a robot process dies unplanned: go on without it, or start a fresh one.
    #[arg(long, value_enum, default_value_t = RestartPolicyArg::Never)]
    pub restart_policy: RestartPolicyArg,
    /// How many times `on-failure` restarts one robot.
    #[arg(long, default_value_t = 3)]
    pub max_restarts: u32,
    /// Progress on stderr: `auto` (a line that updates, on a terminal), `lines` (a line
    /// `tick K of N` as rows are recorded), `off`.
    #[arg(long, value_enum, default_value_t = ProgressArg::Auto)]
    pub progress: ProgressArg,
    /// Real-time mode: the plant runs at 1/dt on the wall clock, robots on arrival of
    /// their state, commands apply when they arrive (model.md §13).
    #[arg(long)]
    pub realtime: bool,
    /// Override the scenario's tick, s (real time: 0.01 = 100 Hz, down to 0.001 = 1 kHz).
    #[arg(long)]
    pub dt_s: Option<f64>,
    /// How every process waits for its next message.
    #[arg(long, value_enum, default_value_t = WaitArg::Block)]
    pub wait: WaitArg,
    /// The spin budget of `--wait spin-then-block`, µs.
    #[arg(long, default_value_t = 30)]
    pub spin_us: u64,
    /// After this long without a new row, say what the run waits for (which process,
    /// its pid and state), again every as long, and record a `stall` event, s.
    #[arg(long, default_value_t = 5.0, value_parser = positive_seconds)]
    pub stall_timeout_s: f64,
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

/// `--wait`.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitArg {
    /// Block on the iceoryx2 event at once.
    Block,
    /// Poll for a bounded budget (--spin-us), then block.
    SpinThenBlock,
    /// Poll (dedicated cores only); every wait keeps its timeout.
    Poll,
}

impl From<WaitArg> for WaitStrategy {
    fn from(w: WaitArg) -> Self {
        match w {
            WaitArg::Block => WaitStrategy::Block,
            WaitArg::SpinThenBlock => WaitStrategy::SpinThenBlock,
            WaitArg::Poll => WaitStrategy::Poll,
        }
    }
}

/// `--restart-policy`.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartPolicyArg {
    /// The run goes on without the dead robot.
    Never,
    /// A fresh process rejoins (at most --max-restarts times per robot).
    OnFailure,
}

/// `--progress`.
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressArg {
    /// An updating line when stderr is a terminal (not with --json).
    Auto,
    /// `tick K of N` lines.
    Lines,
    /// Nothing.
    Off,
}

impl Default for RunArgs {
    fn default() -> Self {
        Self {
            scenario: scenarios::DEFAULT.to_owned(),
            control: None,
            in_process: false,
            json: false,
            out: None,
            foxglove: None,
            foxglove_wait: false,
            force: false,
            until_s: None,
            kappa: None,
            no_sync: false,
            no_compensation: false,
            seed: None,
            restart_policy: RestartPolicyArg::Never,
            max_restarts: 3,
            progress: ProgressArg::Auto,
            realtime: false,
            dt_s: None,
            wait: WaitArg::Block,
            spin_us: 30,
            stall_timeout_s: supervisor::DEFAULT_STALL_TIMEOUT.as_secs_f64(),
        }
    }
}

/// What ends a command with an error, and with which exit code.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Bad input: exit code 2.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// A bridge or host agent failed while running: exit code 1.
    #[error("{0}")]
    Runtime(String),
    /// The live view cannot serve (the port is taken): exit code 2.
    #[error("{0}")]
    Live(String),
    /// Options that do not go together: exit code 2.
    #[error("{0}")]
    Usage(String),
    /// Bad input: exit code 2.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The run failed: exit code 1.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    /// The in-process run failed: exit code 1.
    #[error(transparent)]
    Engine(#[from] engine::EngineError),
    /// The benchmark failed: exit code 1.
    #[error("bench: {0}")]
    Bench(String),
    /// A figure could not be drawn: exit code 1.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The --out folder is another run's (busy, or its results without --force): exit
    /// code 2.
    #[error(transparent)]
    Out(#[from] crate::stale::OutError),
    /// `--out` names no usable folder (a file, no permission): bad input, exit code 2.
    #[error("--out {path}: {reason}")]
    OutDir {
        /// The folder given.
        path: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// Writing an output failed: exit code 1.
    #[error("cannot write {path}: {source}")]
    Output {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
}

impl CliError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Load(_)
            | CliError::Scenario(_)
            | CliError::Usage(_)
            | CliError::Live(_)
            | CliError::OutDir { .. } => 2,
            // a folder we may not write into is bad input too
            CliError::Out(crate::stale::OutError::Io { source, .. }) => {
                let refused = [nix::libc::EACCES, nix::libc::EPERM, nix::libc::EROFS];
                if source.raw_os_error().is_some_and(|c| refused.contains(&c)) {
                    2
                } else {
                    1
                }
            }
            CliError::Out(_) => 2,
            _ => 1,
        }
    }
}

/// The outcome of `run`.
pub struct RunOutcome {
    /// The summary.
    pub summary: Summary,
    /// How it ended.
    pub ending: Ending,
}

/// Loads the scenario of `args` with the command-line overrides applied.
pub fn scenario_for(args: &RunArgs) -> Result<Scenario, CliError> {
    let mut s = scenarios::load(&args.scenario)?;
    if let Some(c) = args.control {
        s.control = c.into();
    }
    if let Some(until) = args.until_s {
        // a shortened run never reaches the events past its end
        s.duration_s = Some(until);
        s.events.retain(|e| e.t_s() < until);
    }
    if let Some(kappa) = args.kappa {
        s.gains.kappa = kappa;
    }
    if let Some(seed) = args.seed {
        s.seed = seed;
    }
    if let Some(dt) = args.dt_s {
        s.dt_s = dt;
    }
    s.sync.enabled &= !args.no_sync;
    s.links.compensation &= !args.no_compensation;
    let problems = s.validate();
    if !problems.is_empty() {
        return Err(ScenarioError::Invalid {
            source_name: args.scenario.clone(),
            problems,
        }
        .into());
    }
    Ok(s)
}

/// Runs past this many ticks say, before they start, how long they are and how much
/// disk their record takes.
pub const LONG_RUN_TICKS: u64 = 1_000_000;

/// About how many bytes `timeseries.csv` of `s` takes: measured ≈ 17 bytes a value
/// (Rust's shortest round-trip form of an f64 and its comma), one value for the time,
/// nine per robot and one per pair.
pub fn csv_bytes_estimate(s: &Scenario) -> u64 {
    let n = s.robots.len() as u64;
    let values = 1 + 9 * n + n * n.saturating_sub(1) / 2;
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

/// Runs a scenario as `run` does, without printing.
pub fn run(args: &RunArgs, interrupt: Arc<AtomicBool>) -> Result<RunOutcome, CliError> {
    let s = scenario_for(args)?;
    if args.realtime && args.in_process {
        return Err(CliError::Usage(
            "--realtime paces the plant process by the wall clock; it cannot run --in-process"
                .to_owned(),
        ));
    }
    if s.ticks() > LONG_RUN_TICKS {
        eprintln!(
            "group_proc: a long run: {} ticks ({:.0} s simulated){}",
            s.ticks(),
            s.ticks() as f64 * s.dt_s,
            match &args.out {
                Some(_) => format!(
                    "; timeseries.csv will take about {}",
                    human_bytes(csv_bytes_estimate(&s))
                ),
                None => String::new(),
            }
        );
    }
    let out_err = |path: &std::path::Path| {
        let path = path.display().to_string();
        move |source| CliError::Output { path, source }
    };
    // held until the run's last file is written
    let _out_lock = match &args.out {
        Some(dir) => {
            usable_out_dir(dir)?;
            Some(crate::stale::OutLock::acquire(dir, args.force)?)
        }
        None => None,
    };
    let scenario_toml = s.to_toml()?;
    let provenance = crate::provenance::Provenance::now(&scenario_toml);
    if let Some(dir) = &args.out {
        prepare_out_dir(dir, &scenario_toml)?;
    }
    crate::limits::ensure_descriptors(&s, args.in_process)?;
    let csv = args.out.as_ref().map(|d| d.join("timeseries.csv"));
    // the file errors name (without --out the recorder writes none)
    let csv_path = csv
        .clone()
        .unwrap_or_else(|| PathBuf::from("timeseries.csv"));
    let csv_name = csv_path.display().to_string();
    let mut recorder = Recorder::new(&s, csv.as_deref()).map_err(out_err(&csv_path))?;
    if args.out.is_some() {
        recorder = recorder.with_trace();
    }
    if args.realtime && !args.in_process {
        recorder = recorder.closing_late_rows();
    }
    if let Some(dir) = &args.out {
        let path = dir.join("run.mcap");
        let info = crate::mcap_record::RunInfo {
            realtime: args.realtime,
            in_process: args.in_process,
        };
        let mcap = crate::mcap_record::McapRecording::create(
            &path,
            &s,
            &recorder.pairs(),
            &provenance,
            &scenario_toml,
            &info,
        )
        .map_err(out_err(&path))?;
        recorder = recorder.with_sink(Box::new(mcap));
    }
    if let Some(addr) = args.foxglove {
        let live = crate::live::LiveView::start(addr, &s, &recorder.pairs(), args.realtime)
            .map_err(|e| CliError::Live(e.to_string()))?;
        eprintln!(
            "group_proc: live view on ws://{} (Foxglove: Open connection → Foxglove WebSocket)",
            live.addr()
        );
        if args.foxglove_wait {
            live.wait_for_subscribers(&interrupt)
                .map_err(|e| CliError::Live(e.to_string()))?;
        }
        recorder = recorder.with_sink(Box::new(live));
    }
    let started = Instant::now();
    let (ending, prefix) = if args.in_process {
        engine::run(&s, None, &mut recorder).map_err(|e| match e {
            // the recorder writes only the CSV: name it (a full disk, say)
            engine::EngineError::Record(source) => CliError::Output {
                path: csv_name.clone(),
                source,
            },
            e => e.into(),
        })?;
        (Ending::Completed, String::new())
    } else {
        let opts = ProcessOptions {
            interrupt,
            progress: match args.progress {
                ProgressArg::Auto if args.json => Progress::Off,
                ProgressArg::Auto => Progress::Terminal,
                ProgressArg::Lines => Progress::Lines,
                ProgressArg::Off => Progress::Off,
            },
            restart_policy: match args.restart_policy {
                RestartPolicyArg::Never => RestartPolicy::Never,
                RestartPolicyArg::OnFailure => RestartPolicy::OnFailure,
            },
            max_restarts: args.max_restarts,
            waiter: Waiter {
                strategy: args.wait.into(),
                spin: std::time::Duration::from_micros(args.spin_us),
            },
            realtime: args.realtime,
            stall_timeout: std::time::Duration::from_secs_f64(args.stall_timeout_s),
        };
        // what runs whose processes all died left behind
        let cleaned = crate::stale::clean(false);
        if !cleaned.paths.is_empty() {
            eprintln!(
                "group_proc: removed {} files and folders ({:.1} MB) left by {} dead run(s)",
                cleaned.paths.len(),
                cleaned.bytes as f64 / 1e6,
                cleaned.runs.len()
            );
        }
        let done = supervisor::run_processes(&s, &mut recorder, &opts).map_err(|e| match e {
            SupervisorError::Drain(crate::node::DrainError::Record(source)) => CliError::Output {
                path: csv_name.clone(),
                source,
            },
            e => e.into(),
        })?;
        (done.ending, done.prefix.to_string())
    };
    let wall = started.elapsed().as_secs_f64();
    let (recorded, sinks) = recorder.finish_rows().map_err(out_err(&csv_path))?;
    let facts = RunFacts {
        in_process: args.in_process,
        realtime: args.realtime,
        ticks: recorded.rows,
        lost_rows: recorded.lost_rows,
        incomplete_rows: recorded.incomplete_rows,
        wall_time_s: wall,
        ending,
        service_prefix: prefix,
        provenance,
    };
    let summary = Summary::new(&s, facts, recorded.figures);
    if let (Some(dir), Some(trace)) = (&args.out, &recorded.trace) {
        let label = format!("{} · {}", s.name, summary::variant(&s));
        plot::write_all(dir, &label, &s, trace)?;
    }
    let summary_json = serde_json::to_string_pretty(&summary).unwrap_or_default() + "\n";
    if let Some(dir) = &args.out {
        let file = dir.join("summary.json");
        std::fs::write(&file, &summary_json).map_err(out_err(&file))?;
    }
    let mcap_path = args
        .out
        .as_ref()
        .map(|d| d.join("run.mcap"))
        .unwrap_or_default();
    for sink in sinks {
        sink.finish(Some(&summary_json))
            .map_err(out_err(&mcap_path))?;
    }
    Ok(RunOutcome { summary, ending })
}

/// Makes `--out` DIR and writes the resolved scenario into it. A DIR that is a file, or
/// that cannot be created or written for want of permission, is bad input (exit 2,
/// the path named); any other failure (a full disk) is a failed run (exit 1).
/// `--out` as a folder: made if missing; a file there, or a folder that cannot be made,
/// is bad input.
fn usable_out_dir(dir: &std::path::Path) -> Result<(), CliError> {
    let bad = |reason: String| CliError::OutDir {
        path: dir.display().to_string(),
        reason,
    };
    if dir.exists() && !dir.is_dir() {
        return Err(bad("exists and is not a folder".to_owned()));
    }
    std::fs::create_dir_all(dir).map_err(|e| bad(format!("cannot create the folder: {e}")))
}

fn prepare_out_dir(dir: &std::path::Path, scenario_toml: &str) -> Result<(), CliError> {
    let bad = |reason: String| CliError::OutDir {
        path: dir.display().to_string(),
        reason,
    };
    usable_out_dir(dir)?;
    let file = dir.join("scenario.toml");
    std::fs::write(&file, scenario_toml).map_err(|source| {
        let refused = [nix::libc::EACCES, nix::libc::EPERM, nix::libc::EROFS];
        if source.raw_os_error().is_some_and(|c| refused.contains(&c)) {
            bad(format!("cannot write into the folder: {source}"))
        } else {
            CliError::Output {
                path: file.display().to_string(),
                source,
            }
        }
    })
}

/// `bench --robots`: every count must be a group the runtime can run.
fn check_bench_robots(robots: &[u32]) -> Result<(), CliError> {
    match robots
        .iter()
        .find(|&&n| !(1..=shared_types::MAX_ROBOTS as u32).contains(&n))
    {
        Some(n) => Err(CliError::Usage(format!(
            "--robots {n}: a group has 1..={} robots",
            shared_types::MAX_ROBOTS
        ))),
        None => Ok(()),
    }
}

/// Prints `report` as JSON, or as the table `table` makes of it.
fn print_report<T: serde::Serialize + ?Sized>(
    json: bool,
    report: &T,
    table: impl FnOnce(&T) -> String,
) {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(report).unwrap_or_default()
        );
    } else {
        print!("{}", table(report));
    }
}

/// The benchmarks' progress on stderr ("measuring …"), unless `quiet`.
fn measuring(quiet: bool) -> impl FnMut(&str) {
    move |what| {
        if !quiet {
            eprintln!("measuring {what} …");
        }
    }
}

/// Runs the command line; returns the exit code.
pub fn main(cli: Cli) -> u8 {
    let command = cli.command.unwrap_or(Command::Run(RunArgs::default()));
    let result = match command {
        Command::Run(args) => {
            let interrupt = Arc::new(AtomicBool::new(false));
            let flag = interrupt.clone();
            let _ =
                ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst));
            run(&args, interrupt).map(|o| {
                print_report(args.json, &o.summary, summary::table);
                if o.summary.lost_rows > 0 {
                    eprintln!(
                        "group_proc: {} rows were lost (the recorder fell behind the real-time plant); the record is incomplete",
                        o.summary.lost_rows
                    );
                }
                match o.ending {
                    Ending::Completed if o.summary.lost_rows > 0 => 1,
                    Ending::Completed => 0,
                    Ending::Interrupted => 130,
                    Ending::PlantDied(_) | Ending::HostLost => 1,
                }
            })
        }
        Command::Bench(b) if b.cross_host => {
            crate::bench::cross::run(b.cross_host_s.max(5.0), measuring(b.json))
                .map_err(|e| CliError::Bench(e.to_string()))
                .map(|r| {
                    print_report(b.json, &r, crate::bench::cross::table);
                    0
                })
        }
        Command::Bench(b) => {
            let mut opts = if b.quick {
                crate::bench::BenchOptions::quick()
            } else {
                crate::bench::BenchOptions::full()
            };
            if let Some(r) = b.robots {
                if let Err(e) = check_bench_robots(&r) {
                    eprintln!("group_proc: {e}");
                    return e.exit_code();
                }
                opts.robots = r;
            }
            if let Some(n) = b.samples {
                opts.samples = n;
            }
            if let Some(s) = b.lockstep_s {
                opts.lockstep_s = s;
            }
            if let Some(s) = b.realtime_s {
                opts.realtime.1 = s;
            }
            if b.latency_only {
                opts.lockstep_s = 0.0;
                opts.realtime.1 = 0.0;
            }
            opts.spin = std::time::Duration::from_micros(b.spin_us);
            crate::bench::run(&opts, measuring(b.json))
                .map_err(|e| CliError::Bench(e.to_string()))
                .map(|r| {
                    print_report(b.json, &r, crate::bench::table);
                    0
                })
        }
        Command::BenchPeer {
            transport,
            wait,
            spin_us,
            robot,
            robots,
            endpoint,
            dir,
            supervisor_pid,
        } => {
            shared_types::child::die_with_parent(supervisor_pid);
            let kind = crate::bench::Kind::parse(&transport)
                .ok_or_else(|| CliError::Usage(format!("unknown transport {transport:?}")));
            let strategy = WaitStrategy::parse(&wait)
                .ok_or_else(|| CliError::Usage(format!("unknown wait strategy {wait:?}")));
            kind.and_then(|kind| strategy.map(|s| (kind, s)))
                .and_then(|(kind, strategy)| {
                    let waiter = Waiter {
                        strategy,
                        spin: std::time::Duration::from_micros(spin_us),
                    };
                    crate::bench::peer(kind, waiter, robot, robots, &endpoint, &dir)
                        .map(|()| 0)
                        .map_err(|e| CliError::Bench(e.to_string()))
                })
        }
        Command::Paper { json, out } => {
            let quiet = json || !std::io::IsTerminal::is_terminal(&std::io::stderr());
            crate::paper::run_all(out.as_deref(), |name| {
                if !quiet {
                    eprintln!("running {name} …");
                }
            })
            .map(|all| {
                print_report(json, &all, |a| crate::paper::table(a));
                0
            })
        }
        Command::Host {
            name,
            listen,
            once,
            orphan_timeout_s,
        } => {
            let interrupt = Arc::new(AtomicBool::new(false));
            let flag = interrupt.clone();
            let _ =
                ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst));
            crate::host::serve(&crate::host::AgentOptions {
                name,
                listen,
                once,
                interrupt,
                orphan_timeout: std::time::Duration::try_from_secs_f64(orphan_timeout_s)
                    .unwrap_or(std::time::Duration::from_secs(30)),
            })
            .map_err(|e| CliError::Runtime(e.to_string()))
        }
        Command::Bridge { child, run } => {
            shared_types::transport::quiet_logs();
            let loaded = child.load().map_err(|e| CliError::Usage(e.to_string()));
            loaded.and_then(|(scenario, ctx)| {
                let run = shared_types::services::RunPrefix::new(&run)
                    .map_err(|e| CliError::Usage(e.to_string()))?;
                crate::bridge::run(&scenario, &ctx, &run)
                    .map(|_| 0)
                    .map_err(|e| CliError::Runtime(format!("bridge: {e}")))
            })
        }
        Command::Clean { dry_run } => {
            let report = crate::stale::clean(dry_run);
            let verb = if dry_run { "would remove" } else { "removed" };
            for p in &report.paths {
                println!("{verb} {}", p.display());
            }
            println!("{}", report.total());
            Ok(0)
        }
        Command::Replay { file } => Ok(crate::replay::main(&file)),
        Command::Scenarios => {
            for e in EMBEDDED {
                let description = Scenario::from_toml(e.text, e.name)
                    .map(|s| s.description)
                    .unwrap_or_default();
                println!("{:<16} {description}", e.name);
            }
            Ok(0)
        }
        Command::Validate { file } => match scenarios::load(&file) {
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
            // every problem on its own line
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
            Err(e) => Err(e.into()),
        },
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("group_proc: {e}");
            e.exit_code()
        }
    }
}
