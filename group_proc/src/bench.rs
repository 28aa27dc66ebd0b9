//! `group_proc bench`: lockstep throughput of the multi-process runtime against the
//! in-process engine, measured in the same invocation (these machines are noisy, so the
//! figure that matters is the ratio of two measurements taken side by side).

use crate::cli::{self, CliError, RunArgs};
use serde::Serialize;
use std::fmt::Write;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// One way of running, measured `repeat` times.
#[derive(Debug, Clone, Serialize)]
pub struct Throughput {
    /// `multi-process` or `in-process`.
    pub how: &'static str,
    /// Ticks per run.
    pub ticks: u64,
    /// Wall time of each run, s.
    pub wall_times_s: Vec<f64>,
    /// Median ticks per second.
    pub ticks_per_s_median: f64,
    /// Best ticks per second.
    pub ticks_per_s_best: f64,
}

/// The benchmark's result.
#[derive(Debug, Clone, Serialize)]
pub struct LockstepBench {
    /// Scenario measured.
    pub scenario: String,
    /// Multi-process, then in-process.
    pub results: Vec<Throughput>,
    /// Median in-process ticks/s over median multi-process ticks/s.
    pub in_process_over_multi_process: f64,
}

fn measure(args: &RunArgs, how: &'static str, repeat: usize) -> Result<Throughput, CliError> {
    let mut wall = Vec::new();
    let mut ticks = 0;
    for _ in 0..repeat {
        let o = cli::run(args, Arc::new(AtomicBool::new(false)))?;
        ticks = o.summary.ticks;
        wall.push(o.summary.wall_time_s);
    }
    let mut rates: Vec<f64> = wall.iter().map(|w| ticks as f64 / w).collect();
    rates.sort_by(f64::total_cmp);
    Ok(Throughput {
        how,
        ticks,
        ticks_per_s_median: rates[rates.len() / 2],
        ticks_per_s_best: rates[rates.len() - 1],
        wall_times_s: wall,
    })
}

/// Runs `scenario` `repeat` times each way.
pub fn lockstep(scenario: &str, repeat: usize) -> Result<LockstepBench, CliError> {
    let repeat = repeat.max(1);
    let base = RunArgs {
        scenario: scenario.to_owned(),
        json: true,
        ..RunArgs::default()
    };
    let multi = measure(&base, "multi-process", repeat)?;
    let single = measure(
        &RunArgs {
            in_process: true,
            ..base
        },
        "in-process",
        repeat,
    )?;
    Ok(LockstepBench {
        scenario: scenario.to_owned(),
        in_process_over_multi_process: single.ticks_per_s_median / multi.ticks_per_s_median,
        results: vec![multi, single],
    })
}

/// The benchmark as a table.
pub fn table(b: &LockstepBench) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "lockstep throughput, {} ({} ticks per run)\n",
        b.scenario, b.results[0].ticks
    );
    let _ = writeln!(
        out,
        "{:<14} {:>6} {:>16} {:>14} {:>16}",
        "how", "runs", "median ticks/s", "best ticks/s", "median wall s"
    );
    for r in &b.results {
        let mut w = r.wall_times_s.clone();
        w.sort_by(f64::total_cmp);
        let _ = writeln!(
            out,
            "{:<14} {:>6} {:>16.0} {:>14.0} {:>16.3}",
            r.how,
            r.wall_times_s.len(),
            r.ticks_per_s_median,
            r.ticks_per_s_best,
            w[w.len() / 2]
        );
    }
    let _ = writeln!(
        out,
        "\nin-process is {:.1}× the multi-process throughput (same run, same machine)",
        b.in_process_over_multi_process
    );
    out
}
