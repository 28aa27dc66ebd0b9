//! Launching, watching and cleaning up the processes of a run (model.md §13, §14).
//!
//! The supervisor opens its telemetry ports first, writes the resolved scenario into the
//! run's folder, spawns `plant_proc` and one `robot_proc` per robot (found next to its
//! own executable) into its [`ProcessTable`], drains telemetry while the run goes,
//! reaps every child, and removes every file of the run's prefix from `/dev/shm` and the
//! iceoryx2 root folder.
//!
//! Nothing recorded is lost: the supervisor acknowledges the rows it has written, the
//! plant runs at most a window of ticks ahead of them (lockstep waits, real time drops
//! and the recorder counts the row lost), and no process leaves the run before its last
//! row is recorded.
//!
//! Faults (model.md §14, §16). Scheduled kills and restarts are part of the scenario, so the
//! plant stops at a barrier after the tick concerned and the supervisor acts while
//! every process waits: it kills and reaps an idle robot process (it takes no part in
//! its kill tick), or starts a fresh one that the plant admits at the restart tick — so
//! the run stays deterministic. An unplanned death (someone's `kill -9`, before the
//! robot was ready or at any tick after) is noticed by `waitpid` within
//! [`DRAIN_PERIOD`]; the supervisor takes the dead process's last telemetry, removes its
//! stale iceoryx2 resources, tells the plant not to wait for it, and with
//! `--restart-policy on-failure` starts a fresh process (a bounded number of times). A
//! dead plant ends the run: what was recorded is kept, and the exit code says so. A run
//! that makes no progress for the stall timeout says what the plant waits for.

use crate::hosts::seal::RunKey;
use crate::reporting::metrics::EventKind;
use crate::running::node::{DrainError, SupervisorNode};
use crate::running::procs::{
    HostPart, ProcessTable, Role, SpawnError, BRIDGE_RESTARTS, STOP_GRACE,
};
use crate::running::record::Recorder;
use shared_types::scenario::{Event, Scenario, ScenarioError};
use shared_types::services::{wake::SupervisorWake, RunPrefix};
use shared_types::transport::{self, IpcError};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Across hosts: how long after the plant's end the other hosts have to report their
/// part over before they are told to stop.
const REMOTE_FINISH: Duration = Duration::from_secs(5);
/// Lockstep across hosts: how long a host may stay unreachable before the run ends
/// (real time goes on without its robots, braked by the watchdog).
pub const HOST_LOST_LIMIT: Duration = Duration::from_secs(10);
/// How often the supervisor wakes when nobody notifies it: to drain telemetry, and to
/// notice a child's death (`waitpid`) within it.
const DRAIN_PERIOD: Duration = Duration::from_millis(50);
/// Once every row is recorded the processes leave within milliseconds, and no one
/// notifies their exit: the supervisor looks this often instead (a run ended some 50 ms
/// after its processes had, before: half the wall time of a short run).
const LEAVING_PERIOD: Duration = Duration::from_millis(2);
/// Rows between two acknowledgements (the plant asks for one sooner when it is half its
/// record window ahead).
const ACK_EVERY: u64 = 128;
/// The default of `--stall-timeout-s`.
pub const DEFAULT_STALL_TIMEOUT: Duration = Duration::from_secs(5);

/// What can go wrong while running the processes of a run.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// A sibling binary is missing: build (or install) every binary of the workspace.
    #[error("{name} not found next to group_proc (looked in {dir}) nor on PATH; in a checkout build every binary first: `cargo build --release`, then run ./target/release/group_proc; to install the runtime: `cargo install --path plant_proc && cargo install --path robot_proc && cargo install --path group_proc`")]
    MissingBinary {
        /// The binary's name.
        name: &'static str,
        /// Where it was looked for.
        dir: String,
    },
    /// A child could not be started.
    #[error(transparent)]
    Spawn(#[from] SpawnError),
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
    Remote(#[from] crate::hosts::remote::RemoteError),
    /// Telemetry could not be taken.
    #[error(transparent)]
    Drain(#[from] DrainError),
    /// The run's prefix cannot name a host's iceoryx2 files.
    #[error(transparent)]
    Prefix(#[from] shared_types::services::InvalidPrefix),
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// Every process ran to the end.
    Completed,
    /// The user interrupted the run (Ctrl-C, SIGTERM); what was recorded is kept.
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

/// What the supervisor does when a robot process dies unplanned (`--restart-policy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RestartPolicy {
    /// The run goes on without the dead robot.
    #[default]
    Never,
    /// A fresh process rejoins (at most --max-restarts times per robot).
    OnFailure,
}

/// Where a sibling binary (plant_proc, robot_proc) is: next to our own executable first (a checkout's target/release, or an install of all
/// three binaries into one folder), then on PATH: `cargo install --path group_proc`
/// alone puts only group_proc into ~/.cargo/bin, and a user may have installed the
/// others elsewhere on PATH.
pub(crate) fn sibling(name: &'static str) -> Result<PathBuf, SupervisorError> {
    let dir = crate::running::procs::sibling_dir();
    let beside = dir.join(name);
    let on_path = || {
        std::env::var_os("PATH").and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join(name))
                .find(|p| p.is_file())
        })
    };
    if beside.is_file() {
        Ok(beside)
    } else {
        on_path().ok_or_else(|| SupervisorError::MissingBinary {
            name,
            dir: dir.display().to_string(),
        })
    }
}

/// How `run` shows its progress on stderr (`--progress`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Progress {
    /// An updating line when stderr is a terminal (not with --json).
    #[default]
    Auto,
    /// `tick K of N` lines whenever rows were recorded (for scripts and tests).
    Lines,
    /// Nothing.
    Off,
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
    /// How long the run may go without a new row before the supervisor says what the
    /// plant waits for (and again every as long).
    pub stall_timeout: Duration,
    /// The run's service prefix (`--prefix`, checked by [`crate::running::prefix::claim`]);
    /// without it a fresh one ([`RunPrefix::unique`]).
    pub prefix: Option<RunPrefix>,
    /// The `--out` folder: every process logs into its `logs/`, and the run's iceoryx2
    /// configuration goes into it too.
    pub out: Option<PathBuf>,
    /// How the links of a run across hosts are secured (`--certs`, `--insecure`).
    pub security: crate::hosts::net::Security,
}

/// The barriers of a scenario: after tick k, kill these, start those (their restart
/// is at k + 1).
fn barriers(scenario: &Scenario) -> VecDeque<(u64, Vec<u32>, Vec<u32>)> {
    let mut at: BTreeMap<u64, (Vec<u32>, Vec<u32>)> = Default::default();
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
    // across hosts, every host has its own iceoryx2 prefix; `run` names the whole run
    let run_prefix = opts.prefix.clone().unwrap_or_else(RunPrefix::unique);
    let prefix = match scenario.placement {
        Some(_) => shared_types::placement::try_host_prefix(&run_prefix, 0)?,
        None => run_prefix.clone(),
    };
    let (mut run, common, key) = run_folder(scenario, opts, &prefix)?;
    let node = SupervisorNode::open(
        &prefix,
        &scenario.robot_ids(),
        scenario.max_neighbours(),
        scenario.placement.is_some(),
    )?;
    let mut remote = match &key {
        Some(key) => start_other_hosts(&mut run, scenario, opts, &common, &run_prefix, key)?,
        None => None,
    };
    run.table.spawn(Role::Plant, &plant_bin, common.clone())?;
    let here = |id: &u32| (scenario.placement.as_ref()).is_none_or(|p| p.host_of(*id) == Some(0));
    for id in scenario.robot_ids().into_iter().filter(here) {
        let mut args = common.clone();
        args.extend(["--robot".to_owned(), id.to_string()]);
        run.table.spawn(Role::Robot(id), &robot_bin, args)?;
    }

    let mut watch = Supervision {
        scenario,
        opts,
        node: &node,
        table: &mut run.table,
        remote: remote.as_mut(),
        barriers: barriers(scenario),
        restarts: BTreeMap::new(),
        bridge_restarts: 0,
        deaths: Vec::new(),
        finished: BTreeSet::new(),
        local_done: None,
        host_down_since: None,
        acked: 0,
        stall: StallWatch::new(opts.stall_timeout),
        progress: ProgressView::new(opts.progress, scenario.ticks()),
        heartbeat: crate::running::heartbeat::Heartbeat::start(),
    };
    let ending = loop {
        if let Some(ending) = watch.step(recorder)? {
            break ending;
        }
    };
    watch.shutdown(ending, recorder)?;
    let deaths = std::mem::take(&mut watch.deaths);
    drop(watch);
    drop(remote);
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

/// Makes this host's private run folder, writes the resolved scenario into it (every
/// child reads that file) and, across hosts, a fresh run key (the bridge's); returns
/// the table for the run's processes with the command line they share, and the key.
fn run_folder(
    scenario: &Scenario,
    opts: &ProcessOptions,
    prefix: &RunPrefix,
) -> Result<(HostPart, Vec<String>, Option<RunKey>), SupervisorError> {
    let dir = std::env::temp_dir().join(format!("formation-{prefix}"));
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| SupervisorError::Io { path, source }
    };
    let run_dir = crate::running::stale::RunDir::create(&dir).map_err(io(&dir))?;
    let key = match scenario.placement {
        Some(_) => {
            let key = RunKey::generate().map_err(io(Path::new("/dev/urandom")))?;
            run_dir
                .write_new(crate::hosts::seal::KEY_FILE, key.to_hex().as_bytes())
                .map_err(io(&dir))?;
            Some(key)
        }
        None => None,
    };
    let run = HostPart::new(prefix.clone(), run_dir);
    let scenario_file = dir.join("scenario.toml");
    let common = shared_types::child::ChildArgs {
        scenario: scenario_file.clone(),
        prefix: prefix.to_string(),
        supervisor_pid: Some(std::process::id()),
        wait: opts.waiter.strategy,
        spin_us: opts.waiter.spin.as_micros() as u64,
        realtime: opts.realtime,
        host: scenario.placement.as_ref().map(|p| p.first().name.clone()),
        verbosity: shared_types::log::verbosity(),
        log_dir: opts.out.as_deref().map(shared_types::log::dir_in),
    }
    .to_args();
    std::fs::write(&scenario_file, scenario.to_toml()?).map_err(io(&scenario_file))?;
    // `cd DIR && iox2 service list` (DIR: the run's folder, or --out) sees this run
    let mut config = transport::write_config(&dir, prefix)?;
    if let Some(out) = &opts.out {
        config = transport::write_config(out, prefix)?;
    }
    tracing::info!(
        "service prefix {prefix}; inspect the live run with `cd {} && iox2 service list` ({})",
        config
            .parent()
            .and_then(Path::parent)
            .unwrap_or(&dir)
            .display(),
        transport::CONFIG_FILE
    );
    Ok((run, common, key))
}

/// Across hosts: this host's bridge first (the others connect to it), then the other
/// hosts' parts through their agents; the plant then waits for every robot to be ready.
/// Nothing (None) on one host.
fn start_other_hosts(
    run: &mut HostPart,
    scenario: &Scenario,
    opts: &ProcessOptions,
    common: &[String],
    run_prefix: &RunPrefix,
    key: &RunKey,
) -> Result<Option<crate::hosts::remote::Remote>, SupervisorError> {
    let Some(p) = &scenario.placement else {
        return Ok(None);
    };
    let exe = std::env::current_exe().map_err(|source| SupervisorError::Io {
        path: "current executable".into(),
        source,
    })?;
    let links = crate::hosts::remote::run_links(p, &opts.security)?;
    let mut args = vec!["bridge".to_owned()];
    args.extend(common.iter().cloned());
    args.extend(["--run".to_owned(), run_prefix.to_string()]);
    args.extend(opts.security.to_args());
    run.table.spawn(Role::Bridge, &exe, args)?;
    let request = crate::hosts::net::LaunchRequest {
        run: run_prefix.to_string(),
        host: String::new(),
        scenario: scenario.to_toml()?,
        wait: opts.waiter.strategy,
        spin_us: opts.waiter.spin.as_micros() as u64,
        realtime: opts.realtime,
        key: key.to_hex(),
    };
    Ok(Some(crate::hosts::remote::Remote::launch(
        p, run_prefix, key, request, &links,
    )?))
}

/// The supervisor's view of a run while it goes.
struct Supervision<'a> {
    scenario: &'a Scenario,
    opts: &'a ProcessOptions,
    node: &'a SupervisorNode,
    table: &'a mut ProcessTable,
    remote: Option<&'a mut crate::hosts::remote::Remote>,
    barriers: VecDeque<(u64, Vec<u32>, Vec<u32>)>,
    restarts: BTreeMap<u32, u32>,
    bridge_restarts: u32,
    deaths: Vec<(u32, String)>,
    /// Robots whose process ended by itself after its last tick (rows are no longer
    /// held for them).
    finished: BTreeSet<u32>,
    /// When every local process was done while other hosts were not.
    local_done: Option<Instant>,
    host_down_since: Option<Instant>,
    /// The rows last acknowledged to the plant.
    acked: u64,
    stall: StallWatch,
    progress: ProgressView,
    /// The loop's own liveness ([`crate::running::heartbeat`]).
    heartbeat: crate::running::heartbeat::Heartbeat,
}

impl Supervision<'_> {
    /// One round: take telemetry, acknowledge it, look at every process, wait for the
    /// next notification. Returns how the run ended, once it has.
    fn step(&mut self, recorder: &mut Recorder) -> Result<Option<Ending>, SupervisorError> {
        self.heartbeat.beat("taking telemetry");
        self.node.drain(recorder)?;
        self.node.update_connections();
        self.acknowledge(recorder, false)?;
        self.heartbeat.beat("looking at the processes");
        // Whether everyone has ended, looked at before each process is: the looks below
        // then see every death that came before it, so a plant that dies during this
        // round (while it reports the deaths of every robot, say) is never taken for
        // the end of a run that completed, nor a robot's death left unreported.
        let everyone_gone = self.table.all_exited();
        // the plant first: without it the run cannot go on
        let plant = self.table.poll(Role::Plant);
        // (a plant that dies once every row is recorded only waited to leave)
        if failed_early(plant, recorder.rows(), self.scenario.ticks()) {
            self.node.drain(recorder)?;
            let tick = recorder.rows();
            recorder.plant_died();
            tracing::error!(
                "plant_proc died at tick {tick} ({}); the run ends there",
                plant.map(describe).unwrap_or_default()
            );
            return Ok(Some(Ending::PlantDied(tick)));
        }
        self.watch_robots(recorder, plant.is_some())?;
        if let Some(ending) = self.watch_bridge()? {
            return Ok(Some(ending));
        }
        self.watch_remote(recorder, plant.is_some())?;
        if let Some(ending) = self.watch_end(everyone_gone) {
            return Ok(Some(ending));
        }
        if let Some(ending) = self.watch_hosts(recorder) {
            return Ok(Some(ending));
        }
        if self.opts.interrupt.load(Ordering::SeqCst) {
            return Ok(Some(Ending::Interrupted));
        }
        self.watch_stall(recorder);
        self.progress
            .show(recorder, self.scenario.dt_s, self.opts.realtime);
        self.heartbeat.beat("waiting for a notification");
        let period = if recorder.rows() >= self.scenario.ticks() {
            LEAVING_PERIOD
        } else {
            DRAIN_PERIOD
        };
        let woke = self.node.wait(period)?;
        if woke.contains(&SupervisorWake::Joined) {
            self.node.hello()?;
        }
        if woke.contains(&SupervisorWake::Progress) {
            self.node.drain(recorder)?;
            self.acknowledge(recorder, true)?;
        }
        if woke.contains(&SupervisorWake::Barrier) {
            self.serve_barrier(recorder)?;
        }
        Ok(None)
    }

    /// Tells the plant how far the record is: every [`ACK_EVERY`] rows, when it asks
    /// (`now`), and at the last row (which the processes wait for before they leave).
    fn acknowledge(&mut self, recorder: &Recorder, now: bool) -> Result<(), SupervisorError> {
        let rows = recorder.rows();
        let last = rows >= self.scenario.ticks();
        if rows > self.acked && (now || last || rows >= self.acked + ACK_EVERY) {
            self.node.acknowledge(rows, last)?;
            self.acked = rows;
        }
        Ok(())
    }

    /// Robots whose process ended without running every tick: deaths.
    fn watch_robots(
        &mut self,
        recorder: &mut Recorder,
        plant_ended: bool,
    ) -> Result<(), SupervisorError> {
        let total = self.scenario.ticks();
        for (id, status) in self.table.ended_robots() {
            // a robot that ran every tick (it leaves once its rows are recorded, or in
            // real time after a bounded wait): what it did not report is not coming
            if status.success() {
                if self.finished.insert(id) {
                    self.node.drain(recorder)?;
                    recorder.robot_finished(id).map_err(DrainError::Record)?;
                }
                continue;
            }
            self.table.remove(Role::Robot(id));
            self.node.drain(recorder)?;
            // its last tick done, it waited for its rows to be recorded (a signal then
            // ends it before the recorder, still taking the plant's last record, has
            // them all: that robot took part in every tick all the same)
            let when = if recorder.rows() >= total
                || recorder.robot_reported(id, total.saturating_sub(1))
            {
                "after the last tick".to_owned()
            } else {
                format!("near tick {}", recorder.rows())
            };
            tracing::warn!("robot_proc {id} died ({}) {when}", describe(status));
            self.deaths.push((id, describe(status)));
            recorder.robot_died(id).map_err(DrainError::Record)?;
            self.heartbeat
                .beat("removing a dead robot's iceoryx2 resources");
            self.node.cleanup_dead_nodes();
            self.heartbeat
                .beat("restarting a dead robot, or telling the plant it is gone");
            let n = self.restarts.entry(id).or_insert(0);
            if self.opts.restart_policy == RestartPolicy::OnFailure
                && *n < self.opts.max_restarts
                && !plant_ended
                && recorder.rows() < total
            {
                *n += 1;
                // said before the fresh process exists, so that no ready call of it can
                // reach the plant before the plant has heard that the old one died (it
                // would take the fresh process for the old, then drop it on the news)
                self.node.robot_back(id)?;
                if let Err(e) = self.table.restart(Role::Robot(id)) {
                    let _ = self.node.robot_gone(id);
                    return Err(e.into());
                }
            } else {
                self.node.robot_gone(id)?;
            }
        }
        Ok(())
    }

    /// This host's bridge: without it the other hosts are cut off; started again.
    fn watch_bridge(&mut self) -> Result<Option<Ending>, SupervisorError> {
        let Some(status) = self.table.poll(Role::Bridge) else {
            return Ok(None);
        };
        if self.bridge_restarts >= BRIDGE_RESTARTS {
            tracing::error!(
                "the bridge died ({}) {} times; the run ends",
                describe(status),
                self.bridge_restarts
            );
            return Ok(Some(Ending::HostLost));
        }
        self.bridge_restarts += 1;
        tracing::warn!("the bridge died ({}); starting it again", describe(status));
        self.table.restart(Role::Bridge)?;
        Ok(None)
    }

    /// The other hosts: their robots' fates.
    fn watch_remote(
        &mut self,
        recorder: &mut Recorder,
        plant_ended: bool,
    ) -> Result<(), SupervisorError> {
        let Some(r) = self.remote.as_mut() else {
            return Ok(());
        };
        for (host, status) in r.poll() {
            let crate::hosts::net::AgentStatus::RobotExited {
                robot,
                success,
                finished,
                status,
            } = status
            else {
                continue;
            };
            if !success {
                self.node.drain(recorder)?;
                tracing::warn!(
                    "robot_proc {robot} on host {host} died ({status}) near tick {}",
                    recorder.rows()
                );
                self.deaths.push((robot, status));
                recorder.robot_died(robot).map_err(DrainError::Record)?;
            }
            // a robot that ended before its last tick (died, or stopped) is not
            // waited for any more
            if !finished && !plant_ended {
                self.node.robot_gone(robot)?;
            }
        }
        Ok(())
    }

    /// Whether every process is done (`everyone_gone`: every local process but the
    /// bridge had ended when this round began; across hosts, every host's part too).
    fn watch_end(&mut self, everyone_gone: bool) -> Option<Ending> {
        if !everyone_gone {
            return None;
        }
        let Some(r) = self.remote.as_ref() else {
            return Some(Ending::Completed);
        };
        if r.all_done() {
            return Some(Ending::Completed);
        }
        // the plant is done: a robot elsewhere still waiting for a last state (it
        // missed it, cut off) is told to stop — control messages cross losslessly —
        // and given a little longer to say so
        if self.local_done.is_none() {
            let _ = self.node.stop_all();
        }
        let since = *self.local_done.get_or_insert_with(Instant::now);
        if since.elapsed() > REMOTE_FINISH {
            r.stop();
        }
        if since.elapsed() > REMOTE_FINISH + STOP_GRACE * 2 {
            tracing::error!(
                "a host did not report its part of the run over (its processes may still run there)"
            );
            return Some(Ending::HostLost);
        }
        None
    }

    /// Lockstep across hosts cannot go on without a host's robots: a host down, or no
    /// new row (a frame lost with a closed session), for [`HOST_LOST_LIMIT`] ends it.
    fn watch_hosts(&mut self, recorder: &Recorder) -> Option<Ending> {
        if self.scenario.placement.is_none() || self.opts.realtime {
            return None;
        }
        let lost = recorder.hosts_lost();
        if !lost.is_empty() {
            // the bridge said so: nothing to wait for
            tracing::error!(
                "frames of this lockstep run were lost in flight (host {}'s bridge); it can no longer be the run on one host, so it ends at tick {}",
                lost.join(", "),
                recorder.rows()
            );
            return Some(Ending::HostLost);
        }
        let down = recorder.hosts_down();
        let stalled = recorder.rows() > 0 && self.stall.quiet_for() > HOST_LOST_LIMIT;
        if down.is_empty() && !stalled {
            self.host_down_since = None;
            return None;
        }
        let since = *self.host_down_since.get_or_insert_with(Instant::now);
        if !stalled && since.elapsed() <= HOST_LOST_LIMIT {
            return None;
        }
        let what = if down.is_empty() {
            "no tick completed".to_owned()
        } else {
            format!("host {} unreachable", down.join(", "))
        };
        tracing::error!(
            "{what} for {HOST_LOST_LIMIT:?}; a lockstep run cannot go on without its robots, so it ends at tick {}",
            recorder.rows()
        );
        Some(Ending::HostLost)
    }

    /// No new row for the stall timeout: one line saying what the run waits for, again
    /// every stall timeout while it lasts, and one `stall` event per stall.
    fn watch_stall(&mut self, recorder: &mut Recorder) {
        let Some(first) = self.stall.due(recorder.rows()) else {
            return;
        };
        let (robot, what) = self.waiting_for(recorder);
        tracing::warn!(
            "no progress for {:.1} s at tick {}: {what}",
            self.stall.quiet_for().as_secs_f64(),
            recorder.rows()
        );
        if first {
            recorder.event(EventKind::Stall, robot);
        }
    }

    /// What the first unwritten row waits for, in words, and the robot to name in the
    /// event (0: the plant).
    fn waiting_for(&self, recorder: &Recorder) -> (u32, String) {
        let who = |id: u32| match self.table.get(Role::Robot(id)) {
            Some(p) => format!("robot {id} (pid {}, {})", p.pid(), p.state()),
            None if self.scenario.placement.is_some() => format!("robot {id} (on another host)"),
            None => format!("robot {id} (its process is gone)"),
        };
        let plant = match self.table.get(Role::Plant) {
            Some(p) => format!("the plant (pid {}, {})", p.pid(), p.state()),
            None => "the plant".to_owned(),
        };
        if let Some(robots) = recorder.waiting_for() {
            let first = robots.first().copied().unwrap_or(0);
            let names: Vec<String> = robots.into_iter().map(who).collect();
            return (first, format!("the record waits for {}", names.join(", ")));
        }
        let reported = recorder.reported_next();
        let waited: Vec<u32> = self
            .scenario
            .robot_ids()
            .into_iter()
            .filter(|id| !reported.contains(id))
            .filter(|&id| {
                self.table.get(Role::Robot(id)).is_some() || self.scenario.placement.is_some()
            })
            .collect();
        match waited.first() {
            Some(&first) => {
                let names: Vec<String> = waited.into_iter().map(who).collect();
                (first, format!("{plant} waits for {}", names.join(", ")))
            }
            None => (0, format!("{plant} has not finished the tick")),
        }
    }

    /// The plant waits at a barrier after tick k: every process is idle; take the
    /// telemetry of tick k, kill and start what the scenario says, release it.
    fn serve_barrier(&mut self, recorder: &mut Recorder) -> Result<(), SupervisorError> {
        let Some((k, kill, start)) = self.barriers.pop_front() else {
            return Ok(());
        };
        self.node.drain(recorder)?;
        for id in kill {
            self.table.kill(Role::Robot(id));
        }
        self.node.cleanup_dead_nodes();
        for id in start {
            self.table.restart(Role::Robot(id))?;
        }
        self.node.release(k)?;
        Ok(())
    }

    /// Ends the run as `ending` says: a run that did not complete tells every process
    /// (and every other host) to stop; every process is stopped with a grace and reaped;
    /// the last telemetry is taken.
    fn shutdown(&mut self, ending: Ending, recorder: &mut Recorder) -> Result<(), SupervisorError> {
        self.heartbeat.beat("stopping the processes");
        self.progress.finish();
        if ending != Ending::Completed {
            let _ = self.node.stop_all();
            if let Some(r) = self.remote.as_ref() {
                r.stop();
            }
        }
        self.node.drain(recorder)?;
        self.table.stop_all(STOP_GRACE);
        self.node.drain(recorder)?;
        Ok(())
    }
}

/// Whether a process that ended as `status` says (`None`: it has not) failed with fewer
/// than `ticks` rows recorded.
fn failed_early(status: Option<ExitStatus>, rows: u64, ticks: u64) -> bool {
    status.is_some_and(|s| !s.success()) && rows < ticks
}

/// How a child ended, in words.
fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(3), _) => "exit status 3: stopped by a signal or a stop request".to_owned(),
        (_, Some(sig)) => match nix::sys::signal::Signal::try_from(sig) {
            Ok(s) => format!("killed by {s}"),
            Err(_) => format!("killed by signal {sig}"),
        },
        _ => status.to_string(),
    }
}

/// When the run last made progress, and when a stall was last reported.
struct StallWatch {
    timeout: Duration,
    rows: u64,
    since: Instant,
    reported: Option<Instant>,
}

impl StallWatch {
    fn new(timeout: Duration) -> Self {
        Self {
            timeout,
            rows: 0,
            since: Instant::now(),
            reported: None,
        }
    }

    /// How long no new row has come.
    fn quiet_for(&self) -> Duration {
        self.since.elapsed()
    }

    /// With the rows so far: `Some(first)` when a stall is to be reported now (`first`:
    /// the first report of this stall), at most once a timeout.
    fn due(&mut self, rows: u64) -> Option<bool> {
        if rows != self.rows {
            self.rows = rows;
            self.since = Instant::now();
            self.reported = None;
            return None;
        }
        if self.since.elapsed() < self.timeout {
            return None;
        }
        match self.reported {
            Some(at) if at.elapsed() < self.timeout => None,
            previous => {
                self.reported = Some(Instant::now());
                Some(previous.is_none())
            }
        }
    }
}

/// The progress shown on stderr: a bar on a terminal, or `tick K of N` lines.
struct ProgressView {
    lines: bool,
    bar: Option<indicatif::ProgressBar>,
    total: u64,
    last: (Instant, u64),
}

impl ProgressView {
    fn new(progress: Progress, total: u64) -> Self {
        let terminal = progress == Progress::Auto && std::io::stderr().is_terminal();
        let bar = terminal.then(|| {
            let bar = indicatif::ProgressBar::new(total);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "  {bar:32.cyan/blue} {msg} · {elapsed_precise} wall",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        });
        Self {
            lines: progress == Progress::Lines,
            bar,
            total,
            last: (Instant::now(), 0),
        }
    }

    fn show(&mut self, recorder: &Recorder, dt: f64, realtime: bool) {
        let rows = recorder.rows();
        if (!self.lines && self.bar.is_none())
            || self.last.0.elapsed() < Duration::from_millis(100)
            || rows <= self.last.1
        {
            return;
        }
        match &self.bar {
            Some(bar) => {
                bar.set_position(rows);
                let t = rows as f64 * dt;
                bar.set_message(if realtime {
                    format!(
                        "{t:.1} s simulated · {} deadline misses",
                        recorder.deadline_misses()
                    )
                } else {
                    format!("{t:.1} s simulated")
                });
            }
            None => eprintln!("tick {rows} of {}", self.total),
        }
        self.last = (Instant::now(), rows);
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stall_is_reported_once_a_timeout_and_first_only_once() {
        let mut w = StallWatch::new(Duration::ZERO);
        assert_eq!(w.due(0), Some(true));
        // timeout zero: due again at once, but not the first any more
        assert_eq!(w.due(0), Some(false));
        // progress ends the stall
        assert_eq!(w.due(5), None);
        assert_eq!(w.due(5), Some(true));
    }

    #[test]
    fn a_slow_run_within_the_timeout_is_no_stall() {
        let mut w = StallWatch::new(Duration::from_secs(3600));
        for rows in [0, 0, 1, 1, 1, 2] {
            assert_eq!(w.due(rows), None);
        }
    }

    #[test]
    fn a_plant_that_failed_short_of_the_last_row_died_and_one_after_it_only_left() {
        use std::os::unix::process::ExitStatusExt;
        let (failed, killed, ok) = (
            ExitStatus::from_raw(1 << 8),
            ExitStatus::from_raw(9),
            ExitStatus::from_raw(0),
        );
        assert!(failed_early(Some(failed), 0, 100));
        assert!(failed_early(Some(killed), 99, 100));
        assert!(!failed_early(Some(failed), 100, 100), "every row is in");
        assert!(
            !failed_early(Some(ok), 0, 100),
            "a clean exit is the end's business"
        );
        assert!(!failed_early(None, 0, 100), "still running");
    }

    #[test]
    fn barriers_kill_after_the_tick_and_start_before_the_restart() {
        let mut s = crate::running::scenarios::load("kill-restart").unwrap();
        s.dt_s = 0.01;
        let b = barriers(&s);
        assert!(!b.is_empty());
        for (k, kill, start) in &b {
            for id in kill {
                assert!(s.events.iter().any(|e| matches!(e,
                    Event::Kill { t_s, robot } if robot == id && s.tick_of(*t_s) == *k)));
            }
            for id in start {
                assert!(s.events.iter().any(|e| matches!(e,
                    Event::Restart { t_s, robot } if robot == id && s.tick_of(*t_s) == k + 1)));
            }
        }
    }
}
