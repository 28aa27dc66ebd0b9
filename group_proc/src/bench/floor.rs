//! The floor of a lockstep tick across processes: the minimal shared-memory barrier.
//!
//! The plant (this process) and N robot processes (`bench-floor`) share one mapping of
//! a few words (`shared_types::shm_words`, which the runtime's own wake-up path uses too). Per tick the plant advances its model, stores the tick
//! number and wakes every waiter with one futex wake; each robot runs its real
//! controller step ([`Robot::step`]) and counts itself done; the last one wakes the
//! plant. As many processes as a lockstep run (plant + N robots), nothing else: what a
//! tick of the runtime could cost at best on this machine. Every wait has a timeout,
//! after which the waiter checks that the other side is still there.
//!
//! Paced at a real-time run's rate ([`measure_paced`]), the same barrier is the floor of
//! what a real-time run's CPU could be.

use super::{bench_scenario, histogram, idle_state, BenchError, Percentiles};
use robot_proc::robot::Robot;
use serde::Serialize;
use shared_types::shm_words::{self as shm_barrier, Mapping};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The tick word: the last tick the plant published (0: none yet; [`STOP`]: leave).
const TICK: usize = 0;
/// The completion count: one per robot when it starts and after each tick it ran.
const DONE: usize = 1;
/// The tick word's value that ends the robots.
const STOP: u32 = u32::MAX;
/// How long a waiter sleeps before it looks whether the other side is still there.
const CHECK: Duration = Duration::from_millis(100);
/// A side silent for this long is gone.
const GONE: Duration = Duration::from_secs(10);

/// One floor row: N robot processes ticked through the barrier.
#[derive(Debug, Clone, Serialize)]
pub struct FloorResult {
    /// Robot processes (plus the plant).
    pub robots: u32,
    /// Ticks run.
    pub ticks: u32,
    /// Ticks per second (with several rounds: the median round's).
    pub ticks_per_s: f64,
    /// One tick, µs: the plant's wake → the last robot done, seen by the plant.
    pub tick_us: Percentiles,
    /// Ticks per second of every round, in the order they ran (one per lockstep round:
    /// each lockstep figure is divided by the floor measured just before it).
    pub rounds_ticks_per_s: Vec<f64>,
}

impl FloorResult {
    /// One row for several rounds of the same N: the median round's figures, and every
    /// round's ticks/s.
    pub fn of_rounds(rounds: Vec<FloorResult>) -> Option<FloorResult> {
        let all: Vec<f64> = rounds.iter().map(|r| r.ticks_per_s).collect();
        let mut row = super::lower_median(rounds, |r| r.ticks_per_s)?;
        row.rounds_ticks_per_s = all;
        Some(row)
    }
}

/// Removes the mapping's file and reaps the robots, however the measurement ends.
struct Floor {
    path: PathBuf,
    map: Mapping,
    children: Vec<Child>,
}

impl Floor {
    /// Ends the robots (STOP, then a kill for any that do not leave) and reaps them.
    fn stop(&mut self) {
        self.map.word(TICK).store(STOP, Ordering::Release);
        shm_barrier::wake(self.map.word(TICK), u32::MAX);
        super::reap(&mut self.children);
    }

    /// Waits until the completion count reaches `target`; an error if a robot exited or
    /// nothing moved for [`GONE`].
    fn await_done(&mut self, target: u32) -> Result<(), BenchError> {
        let done = self.map.word(DONE);
        let mut last_move = Instant::now();
        loop {
            let d = done.load(Ordering::Acquire);
            if d == target {
                return Ok(());
            }
            shm_barrier::wait(done, d, CHECK);
            if done.load(Ordering::Acquire) != d {
                last_move = Instant::now();
                continue;
            }
            if self
                .children
                .iter_mut()
                .any(|c| !matches!(c.try_wait(), Ok(None)))
                || last_move.elapsed() > GONE
            {
                return Err(BenchError::Peer(format!(
                    "floor: a robot process stopped ({d} of {target} done)"
                )));
            }
        }
    }
}

impl Drop for Floor {
    fn drop(&mut self) {
        self.stop();
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Starts the floor's `n` robot processes on a fresh mapping and waits until each has
/// said it is ready.
fn spawn_robots(n: u32) -> Result<Floor, BenchError> {
    let prefix = shared_types::services::RunPrefix::unique();
    let path = Path::new("/dev/shm").join(format!("{prefix}floor"));
    let map =
        Mapping::create(&path).map_err(|e| BenchError::Peer(format!("{}: {e}", path.display())))?;
    let mut floor = Floor {
        path: path.clone(),
        map,
        children: Vec::new(),
    };
    let exe = std::env::current_exe().map_err(|e| BenchError::Peer(e.to_string()))?;
    for id in 1..=n {
        let child = Command::new(&exe)
            .args(["bench-floor", "--robot", &id.to_string()])
            .args(["--robots", &n.to_string(), "--mapping"])
            .arg(&path)
            .args(["--supervisor-pid", &std::process::id().to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .process_group(0)
            .spawn()
            .map_err(|e| BenchError::Peer(format!("cannot start bench-floor: {e}")))?;
        floor.children.push(child);
    }
    // every robot counts itself once when it is ready
    floor.await_done(n)?;
    Ok(floor)
}

impl Floor {
    /// Tick `ticks` (the count so far, from 1): publish it, wake every robot, wait for
    /// all `n` to have run it.
    fn tick(&mut self, n: u32, ticks: u32) -> Result<(), BenchError> {
        self.map.word(TICK).store(ticks, Ordering::Release);
        shm_barrier::wake(self.map.word(TICK), u32::MAX);
        self.await_done(n * (ticks + 1))
    }
}

/// The floor for `n` robot processes: ticks for `budget` of wall time (at least 100).
pub fn measure(n: u32, budget: Duration) -> Result<FloorResult, BenchError> {
    let mut floor = spawn_robots(n)?;
    let mut plant = plant_proc::plant::Plant::new(&bench_scenario(n))
        .map_err(|e| BenchError::Peer(e.to_string()))?;
    let mut tick_ns = histogram();
    let start = Instant::now();
    let mut ticks = 0u32;
    while ticks < 100 || start.elapsed() < budget {
        plant.advance();
        ticks += 1;
        let t0 = super::now_ns();
        floor.tick(n, ticks)?;
        let _ = tick_ns.record(super::now_ns().saturating_sub(t0).max(1));
    }
    let wall = start.elapsed().as_secs_f64();
    floor.stop();
    Ok(FloorResult {
        robots: n,
        ticks,
        ticks_per_s: ticks as f64 / wall.max(1e-9),
        tick_us: Percentiles::of(&tick_ns),
        rounds_ticks_per_s: Vec::new(),
    })
}

/// The floor of a real-time run: `n` robot processes ticked through the barrier at
/// `rate_hz` on the wall clock for `seconds` (the plant sleeps to each deadline, as the
/// runtime's does), and what that costs.
#[derive(Debug, Clone, Serialize)]
pub struct PacedFloor {
    /// Robot processes (plus the plant).
    pub robots: u32,
    /// Ticks per second asked for.
    pub rate_hz: f64,
    /// Seconds measured.
    pub seconds: f64,
    /// CPU time of the plant (this process) and the robots over wall time, measured
    /// once they have all started (2 cores: at most 2).
    pub cpu_over_wall: f64,
    /// Ticks that started late: the one before had not finished by their deadline.
    pub late_ticks: u32,
}

/// The floor of `n` robot processes at `rate_hz` for `seconds`: see [`PacedFloor`].
pub fn measure_paced(n: u32, rate_hz: f64, seconds: f64) -> Result<PacedFloor, BenchError> {
    let mut floor = spawn_robots(n)?;
    let mut plant = plant_proc::plant::Plant::new(&bench_scenario(n))
        .map_err(|e| BenchError::Peer(e.to_string()))?;
    let dt = Duration::from_secs_f64(1.0 / rate_hz);
    let (cpu0, start) = (super::throughput::family_cpu_s(), Instant::now());
    let (mut ticks, mut late_ticks) = (0u32, 0u32);
    while start.elapsed().as_secs_f64() < seconds {
        ticks += 1;
        // each deadline from the start, so that the rate holds over the run
        let due = start + dt * ticks;
        if let Some(left) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(left);
        } else {
            late_ticks += 1;
        }
        plant.advance();
        floor.tick(n, ticks)?;
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu = super::throughput::family_cpu_s() - cpu0;
    floor.stop();
    Ok(PacedFloor {
        robots: n,
        rate_hz,
        seconds: wall,
        cpu_over_wall: cpu / wall.max(1e-9),
        late_ticks,
    })
}

/// `group_proc bench-floor`: one robot of the floor, until the plant says stop or is
/// gone.
pub fn peer(
    id: u32,
    n: u32,
    mapping: &Path,
    supervisor_pid: Option<u32>,
) -> Result<(), BenchError> {
    let s = bench_scenario(n);
    let mut robot = Robot::new(&s, id).map_err(|e| BenchError::Peer(e.to_string()))?;
    let mut state = plant_proc::plant::Plant::new(&s)
        .map_err(|e| BenchError::Peer(e.to_string()))?
        .state_of(id)
        .unwrap_or_else(|| idle_state(id));
    let map = Mapping::open(mapping)
        .map_err(|e| BenchError::Peer(format!("{}: {e}", mapping.display())))?;
    let (tick, done) = (map.word(TICK), map.word(DONE));
    let finish = |done: &AtomicU32, target: u32| {
        if done.fetch_add(1, Ordering::AcqRel) + 1 == target {
            shm_barrier::wake(done, 1);
        }
    };
    finish(done, n);
    let (mut seen, mut last_move) = (0u32, Instant::now());
    loop {
        let t = tick.load(Ordering::Acquire);
        if t == STOP {
            return Ok(());
        }
        if t == seen {
            shm_barrier::wait(tick, seen, CHECK);
            if tick.load(Ordering::Acquire) == seen {
                let orphaned =
                    supervisor_pid.is_some_and(|p| std::os::unix::process::parent_id() != p);
                if orphaned || last_move.elapsed() > GONE {
                    return Ok(());
                }
            }
            continue;
        }
        seen = t;
        last_move = Instant::now();
        state.tick = u64::from(t);
        state.t_s = f64::from(t) * s.dt_s;
        // (the work of a robot's tick, as a robot process does it)
        let out = robot.step(&state);
        robot.recycle(std::hint::black_box(out));
        finish(done, n * (t + 1));
    }
}
