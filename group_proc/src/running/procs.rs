//! The processes of one host's part of a run: spawned in their own process group,
//! watched, stopped with a grace period, always reaped.
//!
//! The supervisor and the host agent keep their children in one [`ProcessTable`]:
//! whoever spawns, restarts or stops a process does it through the table, and dropping
//! the table stops and reaps whatever still runs, on every path out.

use shared_types::services::RunPrefix;
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How long children get to stop after a STOP and SIGTERM before they are killed.
pub const STOP_GRACE: Duration = Duration::from_secs(2);

/// Times a host's bridge is started again after dying within one run.
pub const BRIDGE_RESTARTS: u32 = 10;

/// A child could not be started.
#[derive(Debug, thiserror::Error)]
#[error("cannot start {name}: {source}")]
pub struct SpawnError {
    /// Which child.
    pub name: String,
    /// The OS error.
    pub source: std::io::Error,
}

/// What a child process is to its run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// `plant_proc`, the clock of a lockstep run.
    Plant,
    /// `robot_proc` for robot i.
    Robot(u32),
    /// `group_proc bridge`, this host's link to the others (stopped last: the other
    /// hosts' robots need it until they are done).
    Bridge,
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Plant => f.write_str("plant_proc"),
            Role::Robot(id) => write!(f, "robot_proc {id}"),
            Role::Bridge => f.write_str("bridge"),
        }
    }
}

/// A child process and, once reaped, how it ended.
pub struct Proc {
    child: Child,
    name: String,
    status: Option<ExitStatus>,
}

impl Proc {
    /// Starts `bin` with `args` in its own process group (a terminal's Ctrl-C reaches
    /// only its parent, which stops it in order), stdin and stdout closed.
    pub fn spawn(bin: &Path, name: &str, args: &[String]) -> Result<Proc, SpawnError> {
        let child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .process_group(0)
            .spawn()
            .map_err(|source| SpawnError {
                name: name.to_owned(),
                source,
            })?;
        tracing::debug!(pid = child.id(), "started {name}");
        Ok(Proc {
            child,
            name: name.to_owned(),
            status: None,
        })
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How it ended, once it has (reaps it).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            if let Ok(Some(s)) = self.child.try_wait() {
                tracing::debug!(pid = self.child.id(), "{} ended: {s}", self.name);
                self.status = Some(s);
            }
        }
        self.status
    }

    /// Sends `signal` unless it has been reaped.
    pub fn signal(&self, signal: nix::sys::signal::Signal) {
        if self.status.is_none() {
            let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
            let _ = nix::sys::signal::kill(pid, signal);
        }
    }

    /// SIGKILL, then reap (a killed child that is not reaped keeps its iceoryx2 node
    /// looking alive).
    pub fn kill(&mut self) {
        self.signal(nix::sys::signal::Signal::SIGKILL);
        if self.status.is_none() {
            self.status = self.child.wait().ok();
            tracing::debug!(pid = self.child.id(), "{} killed", self.name);
        }
    }

    /// What the kernel says the process is doing: running, sleeping, stopped, zombie…
    pub fn state(&self) -> &'static str {
        process_state(self.child.id())
    }
}

pub use shared_types::child::process_state;

/// The children of one host's part of a run, by role, and how to start each again.
pub struct ProcessTable {
    procs: BTreeMap<Role, Proc>,
    /// The binary and arguments each role was started with (for restarts).
    commands: BTreeMap<Role, (PathBuf, Vec<String>)>,
}

impl ProcessTable {
    /// An empty table.
    pub fn new() -> Self {
        Self {
            procs: BTreeMap::new(),
            commands: BTreeMap::new(),
        }
    }

    /// Starts `role` as `bin args`, remembering how for [`ProcessTable::restart`].
    pub fn spawn(&mut self, role: Role, bin: &Path, args: Vec<String>) -> Result<(), SpawnError> {
        let p = Proc::spawn(bin, &role.to_string(), &args)?;
        tracing::trace!(pid = p.pid(), "{role}: {}", args.join(" "));
        self.procs.insert(role, p);
        self.commands.insert(role, (bin.to_path_buf(), args));
        Ok(())
    }

    /// Starts `role` again as it was started first.
    pub fn restart(&mut self, role: Role) -> Result<(), SpawnError> {
        let (bin, args) = self
            .commands
            .get(&role)
            .cloned()
            .ok_or_else(|| SpawnError {
                name: role.to_string(),
                source: std::io::Error::other("never started"),
            })?;
        self.spawn(role, &bin, args)
    }

    /// The process of `role`, while it is in the table.
    pub fn get(&self, role: Role) -> Option<&Proc> {
        self.procs.get(&role)
    }

    /// Takes `role` out of the table (it has ended and was dealt with).
    pub fn remove(&mut self, role: Role) -> Option<Proc> {
        self.procs.remove(&role)
    }

    /// How `role` ended, if it has (reaps it).
    pub fn poll(&mut self, role: Role) -> Option<ExitStatus> {
        self.procs.get_mut(&role).and_then(Proc::poll)
    }

    /// The robots whose process ended, with how, in id order (reaped).
    pub fn ended_robots(&mut self) -> Vec<(u32, ExitStatus)> {
        self.procs
            .iter_mut()
            .filter_map(|(role, p)| match role {
                Role::Robot(id) => p.poll().map(|s| (*id, s)),
                _ => None,
            })
            .collect()
    }

    /// Whether a robot's process is still in the table.
    pub fn has_robots(&self) -> bool {
        self.procs.keys().any(|r| matches!(r, Role::Robot(_)))
    }

    /// Whether every process but the bridge has ended.
    pub fn all_exited(&mut self) -> bool {
        self.procs
            .iter_mut()
            .filter(|(role, _)| **role != Role::Bridge)
            .all(|(_, p)| p.poll().is_some())
    }

    /// SIGKILLs and reaps `role` (a scheduled kill at a barrier).
    pub fn kill(&mut self, role: Role) {
        if let Some(mut p) = self.procs.remove(&role) {
            p.kill();
        }
    }

    /// Stops every process: SIGTERM to all but the bridge, up to `grace` for them to
    /// exit, SIGKILL for the rest; then the same for the bridge. Every child is reaped
    /// when this returns.
    pub fn stop_all(&mut self, grace: Duration) {
        for last in [false, true] {
            let group = |role: &Role| (*role == Role::Bridge) == last;
            for (_, p) in self.procs.iter().filter(|(r, _)| group(r)) {
                p.signal(nix::sys::signal::Signal::SIGTERM);
            }
            let deadline = Instant::now() + grace;
            while Instant::now() < deadline
                && self
                    .procs
                    .iter_mut()
                    .filter(|(r, _)| group(r))
                    .any(|(_, p)| p.poll().is_none())
            {
                std::thread::sleep(Duration::from_millis(5));
            }
            for (_, p) in self.procs.iter_mut().filter(|(r, _)| group(r)) {
                p.kill();
            }
        }
    }
}

impl Default for ProcessTable {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for ProcessTable {
    fn drop(&mut self) {
        self.stop_all(STOP_GRACE);
    }
}

/// One host's part of a run: its processes, then its files — the run's iceoryx2 files
/// and its folder (fields drop in order, so every child is stopped and reaped before
/// the files go, on every path out). The supervisor and the host agent each keep one.
pub struct HostPart {
    /// The processes.
    pub table: ProcessTable,
    // (fields drop in order: the processes are gone before the services they opened,
    // and those before the run's files)
    _services: Option<crate::running::node::HeldServices>,
    _files: RunFiles,
}

impl HostPart {
    /// An empty part of run `prefix` whose folder is `dir`.
    pub fn new(prefix: RunPrefix, dir: crate::running::stale::RunDir) -> Self {
        Self {
            table: ProcessTable::new(),
            _services: None,
            _files: RunFiles { prefix, dir },
        }
    }

    /// The part holding `services` (the agent's: see [`crate::running::node::HeldServices`]).
    pub fn holding(mut self, services: crate::running::node::HeldServices) -> Self {
        self._services = Some(services);
        self
    }
}

struct RunFiles {
    prefix: RunPrefix,
    /// Created fresh and locked while the run lives (so a cleaner never takes it for a
    /// dead run's leftovers).
    dir: crate::running::stale::RunDir,
}

impl Drop for RunFiles {
    fn drop(&mut self) {
        shared_types::transport::remove_run_files(&self.prefix);
        self.dir.remove();
    }
}

/// The directory group_proc's binary is in, where its siblings are.
pub fn sibling_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> (PathBuf, Vec<String>) {
        (PathBuf::from("/bin/sh"), vec!["-c".into(), script.into()])
    }

    #[test]
    fn a_stopped_table_has_reaped_every_child() {
        let mut t = ProcessTable::new();
        let (bin, args) = sh("exec sleep 30");
        t.spawn(Role::Robot(1), &bin, args.clone()).unwrap();
        t.spawn(Role::Bridge, &bin, args).unwrap();
        let pids: Vec<u32> = [Role::Robot(1), Role::Bridge]
            .iter()
            .map(|r| t.get(*r).unwrap().pid())
            .collect();
        assert!(!t.all_exited());
        t.stop_all(Duration::from_millis(200));
        assert!(t.all_exited());
        for pid in pids {
            assert_eq!(process_state(pid), "gone", "pid {pid} not reaped");
        }
    }

    #[test]
    fn ended_robots_reports_each_exit_once_removed() {
        let mut t = ProcessTable::new();
        let (bin, args) = sh("exit 7");
        t.spawn(Role::Robot(2), &bin, args).unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        let ended = loop {
            let e = t.ended_robots();
            if !e.is_empty() || Instant::now() > deadline {
                break e;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(ended.len(), 1);
        assert_eq!(ended[0].0, 2);
        assert_eq!(ended[0].1.code(), Some(7));
        t.remove(Role::Robot(2));
        assert!(t.ended_robots().is_empty());
        // and it can be started again as it was
        t.restart(Role::Robot(2)).unwrap();
        assert!(t.get(Role::Robot(2)).is_some());
    }

    #[test]
    fn a_stopped_process_reads_as_stopped() {
        let mut p = Proc::spawn(Path::new("/bin/sleep"), "sleep", &["30".into()]).unwrap();
        p.signal(nix::sys::signal::Signal::SIGSTOP);
        let deadline = Instant::now() + Duration::from_secs(10);
        while p.state() != "stopped" && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(p.state(), "stopped");
        p.kill();
        assert_eq!(process_state(p.pid()), "gone");
    }
}
