//! Launching, watching and cleaning up the processes of a run (SPEC §13, §14).
//!
//! The supervisor opens its telemetry ports first, writes the resolved scenario into the
//! run's folder, spawns `plant_proc` and one `robot_proc` per robot (found next to its
//! own executable), each in its own process group (so a terminal's Ctrl-C reaches only
//! the supervisor, which then stops the children in order) and with a death signal tied
//! to the supervisor. It drains telemetry while the run goes, reaps every child, and
//! removes every file of the run's prefix from `/dev/shm` and the iceoryx2 root folder.

use crate::node::{DrainError, SupervisorNode};
use crate::record::Recorder;
use shared_types::scenario::{Scenario, ScenarioError};
use shared_types::services::RunPrefix;
use shared_types::transport::IpcError;
use std::io::IsTerminal;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long children get to stop after a STOP and SIGTERM before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(2);
/// How often the supervisor wakes to drain telemetry when nobody notifies it.
const DRAIN_PERIOD: Duration = Duration::from_millis(20);
/// Where iceoryx2 keeps its files besides `/dev/shm` (its default root).
const ICEORYX2_ROOT: &str = "/tmp/iceoryx2";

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
    /// A child ended with an error before the run was over (its own message is above).
    #[error("{name} failed ({status}); the run is aborted")]
    ChildFailed {
        /// Which child.
        name: String,
        /// How it ended.
        status: String,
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
}

/// A finished multi-process run.
#[derive(Debug, Clone)]
pub struct Finished {
    /// How it ended.
    pub ending: Ending,
    /// The run's prefix.
    pub prefix: RunPrefix,
}

struct Proc {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
}

/// The processes of a run and the run's files; dropping it kills what still runs, reaps
/// it and removes the files, whatever path the supervisor leaves by.
struct Run {
    prefix: RunPrefix,
    dir: PathBuf,
    procs: Vec<Proc>,
}

impl Run {
    fn poll(&mut self) {
        for p in &mut self.procs {
            if p.status.is_none() {
                if let Ok(Some(s)) = p.child.try_wait() {
                    p.status = Some(s);
                }
            }
        }
    }

    fn all_exited(&self) -> bool {
        self.procs.iter().all(|p| p.status.is_some())
    }

    fn failed(&self) -> Option<&Proc> {
        self.procs
            .iter()
            .find(|p| p.status.is_some_and(|s| !s.success()))
    }

    fn signal_all(&self, signal: nix::sys::signal::Signal) {
        for p in &self.procs {
            if p.status.is_none() {
                let pid = nix::unistd::Pid::from_raw(p.child.id() as i32);
                let _ = nix::sys::signal::kill(pid, signal);
            }
        }
    }

    /// Waits up to `grace` for every child to exit on its own, then kills the rest;
    /// every child is reaped when this returns.
    fn stop(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        loop {
            self.poll();
            if self.all_exited() || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.signal_all(nix::sys::signal::Signal::SIGKILL);
        for p in &mut self.procs {
            if p.status.is_none() {
                p.status = p.child.wait().ok();
            }
        }
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        self.signal_all(nix::sys::signal::Signal::SIGTERM);
        self.stop(STOP_GRACE);
        remove_run_files(&self.prefix);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The directory group_proc's binary is in, where its siblings are.
fn sibling(name: &'static str) -> Result<PathBuf, SupervisorError> {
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

/// Removes every file and folder named with the run's prefix under `/dev/shm` and the
/// iceoryx2 root folder; returns how many it removed.
pub fn remove_run_files(prefix: &RunPrefix) -> usize {
    fn walk(dir: &Path, prefix: &str, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            let named = e.file_name().to_string_lossy().starts_with(prefix);
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            if named {
                let ok = if is_dir {
                    std::fs::remove_dir_all(&path)
                } else {
                    std::fs::remove_file(&path)
                };
                if ok.is_ok() {
                    *removed += 1;
                }
            } else if is_dir {
                walk(&path, prefix, removed);
            }
        }
    }
    let mut removed = 0;
    for root in ["/dev/shm", ICEORYX2_ROOT] {
        walk(Path::new(root), prefix.as_str(), &mut removed);
    }
    removed
}

/// Lists what is left of a run's prefix under `/dev/shm` and the iceoryx2 root folder.
pub fn run_files(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path);
            } else if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&path, prefix, out);
            }
        }
    }
    let mut out = Vec::new();
    for root in ["/dev/shm", ICEORYX2_ROOT] {
        walk(Path::new(root), prefix, &mut out);
    }
    out
}

/// Options of a multi-process run.
pub struct ProcessOptions {
    /// Set when the user asks to stop (Ctrl-C).
    pub interrupt: Arc<AtomicBool>,
    /// Report progress on stderr (when it is a terminal).
    pub progress: bool,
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
    let prefix = RunPrefix::unique();
    let dir = std::env::temp_dir().join(format!("formation-{prefix}"));
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| SupervisorError::Io { path, source }
    };
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let mut run = Run {
        prefix: prefix.clone(),
        dir: dir.clone(),
        procs: Vec::new(),
    };
    let scenario_file = dir.join("scenario.toml");
    std::fs::write(&scenario_file, scenario.to_toml()?).map_err(io(&scenario_file))?;

    let ids = scenario.robot_ids();
    let node = SupervisorNode::open(&prefix, &ids)?;
    let me = std::process::id().to_string();
    let common = [
        "--scenario".to_owned(),
        scenario_file.display().to_string(),
        "--prefix".to_owned(),
        prefix.to_string(),
        "--supervisor-pid".to_owned(),
        me,
    ];
    let mut launch =
        |name: String, bin: &Path, extra: Vec<String>| -> Result<(), SupervisorError> {
            let child = Command::new(bin)
                .args(&common)
                .args(extra)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .process_group(0)
                .spawn()
                .map_err(|source| SupervisorError::Spawn {
                    name: name.clone(),
                    source,
                })?;
            run.procs.push(Proc {
                name,
                child,
                status: None,
            });
            Ok(())
        };
    launch("plant_proc".to_owned(), &plant_bin, Vec::new())?;
    for &id in &ids {
        launch(
            format!("robot_proc {id}"),
            &robot_bin,
            vec!["--robot".to_owned(), id.to_string()],
        )?;
    }

    let total = scenario.ticks();
    let show = opts.progress && std::io::stderr().is_terminal();
    let mut last_progress = Instant::now();
    let ending = loop {
        node.drain(recorder)?;
        run.poll();
        if let Some(p) = run.failed() {
            let (name, status) = (p.name.clone(), format!("{:?}", p.status));
            return Err(SupervisorError::ChildFailed { name, status });
        }
        if run.all_exited() {
            break Ending::Completed;
        }
        if opts.interrupt.load(Ordering::SeqCst) {
            let _ = node.stop_all();
            run.signal_all(nix::sys::signal::Signal::SIGTERM);
            run.stop(STOP_GRACE);
            break Ending::Interrupted;
        }
        if show && last_progress.elapsed() > Duration::from_millis(500) {
            eprint!("\r  tick {} of {total}", recorder.rows());
            last_progress = Instant::now();
        }
        node.wait(DRAIN_PERIOD)?;
    };
    if show {
        eprint!("\r\x1b[2K");
    }
    node.drain(recorder)?;
    node.cleanup_dead_nodes();
    drop(node);
    drop(run);
    Ok(Finished { ending, prefix })
}
