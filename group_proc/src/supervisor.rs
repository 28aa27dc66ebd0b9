//! Launching, watching and cleaning up the processes of a run (SPEC §13, §14).
//!
//! The supervisor opens its telemetry ports first, writes the resolved scenario into the
//! run's folder, spawns `plant_proc` and one `robot_proc` per robot (found next to its
//! own executable), each in its own process group (so a terminal's Ctrl-C reaches only
//! the supervisor, which then stops the children in order) and with a death signal tied
//! to the supervisor. It drains telemetry while the run goes, reaps every child, and
//! removes every file of the run's prefix from `/dev/shm` and the iceoryx2 root folder.
//!
//! Faults (SPEC §14, §16). Scheduled kills and restarts are part of the scenario, so the
//! plant stops at a barrier after the tick concerned and the supervisor acts while
//! every process waits: it kills and reaps an idle robot process (it takes no part in
//! its kill tick), or starts a fresh one that the plant admits at the restart tick — so
//! the run stays deterministic. An unplanned death (someone's `kill -9`) is noticed by
//! `waitpid`; the supervisor takes the dead process's last telemetry, removes its stale
//! iceoryx2 resources, tells the plant not to wait for it, and with
//! `--restart-policy on-failure` starts a fresh process (a bounded number of times).
//! A dead plant ends the run: what was recorded is kept, and the exit code says so.

use crate::node::{DrainError, SupervisorNode};
use crate::record::Recorder;
use shared_types::scenario::{Event, Scenario, ScenarioError};
use shared_types::services::{event_ids, RunPrefix};
use shared_types::transport::{self, IpcError};
use std::io::IsTerminal;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long children get to stop after a STOP and SIGTERM before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(2);
/// Across hosts: how long after the plant's end the other hosts have to report their
/// part over before they are told to stop.
const REMOTE_FINISH: Duration = Duration::from_secs(5);
/// Times this host's bridge is started again after dying within one run.
const BRIDGE_RESTARTS: u32 = 10;
/// Lockstep across hosts: how long a host may stay unreachable before the run ends
/// (real time goes on without its robots, braked by the watchdog).
pub const HOST_LOST_LIMIT: Duration = Duration::from_secs(10);
/// How often the supervisor wakes to drain telemetry when nobody notifies it (the
/// buffers hold 2048 ticks: 20 s at 100 Hz, 2 s at 1 kHz).
const DRAIN_PERIOD: Duration = Duration::from_millis(50);

/// What can go wrong while running the processes of a run.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// A sibling binary is missing: build every binary of the workspace first.
    #[error("{name} not found next to group_proc (looked in {dir}); build every binary first: `cargo build --release`, then run ./target/release/group_proc")]
    MissingBinary {
        /// The binary's name.
        name: &'static str,
        /// Where it was looked for.
        dir: String,
    },
    /// A child could not be started.
    #[error("cannot start {name}: {source}")]
    Spawn {
        /// Which child.
        name: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A restarted robot never became ready, or a barrier could not be served.
    #[error("robot {robot}: {detail}")]
    Barrier {
        /// Which robot.
        robot: u32,
        /// What went wrong.
        detail: String,
    },
    /// The run's folder or files could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file or folder.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The scenario could not be written for the children.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The supervisor's own iceoryx2 ports failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Another host's part of the run could not be started.
    #[error(transparent)]
    Remote(#[from] crate::remote::RemoteError),
    /// Telemetry could not be taken.
    #[error(transparent)]
    Drain(#[from] DrainError),
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// Every process ran to the end.
    Completed,
    /// The user interrupted the run (Ctrl-C); what was recorded is kept.
    Interrupted,
    /// The plant process died at this tick; the run ended there.
    PlantDied(u64),
    /// Lockstep across hosts: a host stayed unreachable for [`HOST_LOST_LIMIT`]; the
    /// plant cannot go on without its robots' commands, so the run ended.
    HostLost,
}

/// A finished multi-process run.
#[derive(Debug, Clone)]
pub struct Finished {
    /// How it ended.
    pub ending: Ending,
    /// The run's prefix.
    pub prefix: RunPrefix,
    /// Robot processes that died without being asked to, as (robot, how).
    pub deaths: Vec<(u32, String)>,
}

/// What the supervisor does when a robot process dies unplanned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RestartPolicy {
    /// The run goes on without it.
    #[default]
    Never,
    /// A fresh process takes over, at most `max_restarts` times per robot.
    OnFailure,
}

/// A child process and, once reaped, how it ended.
pub(crate) struct Proc {
    pub(crate) name: String,
    child: Child,
    status: Option<ExitStatus>,
}

impl Proc {
    /// Starts `bin` with `args` in its own process group (a terminal's Ctrl-C reaches
    /// only its parent, which stops it in order), stdin and stdout closed.
    pub(crate) fn spawn(
        bin: &Path,
        name: String,
        args: &[String],
    ) -> Result<Proc, SupervisorError> {
        let child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .process_group(0)
            .spawn()
            .map_err(|source| SupervisorError::Spawn {
                name: name.clone(),
                source,
            })?;
        Ok(Proc {
            name,
            child,
            status: None,
        })
    }

    /// How it ended, once it has (reaps it).
    pub(crate) fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.status = Some(s);
            }
        }
        self.status
    }

    /// Sends `signal` unless it has been reaped.
    pub(crate) fn signal(&self, signal: nix::sys::signal::Signal) {
        if self.status.is_none() {
            let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
            let _ = nix::sys::signal::kill(pid, signal);
        }
    }

    /// SIGKILL, then reap (a killed child that is not reaped keeps its iceoryx2 node
    /// looking alive).
    pub(crate) fn kill(&mut self) {
        self.signal(nix::sys::signal::Signal::SIGKILL);
        if self.status.is_none() {
            self.status = self.child.wait().ok();
        }
    }
}

/// The processes of a run and the run's files; dropping it kills what still runs, reaps
/// it and removes the files, whatever path the supervisor leaves by.
struct Run {
    prefix: RunPrefix,
    dir: crate::stale::RunDir,
    common: Vec<String>,
    robot_bin: PathBuf,
    plant: Option<Proc>,
    robots: std::collections::BTreeMap<u32, Proc>,
    /// Across hosts: this host's bridge (stopped last: the other hosts' robots need it
    /// until they are done).
    bridge: Option<Proc>,
}

impl Run {
    fn spawn_robot(&mut self, id: u32) -> Result<(), SupervisorError> {
        let mut args = self.common.clone();
        args.extend(["--robot".to_owned(), id.to_string()]);
        let p = Proc::spawn(&self.robot_bin, format!("robot_proc {id}"), &args)?;
        self.robots.insert(id, p);
        Ok(())
    }

    fn procs(&mut self) -> impl Iterator<Item = &mut Proc> {
        self.plant.iter_mut().chain(self.robots.values_mut())
    }

    fn all_exited(&mut self) -> bool {
        self.procs().all(|p| p.poll().is_some())
    }

    fn signal_all(&mut self, signal: nix::sys::signal::Signal) {
        for p in self.procs() {
            p.signal(signal);
        }
    }

    /// Waits up to `grace` for every child to exit on its own, then kills the rest;
    /// every child is reaped when this returns.
    fn stop(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        while !self.all_exited() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        for p in self.procs() {
            p.kill();
        }
    }
}

impl Run {
    /// SIGTERM to the bridge, SIGKILL after the grace; reaped when this returns.
    fn stop_bridge(&mut self) {
        if let Some(b) = self.bridge.as_mut() {
            b.signal(nix::sys::signal::Signal::SIGTERM);
            let deadline = Instant::now() + STOP_GRACE;
            while b.poll().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            b.kill();
        }
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        self.signal_all(nix::sys::signal::Signal::SIGTERM);
        self.stop(STOP_GRACE);
        self.stop_bridge();
        transport::remove_run_files(&self.prefix);
        self.dir.remove();
    }
}

/// The directory group_proc's binary is in, where its siblings are.
pub(crate) fn sibling(name: &'static str) -> Result<PathBuf, SupervisorError> {
    let dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_default();
    let path = dir.join(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err(SupervisorError::MissingBinary {
            name,
            dir: dir.display().to_string(),
        })
    }
}

/// How `run` shows its progress on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Progress {
    /// Nothing.
    #[default]
    Off,
    /// One updating line, when stderr is a terminal.
    Terminal,
    /// A line `tick K of N` whenever rows were recorded (for scripts and tests).
    Lines,
}

/// Options of a multi-process run.
pub struct ProcessOptions {
    /// Set when the user asks to stop (Ctrl-C).
    pub interrupt: Arc<AtomicBool>,
    /// How to show progress.
    pub progress: Progress,
    /// What to do when a robot process dies unplanned.
    pub restart_policy: RestartPolicy,
    /// Restarts per robot under `on-failure`.
    pub max_restarts: u32,
    /// How every process waits for its messages.
    pub waiter: transport::Waiter,
    /// Real-time mode: the plant paced by the wall clock.
    pub realtime: bool,
}

/// The barriers of a scenario: after tick k, kill these, start those (their restart
/// is at k + 1).
fn barriers(scenario: &Scenario) -> std::collections::VecDeque<(u64, Vec<u32>, Vec<u32>)> {
    let mut at: std::collections::BTreeMap<u64, (Vec<u32>, Vec<u32>)> = Default::default();
    for e in &scenario.events {
        match e {
            Event::Kill { t_s, robot } => {
                at.entry(scenario.tick_of(*t_s)).or_default().0.push(*robot)
            }
            Event::Restart { t_s, robot } => at
                .entry(scenario.tick_of(*t_s) - 1)
                .or_default()
                .1
                .push(*robot),
            _ => {}
        }
    }
    at.into_iter()
        .map(|(k, (kill, start))| (k, kill, start))
        .collect()
}

/// Runs `scenario` as one plant process and one process per robot, recording into
/// `recorder`. Returns how it ended; every child is reaped and the run's shared memory
/// removed before it returns, on every path.
pub fn run_processes(
    scenario: &Scenario,
    recorder: &mut Recorder,
    opts: &ProcessOptions,
) -> Result<Finished, SupervisorError> {
    let plant_bin = sibling("plant_proc")?;
    let robot_bin = sibling("robot_proc")?;
    let placement = scenario.placement.as_ref();
    // across hosts, every host has its own iceoryx2 prefix; `run` names the whole run
    let run_prefix = RunPrefix::unique();
    let prefix = match placement {
        Some(_) => shared_types::placement::host_prefix(&run_prefix, 0),
        None => run_prefix.clone(),
    };
    let dir = std::env::temp_dir().join(format!("formation-{prefix}"));
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| SupervisorError::Io { path, source }
    };
    let run_dir = crate::stale::RunDir::create(&dir).map_err(io(&dir))?;
    let scenario_file = dir.join("scenario.toml");
    let mut run = Run {
        prefix: prefix.clone(),
        dir: run_dir,
        common: vec![
            "--scenario".to_owned(),
            scenario_file.display().to_string(),
            "--prefix".to_owned(),
            prefix.to_string(),
            "--supervisor-pid".to_owned(),
            std::process::id().to_string(),
            "--wait".to_owned(),
            opts.waiter.strategy.as_str().to_owned(),
            "--spin-us".to_owned(),
            opts.waiter.spin.as_micros().to_string(),
        ]
        .into_iter()
        .chain(opts.realtime.then(|| "--realtime".to_owned()))
        .chain(
            placement
                .into_iter()
                .flat_map(|p| ["--host".to_owned(), p.first().name.clone()]),
        )
        .collect(),
        robot_bin,
        plant: None,
        robots: Default::default(),
        bridge: None,
    };
    std::fs::write(&scenario_file, scenario.to_toml()?).map_err(io(&scenario_file))?;

    let ids = scenario.robot_ids();
    let node = SupervisorNode::open(&prefix, &ids, placement.is_some())?;
    // Across hosts: this host's bridge first (the others connect to it), then the other
    // hosts' parts through their agents; the plant waits for every robot to be ready.
    let mut remote = None;
    let exe_path = std::env::current_exe().map_err(|source| SupervisorError::Io {
        path: "current executable".into(),
        source,
    })?;
    let mut bridge_args = vec!["bridge".to_owned()];
    bridge_args.extend(run.common.iter().cloned());
    bridge_args.extend(["--run".to_owned(), run_prefix.to_string()]);
    let mut bridge_restarts = 0;
    if let Some(p) = placement {
        run.bridge = Some(Proc::spawn(&exe_path, "bridge".to_owned(), &bridge_args)?);
        remote = Some(crate::remote::Remote::launch(
            p,
            &run_prefix,
            &scenario.to_toml()?,
            opts.waiter.strategy.as_str(),
            opts.waiter.spin.as_micros() as u64,
            opts.realtime,
        )?);
    }
    let here = |id: &u32| placement.is_none_or(|p| p.host_of(*id) == Some(0));
    run.plant = Some(Proc::spawn(
        &plant_bin,
        "plant_proc".to_owned(),
        &run.common,
    )?);
    for &id in ids.iter().filter(|id| here(id)) {
        run.spawn_robot(id)?;
    }
    let mut local_done: Option<Instant> = None;
    let mut host_down_since: Option<Instant> = None;
    let mut last_rows = (0u64, Instant::now());

    let mut barriers = barriers(scenario);
    let mut restarts: std::collections::BTreeMap<u32, u32> = Default::default();
    let mut deaths = Vec::new();
    let total = scenario.ticks();
    let show = match opts.progress {
        Progress::Terminal => std::io::stderr().is_terminal(),
        Progress::Lines => true,
        Progress::Off => false,
    };
    let mut last_progress = (Instant::now(), 0u64);
    let bar = (opts.progress == Progress::Terminal && show).then(|| {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "  {bar:32.cyan/blue} {msg} · {elapsed_precise} wall",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    });
    let ending = loop {
        node.drain(recorder)?;
        // the plant first: without it the run cannot go on
        let plant_status = run.plant.as_mut().and_then(Proc::poll);
        if let Some(status) = plant_status {
            if !status.success() {
                node.drain(recorder)?;
                let tick = recorder.rows();
                recorder.plant_died();
                eprintln!(
                    "group_proc: plant_proc died at tick {tick} ({status}); the run ends there"
                );
                let _ = node.stop_all();
                if let Some(r) = remote.as_ref() {
                    r.stop();
                }
                run.signal_all(nix::sys::signal::Signal::SIGTERM);
                run.stop(STOP_GRACE);
                break Ending::PlantDied(tick);
            }
        }
        // robots that died without being asked to
        let dead: Vec<(u32, ExitStatus)> = run
            .robots
            .iter_mut()
            .filter_map(|(id, p)| p.poll().filter(|s| !s.success()).map(|s| (*id, s)))
            .collect();
        for (id, status) in dead {
            let Some(p) = run.robots.remove(&id) else {
                continue;
            };
            node.drain(recorder)?;
            eprintln!(
                "group_proc: {} died ({status}) near tick {}",
                p.name,
                recorder.rows()
            );
            deaths.push((id, status.to_string()));
            node.cleanup_dead_nodes();
            node.robot_gone(id)?;
            let n = restarts.entry(id).or_insert(0);
            if opts.restart_policy == RestartPolicy::OnFailure
                && *n < opts.max_restarts
                && plant_status.is_none()
            {
                *n += 1;
                run.spawn_robot(id)?;
                node.robot_back(id)?;
            }
        }
        // this host's bridge: without it the other hosts are cut off; started again
        if let Some(status) = run.bridge.as_mut().and_then(Proc::poll) {
            if bridge_restarts >= BRIDGE_RESTARTS {
                eprintln!(
                    "group_proc: the bridge died ({status}) {bridge_restarts} times; the run ends"
                );
                let _ = node.stop_all();
                if let Some(r) = remote.as_ref() {
                    r.stop();
                }
                run.signal_all(nix::sys::signal::Signal::SIGTERM);
                run.stop(STOP_GRACE);
                break Ending::HostLost;
            }
            bridge_restarts += 1;
            eprintln!("group_proc: the bridge died ({status}); starting it again");
            run.bridge = Some(Proc::spawn(&exe_path, "bridge".to_owned(), &bridge_args)?);
        }
        // the other hosts: their robots' fates, and whether their part is over
        if let Some(r) = remote.as_mut() {
            for (host, status) in r.poll() {
                let crate::net::AgentStatus::RobotExited {
                    robot,
                    success,
                    finished,
                    status,
                } = status
                else {
                    continue;
                };
                if !success {
                    node.drain(recorder)?;
                    eprintln!(
                        "group_proc: robot_proc {robot} on host {host} died ({status}) near tick {}",
                        recorder.rows()
                    );
                    deaths.push((robot, status));
                }
                // a robot that ended before its last tick (died, or stopped) is not
                // waited for any more
                if !finished && plant_status.is_none() {
                    node.robot_gone(robot)?;
                }
            }
        }
        if run.all_exited() {
            let remote_done = remote.as_ref().is_none_or(|r| r.all_done());
            if remote_done {
                break Ending::Completed;
            }
            // the plant is done: a robot elsewhere still waiting for a last state (it
            // missed it, cut off) is told to stop — control messages cross losslessly
            if local_done.is_none() {
                let _ = node.stop_all();
            }
            let since = *local_done.get_or_insert_with(Instant::now);
            // the plant is done: robots elsewhere that have not finished (cut off from
            // it, say) are stopped, and given a little longer to say so
            if since.elapsed() > REMOTE_FINISH {
                if let Some(r) = remote.as_ref() {
                    r.stop();
                }
            }
            if since.elapsed() > REMOTE_FINISH + STOP_GRACE * 2 {
                eprintln!(
                    "group_proc: a host did not report its part of the run over (its processes may still run there)"
                );
                break Ending::HostLost;
            }
        }
        if placement.is_some() && !opts.realtime {
            // lockstep across hosts cannot go on without a host's robots: a host down,
            // or no new row (a frame lost with a closed session), for the limit ends it
            let down = recorder.hosts_down();
            if recorder.rows() != last_rows.0 {
                last_rows = (recorder.rows(), Instant::now());
            }
            let stalled = recorder.rows() > 0 && last_rows.1.elapsed() > HOST_LOST_LIMIT;
            if down.is_empty() && !stalled {
                host_down_since = None;
            } else if stalled
                || host_down_since.get_or_insert_with(Instant::now).elapsed() > HOST_LOST_LIMIT
            {
                let what = if down.is_empty() {
                    "no tick completed".to_owned()
                } else {
                    format!("host {} unreachable", down.join(", "))
                };
                eprintln!(
                    "group_proc: {what} for {HOST_LOST_LIMIT:?}; a lockstep run cannot go on without its robots, so it ends at tick {}",
                    recorder.rows()
                );
                if let Some(r) = remote.as_ref() {
                    r.stop();
                }
                let _ = node.stop_all();
                run.signal_all(nix::sys::signal::Signal::SIGTERM);
                run.stop(STOP_GRACE);
                break Ending::HostLost;
            }
        }
        if opts.interrupt.load(Ordering::SeqCst) {
            if let Some(r) = remote.as_ref() {
                r.stop();
            }
            let _ = node.stop_all();
            run.signal_all(nix::sys::signal::Signal::SIGTERM);
            run.stop(STOP_GRACE);
            break Ending::Interrupted;
        }
        if show
            && last_progress.0.elapsed() > Duration::from_millis(100)
            && recorder.rows() > last_progress.1
        {
            let rows = recorder.rows();
            match &bar {
                Some(bar) => {
                    bar.set_position(rows);
                    let t = rows as f64 * scenario.dt_s;
                    bar.set_message(if opts.realtime {
                        format!(
                            "{t:.1} s simulated · {} deadline misses",
                            recorder.deadline_misses()
                        )
                    } else {
                        format!("{t:.1} s simulated")
                    });
                }
                None => eprintln!("tick {rows} of {total}"),
            }
            last_progress = (Instant::now(), rows);
        }
        let woke = node.wait(DRAIN_PERIOD)?;
        if woke.contains(&event_ids::BARRIER) {
            let Some((k, kill, start)) = barriers.pop_front() else {
                continue;
            };
            // every process waits: take the telemetry of tick k, then act
            node.drain(recorder)?;
            for id in kill {
                if let Some(mut p) = run.robots.remove(&id) {
                    p.kill();
                }
            }
            node.cleanup_dead_nodes();
            for id in start {
                run.spawn_robot(id)?;
            }
            node.release(k)?;
        }
    };
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    node.drain(recorder)?;
    run.stop_bridge();
    drop(remote);
    node.drain(recorder)?;
    node.cleanup_dead_nodes();
    drop(node);
    drop(run);
    Ok(Finished {
        ending,
        // across hosts, the run's prefix: every host's files start with it
        prefix: run_prefix,
        deaths,
    })
}
