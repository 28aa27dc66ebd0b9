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
//! A host agent starts one for each run it serves, and tells it the prefix of its host's
//! part of the run (`part <prefix>`): the agent's part is its alone to remove in the
//! same window, and the run's prefix names a supervisor on another host, so the guard
//! removes that part by what holds it here instead ([`stale::clean_part`]).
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

/// What a host agent writes before it starts a host's part of a run across hosts, with
/// the part's prefix and a newline: a part the guard removes too if the agent dies
/// ([`stale::clean_part`]).
const PART: &str = "part ";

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

    /// A host agent's guard: also remove host part `prefix` if the agent dies. The
    /// run's prefix names the supervisor on another host, whose life says nothing of
    /// this one's part (see [`stale::clean_part`]).
    pub fn watch_part(&mut self, prefix: &shared_types::services::RunPrefix) {
        let line = format!("{PART}{prefix}\n");
        let told = self
            .stdin
            .as_mut()
            .is_some_and(|stdin| stdin.write_all(line.as_bytes()).is_ok());
        if !told {
            tracing::warn!("the guard cannot be told of run part {prefix}");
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

/// The guard's side (`group_proc guard`): waits for its parent (the supervisor, or a
/// host agent) to dismiss it or die; after a death removes the dead run's files.
/// Returns the exit code (0: dismissed, or what was left is gone; 1: something was
/// still left at the end).
pub fn serve() -> u8 {
    let parent = nix::unistd::getppid().as_raw() as u32;
    if let Ok(name) = std::ffi::CString::new(PROCESS_NAME) {
        let _ = nix::sys::prctl::set_name(&name);
    }
    let mut said = Vec::new();
    let _ = std::io::stdin().lock().read_to_end(&mut said);
    if said.ends_with(DONE) {
        return 0;
    }
    let said = String::from_utf8_lossy(&said);
    let parts: Vec<&str> = said.lines().filter_map(|l| l.strip_prefix(PART)).collect();
    let who = if parts.is_empty() {
        "the supervisor"
    } else {
        "the host agent"
    };
    let started = Instant::now();
    let mut removed = 0;
    loop {
        removed += stale::clean(false).paths.len();
        let mut left = stale::left_by(parent);
        for part in &parts {
            let (gone, there) = stale::clean_part(part);
            removed += gone;
            left += there;
        }
        if left == 0 {
            if removed > 0 {
                tracing::info!(
                    "guard: {who} (pid {parent}) died before its run \
                     was cleaned up; removed {removed} files and folders it left"
                );
            }
            return 0;
        }
        if started.elapsed() > GIVE_UP {
            tracing::warn!(
                "guard: {who} (pid {parent}) died; {left} files of \
                 its run are still there after {GIVE_UP:?} (`group_proc clean` removes them \
                 once its processes are gone)"
            );
            return 1;
        }
        std::thread::sleep(LOOK_EVERY);
    }
}
