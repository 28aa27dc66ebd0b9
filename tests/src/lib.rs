//! Helpers shared by the integration tests: the real binaries, per-test folders, and
//! what a run leaves behind (processes, shared-memory files).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::OnceLock;

/// The folder holding the workspace's binaries of the profile these tests were built
/// with. The binaries are built once per test run: `cargo test` builds only this
/// package's targets. The build selects what the README's test command selects (every
/// member's binaries and tests), so its features resolve the same (dev-dependencies
/// add features to shared crates, zenoh's among them) and it reuses what that command
/// compiled: after `cargo test --workspace --release` it links three binaries, where
/// `-p group_proc -p robot_proc -p plant_proc` alone rebuilt zenoh (3.7 min in CI).
/// It also runs without the variables cargo set for this test process (see
/// `set_by_cargo_for_a_test`): build scripts that watch them (ring's watches
/// `CARGO_PKG_NAME`, `CARGO_MANIFEST_DIR`, `OUT_DIR`) would rerun, and ring's rebuild
/// takes rustls, zenoh and group_proc with it. The price falls on other selections:
/// after `cargo test -p integration` alone, the first test also builds every member's
/// tests, with the workspace's features (zenoh's stack once more, a few minutes).
pub fn bin_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let exe = std::env::current_exe().expect("test executable path");
        // target/<profile>/deps/integration-<hash>
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile>")
            .to_path_buf();
        let target_dir = profile_dir.parent().expect("target").to_path_buf();
        let profile = profile_dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("debug");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "--quiet", "--workspace", "--bins", "--tests"])
            .arg("--target-dir")
            .arg(&target_dir)
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        for (name, _) in std::env::vars_os() {
            if name.to_str().is_some_and(set_by_cargo_for_a_test) {
                cmd.env_remove(name);
            }
        }
        if profile == "release" {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "building the binaries failed");
        profile_dir
    })
}

/// Whether `name` is one of the variables cargo sets for the crate it runs (its
/// package's name, version and folders; `CARGO` itself, the cargo to call, stays).
fn set_by_cargo_for_a_test(name: &str) -> bool {
    [
        "CARGO_PKG_",
        "CARGO_MANIFEST_",
        "CARGO_BIN_",
        "CARGO_CRATE_NAME",
        "CARGO_PRIMARY_PACKAGE",
        "CARGO_TARGET_TMPDIR",
        "CARGO_RUSTC_CURRENT_DIR",
        "OUT_DIR",
    ]
    .iter()
    .any(|p| name.starts_with(p))
}

/// A `group_proc` command.
pub fn group_proc() -> Command {
    Command::new(bin_dir().join("group_proc"))
}

/// A test's own folder, removed when the test is done with it (kept, and named on
/// stderr, when the test fails: what a failed run wrote is the evidence).
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl TempDir {
    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TempDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            say(&format!("kept {} (the test failed)", self.0.display()));
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A fresh, empty folder for one test, removed when the returned guard goes.
pub fn temp_dir(name: &str) -> TempDir {
    static N: AtomicU32 = AtomicU32::new(0);
    let dir = std::env::temp_dir().join(format!(
        "formation-test-{name}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create test folder");
    TempDir(dir)
}

/// Writes `line` to the terminal even while the test harness captures the test's
/// output (it captures `print!` and `eprint!`, not the stderr handle itself).
pub fn say(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// Says that test `test` was skipped and why, where the person running the tests sees it.
pub fn skip(test: &str, why: &str) {
    say(&format!("SKIP {test}: {why}"));
}

/// A TCP port on 127.0.0.1 kept for one test: the socket that holds it is bound (with
/// SO_REUSEADDR) but never listens, so the kernel hands the port to nobody else — not
/// to an outgoing connection, not to another `bind` to port 0 — while a Zenoh listener
/// (which binds with SO_REUSEADDR too) can still take it. Released when dropped.
#[derive(Debug)]
pub struct Port {
    /// The port number.
    pub port: u16,
    _socket: socket2::Socket,
}

impl Port {
    /// A port of the OS's choice, held.
    pub fn reserve() -> Port {
        use socket2::{Domain, SockAddr, Socket, Type};
        let socket = Socket::new(Domain::IPV4, Type::STREAM, None).expect("a TCP socket");
        socket.set_reuse_address(true).expect("SO_REUSEADDR");
        let any = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
        socket.bind(&SockAddr::from(any)).expect("bind 127.0.0.1:0");
        let port = socket
            .local_addr()
            .ok()
            .and_then(|a| a.as_socket())
            .map(|a| a.port())
            .expect("the bound address");
        Port {
            port,
            _socket: socket,
        }
    }

    /// The port as a Zenoh TCP endpoint on 127.0.0.1.
    pub fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }
}

/// The live children of process `pid`: (pid, command name), from /proc.
pub fn children_of(pid: u32) -> Vec<(u32, String)> {
    children_named(pid, |comm| comm != GUARD_NAME)
}

/// The process name of a run's guard.
pub const GUARD_NAME: &str = group_proc::running::guard::PROCESS_NAME;

/// The guard the supervisor `pid` started for its run, if it is running.
pub fn guard_of(pid: u32) -> Option<u32> {
    children_named(pid, |comm| comm == GUARD_NAME)
        .first()
        .map(|c| c.0)
}

fn children_named(pid: u32, keep: impl Fn(&str) -> bool) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in entries.flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // pid (comm) state ppid ...; comm may contain spaces, so split at the last ')'
        let Some(close) = stat.rfind(')') else {
            continue;
        };
        let comm = stat[stat.find('(').map_or(0, |i| i + 1)..close].to_owned();
        let mut rest = stat[close + 1..].split_whitespace();
        let state = rest.next().unwrap_or("");
        let ppid: u32 = rest.next().and_then(|p| p.parse().ok()).unwrap_or(0);
        if ppid == pid && state != "Z" && keep(&comm) {
            out.push((child, comm));
        }
    }
    out.sort();
    out
}

/// Files a run with `prefix` left in /dev/shm or the iceoryx2 root folder.
pub fn leftover_files(prefix: &str) -> Vec<PathBuf> {
    shared_types::transport::run_files(prefix)
}

/// Runs `group_proc` with `args`, expects success, and parses the JSON it printed.
pub fn run_json<I, S>(args: I) -> serde_json::Value
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    succeeded(&group_proc().args(args).output().expect("run group_proc"))
}

/// Expects `out` (of `run --json`) to have succeeded, and parses its summary.
pub fn succeeded(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    summary(&out.stdout)
}

/// Parses a summary printed by `run --json`.
pub fn summary(stdout: &[u8]) -> serde_json::Value {
    serde_json::from_slice(stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}): {}",
            String::from_utf8_lossy(stdout)
        )
    })
}

/// Keeps every record of an in-process run, by tick.
#[derive(Default)]
pub struct Capture {
    /// The plant's record of every tick.
    pub plant: std::collections::BTreeMap<u64, shared_types::messages::PlantTelemetry>,
    /// Every robot's telemetry, by (tick, robot).
    pub robots: std::collections::BTreeMap<(u64, u32), shared_types::messages::RobotTelemetry>,
}

impl group_proc::running::record::TelemetrySink for Capture {
    fn plant(&mut self, t: &shared_types::messages::PlantTelemetry) -> std::io::Result<()> {
        self.plant.insert(t.head.tick, t.clone());
        Ok(())
    }
    fn robot(&mut self, t: &shared_types::messages::RobotTelemetry) -> std::io::Result<()> {
        self.robots.insert((t.head.tick, t.head.robot), t.clone());
        Ok(())
    }
}

/// Runs `scenario` in process and keeps everything.
pub fn capture(scenario: &shared_types::scenario::Scenario) -> Capture {
    let mut cap = Capture::default();
    group_proc::running::engine::run(scenario, None, &mut cap).expect("in-process run");
    cap
}

/// Writes an embedded scenario, renamed `name`, with `extra` TOML appended (events, say).
pub fn scenario_file(dir: &Path, base: &str, name: &str, extra: &str) -> PathBuf {
    let text = group_proc::running::scenarios::EMBEDDED
        .iter()
        .find(|e| e.name == base)
        .expect("embedded scenario")
        .text
        .replacen(
            &format!("name = \"{base}\""),
            &format!("name = \"{name}\""),
            1,
        );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{text}\n{extra}\n")).expect("write scenario");
    path
}

/// The command line of process `pid`.
pub fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            b.split(|&c| c == 0)
                .filter(|s| !s.is_empty())
                .map(|s| String::from_utf8_lossy(s).into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// The value after `flag` on process `pid`'s command line.
pub fn arg_of(pid: u32, flag: &str) -> Option<String> {
    let args = cmdline(pid);
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1).cloned())
}

/// Whether process `pid` exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            s.rfind(')')
                .is_some_and(|i| !s[i + 1..].trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

/// Waits until none of `pids` is alive; returns how long it took, or panics after
/// `deadline` naming the survivors.
pub fn wait_all_gone(pids: &[u32], deadline: std::time::Duration) -> std::time::Duration {
    let start = std::time::Instant::now();
    loop {
        let left: Vec<u32> = pids.iter().copied().filter(|&p| alive(p)).collect();
        if left.is_empty() {
            return start.elapsed();
        }
        assert!(
            start.elapsed() < deadline,
            "processes {left:?} still alive after {deadline:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Reads `from` (a child's stdout or stderr) line by line on a thread of its own; the
/// lines come on the receiver until `from` ends.
pub fn lines_of(from: impl std::io::Read + Send + 'static) -> std::sync::mpsc::Receiver<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(from).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Reads a child's stderr on a thread; `wait_for_tick(k)` blocks until the run reports
/// (with `--progress lines`) that it recorded tick k.
pub struct Progress {
    rx: std::sync::mpsc::Receiver<String>,
    /// Every line seen so far.
    pub lines: Vec<String>,
}

impl Progress {
    /// Starts reading `stderr`.
    pub fn new(stderr: std::process::ChildStderr) -> Self {
        Self {
            rx: lines_of(stderr),
            lines: Vec::new(),
        }
    }

    /// Blocks until a `tick K of N` line with K ≥ `tick` (panics after `deadline`).
    pub fn wait_for_tick(&mut self, tick: u64, deadline: std::time::Duration) -> u64 {
        let until = std::time::Instant::now() + deadline;
        loop {
            let left = until.saturating_duration_since(std::time::Instant::now());
            let line = self
                .rx
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("no progress to tick {tick}: {:?}", self.lines));
            let reached = line
                .strip_prefix("tick ")
                .and_then(|r| r.split(' ').next())
                .and_then(|k| k.parse::<u64>().ok());
            self.lines.push(line);
            if let Some(k) = reached.filter(|&k| k >= tick) {
                return k;
            }
        }
    }

    /// The next line, if one comes within `wait` (kept in `lines` too).
    pub fn next_line_within(&mut self, wait: std::time::Duration) -> Option<String> {
        let line = self.rx.recv_timeout(wait).ok()?;
        self.lines.push(line.clone());
        Some(line)
    }

    /// The rest of stderr, once the child is done.
    pub fn rest(mut self) -> Vec<String> {
        self.lines.extend(self.rx.iter());
        self.lines
    }
}

/// A Python interpreter that has the `mcap` package (PyPI), the independent reader the
/// recording tests check `run.mcap` with ([`python_venv`]: `target/py-mcap`).
pub fn python_with_mcap() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| python_venv("py-mcap", "mcap.reader", "mcap"))
}

/// A Python interpreter that has Python's Zenoh (`eclipse-zenoh` of the Zenoh version
/// the runtime uses), the foreign peer of the cross-host tests ([`python_venv`]:
/// `target/py-zenoh`).
pub fn python_with_zenoh() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| python_venv("py-zenoh", "zenoh", "eclipse-zenoh==1.10.2"))
}

/// The Python of virtual environment `name` in the target folder, made with `package`
/// (a pip requirement) once, and reused while `module` imports: the first test run
/// needs PyPI, later ones nothing.
fn python_venv(name: &str, module: &str, package: &str) -> PathBuf {
    let venv = bin_dir().parent().expect("the target folder").join(name);
    let python = venv.join("bin").join("python");
    let has_it = || {
        Command::new(&python)
            .args(["-c", &format!("import {module}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has_it() {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .expect("python3 (CPython with venv) is needed by the tests that use Python");
        assert!(made.success(), "python3 -m venv {} failed", venv.display());
        let installed = Command::new(venv.join("bin").join("pip"))
            .args(["install", "--quiet", "--disable-pip-version-check", package])
            .status()
            .expect("run pip");
        assert!(installed.success(), "pip install {package} failed");
        assert!(
            has_it(),
            "{module} does not import after pip install {package}"
        );
    }
    python
}
