//! The run's guard: a small process (`group_proc guard`) the supervisor starts before it
//! makes anything of a run, which removes the run's files if the supervisor dies before
//! it could.
//!
//! A supervisor killed while its children run is covered without it: they see their
//! parent gone, and the last to leave removes the run's files. But once they have left —
//! each saw the supervisor alive, so none removed anything — the files are the
//! supervisor's alone to remove, from its last tick's record to its exit (tens of
//! milliseconds, more on a loaded machine). Killed in that window, it would leave them to
//! the next run's clean-up. The guard closes the window: it reads its stdin, a pipe from
//! the supervisor, to the end. The supervisor writes `done` after its last file is gone;
//! an end without it means the supervisor died, and the guard removes what the dead
//! run left ([`stale::clean`], which leaves every run alone while any of its processes
//! lives), for at most [`GIVE_UP`].
//!
//! The guard's wait is a read on a pipe, which ends when the supervisor ends however it
//! ends, so it needs no timeout of its own. It runs in a process group of its own, so a
//! Ctrl-C at the terminal, which the supervisor answers by ending the run cleanly, does
//! not also end the guard. Its command line names no run, so it never makes a run look
//! alive to [`stale`].

use super::stale;
use std::io::{Read, Write};
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

/// The guard's process name (`/proc/<pid>/comm`), which tells it from the supervisor's
/// other children (all of them `robot_proc`, `plant_proc`, or `group_proc bridge`).
pub const PROCESS_NAME: &str = "fm_guard";

/// What the supervisor writes when the run's files are gone.
const DONE: &[u8] = b"done\n";

/// How long the guard tries to remove a dead supervisor's run before it gives up
/// (children still leaving are waited for; `group_proc clean` and the next run remove
/// what is left after this).
const GIVE_UP: Duration = Duration::from_secs(10);

/// How long the guard waits between two looks at what is left.
const LOOK_EVERY: Duration = Duration::from_millis(20);

/// How long a dismissed guard may take to exit before it is killed.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// The supervisor's side: the guard process, dismissed when dropped.
#[derive(Debug)]
pub struct Guard {
    child: Child,
    stdin: Option<ChildStdin>,
}

impl Guard {
    /// Starts the guard. A guard that cannot start is a warning: the run goes on, as
    /// safe as before (its leftovers are removed by `clean` and by the next run).
    pub fn start() -> Option<Self> {
        let exe = match std::env::current_exe() {
            Ok(exe) => exe,
            Err(e) => {
                tracing::warn!("no guard for this run (cannot find group_proc: {e})");
                return None;
            }
        };
        let spawned = Command::new(exe)
            .arg("guard")
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .process_group(0)
            .spawn();
        match spawned {
            Ok(mut child) => {
                let stdin = child.stdin.take();
                Some(Self { child, stdin })
            }
            Err(e) => {
                tracing::warn!("no guard for this run (cannot start it: {e})");
                None
            }
        }
    }
}

impl Drop for Guard {
    /// Tells the guard that the run's files are gone, then reaps it.
    fn drop(&mut self) {
        if let Some(mut stdin) = self.stdin.take() {
            // a guard that is gone already cannot be told (EPIPE): it is reaped below
            let _ = stdin.write_all(DONE);
        }
        let until = Instant::now() + EXIT_GRACE;
        while matches!(self.child.try_wait(), Ok(None)) {
            if Instant::now() > until {
                tracing::warn!("the run's guard did not exit: killed");
                let _ = self.child.kill();
                let _ = self.child.wait();
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// The guard's side (`group_proc guard`): waits for the supervisor, its parent, to
/// dismiss it or die; after a death removes the dead run's files. Returns the exit code
/// (0: dismissed, or what was left is gone; 1: something was still left at the end).
pub fn serve() -> u8 {
    let supervisor = nix::unistd::getppid().as_raw() as u32;
    if let Ok(name) = std::ffi::CString::new(PROCESS_NAME) {
        let _ = nix::sys::prctl::set_name(&name);
    }
    let mut said = Vec::new();
    let _ = std::io::stdin().lock().read_to_end(&mut said);
    if said.ends_with(DONE) {
        return 0;
    }
    let started = Instant::now();
    let mut removed = 0;
    loop {
        removed += stale::clean(false).paths.len();
        let left = stale::left_by(supervisor);
        if left == 0 {
            if removed > 0 {
                tracing::info!(
                    "guard: the supervisor (pid {supervisor}) died before its run \
                     was cleaned up; removed {removed} files and folders it left"
                );
            }
            return 0;
        }
        if started.elapsed() > GIVE_UP {
            tracing::warn!(
                "guard: the supervisor (pid {supervisor}) died; {left} files of \
                 its run are still there after {GIVE_UP:?} (`group_proc clean` removes them \
                 once its processes are gone)"
            );
            return 1;
        }
        std::thread::sleep(LOOK_EVERY);
    }
}
