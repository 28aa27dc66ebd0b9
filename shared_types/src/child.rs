//! What every child process of a run does about its parent (model.md §14).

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

/// Asks the kernel to send SIGTERM when the parent dies (PR_SET_PDEATHSIG), and, if the
/// parent is already gone, raises SIGTERM itself: a run's child held that signal back
/// ([`hold_termination_signals`]) and gets it once it has joined the run, so it leaves
/// the way a stopped child does — removing what the run left, as the last one out —
/// instead of exiting with the run's files still there.
pub fn tie_to_parent(supervisor_pid: Option<u32>) {
    let Some(pid) = supervisor_pid else {
        return;
    };
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM);
    if std::os::unix::process::parent_id() != pid {
        let _ = nix::sys::signal::raise(nix::sys::signal::Signal::SIGTERM);
    }
}

/// The signals that end a child cleanly once `Transport::join` handles them.
fn termination_signals() -> nix::sys::signal::SigSet {
    let mut set = nix::sys::signal::SigSet::empty();
    set.add(nix::sys::signal::Signal::SIGTERM);
    set.add(nix::sys::signal::Signal::SIGINT);
    set
}

/// Holds SIGTERM and SIGINT back (pending, not lost) until
/// [`release_termination_signals`]: a child told to stop in its first milliseconds —
/// before `Transport::join` installed the handler that turns the signal into a clean exit — would
/// otherwise die at once and leave its files behind.
pub fn hold_termination_signals() {
    let _ = termination_signals().thread_block();
}

/// Lets SIGTERM and SIGINT through again (one that came meanwhile is delivered now).
pub fn release_termination_signals() {
    let _ = termination_signals().thread_unblock();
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
    /// How to wait for messages.
    pub waiter: crate::transport::Waiter,
    /// Real-time mode: the plant runs on the wall clock.
    pub realtime: bool,
    /// In a run across hosts (`[placement]`): the host this process runs on.
    pub host: Option<String>,
}

impl RunContext {
    /// Whether the plant runs on this process's host (always, without a placement).
    pub fn plant_here(&self, scenario: &crate::scenario::Scenario) -> bool {
        match (&scenario.placement, &self.host) {
            (Some(p), Some(h)) => p.first().name == *h,
            _ => true,
        }
    }

    /// Whether the supervisor is still our parent (always true without one).
    pub fn supervisor_alive(&self) -> bool {
        self.supervisor_pid
            .is_none_or(|pid| std::os::unix::process::parent_id() == pid)
    }
}

/// The state of process `pid` as /proc/PID/stat has it, in words ("gone" when there
/// is no such process).
pub fn process_state(pid: u32) -> &'static str {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // pid (comm) state …: comm may hold spaces and parentheses, the state follows the last ')'
    let state = stat
        .rfind(')')
        .and_then(|i| stat[i + 1..].split_whitespace().next());
    match state {
        Some("R") => "running",
        Some("S") => "sleeping",
        Some("D") => "in uninterruptible sleep",
        Some("T") | Some("t") => "stopped",
        Some("Z") => "zombie",
        Some("X") | Some("x") => "dead",
        Some(_) => "in another state",
        None => "gone",
    }
}

/// Whether process `pid` lives: it exists and its main thread is neither a zombie nor
/// dead (being reaped). A process in either state has let go of everything it held
/// but its pid, so nothing of a run is kept alive by it.
pub fn process_lives(pid: u32) -> bool {
    !matches!(process_state(pid), "zombie" | "dead" | "gone")
}

/// An error and its causes for a person, each said once: our messages already name
/// their cause ("cannot read x.toml: No such file or directory"), and printing the
/// whole chain would say it twice.
pub fn explain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let said = c.to_string();
        if !text.contains(&said) {
            text = format!("{text}: {said}");
        }
        cause = c.source();
    }
    text
}

/// The command line every child process of a run takes from the supervisor.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ChildArgs {
    /// The resolved scenario file the supervisor wrote for this run.
    #[arg(long)]
    pub scenario: std::path::PathBuf,
    /// The run's service prefix.
    #[arg(long)]
    pub prefix: String,
    /// Exit when this process (the supervisor) is no longer our parent.
    #[arg(long)]
    pub supervisor_pid: Option<u32>,
    /// How to wait for messages.
    #[arg(long, value_enum, default_value_t = crate::transport::WaitStrategy::Block)]
    pub wait: crate::transport::WaitStrategy,
    /// Spin budget of spin-then-block, µs.
    #[arg(long, default_value_t = 30)]
    pub spin_us: u64,
    /// Real-time mode: the plant runs on the wall clock.
    #[arg(long)]
    pub realtime: bool,
    /// In a run across hosts: the name of this process's host in the scenario's
    /// `[placement]`.
    #[arg(long)]
    pub host: Option<String>,
    /// How much to say on stderr: quiet, normal, verbose, trace (the supervisor's `-q`,
    /// default, `-v`, `-vv`).
    #[arg(long, value_enum, default_value_t = crate::log::Verbosity::Normal)]
    pub verbosity: crate::log::Verbosity,
    /// The folder of the run's log files (`--out DIR`'s `logs/`); without it this process
    /// logs to stderr only.
    #[arg(long)]
    pub log_dir: Option<std::path::PathBuf>,
}

/// A child's command line that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ChildError {
    /// The scenario file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The scenario file is not valid.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The prefix is not valid.
    #[error(transparent)]
    Prefix(#[from] crate::services::InvalidPrefix),
    /// `--host` names no host of the placement, or the scenario has none.
    #[error("--host {0:?}: the scenario's [placement] has no such host")]
    Host(String),
}

impl ChildArgs {
    /// The command line that parses back into these arguments: what a parent (the
    /// supervisor, a host agent) passes to the children it starts.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--scenario".to_owned(),
            self.scenario.display().to_string(),
            "--prefix".to_owned(),
            self.prefix.clone(),
        ];
        if let Some(pid) = self.supervisor_pid {
            a.extend(["--supervisor-pid".to_owned(), pid.to_string()]);
        }
        a.extend([
            "--wait".to_owned(),
            self.wait.as_str().to_owned(),
            "--spin-us".to_owned(),
            self.spin_us.to_string(),
        ]);
        if self.realtime {
            a.push("--realtime".to_owned());
        }
        if let Some(h) = &self.host {
            a.extend(["--host".to_owned(), h.clone()]);
        }
        a.extend(["--verbosity".to_owned(), self.verbosity.as_str().to_owned()]);
        if let Some(d) = &self.log_dir {
            a.extend(["--log-dir".to_owned(), d.display().to_string()]);
        }
        a
    }

    /// Starts this process's log ([`crate::log::init`]) as `identity`, at the
    /// verbosity and into the log folder this command line gives. A log that cannot be
    /// set up is a warning; the process goes on without its file.
    pub fn init_log(&self, identity: crate::log::Identity) {
        if let Err(e) = crate::log::init(identity, self.verbosity, self.log_dir.as_deref()) {
            tracing::warn!("{e}");
        }
    }

    /// Ties this process to its supervisor ([`tie_to_parent`]), holds the termination
    /// signals until the process has joined the run ([`hold_termination_signals`]),
    /// reads the scenario and builds the run context.
    pub fn load(&self) -> Result<(crate::scenario::Scenario, RunContext), ChildError> {
        // (released by `Transport::join` once it handles them)
        hold_termination_signals();
        tie_to_parent(self.supervisor_pid);
        let path = self.scenario.display().to_string();
        let text = std::fs::read_to_string(&self.scenario).map_err(|source| ChildError::Read {
            path: path.clone(),
            source,
        })?;
        let scenario = crate::scenario::Scenario::from_toml(&text, &path)?;
        let ctx = RunContext {
            prefix: crate::services::RunPrefix::new(&self.prefix)?,
            supervisor_pid: self.supervisor_pid,
            run_dir: self.scenario.parent().map(std::path::Path::to_path_buf),
            waiter: crate::transport::Waiter {
                strategy: self.wait,
                spin: std::time::Duration::from_micros(self.spin_us),
            },
            realtime: self.realtime,
            host: self.host.clone(),
        };
        if let Some(h) = &self.host {
            if scenario
                .placement
                .as_ref()
                .and_then(|p| p.index_of(h))
                .is_none()
            {
                return Err(ChildError::Host(h.clone()));
            }
        }
        Ok((scenario, ctx))
    }
}

/// How a child process's run ended (its exit code: 0, or 3 for a stop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// It ran every tick of the scenario.
    Finished,
    /// The supervisor asked it to stop, or a signal did.
    Stopped,
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Outcome::Finished => "finished (exit 0)",
            Outcome::Stopped => "stopped (exit 3)",
        })
    }
}

impl Outcome {
    /// The exit code the supervisor reads: 0 for a finished run, 3 for a stop.
    pub fn exit_code(&self) -> std::process::ExitCode {
        match self {
            Outcome::Finished => std::process::ExitCode::SUCCESS,
            Outcome::Stopped => std::process::ExitCode::from(3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_lives_until_it_exits_not_until_it_is_reaped() {
        assert!(process_lives(std::process::id()));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        // exited and not yet reaped: a zombie, which holds nothing of a run
        let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while process_state(pid) != "zombie" {
            assert!(std::time::Instant::now() < until, "{pid} never exited");
            std::thread::yield_now();
        }
        assert!(!process_lives(pid));
        child.wait().unwrap();
        assert_eq!(process_state(pid), "gone");
        assert!(!process_lives(pid));
    }

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let read = ChildError::Read {
            path: "x.toml".into(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        let text = explain(&read);
        assert_eq!(text.matches("not found").count(), 1, "{text}");
        assert!(text.starts_with("cannot read x.toml"), "{text}");
    }
    use clap::Parser;

    #[derive(Parser)]
    struct Wrapper {
        #[command(flatten)]
        child: ChildArgs,
    }

    #[test]
    fn a_childs_command_line_parses_back_into_its_arguments() {
        for (pid, realtime, host) in [(None, false, None), (Some(42), true, Some("b"))] {
            let args = ChildArgs {
                scenario: "/tmp/formation-x/scenario.toml".into(),
                prefix: "fm_1_2_3_".into(),
                supervisor_pid: pid,
                wait: crate::transport::WaitStrategy::SpinThenBlock,
                spin_us: 17,
                realtime,
                host: host.map(str::to_owned),
                verbosity: crate::log::Verbosity::Verbose,
                log_dir: pid.map(|_| "/tmp/out/logs".into()),
            };
            let line = std::iter::once("robot_proc".to_owned()).chain(args.to_args());
            let back = Wrapper::try_parse_from(line).unwrap().child;
            assert_eq!(back, args);
        }
    }
}
