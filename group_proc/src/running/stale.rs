//! What runs leave behind, and who may write where.
//!
//! * [`RunDir`] — a run's folder `temp_dir()/formation-<prefix>`, created fresh (mode
//!   0700, never through an existing path or link) with a `lock` file inside on which the
//!   supervisor holds an exclusive `flock` for the run's life. The kernel releases the
//!   lock when the process dies, however it dies, so "someone holds the lock" tells a
//!   live run from a dead one without trusting a pid.
//! * [`scan`] / [`clean`] — the leftovers of runs whose processes are all dead (a
//!   `kill -9` of every process at once, a supervisor killed while it started): their
//!   files in `/dev/shm` (the iceoryx2 root folder in it) and their run folders. `group_proc
//!   clean` removes them on demand, every multi-process `run` as it starts.
//! * [`OutLock`] — one run at a time in an `--out` folder, and a finished run's files
//!   replaced only with `--force`.
//!
//! A run is recognised by its prefix `fm_<pid>_<clock>_<count>_` (see
//! [`RunPrefix::unique`]), across hosts `<run>h<k>_` per host, which belong to the run.
//! It is left alone while any of these holds: its run folder's lock is held (or cannot
//! be probed: someone else's), the process that named it (the pid in the prefix) is
//! alive, a process with the run's `--prefix` or `--run` on its command line is alive
//! (a dead supervisor's children finish and clean up after themselves), or one of its
//! iceoryx2 nodes is alive (or cannot be probed). Only then are its dead nodes'
//! resources removed with iceoryx2's own cleanup, then every file named with its
//! prefix, then its run folders. Nothing that does not match these names is touched
//! (tests' `formation-test-*` folders, benchmarks' `formation-bench-*`, other programs').

use iceoryx2::prelude::*;
use nix::fcntl::{Flock, FlockArg, OFlag};
use shared_types::services::RunPrefix;
use shared_types::transport::{self, Ipc, SHM_ROOT};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{self, Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The name of the lock file in a run's folder.
pub const LOCK_FILE: &str = "lock";
/// Run folders are named `formation-<prefix>`.
pub(crate) const RUN_DIR_PREFIX: &str = "formation-";
/// The lock file of an `--out` folder.
pub const OUT_LOCK_FILE: &str = ".formation.lock";
/// The files that say an `--out` folder holds a run's results.
pub const RUN_OUTPUTS: [&str; 2] = ["timeseries.csv", "summary.json"];

/// The folder of run `prefix`: `temp_dir()/formation-<prefix>`.
pub fn run_dir_path(prefix: &RunPrefix) -> PathBuf {
    std::env::temp_dir().join(format!("{RUN_DIR_PREFIX}{prefix}"))
}

/// The folder the host agent keeps its run folders in, chosen as
/// [`private_root`] does it (without creating or checking it).
pub fn private_root_path() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        Some(xdg) if xdg.is_absolute() && private(&xdg).is_ok() => xdg.join("formation"),
        _ => std::env::temp_dir().join(format!("formation-agent-{}", nix::unistd::geteuid())),
    }
}

/// The host agent's own folder for its run folders, which nobody else can write:
/// `$XDG_RUNTIME_DIR/formation` when the session has a private runtime folder, else
/// `temp_dir()/formation-agent-<uid>`. Made (mode 0700) if missing; refused if what is
/// there is a symbolic link (never followed), not a folder, someone else's, or writable
/// by others — then the agent refuses its launches rather than write where someone else
/// could have put a link.
pub fn private_root() -> io::Result<PathBuf> {
    let root = private_root_path();
    match std::fs::DirBuilder::new().mode(0o700).create(&root) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e),
    }
    private(&root)?;
    Ok(root)
}

/// Whether `dir` is a folder of this user's (not a link to one) that only it can write
/// or enter: an error saying why not otherwise.
fn private(dir: &Path) -> io::Result<()> {
    match refusal_of_folder(dir, 0o077)? {
        None => Ok(()),
        Some(why) => Err(io::Error::new(
            io::ErrorKind::PermissionDenied,
            format!("{} {why}", dir.display()),
        )),
    }
}

/// Why `dir` is not a folder of this user's, not a link to one, whose mode grants other
/// users none of the bits `forbidden` (0o077: they may not even enter; 0o022: they may
/// not write) — None when it is.
pub(crate) fn refusal_of_folder(dir: &Path, forbidden: u32) -> io::Result<Option<String>> {
    let meta = std::fs::symlink_metadata(dir)?;
    Ok(if meta.file_type().is_symlink() {
        Some("is a symbolic link (not followed)".to_owned())
    } else if !meta.is_dir() {
        Some("is not a folder".to_owned())
    } else if meta.uid() != nix::unistd::geteuid().as_raw() {
        Some("belongs to another user".to_owned())
    } else if meta.mode() & forbidden != 0 {
        let (mode, allowed) = (meta.mode() & 0o777, 0o777 & !forbidden);
        Some(format!(
            "is open to other users (mode {mode:03o}; chmod it to at most {allowed:03o})"
        ))
    } else {
        None
    })
}

/// Opens `path` for a lock: created if `create_new` (and then it must not exist), never
/// through a symbolic link, mode 0600.
fn open_lock_file(path: &Path, create_new: bool, create: bool) -> io::Result<File> {
    let mut o = std::fs::OpenOptions::new();
    o.read(true)
        .mode(0o600)
        .custom_flags(OFlag::O_NOFOLLOW.bits() | OFlag::O_CLOEXEC.bits());
    if create_new {
        o.write(true).create_new(true);
    } else if create {
        o.write(true).create(true);
    }
    o.open(path)
}

/// The facts a lock file holds, written by its holder.
fn lock_text() -> String {
    let started = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!("pid {}\nstarted {started}\n", std::process::id())
}

/// The pid a lock file names, if it names one.
fn lock_pid(file: &mut File) -> Option<u32> {
    let mut text = String::new();
    file.read_to_string(&mut text).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("pid "))
        .and_then(|p| p.trim().parse().ok())
}

/// A run's folder, held for the run's life (see the module's doc). Dropping it removes
/// the folder, then releases the lock.
#[derive(Debug)]
pub struct RunDir {
    path: PathBuf,
    lock: Option<Flock<File>>,
}

impl RunDir {
    /// Creates the folder `path` (mode 0700) with its lock file and takes the lock. Fails
    /// if anything is at `path` already — a folder, a file or a symbolic link, which is
    /// not followed.
    pub fn create(path: &Path) -> io::Result<RunDir> {
        std::fs::DirBuilder::new().mode(0o700).create(path)?;
        // from here the folder is ours: a failure below removes it again
        let mut dir = RunDir {
            path: path.to_path_buf(),
            lock: None,
        };
        let file = open_lock_file(&path.join(LOCK_FILE), true, true)?;
        // blocking: nobody else holds this new file but a cleaner probing it, briefly
        let mut lock = Flock::lock(file, FlockArg::LockExclusive)
            .map_err(|(_, errno)| io::Error::from(errno))?;
        lock.write_all(lock_text().as_bytes())?;
        dir.lock = Some(lock);
        Ok(dir)
    }

    /// The folder of run `prefix` ([`run_dir_path`]), created as [`RunDir::create`] does.
    pub fn for_prefix(prefix: &RunPrefix) -> io::Result<RunDir> {
        RunDir::create(&run_dir_path(prefix))
    }

    /// Writes a new file `name` (mode 0600) in the folder: never over an existing
    /// file, never through a link. Returns its path.
    pub fn write_new(&self, name: &str, bytes: &[u8]) -> io::Result<PathBuf> {
        let file = self.path.join(name);
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .custom_flags(OFlag::O_NOFOLLOW.bits() | OFlag::O_CLOEXEC.bits())
            .open(&file)?
            .write_all(bytes)?;
        Ok(file)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Removes the folder while still holding its lock, then releases the lock.
    pub fn remove(&mut self) {
        if self.lock.is_some() || self.path.exists() {
            let _ = std::fs::remove_dir_all(&self.path);
        }
        self.lock = None;
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        self.remove();
    }
}

/// Whether the lock file in run folder `dir` is held by someone (or cannot be probed:
/// someone else's folder, say). A folder without a lock file is not held.
pub(crate) fn held(dir: &Path) -> bool {
    match open_lock_file(&dir.join(LOCK_FILE), false, false) {
        Ok(file) => match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
            Ok(_probe) => false,
            Err(_) => true,
        },
        Err(e) => e.kind() != io::ErrorKind::NotFound,
    }
}

/// Splits a file name that starts with a run prefix: (the run's prefix
/// `fm_<hex>_<hex>_<hex>_`, the full prefix — the run's with its host part `h<k>_`, if
/// any).
fn parse_prefix(name: &str) -> Option<(&str, &str)> {
    let b = name.as_bytes();
    let mut i = "fm_".len();
    if !name.starts_with("fm_") {
        return None;
    }
    for _ in 0..3 {
        let start = i;
        while i < b.len() && (b[i].is_ascii_digit() || (b'a'..=b'f').contains(&b[i])) {
            i += 1;
        }
        if i == start || i >= b.len() || b[i] != b'_' {
            return None;
        }
        i += 1;
    }
    let run = &name[..i];
    let mut j = i;
    if j < b.len() && b[j] == b'h' {
        j += 1;
        let start = j;
        while j < b.len() && b[j].is_ascii_digit() {
            j += 1;
        }
        if j > start && j < b.len() && b[j] == b'_' {
            return Some((run, &name[..=j]));
        }
    }
    Some((run, run))
}

/// The pid a run's prefix names (the process that named the run: its supervisor).
fn creator(run: &str) -> Option<u32> {
    let hex = run.strip_prefix("fm_")?.split('_').next()?;
    u32::from_str_radix(hex, 16).ok()
}

/// The values of `--prefix` and `--run` on the command lines of every live process.
pub(crate) fn prefixes_in_use() -> BTreeSet<String> {
    processes_with_prefixes()
        .into_iter()
        .map(|(_, p)| p)
        .collect()
}

/// Every live process with `--prefix` or `--run` on its command line, with the value.
pub(crate) fn processes_with_prefixes() -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in entries.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(bytes) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = bytes.split(|&c| c == 0).collect();
        let mut found = Vec::new();
        for w in args.windows(2) {
            if w[0] == b"--prefix" || w[0] == b"--run" {
                found.push(String::from_utf8_lossy(w[1]).into_owned());
            }
        }
        if !found.is_empty() && shared_types::child::process_lives(pid) {
            out.extend(found.into_iter().map(|p| (pid, p)));
        }
    }
    out
}

/// The iceoryx2 configuration of prefix `prefix`, if it is one.
fn config_of(prefix: &str) -> Option<Config> {
    transport::config(&RunPrefix::new(prefix).ok()?).ok()
}

/// Whether a node of iceoryx2 prefix `prefix` is alive, or cannot be told dead.
pub(crate) fn nodes_alive(prefix: &str) -> bool {
    let Some(config) = config_of(prefix) else {
        return false;
    };
    let mut alive = false;
    let _ = Node::<Ipc>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_) | NodeState::Inaccessible(_)) {
            alive = true;
        }
        CallbackProgression::Continue
    });
    alive
}

/// Removes the resources of every dead iceoryx2 node of prefix `prefix` with
/// iceoryx2's own cleanup.
pub(crate) fn remove_dead_nodes(prefix: &str) {
    let Some(config) = config_of(prefix) else {
        return;
    };
    // (iceoryx2 would wait for good on a segment a killed process never sized)
    transport::remove_unsized_segments(Path::new(SHM_ROOT), prefix, transport::UNSIZED_RECHECK);
    let _ = Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
}

/// Where leftovers are looked for.
#[derive(Debug, Clone)]
struct Roots {
    /// Folders whose entries (and, recursively, sub-folders' entries) are named with a
    /// prefix: `/dev/shm`, the iceoryx2 root.
    ipc: Vec<PathBuf>,
    /// The folders of the run folders: `temp_dir()` (supervisors') and the host
    /// agent's [`private_root`] where it exists.
    tmp: Vec<PathBuf>,
}

impl Roots {
    fn system() -> Self {
        Roots {
            ipc: vec![PathBuf::from(SHM_ROOT)],
            tmp: [std::env::temp_dir(), private_root_path()]
                .into_iter()
                .filter(|d| private(d).is_ok() || *d == std::env::temp_dir())
                .collect(),
        }
    }
}

/// What one run left: its full prefixes, its files and its run folders.
#[derive(Debug, Default, Clone)]
struct Found {
    prefixes: BTreeSet<String>,
    files: BTreeSet<PathBuf>,
    folders: BTreeSet<PathBuf>,
}

fn walk(dir: &Path, runs: &mut BTreeMap<String, Found>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if let Some((run, full)) = parse_prefix(&name) {
            let f = runs.entry(run.to_owned()).or_default();
            f.prefixes.insert(full.to_owned());
            f.files.insert(e.path());
        } else if e.file_type().is_ok_and(|t| t.is_dir()) {
            walk(&e.path(), runs);
        }
    }
}

fn collect(roots: &Roots) -> BTreeMap<String, Found> {
    let mut runs = BTreeMap::new();
    for root in &roots.ipc {
        walk(root, &mut runs);
    }
    for entries in roots.tmp.iter().filter_map(|d| std::fs::read_dir(d).ok()) {
        for e in entries.flatten() {
            let name = e.file_name();
            let name = name.to_string_lossy();
            let Some(rest) = name.strip_prefix(RUN_DIR_PREFIX) else {
                continue;
            };
            // exactly a run's prefix, nothing else (not formation-test-*, -bench-*)
            if let Some((run, full)) = parse_prefix(rest).filter(|(_, full)| *full == rest) {
                let f = runs.entry(run.to_owned()).or_default();
                f.prefixes.insert(full.to_owned());
                f.folders.insert(e.path());
            }
        }
    }
    runs
}

/// How many files and folders of the runs that process `pid` named (their prefix
/// carries it) are here now, wherever [`clean`] looks.
pub(crate) fn left_by(pid: u32) -> usize {
    collect(&Roots::system())
        .iter()
        .filter(|(run, _)| creator(run) == Some(pid))
        .map(|(_, found)| found.files.len() + found.folders.len())
        .sum()
}

/// The files, then the run folders, here of host part `prefix` (`<run>h<k>_`, a host's
/// part of a run across hosts) only, not of the run's other hosts' parts on this machine.
fn part_paths(roots: &Roots, prefix: &str) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let part = parse_prefix(prefix).filter(|(run, full)| full == &prefix && run != full);
    let Some(found) = part.and_then(|(run, _)| collect(roots).remove(run)) else {
        return (Vec::new(), Vec::new());
    };
    let of_part = |p: &PathBuf| {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default();
        let name = name.strip_prefix(RUN_DIR_PREFIX).unwrap_or(&name);
        parse_prefix(name).is_some_and(|(_, full)| full == prefix)
    };
    let only = |set: BTreeSet<PathBuf>| set.into_iter().filter(of_part).collect();
    (only(found.files), only(found.folders))
}

/// For the guard of a host agent that died (see [`super::guard`]): removes what host
/// part `prefix` left here once nothing holds it — its run folder's lock is free, no
/// process has the prefix on its command line, none of its iceoryx2 nodes lives. The
/// run's creator is not asked, as [`clean`] asks it: the pid in the prefix is the
/// supervisor's, on another host (or, in tests on one machine, alive until the run
/// ends). Returns how many paths it removed and how many are still there.
pub(crate) fn clean_part(prefix: &str) -> (usize, usize) {
    clean_part_in(&Roots::system(), prefix)
}

fn clean_part_in(roots: &Roots, prefix: &str) -> (usize, usize) {
    let (files, folders) = part_paths(roots, prefix);
    let there = files.len() + folders.len();
    if there == 0 {
        return (0, 0);
    }
    if held_here(&folders, prefix, &[prefix], &prefixes_in_use()) {
        return (0, there);
    }
    let paths: Vec<PathBuf> = files.into_iter().chain(folders).collect();
    let gone = remove(&[prefix], paths).len();
    (gone, there - gone)
}

/// Whether run `run` is alive (see the module's doc): its creator lives, or something
/// here holds it.
fn live(run: &str, found: &Found, in_use: &BTreeSet<String>) -> bool {
    let prefixes: Vec<&str> = found.prefixes.iter().map(String::as_str).collect();
    creator(run)
        .is_some_and(|pid| pid == std::process::id() || shared_types::child::process_lives(pid))
        || held_here(&found.folders, run, &prefixes, in_use)
}

/// Whether something on this machine holds what was named with `stem`: one of its run
/// `folders`' lock is held, a process has a prefix starting with `stem` on its command
/// line (`in_use`), or an iceoryx2 node of one of its `prefixes` lives.
fn held_here<'a>(
    folders: impl IntoIterator<Item = &'a PathBuf>,
    stem: &str,
    prefixes: &[&str],
    in_use: &BTreeSet<String>,
) -> bool {
    folders.into_iter().any(|d| held(d))
        || in_use.iter().any(|p| p.starts_with(stem))
        || prefixes.iter().any(|p| nodes_alive(p))
}

/// Removes a dead run's `paths` (of `prefixes`): iceoryx2's own clean-up of its dead
/// nodes first (it knows its resources), then whatever is left. Returns the paths that
/// are gone.
fn remove<S: AsRef<str>>(prefixes: &[S], paths: Vec<PathBuf>) -> Vec<PathBuf> {
    for p in prefixes {
        remove_dead_nodes(p.as_ref());
    }
    for p in &paths {
        transport::remove_path(p);
    }
    paths
        .into_iter()
        .filter(|p| std::fs::symlink_metadata(p).is_err())
        .collect()
}

/// The leftovers of one dead run.
#[derive(Debug, Clone)]
pub struct Stale {
    /// The run's prefix.
    pub run: String,
    /// Its files and folders in `/dev/shm` and the iceoryx2 root, then its run folders.
    pub paths: Vec<PathBuf>,
    /// What they take in memory or on disk, bytes.
    pub bytes: u64,
    prefixes: Vec<String>,
}

/// What a look for leftovers found.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    /// The runs whose processes are all dead, with what they left.
    pub stale: Vec<Stale>,
    /// How many runs with files here are alive (left alone).
    pub live: usize,
}

fn size(path: &Path) -> u64 {
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return 0;
    };
    if meta.is_dir() {
        std::fs::read_dir(path)
            .map(|entries| entries.flatten().map(|e| size(&e.path())).sum())
            .unwrap_or(0)
    } else {
        // what it takes in memory or on disk (shared-memory files are sparse)
        meta.blocks() * 512
    }
}

fn scan_in(roots: &Roots) -> Scan {
    let runs = collect(roots);
    let in_use = prefixes_in_use();
    let mut scan = Scan::default();
    for (run, found) in runs {
        if live(&run, &found, &in_use) {
            scan.live += 1;
            continue;
        }
        let paths: Vec<PathBuf> = found
            .files
            .iter()
            .chain(found.folders.iter())
            .cloned()
            .collect();
        scan.stale.push(Stale {
            bytes: paths.iter().map(|p| size(p)).sum(),
            run,
            paths,
            prefixes: found.prefixes.into_iter().collect(),
        });
    }
    scan
}

/// Finds the leftovers of every dead run on this machine; removes nothing.
pub fn scan() -> Scan {
    scan_in(&Roots::system())
}

/// What [`clean`] did.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Only looked.
    pub dry_run: bool,
    /// The dead runs whose leftovers were removed (or would be).
    pub runs: Vec<String>,
    /// Every path removed (or that would be).
    pub paths: Vec<PathBuf>,
    /// Their size, bytes.
    pub bytes: u64,
    /// Runs left alone because they are alive.
    pub live: usize,
    /// Of `paths`, the empty node folders nobody owns
    /// ([`transport::orphan_node_folders`]).
    pub orphan_folders: usize,
}

impl Report {
    /// One line: how much of how many runs, and how many live ones were left alone.
    pub fn total(&self) -> String {
        let live = match self.live {
            0 => String::new(),
            1 => "; 1 live run left alone".to_owned(),
            n => format!("; {n} live runs left alone"),
        };
        if self.paths.is_empty() {
            return format!("nothing to remove{live}");
        }
        let verb = if self.dry_run {
            "would remove"
        } else {
            "removed"
        };
        let orphans = match self.orphan_folders {
            0 => String::new(),
            1 => "1 empty iceoryx2 node folder of no run".to_owned(),
            n => format!("{n} empty iceoryx2 node folders of no run"),
        };
        if self.runs.is_empty() {
            return format!("{verb} {orphans}{live}");
        }
        let runs = match self.runs.len() {
            1 => "1 dead run".to_owned(),
            n => format!("{n} dead runs"),
        };
        let and = if orphans.is_empty() {
            String::new()
        } else {
            format!(", and {orphans}")
        };
        format!(
            "{verb} {} files and folders of {runs} ({:.1} MB){and}{live}",
            self.paths.len() - self.orphan_folders,
            self.bytes as f64 / 1e6,
        )
    }
}

fn clean_in(roots: &Roots, dry_run: bool) -> Report {
    let scan = scan_in(roots);
    let mut report = Report {
        dry_run,
        live: scan.live,
        ..Report::default()
    };
    for s in scan.stale {
        if dry_run {
            report.paths.extend(s.paths);
            report.bytes += s.bytes;
            report.runs.push(s.run);
            continue;
        }
        let gone = remove(&s.prefixes, s.paths);
        if !gone.is_empty() {
            report.bytes += s.bytes;
            report.paths.extend(gone);
            report.runs.push(s.run);
        }
    }
    // and the node folders that processes killed while iceoryx2 made their nodes left
    // (named by no run)
    for root in &roots.ipc {
        let nodes = root.join("iceoryx2").join("nodes");
        let age = transport::ORPHAN_NODE_FOLDER_AGE;
        let orphans = if dry_run {
            transport::orphan_node_folders(&nodes, age)
        } else {
            transport::remove_orphan_node_folders(&nodes, age)
        };
        report.orphan_folders += orphans.len();
        report.paths.extend(orphans);
    }
    report
}

/// Removes (with `dry_run`: only lists) the leftovers of every dead run on this
/// machine (see the module's doc).
pub fn clean(dry_run: bool) -> Report {
    clean_in(&Roots::system(), dry_run)
}

/// Why an `--out` folder cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum OutError {
    /// Another run writes into it now.
    #[error("{dir} is in use by another run (pid {pid}); wait for it to end or choose another --out", pid = pid.map_or_else(|| "unknown".to_owned(), |p| p.to_string()))]
    Busy {
        /// The folder.
        dir: String,
        /// The other run's process, if it said.
        pid: Option<u32>,
    },
    /// It holds a finished run's results.
    #[error("{dir} holds another run's results ({files}); pass --force to replace them, or choose another --out")]
    Used {
        /// The folder.
        dir: String,
        /// Which of the results.
        files: String,
    },
    /// The lock file could not be made or taken.
    #[error("cannot lock {path}: {source}")]
    Io {
        /// The lock file.
        path: String,
        /// The OS error.
        source: io::Error,
    },
}

/// One run's hold on an `--out` folder: an exclusive `flock` on its `.formation.lock`,
/// which names the run's pid. Dropping it removes the lock file, then releases it.
#[derive(Debug)]
pub struct OutLock {
    path: PathBuf,
    lock: Option<Flock<File>>,
}

impl OutLock {
    /// Takes folder `dir` (which exists) for this run: refused while another run holds
    /// it, or — unless `force` — while it holds a finished run's results; with `force`
    /// those results are removed.
    pub fn acquire(dir: &Path, force: bool) -> Result<OutLock, OutError> {
        let path = dir.join(OUT_LOCK_FILE);
        let io = |source| OutError::Io {
            path: path.display().to_string(),
            source,
        };
        // the holder removes the file as it leaves: a lock taken on a file that was
        // removed meanwhile is no lock, so look again
        let mut lock = loop {
            let file = open_lock_file(&path, false, true).map_err(io)?;
            match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
                Ok(lock) => {
                    let ours = lock.metadata().map_err(io)?;
                    let there = std::fs::symlink_metadata(&path);
                    if there.is_ok_and(|m| m.dev() == ours.dev() && m.ino() == ours.ino()) {
                        break lock;
                    }
                }
                Err((mut file, nix::errno::Errno::EWOULDBLOCK)) => {
                    return Err(OutError::Busy {
                        dir: dir.display().to_string(),
                        pid: lock_pid(&mut file),
                    })
                }
                Err((_, errno)) => return Err(io(errno.into())),
            }
        };
        let used: Vec<&str> = RUN_OUTPUTS
            .into_iter()
            .filter(|f| std::fs::symlink_metadata(dir.join(f)).is_ok())
            .collect();
        if !used.is_empty() {
            if !force {
                let _ = std::fs::remove_file(&path);
                return Err(OutError::Used {
                    dir: dir.display().to_string(),
                    files: used.join(", "),
                });
            }
            for f in used {
                let _ = std::fs::remove_file(dir.join(f));
            }
        }
        lock.set_len(0).map_err(io)?;
        lock.write_all(lock_text().as_bytes()).map_err(io)?;
        Ok(OutLock {
            path,
            lock: Some(lock),
        })
    }
}

impl Drop for OutLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
        self.lock = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clean_removes_the_node_folders_killed_processes_left_and_no_others() {
        let base = scratch("orphans");
        let nodes = base.join("iceoryx2").join("nodes");
        let aged = |id: &str| {
            let p = nodes.join(id);
            std::fs::create_dir_all(&p).unwrap();
            let past = std::time::SystemTime::now() - std::time::Duration::from_secs(10);
            File::open(&p).unwrap().set_modified(past).unwrap();
            p
        };
        let orphan = aged("1234");
        // a live run's node (this process's pid in its prefix) owns its folder
        let live_monitor = nodes.join(format!(
            "fm_{:x}_1_0_h1_5678.node_monitor",
            std::process::id()
        ));
        let owned = aged("5678");
        std::fs::write(&live_monitor, "").unwrap();
        // a dead run's node: its monitor goes with the run, and then its folder too
        let dead_monitor = nodes.join("fm_7fffffff_1_0_h1_4444.node_monitor");
        let dead = aged("4444");
        std::fs::write(&dead_monitor, "").unwrap();
        let fresh = nodes.join("9999");
        std::fs::create_dir(&fresh).unwrap();
        let roots = Roots {
            ipc: vec![base.clone()],
            tmp: vec![],
        };
        let look = clean_in(&roots, true);
        assert_eq!(look.paths, vec![dead_monitor.clone(), orphan.clone()]);
        assert_eq!(look.orphan_folders, 1);
        assert!(orphan.exists(), "a dry run removes nothing");
        let mut done = clean_in(&roots, false).paths;
        done.sort();
        assert_eq!(done, vec![orphan.clone(), dead.clone(), dead_monitor]);
        assert!(!orphan.exists() && !dead.exists());
        assert!(owned.exists(), "a live node's folder is kept");
        assert!(fresh.exists(), "a folder a node may be filling now is kept");
        std::fs::remove_file(&live_monitor).unwrap();
        std::fs::remove_dir(&owned).unwrap();
        File::open(&fresh)
            .unwrap()
            .set_modified(std::time::SystemTime::now() - std::time::Duration::from_secs(10))
            .unwrap();
        assert_eq!(
            clean_in(&roots, false).total(),
            "removed 1 empty iceoryx2 node folder of no run"
        );
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_dead_agents_part_is_removed_by_what_holds_it_whoever_named_the_run() {
        let base = scratch("part");
        let (shm, tmp) = (base.join("shm"), base.join("tmp"));
        for d in [&shm, &tmp] {
            std::fs::create_dir(d).unwrap();
        }
        // the run is named by a live process (this one, as a supervisor on one machine
        // with its agents in tests), its part h1 is the dead agent's, h0 another host's
        let run = format!("fm_{:x}_1_0_", std::process::id());
        let part = format!("{run}h1_");
        let ours = shm.join(format!("{part}iox2_x.data"));
        let theirs = shm.join(format!("{run}h0_iox2_x.data"));
        let folder = tmp.join(format!("{RUN_DIR_PREFIX}{part}"));
        std::fs::create_dir(&folder).unwrap();
        for f in [&ours, &theirs] {
            std::fs::write(f, "x").unwrap();
        }
        let lock = Flock::lock(
            File::create(folder.join(LOCK_FILE)).unwrap(),
            FlockArg::LockExclusiveNonblock,
        )
        .unwrap();
        let roots = Roots {
            ipc: vec![shm.clone()],
            tmp: vec![tmp.clone()],
        };
        // while the agent's lock is held, nothing goes
        assert_eq!(clean_part_in(&roots, &part), (0, 2));
        drop(lock);
        // the run's creator lives: the ordinary clean-up keeps all of it …
        assert!(clean_in(&roots, false).paths.is_empty());
        assert!(ours.exists() && folder.exists());
        // … the part's guard removes the part, and only the part
        assert_eq!(clean_part_in(&roots, &part), (2, 0));
        assert!(!ours.exists() && !folder.exists());
        assert!(theirs.exists(), "another host's part is not this agent's");
        // a prefix that is not a host's part names nothing to remove
        assert_eq!(clean_part_in(&roots, &run), (0, 0));
        assert!(theirs.exists());
        std::fs::remove_dir_all(&base).unwrap();
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "formation-test-stale-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::DirBuilder::new().mode(0o700).create(&dir).unwrap();
        dir
    }

    #[test]
    fn prefixes_are_recognised_with_their_host_part() {
        assert_eq!(
            parse_prefix("fm_1a_2b_0_iox2_abc"),
            Some(("fm_1a_2b_0_", "fm_1a_2b_0_"))
        );
        assert_eq!(
            parse_prefix("fm_1a_2b_0_h1_x"),
            Some(("fm_1a_2b_0_", "fm_1a_2b_0_h1_"))
        );
        assert_eq!(
            parse_prefix("fm_1a_2b_0_h1x"),
            Some(("fm_1a_2b_0_", "fm_1a_2b_0_"))
        );
        assert_eq!(parse_prefix("fm_1a_2b_"), None);
        assert_eq!(parse_prefix("fm_1g_2b_0_"), None);
        assert_eq!(parse_prefix("test-fm_1_2_3_"), None);
        assert_eq!(creator("fm_1a_2b_0_"), Some(0x1a));
    }

    #[test]
    fn a_planted_link_at_the_run_folder_is_not_followed() {
        let base = scratch("link");
        let target = base.join("target");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("keep"), "x").unwrap();
        let link = base.join("formation-fm_1_2_3_");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let err = RunDir::create(&link).expect_err("a link is not a fresh folder");
        assert_eq!(err.kind(), io::ErrorKind::AlreadyExists);
        // the link is still a link, its target untouched
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        let names: Vec<_> = std::fs::read_dir(&target)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("keep")]);
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn the_agents_root_must_be_a_private_folder_of_its_own_not_a_link_to_one() {
        let base = scratch("private");
        let own = base.join("own");
        std::fs::DirBuilder::new().mode(0o700).create(&own).unwrap();
        assert!(private(&own).is_ok());
        let link = base.join("link");
        std::os::unix::fs::symlink(&own, &link).unwrap();
        let err = private(&link).unwrap_err().to_string();
        assert!(err.contains("symbolic link"), "{err}");
        let open = base.join("open");
        std::fs::DirBuilder::new()
            .mode(0o755)
            .create(&open)
            .unwrap();
        let err = private(&open).unwrap_err().to_string();
        assert!(err.contains("open to other users"), "{err}");
        let file = base.join("file");
        std::fs::write(&file, "").unwrap();
        assert!(private(&file).is_err());
        // a new file in a run folder never goes through a link planted there
        let dir = RunDir::create(&own.join("formation-fm_1_2_3_")).unwrap();
        let target = base.join("target");
        std::os::unix::fs::symlink(&target, dir.path().join("scenario.toml")).unwrap();
        assert!(dir.write_new("scenario.toml", b"x").is_err());
        assert!(!target.exists());
        assert!(dir.write_new("other.toml", b"x").is_ok());
        drop(dir);
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_run_folder_is_private_locked_while_held_and_removed_on_drop() {
        let base = scratch("held");
        let path = base.join("formation-fm_1_2_3_");
        let dir = RunDir::create(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().mode() & 0o777;
        assert_eq!(mode, 0o700);
        assert!(held(&path), "the lock is held while the RunDir lives");
        assert!(
            RunDir::create(&path).is_err(),
            "an existing folder is refused"
        );
        let text = std::fs::read_to_string(path.join(LOCK_FILE)).unwrap();
        assert!(text.starts_with(&format!("pid {}\n", std::process::id())));
        drop(dir);
        assert!(!path.exists());
        assert!(!held(&path));
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn an_out_folder_takes_one_run_and_a_finished_one_needs_force() {
        let dir = scratch("out");
        let first = OutLock::acquire(&dir, false).unwrap();
        let busy = OutLock::acquire(&dir, true).unwrap_err();
        assert!(
            matches!(busy, OutError::Busy { pid: Some(p), .. } if p == std::process::id()),
            "{busy}"
        );
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
        drop(first);
        assert!(!dir.join(OUT_LOCK_FILE).exists());
        let used = OutLock::acquire(&dir, false).unwrap_err();
        assert!(matches!(used, OutError::Used { .. }), "{used}");
        assert!(
            dir.join("summary.json").exists(),
            "nothing removed without force"
        );
        let forced = OutLock::acquire(&dir, true).unwrap();
        assert!(!dir.join("summary.json").exists());
        drop(forced);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_dead_runs_are_stale() {
        let base = scratch("scan");
        let (shm, tmp) = (base.join("shm"), base.join("tmp"));
        std::fs::create_dir_all(shm.join("sub")).unwrap();
        std::fs::create_dir_all(&tmp).unwrap();
        // pid 0x7fffffff does not exist: a dead run; this process's pid: a live one
        let dead = "fm_7fffffff_1_0_";
        let mine = format!("fm_{:x}_1_0_", std::process::id());
        std::fs::write(shm.join(format!("{dead}a")), "1234").unwrap();
        std::fs::write(shm.join("sub").join(format!("{dead}h1_b")), "").unwrap();
        std::fs::write(shm.join(format!("{mine}a")), "").unwrap();
        std::fs::write(shm.join("unrelated"), "").unwrap();
        std::fs::create_dir(tmp.join(format!("formation-{dead}"))).unwrap();
        std::fs::create_dir(tmp.join(format!("formation-test-{dead}"))).unwrap();
        // a dead pid, but its folder is held: alive
        let held_run = "fm_7ffffffe_1_0_";
        let _held = RunDir::create(&tmp.join(format!("formation-{held_run}"))).unwrap();
        let roots = Roots {
            ipc: vec![shm.clone()],
            tmp: vec![tmp.clone()],
        };
        let look = clean_in(&roots, true);
        assert_eq!(look.runs, vec![dead.to_owned()]);
        assert_eq!(look.paths.len(), 3, "{:?}", look.paths);
        assert!(look.bytes >= 4, "{}", look.bytes);
        assert_eq!(look.live, 2);
        assert!(
            shm.join(format!("{dead}a")).exists(),
            "a dry run removes nothing"
        );
        let done = clean_in(&roots, false);
        assert_eq!(done.paths, look.paths);
        assert!(!shm.join(format!("{dead}a")).exists());
        assert!(!shm.join("sub").join(format!("{dead}h1_b")).exists());
        assert!(!tmp.join(format!("formation-{dead}")).exists());
        for kept in [
            shm.join(format!("{mine}a")),
            shm.join("unrelated"),
            tmp.join(format!("formation-test-{dead}")),
            tmp.join(format!("formation-{held_run}")),
        ] {
            assert!(kept.exists(), "{} removed", kept.display());
        }
        assert_eq!(
            clean_in(&roots, false).total(),
            "nothing to remove; 2 live runs left alone"
        );
        drop(_held);
        std::fs::remove_dir_all(&base).unwrap();
    }
}
