//! What every child process of a run does about its parent (SPEC §14).

/// Asks the kernel to send SIGTERM when the parent dies (PR_SET_PDEATHSIG), and exits at
/// once if the parent `supervisor_pid` is already gone (it may have died before the
/// request took effect). The death signal follows the parent *thread* that spawned us;
/// the supervisor spawns from its main thread, which lives for the whole run.
pub fn die_with_parent(supervisor_pid: Option<u32>) {
    let Some(pid) = supervisor_pid else {
        return;
    };
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM);
    if std::os::unix::process::parent_id() != pid {
        eprintln!("supervisor {pid} is gone before this process started; exiting");
        std::process::exit(1);
    }
}

/// Where a child process belongs: its run, its supervisor, the run's folder.
#[derive(Debug, Clone)]
pub struct RunContext {
    /// The run's prefix.
    pub prefix: crate::services::RunPrefix,
    /// The supervisor to outlive by no more than a wait timeout.
    pub supervisor_pid: Option<u32>,
    /// The supervisor's folder for the run (the scenario file's), removed by the last
    /// process out if the supervisor cannot.
    pub run_dir: Option<std::path::PathBuf>,
}

impl RunContext {
    /// Whether the supervisor is still our parent (always true without one).
    pub fn supervisor_alive(&self) -> bool {
        self.supervisor_pid
            .is_none_or(|pid| std::os::unix::process::parent_id() == pid)
    }
}
