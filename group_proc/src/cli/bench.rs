//! `group_proc bench` (and `bench-peer`, the robot processes it starts).

use super::{print_report, CliError};
use crate::bench::{self, BenchOptions, Kind};
use clap::Args;
use shared_types::transport::{WaitStrategy, Waiter};
use std::path::PathBuf;
use std::time::Duration;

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
    #[arg(long, value_delimiter = ',',
          value_parser = clap::value_parser!(u32).range(1..=shared_types::MAX_ROBOTS as i64))]
    pub robots: Option<Vec<u32>>,
    /// Samples per transport, wait strategy and N.
    #[arg(long)]
    pub samples: Option<u32>,
    /// Skip the lockstep-throughput and real-time runs (latency only).
    #[arg(long)]
    pub latency_only: bool,
    /// Simulated seconds of each lockstep-throughput run (default 20; quick 5; 0 skips
    /// them).
    #[arg(long, value_parser = bench_seconds)]
    pub lockstep_s: Option<f64>,
    /// Seconds of each real-time run, and of their floor (default 10; quick 4; 0 skips
    /// them).
    #[arg(long, value_parser = bench_seconds)]
    pub realtime_s: Option<f64>,
    /// Robot processes of the real-time runs and their floor.
    #[arg(long, default_value_t = 32,
          value_parser = clap::value_parser!(u32).range(1..=shared_types::MAX_ROBOTS as i64))]
    pub realtime_robots: u32,
    /// Lockstep rounds per group size (default 3; quick 1): each measures the floor, then
    /// every lockstep run of that N, and every "÷ floor" divides a run by the floor
    /// measured just before it. Rows give the median round and the spread.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub rounds: Option<u32>,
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

/// A duration of a bench run: 0 (skip) up to a day.
fn bench_seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if s.is_finite() && (0.0..=86_400.0).contains(&s) {
        Ok(s)
    } else {
        Err(format!(
            "{text} s: give a number of seconds in [0, 86400] (0 skips these runs)"
        ))
    }
}

impl BenchArgs {
    /// The options these flags ask for.
    fn options(&self) -> BenchOptions {
        let mut opts = if self.quick {
            BenchOptions::quick()
        } else {
            BenchOptions::full()
        };
        if let Some(r) = &self.robots {
            opts.robots = r.clone();
        }
        if let Some(n) = self.samples {
            opts.samples = n;
        }
        if let Some(s) = self.lockstep_s {
            opts.lockstep_s = s;
        }
        if let Some(r) = self.rounds {
            opts.rounds = r;
        }
        if let Some(s) = self.realtime_s {
            opts.realtime.1 = s;
        }
        opts.realtime.0 = self.realtime_robots;
        if self.latency_only {
            opts.lockstep_s = 0.0;
            opts.realtime.1 = 0.0;
        }
        opts.spin = Duration::from_micros(self.spin_us);
        opts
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

/// `group_proc bench`.
pub fn main(args: BenchArgs) -> Result<u8, CliError> {
    if args.cross_host {
        let r = bench::cross::run(args.cross_host_s.max(5.0), measuring(args.json))
            .map_err(|e| CliError::Bench(e.to_string()))?;
        print_report(args.json, &r, bench::cross::table);
    } else {
        let r = bench::run(&args.options(), measuring(args.json))
            .map_err(|e| CliError::Bench(e.to_string()))?;
        print_report(args.json, &r, bench::table);
    }
    Ok(0)
}

/// Options of `bench-peer`.
#[derive(Args, Debug, Clone)]
pub struct BenchPeerArgs {
    /// The transport measured.
    #[arg(long, value_enum)]
    pub transport: Kind,
    /// How to wait.
    #[arg(long, value_enum)]
    pub wait: WaitStrategy,
    /// Spin budget, µs.
    #[arg(long)]
    pub spin_us: u64,
    /// This robot's id.
    #[arg(long)]
    pub robot: u32,
    /// Robots in the group.
    #[arg(long)]
    pub robots: u32,
    /// Where the driver listens.
    #[arg(long)]
    pub endpoint: String,
    /// The benchmark's folder (Unix sockets).
    #[arg(long)]
    pub dir: PathBuf,
    /// Exit when this process is no longer our parent.
    #[arg(long)]
    pub supervisor_pid: Option<u32>,
}

/// Options of `bench-floor`.
#[derive(Args, Debug, Clone)]
pub struct BenchFloorArgs {
    /// This robot's id.
    #[arg(long)]
    pub robot: u32,
    /// Robots in the group.
    #[arg(long)]
    pub robots: u32,
    /// The shared mapping the plant made.
    #[arg(long)]
    pub mapping: PathBuf,
    /// Exit when this process is no longer our parent.
    #[arg(long)]
    pub supervisor_pid: Option<u32>,
}

/// `group_proc bench-floor`: one robot of the floor (the minimal shared-memory barrier).
pub fn floor_peer(args: &BenchFloorArgs) -> Result<u8, CliError> {
    shared_types::child::die_with_parent(args.supervisor_pid);
    bench::floor::peer(args.robot, args.robots, &args.mapping, args.supervisor_pid)
        .map(|()| 0)
        .map_err(|e| CliError::Bench(e.to_string()))
}

/// `group_proc bench-peer`: one robot of a latency measurement.
pub fn peer(args: &BenchPeerArgs) -> Result<u8, CliError> {
    shared_types::child::die_with_parent(args.supervisor_pid);
    let waiter = Waiter {
        strategy: args.wait,
        spin: Duration::from_micros(args.spin_us),
    };
    bench::peer(
        args.transport,
        waiter,
        args.robot,
        args.robots,
        &args.endpoint,
        &args.dir,
    )
    .map(|()| 0)
    .map_err(|e| CliError::Bench(e.to_string()))
}
