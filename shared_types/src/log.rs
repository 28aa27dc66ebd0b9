//! The logs of every process of a run (`tracing`): one line per event on stderr and, with
//! a log folder, every event in the process's own file.
//!
//! * **stderr**, by default: the runtime's user-facing lines as they always were — the
//!   events at `info` and above of our own crates, each as `<process>: <message>`
//!   (`robot_proc 2: …`). With `-v` (`debug`) or `-vv` (`trace`), or when `RUST_LOG` is
//!   set, every line is written in full: UTC time, level, process, robot, pid, target,
//!   message and fields. `-q`: errors only.
//! * **the log file** `<dir>/<process>.log` (`robot_proc-2.log`, `bridge-b.log`, …):
//!   always in full and at least at `debug`; appended to (a restarted robot's process
//!   goes on in its predecessor's file), one `write` per event on an unbuffered file,
//!   so the file is complete whenever and however the process ends.
//! * **`RUST_LOG`** (`tracing` filter directives, e.g. `robot_proc=trace,zenoh=debug`)
//!   adds to both: a crate it names gets the level it gives; other crates' events
//!   (Zenoh's) appear only when it names them.
//!
//! The supervisor passes its verbosity and log folder to every child on the command line
//! ([`crate::child::ChildArgs`]); `RUST_LOG` reaches them through the environment.

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use tracing::{Event, Subscriber};
use tracing_subscriber::filter::EnvFilter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, MakeWriter};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::Layer;

/// The crates whose events are the runtime's own.
pub const OUR_CRATES: [&str; 4] = ["group_proc", "plant_proc", "robot_proc", "shared_types"];

/// How much a process says on stderr (`-q`, default, `-v`, `-vv`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, clap::ValueEnum)]
pub enum Verbosity {
    /// `-q`: errors only.
    Quiet,
    /// The user-facing lines (`info` and above), as `<process>: <message>`.
    #[default]
    Normal,
    /// `-v`: `debug` (every process's start and stop, what the supervisor does), in full.
    Verbose,
    /// `-vv`: `trace`, in full.
    Trace,
}

impl Verbosity {
    /// From the counts of `-v` and `-q` on a command line (`-q` wins).
    pub fn from_flags(verbose: u8, quiet: bool) -> Self {
        match (quiet, verbose) {
            (true, _) => Verbosity::Quiet,
            (false, 0) => Verbosity::Normal,
            (false, 1) => Verbosity::Verbose,
            (false, _) => Verbosity::Trace,
        }
    }

    /// The name a child's `--verbosity` takes.
    pub fn as_str(&self) -> &'static str {
        match self {
            Verbosity::Quiet => "quiet",
            Verbosity::Normal => "normal",
            Verbosity::Verbose => "verbose",
            Verbosity::Trace => "trace",
        }
    }

    /// The level of our crates' events on stderr.
    fn stderr_level(&self) -> &'static str {
        match self {
            Verbosity::Quiet => "error",
            Verbosity::Normal => "info",
            Verbosity::Verbose => "debug",
            Verbosity::Trace => "trace",
        }
    }

    /// The level of our crates' events in the log file: at least `debug`.
    fn file_level(&self) -> &'static str {
        match self {
            Verbosity::Trace => "trace",
            _ => "debug",
        }
    }
}

/// Who writes a log: the process, and the robot or host it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// `group_proc`, `plant_proc`, `robot_proc`, `bridge` or `host`.
    pub process: &'static str,
    /// The robot a `robot_proc` is.
    pub robot: Option<u32>,
    /// The host a bridge or host agent serves (a run across hosts).
    pub host: Option<String>,
}

impl Identity {
    /// A process that is neither a robot nor a host's.
    pub fn process(process: &'static str) -> Self {
        Identity {
            process,
            robot: None,
            host: None,
        }
    }

    /// Robot `robot`'s process.
    pub fn robot(robot: u32) -> Self {
        Identity {
            process: "robot_proc",
            robot: Some(robot),
            host: None,
        }
    }

    /// The bridge or host agent (`process`) of host `host`.
    pub fn of_host(process: &'static str, host: &str) -> Self {
        Identity {
            process,
            robot: None,
            host: Some(host.to_owned()),
        }
    }

    /// How a stderr line starts: `robot_proc 2`, `bridge b`, `group_proc host b`.
    pub fn label(&self) -> String {
        match (self.process, self.robot, &self.host) {
            (p, Some(id), _) => format!("{p} {id}"),
            ("host", None, Some(h)) => format!("group_proc host {h}"),
            (p, None, Some(h)) => format!("{p} {h}"),
            (p, None, None) => p.to_owned(),
        }
    }

    /// The log file's name: `robot_proc-2.log`, `bridge-b.log`, `group_proc.log`.
    pub fn file_name(&self) -> String {
        match (self.robot, &self.host) {
            (Some(id), _) => format!("{}-{id}.log", self.process),
            (None, Some(h)) => format!("{}-{h}.log", self.process),
            (None, None) => format!("{}.log", self.process),
        }
    }
}

/// The subfolder of `--out` that holds every process's log.
pub const LOG_DIR: &str = "logs";

/// The log folder of a run written into `out`.
pub fn dir_in(out: &Path) -> PathBuf {
    out.join(LOG_DIR)
}

/// A log that cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The log folder or file cannot be made or opened; check the folder's permissions.
    #[error("cannot open the log file {path}: {source}")]
    Open {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
}

/// This process's verbosity, once [`init`] ran (its children get the same).
static VERBOSITY: std::sync::OnceLock<Verbosity> = std::sync::OnceLock::new();

/// The verbosity [`init`] set ([`Verbosity::Normal`] before).
pub fn verbosity() -> Verbosity {
    VERBOSITY.get().copied().unwrap_or_default()
}

/// The file every event of this process is appended to, once one is open.
static FILE: Mutex<Option<std::fs::File>> = Mutex::new(None);

/// The [`MakeWriter`] of the file layer: writes to [`FILE`] while one is open.
struct FileSink;

/// One event's write into [`FILE`].
struct FileWrite<'a>(std::sync::MutexGuard<'a, Option<std::fs::File>>);

impl Write for FileWrite<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self.0.as_mut() {
            Some(f) => f.write(buf),
            None => Ok(buf.len()),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for FileSink {
    type Writer = FileWrite<'a>;

    fn make_writer(&'a self) -> Self::Writer {
        // a writer that panicked while holding the lock left a usable file
        FileWrite(FILE.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// Opens (appending, creating it and its folder) `dir/<identity's file name>` as this
/// process's log file, in place of any open one; returns its path.
pub fn open_file(dir: &Path, identity: &Identity) -> Result<PathBuf, LogError> {
    let path = dir.join(identity.file_name());
    let err = |source| LogError::Open {
        path: path.display().to_string(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(err)?;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(err)?;
    *FILE.lock().unwrap_or_else(|p| p.into_inner()) = Some(file);
    Ok(path)
}

/// Closes this process's log file: later events go to stderr only.
pub fn close_file() {
    *FILE.lock().unwrap_or_else(|p| p.into_inner()) = None;
}

/// How a line is written: the bare user-facing message, or in full.
#[derive(Debug, Clone)]
struct LineFormat {
    identity: Identity,
    label: String,
    full: bool,
    pid: u32,
}

/// Takes an event's `message` alone.
struct MessageOnly<'a, 'w>(&'a mut Writer<'w>, fmt::Result);

impl tracing::field::Visit for MessageOnly<'_, '_> {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn fmt::Debug) {
        if field.name() == "message" {
            self.1 = write!(self.0, "{value:?}");
        }
    }
}

impl<S, N> FormatEvent<S, N> for LineFormat
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        if !self.full {
            write!(writer, "{}: ", self.label)?;
            let mut visit = MessageOnly(&mut writer, Ok(()));
            event.record(&mut visit);
            visit.1?;
            return writeln!(writer);
        }
        SystemTime.format_time(&mut writer)?;
        let meta = event.metadata();
        write!(
            writer,
            " {:>5} process={}",
            meta.level(),
            self.identity.process
        )?;
        if let Some(id) = self.identity.robot {
            write!(writer, " robot={id}")?;
        }
        if let Some(h) = &self.identity.host {
            write!(writer, " host={h}")?;
        }
        write!(writer, " pid={} {}: ", self.pid, meta.target())?;
        ctx.field_format().format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}

/// The filter of one layer: our crates at `level`, plus `RUST_LOG`'s directives (which
/// win for the crates they name; a bare level in it applies to every crate).
fn filter(level: &str, rust_log: Option<&str>) -> EnvFilter {
    let extra: Vec<&str> = rust_log
        .map(|r| {
            r.split(',')
                .map(str::trim)
                .filter(|d| !d.is_empty())
                .collect()
        })
        .unwrap_or_default();
    let bare = extra.iter().any(|d| !d.contains('='));
    let named = |c: &str| {
        extra.iter().any(|d| {
            let target = d.split(['=', '[']).next().unwrap_or("");
            target == c || target.starts_with(&format!("{c}::"))
        })
    };
    let mut directives: Vec<String> = Vec::new();
    if !bare {
        directives.extend(
            OUR_CRATES
                .iter()
                .filter(|c| !named(c))
                .map(|c| format!("{c}={level}")),
        );
    }
    directives.extend(extra.iter().map(|d| (*d).to_owned()));
    EnvFilter::builder().parse_lossy(directives.join(","))
}

/// Sets up this process's logging: stderr at `verbosity`, and the log file in `dir`
/// when one is given (see the module's doc). Call once, first thing in `main`; a second
/// call changes nothing. Returns the log file's path.
pub fn init(
    identity: Identity,
    verbosity: Verbosity,
    dir: Option<&Path>,
) -> Result<Option<PathBuf>, LogError> {
    let _ = VERBOSITY.set(verbosity);
    let rust_log = std::env::var("RUST_LOG")
        .ok()
        .filter(|s| !s.trim().is_empty());
    let pid = std::process::id();
    let label = identity.label();
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .event_format(LineFormat {
            identity: identity.clone(),
            label: label.clone(),
            full: verbosity >= Verbosity::Verbose || rust_log.is_some(),
            pid,
        })
        .with_filter(filter(verbosity.stderr_level(), rust_log.as_deref()));
    let file = tracing_subscriber::fmt::layer()
        .with_writer(FileSink)
        .with_ansi(false)
        .event_format(LineFormat {
            identity: identity.clone(),
            label,
            full: true,
            pid,
        })
        .with_filter(filter(verbosity.file_level(), rust_log.as_deref()));
    let subscriber = tracing_subscriber::registry().with(stderr).with(file);
    let _ = tracing::subscriber::set_global_default(subscriber);
    dir.map(|d| open_file(d, &identity)).transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_map_to_verbosities_and_names_are_the_command_lines() {
        assert_eq!(Verbosity::from_flags(0, false), Verbosity::Normal);
        assert_eq!(Verbosity::from_flags(1, false), Verbosity::Verbose);
        assert_eq!(Verbosity::from_flags(3, false), Verbosity::Trace);
        assert_eq!(Verbosity::from_flags(2, true), Verbosity::Quiet);
        for v in [
            Verbosity::Quiet,
            Verbosity::Normal,
            Verbosity::Verbose,
            Verbosity::Trace,
        ] {
            let parsed = <Verbosity as clap::ValueEnum>::from_str(v.as_str(), false);
            assert_eq!(parsed, Ok(v));
        }
    }

    #[test]
    fn every_process_has_its_label_and_file() {
        assert_eq!(Identity::robot(2).label(), "robot_proc 2");
        assert_eq!(Identity::robot(2).file_name(), "robot_proc-2.log");
        assert_eq!(Identity::process("plant_proc").label(), "plant_proc");
        assert_eq!(Identity::of_host("bridge", "b").file_name(), "bridge-b.log");
        assert_eq!(Identity::of_host("bridge", "b").label(), "bridge b");
        assert_eq!(Identity::of_host("host", "b").label(), "group_proc host b");
    }

    #[test]
    fn rust_log_wins_for_the_crates_it_names_and_adds_others() {
        let f = filter("info", Some("robot_proc=trace,zenoh=debug")).to_string();
        assert!(f.contains("robot_proc=trace"), "{f}");
        assert!(!f.contains("robot_proc=info"), "{f}");
        assert!(f.contains("group_proc=info"), "{f}");
        assert!(f.contains("zenoh=debug"), "{f}");
        let bare = filter("info", Some("debug")).to_string();
        assert!(!bare.contains("group_proc"), "{bare}");
        let none = filter("error", None).to_string();
        assert!(none.contains("plant_proc=error"), "{none}");
    }
}
