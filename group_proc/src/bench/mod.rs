//! `group_proc bench`: latency and throughput, every figure measured in the same run,
//! with the same message sizes, for every wait strategy (a benchmark, not a test).
//!
//! * **one-way**: driver (the plant's role) sends a stamped state → the robot process
//!   stamps its arrival (CLOCK_MONOTONIC is one clock for every process);
//! * **cycle**: state sent → the robot's command, computed by the real controller
//!   ([`Robot::step`]), back at the driver;
//! * over iceoryx2, UDP on loopback and Unix datagram sockets (what a user would
//!   otherwise pick), and as plain calls in one process (the floor); for N robot
//!   processes, each answering every state;
//! * lockstep throughput of the whole runtime (plant + N robot processes) for the same N,
//!   beside its floor ([`floor`]: the same processes and controller step through the
//!   minimal shared-memory barrier, one futex wake per tick), and as a fraction of it;
//! * the CPU a real-time run of a group (32 robots unless `--realtime-robots`) takes,
//!   blocking and spinning, beside its floor (the same barrier paced at the run's rate).

pub mod floor;
mod link;
mod throughput;
mod wire;

pub use link::Kind;
pub mod cross;
use link::{now_ns, Driver, Peer};

use crate::running::RunError;
use hdrhistogram::Histogram;
use robot_proc::robot::Robot;
use serde::Serialize;
use shared_types::messages::{BenchCmd, BenchState, PlantState};
use shared_types::scenario::Scenario;
use shared_types::services::RunPrefix;
use shared_types::transport::{WaitStrategy, Waiter};
use std::fmt::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

pub use throughput::RealtimeCost;

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Robot counts.
    pub robots: Vec<u32>,
    /// Samples per (transport, wait, N).
    pub samples: u32,
    /// Wall-time budget per (transport, wait, N): stop sampling after it.
    pub budget: Duration,
    /// Lockstep throughput: simulated seconds per run (0: skip).
    pub lockstep_s: f64,
    /// Real-time cost: robots and seconds (0 s: skip).
    pub realtime: (u32, f64),
    /// Wait strategies.
    pub waits: Vec<WaitStrategy>,
    /// Spin budget of spin-then-block.
    pub spin: Duration,
    /// Lockstep rounds per group size: each runs the floor, then every lockstep run of
    /// that N, so that each figure is divided by a floor measured seconds before it
    /// (on a busy VM the machine's speed drifts between minutes-apart runs by more than
    /// the differences measured). Rows report the median over rounds.
    pub rounds: u32,
}

impl BenchOptions {
    /// The full benchmark.
    pub fn full() -> Self {
        Self {
            robots: vec![1, 3, 8, 16, 32],
            samples: 3000,
            budget: Duration::from_secs(4),
            lockstep_s: 20.0,
            realtime: (32, 10.0),
            waits: vec![
                WaitStrategy::Block,
                WaitStrategy::SpinThenBlock,
                WaitStrategy::Poll,
            ],
            spin: Duration::from_micros(30),
            rounds: 3,
        }
    }

    /// `--quick`: under 30 s here.
    pub fn quick() -> Self {
        Self {
            robots: vec![1, 3],
            samples: 500,
            budget: Duration::from_millis(800),
            lockstep_s: 5.0,
            realtime: (32, 4.0),
            rounds: 1,
            ..Self::full()
        }
    }
}

/// Percentiles of one latency, µs.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        Self {
            p50: us(h.value_at_quantile(0.5)),
            p90: us(h.value_at_quantile(0.9)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// One measured combination.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    /// `iceoryx2`, `udp`, `uds` or `in-process`.
    pub transport: &'static str,
    /// `block`, `spin-then-block` or `poll`.
    pub wait: &'static str,
    /// Robot processes.
    pub robots: u32,
    /// Samples taken (per robot).
    pub samples: u32,
    /// State sent → state received by the robot.
    pub one_way_us: Percentiles,
    /// State sent → command back.
    pub cycle_us: Percentiles,
    /// Lockstep throughput of the runtime for this N and wait once running (first row
    /// to last; iceoryx2 and in-process rows only; null for the socket baselines, which
    /// the runtime does not run over).
    pub lockstep_ticks_per_s: Option<f64>,
    /// The same over the whole run's wall time, start-up included.
    pub lockstep_whole_run_ticks_per_s: Option<f64>,
    /// The lockstep run's start-up: processes launched to the first row, s.
    pub lockstep_startup_s: Option<f64>,
    /// `lockstep_ticks_per_s` over the floor's ticks/s for the same N: the median over
    /// the rounds of each round's run over the floor measured just before it (null
    /// where either is missing).
    pub lockstep_of_floor: Option<f64>,
    /// The lowest and highest of those per-round fractions.
    pub lockstep_of_floor_range: Option<[f64; 2]>,
}

/// The whole benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// What machine this ran on.
    pub machine: String,
    /// Wall time of the benchmark, s.
    pub wall_time_s: f64,
    /// CPU time of the benchmark and every process it started, s.
    pub cpu_time_s: f64,
    /// Every combination.
    pub results: Vec<BenchResult>,
    /// The floor per group size: the minimal shared-memory barrier (lockstep runs only).
    pub floor: Vec<floor::FloorResult>,
    /// Real-time runs of a large group, per wait strategy.
    pub realtime_cost: Vec<RealtimeCost>,
    /// The floor of those runs: as many processes through the minimal barrier at the
    /// same rate, measured just before them (null when they were skipped).
    pub realtime_floor: Option<floor::PacedFloor>,
    /// paper-circle lockstep ticks/s once running, for block and spin-then-block: what
    /// chose the default `--wait`.
    pub default_wait: Vec<(String, f64)>,
    /// The same figures over the floor of paper-circle's group size (median of the
    /// rounds' fractions, as for the rows).
    pub default_wait_of_floor: Vec<(String, f64)>,
    /// The lowest and highest of those per-round fractions.
    pub default_wait_of_floor_range: Vec<(String, [f64; 2])>,
}

impl BenchResult {
    fn set_lockstep(&mut self, p: &Paired) {
        let Some(l) = p.median_run() else { return };
        self.lockstep_ticks_per_s = Some(l.running);
        self.lockstep_whole_run_ticks_per_s = Some(l.whole_run);
        self.lockstep_startup_s = Some(l.startup_s);
        self.lockstep_of_floor = p.of_floor();
        self.lockstep_of_floor_range = p.of_floor_range();
    }
}

/// The lockstep runs of one kind across rounds, each with the floor's ticks/s measured
/// just before it.
#[derive(Debug, Default)]
struct Paired(Vec<(throughput::Lockstep, f64)>);

impl Paired {
    fn push(&mut self, l: throughput::Lockstep, floor_ticks_per_s: f64) {
        self.0.push((l, floor_ticks_per_s));
    }

    /// The run of median throughput.
    fn median_run(&self) -> Option<throughput::Lockstep> {
        lower_median(self.0.iter().map(|(l, _)| *l).collect(), |l| l.running)
    }

    /// Each round's run over its floor (a floor of no ticks left out).
    fn fractions(&self) -> Vec<f64> {
        self.0
            .iter()
            .map(|(l, floor)| l.running / floor)
            .filter(|f| f.is_finite())
            .collect()
    }

    fn of_floor(&self) -> Option<f64> {
        lower_median(self.fractions(), |f| *f)
    }

    fn of_floor_range(&self) -> Option<[f64; 2]> {
        let f = self.fractions();
        let lo = f.iter().copied().reduce(f64::min)?;
        let hi = f.iter().copied().reduce(f64::max)?;
        Some([lo, hi])
    }
}

/// The median of `items` by `key`: the lower middle one of an even count (every figure
/// is then one that was measured). None for none.
pub(crate) fn lower_median<T>(mut items: Vec<T>, key: impl Fn(&T) -> f64) -> Option<T> {
    items.sort_by(|a, b| key(a).total_cmp(&key(b)));
    let mid = items.len().checked_sub(1)? / 2;
    Some(items.swap_remove(mid))
}

/// A state for robot `id` when nothing else matters (the stop message).
pub fn idle_state(id: u32) -> PlantState {
    PlantState {
        tick: 0,
        t_s: 0.0,
        robot: id,
        flags: 0,
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        v: 0.0,
        omega: 0.0,
    }
}

/// The group the benchmark drives: N robots on a ring of 1.5 m (ring topology) on a
/// 3 m circle — the same scenario for every transport, and for the lockstep runs.
pub fn bench_scenario(n: u32) -> Scenario {
    let text = format!(
        "name = \"bench-{n}\"\ntopology = \"{}\"\n[trajectory]\nkind = \"circle\"\ncentre_m = [0.0, 3.0]\nradius_m = 3.0\nstart_angle_deg = -90.0\nsweep_deg = 360.0\nspeed_mps = 0.1\n[formation]\nkind = \"ring\"\nradius_m = 1.5\ncount = {n}\n",
        if n > 2 { "ring" } else { "complete" }
    );
    let s = Scenario::from_toml(&text, "bench").expect("the bench scenario is valid");
    crate::running::scenarios::resolve(s)
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

/// A benchmark run failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A transport failed.
    #[error(transparent)]
    Link(#[from] link::LinkError),
    /// A robot process could not be started or did not answer.
    #[error("{0}")]
    Peer(String),
    /// A whole-runtime run failed.
    #[error(transparent)]
    Run(#[from] Box<RunError>),
}

/// The plant's side of one (transport, wait, N) measurement, robots as processes.
///
/// Start the peers, time `samples` closed-loop exchanges, stop and reap: one function
/// (over 80 lines) because the timed loop and the clean-up share the peers' handles.
fn measure_processes(
    kind: Kind,
    waiter: Waiter,
    n: u32,
    opts: &BenchOptions,
) -> Result<BenchResult, BenchError> {
    let prefix = RunPrefix::unique();
    let dir = std::env::temp_dir().join(format!("formation-bench-{prefix}"));
    std::fs::create_dir_all(&dir)
        .map_err(|e| BenchError::Peer(format!("{}: {e}", dir.display())))?;
    let mut cleanup = Cleanup {
        dir: dir.clone(),
        prefix: prefix.clone(),
        children: Vec::new(),
    };
    let (mut driver, endpoint) = Driver::open(kind, n, &prefix, &dir)?;
    let exe = std::env::current_exe().map_err(|e| BenchError::Peer(e.to_string()))?;
    for id in 1..=n {
        let child = Command::new(&exe)
            .args(["bench-peer", "--transport", kind.as_str(), "--wait"])
            .arg(waiter.strategy.as_str())
            .args(["--spin-us", &waiter.spin.as_micros().to_string()])
            .args(["--robot", &id.to_string(), "--robots", &n.to_string()])
            .args(["--endpoint", &endpoint, "--dir"])
            .arg(&dir)
            .args(["--supervisor-pid", &std::process::id().to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .process_group(0)
            .spawn()
            .map_err(|e| BenchError::Peer(format!("cannot start bench-peer: {e}")))?;
        cleanup.children.push(child);
    }
    if !driver.await_peers(n, Duration::from_secs(30))? {
        return Err(BenchError::Peer(format!(
            "{} robots did not start",
            kind.as_str()
        )));
    }
    let s = bench_scenario(n);
    let mut plant =
        plant_proc::plant::Plant::new(&s).map_err(|e| BenchError::Peer(e.to_string()))?;
    let (mut one_way, mut cycle) = (histogram(), histogram());
    let start = Instant::now();
    let mut taken = 0;
    for seq in 0..opts.samples as u64 {
        if start.elapsed() > opts.budget && taken >= 50 {
            break;
        }
        let states = driver.send_all(&waiter, n, |id| BenchState {
            seq,
            state: plant.state_of(id).unwrap_or_else(|| idle_state(id)),
            sent_ns: now_ns(),
        })?;
        let mut answered = 0;
        while answered < n {
            let Some(c) = driver.recv(&waiter, Duration::from_secs(5))? else {
                return Err(BenchError::Peer(format!(
                    "{} robots stopped answering",
                    kind.as_str()
                )));
            };
            if c.seq != seq {
                continue;
            }
            let arrived = now_ns();
            let sent = states[c.cmd.robot as usize - 1].sent_ns;
            let _ = one_way.record(c.received_ns.saturating_sub(sent).max(1));
            let _ = cycle.record(arrived.saturating_sub(sent).max(1));
            let _ = plant.command(&c.cmd);
            answered += 1;
        }
        plant.advance();
        taken += 1;
    }
    driver.stop(n)?;
    drop(driver);
    cleanup.reap();
    Ok(BenchResult {
        transport: kind.as_str(),
        wait: waiter.strategy.as_str(),
        robots: n,
        samples: taken,
        one_way_us: Percentiles::of(&one_way),
        cycle_us: Percentiles::of(&cycle),
        lockstep_ticks_per_s: None,
        lockstep_whole_run_ticks_per_s: None,
        lockstep_startup_s: None,
        lockstep_of_floor: None,
        lockstep_of_floor_range: None,
    })
}

/// The floor: the same exchange as plain calls in one process.
fn measure_in_process(n: u32, opts: &BenchOptions) -> BenchResult {
    let s = bench_scenario(n);
    let mut plant = plant_proc::plant::Plant::new(&s).expect("bench plant");
    let mut robots: Vec<Robot> = (1..=n)
        .map(|id| Robot::new(&s, id).expect("bench robot"))
        .collect();
    let (mut one_way, mut cycle) = (histogram(), histogram());
    for _ in 0..opts.samples {
        for r in &mut robots {
            let sent = now_ns();
            let state = plant.state_of(r.id()).unwrap_or_else(|| idle_state(r.id()));
            let received = now_ns();
            let out = r.step(&state);
            let _ = plant.command(&out.cmd);
            let _ = one_way.record(received.saturating_sub(sent).max(1));
            let _ = cycle.record(now_ns().saturating_sub(sent).max(1));
            r.recycle(out);
        }
        plant.advance();
    }
    BenchResult {
        transport: "in-process",
        wait: "block",
        robots: n,
        samples: opts.samples,
        one_way_us: Percentiles::of(&one_way),
        cycle_us: Percentiles::of(&cycle),
        lockstep_ticks_per_s: None,
        lockstep_whole_run_ticks_per_s: None,
        lockstep_startup_s: None,
        lockstep_of_floor: None,
        lockstep_of_floor_range: None,
    }
}

/// Reaps the robot processes and removes the benchmark's files, however it ends.
struct Cleanup {
    dir: PathBuf,
    prefix: RunPrefix,
    children: Vec<std::process::Child>,
}

impl Cleanup {
    fn reap(&mut self) {
        reap(&mut self.children);
    }
}

/// Gives the bench's children 2 s (together) to leave on their own, kills those still
/// there, and reaps every one.
pub(crate) fn reap(children: &mut Vec<std::process::Child>) {
    let deadline = Instant::now() + Duration::from_secs(2);
    for c in children.iter_mut() {
        while Instant::now() < deadline && matches!(c.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(2));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
    children.clear();
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        self.reap();
        shared_types::transport::remove_run_files(&self.prefix);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".to_owned());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|k| k.trim().to_owned())
        .unwrap_or_default();
    format!("{cpu}, {cores} cores, Linux {kernel}")
}

/// Runs the benchmark; `progress` gets a line per measurement.
///
/// The benchmark's protocol in the order it runs (per group size: latency per transport
/// and wait strategy, then rounds of the floor and every lockstep run; real-time CPU;
/// rounds of the floor and the default run) — over 80 lines, kept together so the order
/// of the measurements, which matters on a noisy 2-core machine, reads in one place.
pub fn run(opts: &BenchOptions, mut progress: impl FnMut(&str)) -> Result<BenchReport, BenchError> {
    let (t0, cpu0) = (Instant::now(), throughput::cpu_time_s());
    let dir =
        std::env::temp_dir().join(format!("formation-bench-scenarios-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| BenchError::Peer(e.to_string()))?;
    let scenario_file = |n: u32| -> Result<PathBuf, BenchError> {
        let path = dir.join(format!("bench-{n}.toml"));
        let text = bench_scenario(n)
            .to_toml()
            .map_err(|e| BenchError::Peer(e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| BenchError::Peer(e.to_string()))?;
        Ok(path)
    };
    let mut results = Vec::new();
    let mut floors = Vec::new();
    for &n in &opts.robots {
        let file = scenario_file(n)?;
        // the rows that get a lockstep figure (their index in `results`) and their runs
        let (mut lockstep_rows, mut runs) = (Vec::new(), Vec::new());
        // polling with more processes than cores crawls (each spins out its time
        // slice); a short run tells it as well as a long one
        let cores = std::thread::available_parallelism().map_or(2, |c| c.get());
        for &w in &opts.waits {
            let waiter = Waiter {
                strategy: w,
                spin: opts.spin,
            };
            for kind in [Kind::Iceoryx2, Kind::Iceoryx2Events, Kind::Udp, Kind::Uds] {
                progress(&format!("{} {} N={n}", kind.as_str(), w.as_str()));
                if kind == Kind::Iceoryx2 {
                    let crowded = w == WaitStrategy::Poll && n as usize + 1 > cores;
                    lockstep_rows.push(results.len());
                    runs.push(LockstepRun {
                        what: w.as_str(),
                        file: &file,
                        sim_s: if crowded {
                            opts.lockstep_s.min(0.5)
                        } else {
                            opts.lockstep_s
                        },
                        wait: w,
                        in_process: false,
                    });
                }
                results.push(measure_processes(kind, waiter, n, opts)?);
            }
        }
        progress(&format!("in-process N={n}"));
        lockstep_rows.push(results.len());
        runs.push(LockstepRun {
            what: "in-process",
            file: &file,
            sim_s: opts.lockstep_s,
            wait: WaitStrategy::Block,
            in_process: true,
        });
        results.push(measure_in_process(n, opts));
        if opts.lockstep_s > 0.0 {
            let (rounds, paired) = in_rounds(
                n,
                opts,
                &format!("lockstep {{}} N={n}"),
                &runs,
                &mut progress,
            )?;
            floors.extend(floor::FloorResult::of_rounds(rounds));
            for (&i, p) in lockstep_rows.iter().zip(&paired) {
                results[i].set_lockstep(p);
            }
        }
    }
    let (mut realtime_cost, mut realtime_floor) = (Vec::new(), None);
    let (rt_n, rt_s) = opts.realtime;
    if rt_s > 0.0 {
        let file = scenario_file(rt_n)?;
        let rate_hz = 1.0 / bench_scenario(rt_n).dt_s;
        progress(&format!(
            "real-time floor, {rt_n} processes at {rate_hz:.0} Hz"
        ));
        let f = floor::measure_paced(rt_n, rate_hz, rt_s)?;
        for w in [WaitStrategy::Block, WaitStrategy::SpinThenBlock] {
            progress(&format!("real time, {rt_n} robots, {}", w.as_str()));
            let mut c = throughput::realtime_cost(&file, rt_n, rt_s, w).map_err(Box::new)?;
            c.steady_of_floor = c.steady_cpu_over_wall.map(|v| v / f.cpu_over_wall);
            realtime_cost.push(c);
        }
        realtime_floor = Some(f);
    }
    let (mut default_wait, mut default_wait_of_floor, mut default_wait_of_floor_range) =
        (Vec::new(), Vec::new(), Vec::new());
    if opts.lockstep_s > 0.0 {
        let paper = crate::running::scenarios::EMBEDDED[0].name;
        let file = dir.join("paper-circle.toml");
        let scenario =
            crate::running::scenarios::load(paper).map_err(|e| Box::new(RunError::from(e)))?;
        let n = scenario.robots.len() as u32;
        let text = scenario
            .to_toml()
            .map_err(|e| BenchError::Peer(e.to_string()))?;
        std::fs::write(&file, text).map_err(|e| BenchError::Peer(e.to_string()))?;
        // the whole run, unless the lockstep runs were asked to be short
        let sim_s = if opts.lockstep_s >= 5.0 {
            94.25
        } else {
            opts.lockstep_s
        };
        let waits = [WaitStrategy::Block, WaitStrategy::SpinThenBlock];
        let runs = waits.map(|wait| LockstepRun {
            what: wait.as_str(),
            file: &file,
            sim_s,
            wait,
            in_process: false,
        });
        let (rounds, paired) =
            in_rounds(n, opts, "paper-circle lockstep, {}", &runs, &mut progress)?;
        // paper-circle's own floor rounds are a row only if its N had none
        if !floors.iter().any(|f| f.robots == n) {
            floors.extend(floor::FloorResult::of_rounds(rounds));
        }
        for (w, p) in waits.iter().zip(&paired) {
            let w = w.as_str().to_owned();
            if let Some(l) = p.median_run() {
                default_wait.push((w.clone(), l.running));
            }
            if let (Some(f), Some(r)) = (p.of_floor(), p.of_floor_range()) {
                default_wait_of_floor.push((w.clone(), f));
                default_wait_of_floor_range.push((w, r));
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(BenchReport {
        machine: machine(),
        wall_time_s: t0.elapsed().as_secs_f64(),
        cpu_time_s: throughput::cpu_time_s() - cpu0,
        results,
        floor: floors,
        realtime_cost,
        realtime_floor,
        default_wait,
        default_wait_of_floor,
        default_wait_of_floor_range,
    })
}

/// One lockstep run of the bench, repeated in every round.
struct LockstepRun<'a> {
    /// What the progress calls it (in place of `{}` in the rounds' label).
    what: &'static str,
    file: &'a Path,
    sim_s: f64,
    wait: WaitStrategy,
    in_process: bool,
}

/// `opts.rounds` rounds, each the floor of `n` processes, then every run of `runs`
/// (`label` names them in the progress, `{}` standing for the run's `what`): the floor's
/// rounds, and each run's results beside the floor of their round.
fn in_rounds(
    n: u32,
    opts: &BenchOptions,
    label: &str,
    runs: &[LockstepRun<'_>],
    progress: &mut impl FnMut(&str),
) -> Result<(Vec<floor::FloorResult>, Vec<Paired>), BenchError> {
    let mut paired: Vec<Paired> = runs.iter().map(|_| Paired::default()).collect();
    let mut floors = Vec::new();
    for round in 1..=opts.rounds.max(1) {
        let of = of_rounds(round, opts.rounds);
        progress(&format!("floor N={n}{of}"));
        let f = floor::measure(n, opts.budget)?;
        for (r, p) in runs.iter().zip(&mut paired) {
            progress(&format!("{}{of}", label.replace("{}", r.what)));
            let l =
                throughput::lockstep(r.file, r.sim_s, r.wait, r.in_process).map_err(Box::new)?;
            p.push(l, f.ticks_per_s);
        }
        floors.push(f);
    }
    Ok((floors, paired))
}

/// " (round r of R)" when there are several rounds.
fn of_rounds(round: u32, rounds: u32) -> String {
    if rounds > 1 {
        format!(" (round {round} of {rounds})")
    } else {
        String::new()
    }
}

/// The benchmark as tables.
pub fn table(r: &BenchReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "{}\n", r.machine);
    let _ = writeln!(
        out,
        "{:<15} {:<16} {:>3} │ {:>8} {:>8} {:>8} {:>8} {:>8} │ {:>8} {:>8} {:>8} {:>8} {:>8} │ {:>10} {:>7} {:>11} {:>10} {:>7}",
        "transport", "wait", "N", "1-way p50", "p90", "p99", "p99.9", "max", "cycle p50", "p90", "p99", "p99.9", "max", "lockstep", "÷ floor", "rounds", "whole run", "start"
    );
    let _ = writeln!(
        out,
        "{:<15} {:<16} {:>3} │ {:^44} │ {:^44} │ {:>10} {:>7} {:>11} {:>10} {:>7}",
        "", "", "", "µs", "µs", "ticks/s", "median", "÷ floor", "ticks/s", "s"
    );
    for x in &r.results {
        let p = |v: &Percentiles| {
            format!(
                "{:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                v.p50, v.p90, v.p99, v.p999, v.max
            )
        };
        let _ = writeln!(
            out,
            "{:<15} {:<16} {:>3} │ {} │ {} │ {:>10} {:>7} {:>11} {:>10} {:>7}",
            x.transport,
            x.wait,
            x.robots,
            p(&x.one_way_us),
            p(&x.cycle_us),
            x.lockstep_ticks_per_s
                .map_or("—".to_owned(), |t| format!("{t:.0}")),
            x.lockstep_of_floor
                .map_or("—".to_owned(), |f| format!("{f:.3}")),
            x.lockstep_of_floor_range
                .filter(|[lo, hi]| hi > lo)
                .map_or(String::new(), |[lo, hi]| format!("{lo:.2}–{hi:.2}")),
            x.lockstep_whole_run_ticks_per_s
                .map_or("—".to_owned(), |t| format!("{t:.0}")),
            x.lockstep_startup_s
                .map_or("—".to_owned(), |t| format!("{t:.2}"))
        );
    }
    if !r.floor.is_empty() {
        let _ = writeln!(
            out,
            "\nfloor: plant + N processes, one shared mapping, one futex wake per tick, the real controller step"
        );
    }
    for f in &r.floor {
        let t = &f.tick_us;
        let _ = writeln!(
            out,
            "floor N={:<3} {:>10.0} ticks/s over {} ticks; tick µs p50 {:.1} p90 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}{}",
            f.robots,
            f.ticks_per_s,
            f.ticks,
            t.p50,
            t.p90,
            t.p99,
            t.p999,
            t.max,
            if f.rounds_ticks_per_s.len() > 1 {
                let all: Vec<String> = f
                    .rounds_ticks_per_s
                    .iter()
                    .map(|r| format!("{r:.0}"))
                    .collect();
                format!(" (median of rounds {})", all.join(", "))
            } else {
                String::new()
            }
        );
    }
    if let Some(f) = &r.realtime_floor {
        let _ = writeln!(
            out,
            "\nreal-time floor, {} processes through the barrier at {:.0} Hz: CPU {:.3} of one core over {:.1} s ({} ticks late)",
            f.robots, f.rate_hz, f.cpu_over_wall, f.seconds, f.late_ticks
        );
    }
    for c in &r.realtime_cost {
        let _ = writeln!(
            out,
            "real time, {} robot processes at 100 Hz, {}: CPU {:.2} s over {:.2} s wall = {:.3} of one core with start-up, {} once running{} ({} deadline misses)",
            c.robots,
            c.wait,
            c.cpu_time_s,
            c.wall_time_s,
            c.cpu_over_wall,
            c.steady_cpu_over_wall.map_or("—".to_owned(), |v| format!("{v:.3}")),
            c.steady_of_floor
                .map_or(String::new(), |f| format!(" = {f:.2} × the floor")),
            c.deadline_misses
        );
    }
    for (w, tps) in &r.default_wait {
        let of = r
            .default_wait_of_floor
            .iter()
            .find(|(v, _)| v == w)
            .map_or(String::new(), |(_, f)| format!(" = {f:.3} of the floor"));
        let range = r
            .default_wait_of_floor_range
            .iter()
            .find(|(v, _)| v == w)
            .filter(|(_, [lo, hi])| hi > lo)
            .map_or(String::new(), |(_, [lo, hi])| {
                format!(" (rounds {lo:.2}–{hi:.2})")
            });
        let _ = writeln!(
            out,
            "paper-circle lockstep, --wait {w}: {tps:.0} ticks/s{of}{range}"
        );
    }
    let _ = writeln!(
        out,
        "\nbenchmark: {:.1} s wall, {:.1} s CPU (all processes)",
        r.wall_time_s, r.cpu_time_s
    );
    out
}

/// `group_proc bench-peer`: one robot answering the driver (started by `bench`).
pub fn peer(
    kind: Kind,
    waiter: Waiter,
    id: u32,
    n: u32,
    endpoint: &str,
    dir: &Path,
) -> Result<(), BenchError> {
    let s = bench_scenario(n);
    let mut robot = Robot::new(&s, id).map_err(|e| BenchError::Peer(e.to_string()))?;
    let link = Peer::open(kind, id, endpoint, dir)?;
    loop {
        // a driver that stops sending for this long is gone
        let Some(m) = link.recv(&waiter, Duration::from_secs(10))? else {
            return Ok(());
        };
        let received_ns = now_ns();
        if m.seq == wire::CONTROL_SEQ {
            return Ok(());
        }
        let out = robot.step(&m.state);
        link.send(
            &waiter,
            &BenchCmd {
                seq: m.seq,
                received_ns,
                cmd: out.cmd,
            },
        )?;
        robot.recycle(out);
    }
}

#[cfg(test)]
mod tests {
    use super::lower_median;

    #[test]
    fn the_median_is_a_measured_value_the_lower_middle_of_an_even_count() {
        assert_eq!(lower_median(vec![3.0, 1.0, 2.0], |v| *v), Some(2.0));
        assert_eq!(lower_median(vec![4.0, 1.0, 3.0, 2.0], |v| *v), Some(2.0));
        assert_eq!(lower_median(vec![7.0], |v| *v), Some(7.0));
        assert_eq!(lower_median(Vec::<f64>::new(), |v| *v), None);
        // by a key, returning the item itself
        let rows = vec![("slow", 10.0), ("fast", 30.0), ("middle", 20.0)];
        assert_eq!(lower_median(rows, |r| r.1).map(|r| r.0), Some("middle"));
    }
}
