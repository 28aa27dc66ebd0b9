//! Whole-runtime figures: lockstep throughput (ticks per second) of a scenario with a
//! given wait strategy, multi-process or in process, and the CPU a real-time run takes.

use crate::running::{self, RunError, RunRequest};
use shared_types::transport::WaitStrategy;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

/// CPU time of this process and of its reaped children so far, s.
pub fn cpu_time_s() -> f64 {
    use nix::sys::resource::{getrusage, UsageWho};
    let secs = |who| {
        getrusage(who).map_or(0.0, |u| {
            let t = |tv: nix::sys::time::TimeVal| tv.tv_sec() as f64 + tv.tv_usec() as f64 * 1e-6;
            t(u.user_time()) + t(u.system_time())
        })
    };
    secs(UsageWho::RUSAGE_SELF) + secs(UsageWho::RUSAGE_CHILDREN)
}

/// CPU time, s, of this process and its live children: every thread's time on a CPU,
/// in nanoseconds from `/proc/<pid>/task/<tid>/schedstat` (`/proc/<pid>/stat` counts
/// 10 ms clock ticks, too coarse for 33 processes that use a few ms a second each).
pub(crate) fn family_cpu_s() -> f64 {
    let me = std::process::id();
    let parent = |stat: &str| -> Option<u32> {
        let close = stat.rfind(')')?;
        stat[close + 2..].split_whitespace().nth(1)?.parse().ok()
    };
    let on_cpu_ns = |pid: &std::path::Path| -> u64 {
        let Ok(tasks) = std::fs::read_dir(pid.join("task")) else {
            return 0;
        };
        tasks
            .flatten()
            .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
            .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
            .sum()
    };
    let mut total_ns = 0;
    if let Ok(entries) = std::fs::read_dir("/proc") {
        for e in entries.flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
                continue;
            };
            if pid == me || parent(&stat) == Some(me) {
                total_ns += on_cpu_ns(&e.path());
            }
        }
    }
    total_ns as f64 * 1e-9
}

fn request(scenario: &Path, until_s: f64, wait: WaitStrategy) -> RunRequest {
    let mut r = RunRequest::quiet(scenario.display().to_string());
    r.overrides.until_s = Some(until_s);
    r.waiter.strategy = wait;
    r
}

/// A lockstep run's throughput.
#[derive(Debug, Clone, Copy)]
pub struct Lockstep {
    /// Ticks per second once running: from the first row to the last (the summary's
    /// `running_ticks_per_s`), what the floor compares with.
    pub running: f64,
    /// Ticks over the whole run's wall time, start-up included.
    pub whole_run: f64,
    /// Start-up: the run's start to its first row, s.
    pub startup_s: f64,
}

/// Lockstep throughput of `scenario` for `until_s` of simulated time.
pub fn lockstep(
    scenario: &Path,
    until_s: f64,
    wait: WaitStrategy,
    in_process: bool,
) -> Result<Lockstep, RunError> {
    let a = RunRequest {
        in_process,
        ..request(scenario, until_s, wait)
    };
    let o = running::run(&a, Arc::new(AtomicBool::new(false)))?;
    let s = &o.summary;
    let whole_run = s.ticks as f64 / s.wall_time_s.max(1e-9);
    Ok(Lockstep {
        running: s.running_ticks_per_s.unwrap_or(whole_run),
        whole_run,
        startup_s: s.startup_s.unwrap_or(s.wall_time_s),
    })
}

/// A real-time run's cost: CPU time of every process over wall time, and its misses.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RealtimeCost {
    /// Robot processes.
    pub robots: u32,
    /// `block` or `spin-then-block`.
    pub wait: &'static str,
    /// Simulated (= wall) time of the run, s.
    pub run_s: f64,
    /// Wall time including start-up and shutdown, s.
    pub wall_time_s: f64,
    /// CPU time of the supervisor, the plant and every robot, s.
    pub cpu_time_s: f64,
    /// `cpu_time_s / wall_time_s` (2 cores: at most 2).
    pub cpu_over_wall: f64,
    /// The same once every process has started (sampled from /proc over the run, from
    /// 1.5 s in to 1 s before the earliest end): what the waiting loops cost, without the one-time
    /// start-up of 33 processes. Null for runs too short to sample.
    pub steady_cpu_over_wall: Option<f64>,
    /// Deadline misses of the run.
    pub deadline_misses: u64,
    /// `steady_cpu_over_wall` over the real-time floor's (set by the bench, which
    /// measures that floor just before; null without it).
    pub steady_of_floor: Option<f64>,
}

/// Runs `scenario` in real time for `until_s` and measures what it costs.
pub fn realtime_cost(
    scenario: &Path,
    robots: u32,
    until_s: f64,
    wait: WaitStrategy,
) -> Result<RealtimeCost, RunError> {
    let a = RunRequest {
        realtime: true,
        ..request(scenario, until_s, wait)
    };
    let (cpu0, t0) = (cpu_time_s(), Instant::now());
    // The run's processes are this process's children: sample them from /proc once
    // they have started (about a second for 33 processes here) until just before the
    // end (a reaped child leaves /proc, and its CPU would drop out of the sum).
    const STARTED_S: f64 = 1.5;
    // the run's wall time is its start-up plus `until_s`: end the window a second
    // before the earliest end
    let window = until_s - STARTED_S - 1.0;
    let sampler = std::thread::spawn(move || {
        if window < 0.5 {
            return None;
        }
        std::thread::sleep(std::time::Duration::from_secs_f64(STARTED_S));
        let a = (family_cpu_s(), Instant::now());
        std::thread::sleep(std::time::Duration::from_secs_f64(window));
        Some((family_cpu_s() - a.0) / a.1.elapsed().as_secs_f64())
    });
    let o = running::run(&a, Arc::new(AtomicBool::new(false)))?;
    let (cpu, wall) = (cpu_time_s() - cpu0, t0.elapsed().as_secs_f64());
    let steady = sampler
        .join()
        .ok()
        .flatten()
        .filter(|v| v.is_finite() && *v >= 0.0);
    Ok(RealtimeCost {
        robots,
        wait: wait.as_str(),
        run_s: until_s,
        wall_time_s: wall,
        cpu_time_s: cpu,
        cpu_over_wall: cpu / wall,
        steady_cpu_over_wall: steady,
        deadline_misses: o.summary.figures.deadline_misses,
        steady_of_floor: None,
    })
}
