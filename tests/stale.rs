//! What runs whose processes all died leave behind — removed by `group_proc clean` and
//! by every run as it starts, never a live run's — and one run at a time per `--out`.
//! Wall-clock bounds here are generous deadlines that fail clearly, not timings.

use integration::{
    alive, arg_of, children_of, group_proc, leftover_files, succeeded, temp_dir, wait_all_gone,
    Progress,
};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::Duration;

const DEADLINE: Duration = Duration::from_secs(60);

/// The tests that look at every leftover of the machine take turns (one's `clean` would
/// take the other's dead run).
static MACHINE: Mutex<()> = Mutex::new(());

fn machine() -> std::sync::MutexGuard<'static, ()> {
    MACHINE.lock().unwrap_or_else(|e| e.into_inner())
}

fn signal(pid: u32, sig: Signal) {
    kill(Pid::from_raw(pid as i32), sig).unwrap_or_else(|e| panic!("{sig} to {pid}: {e}"));
}

fn run_folder(prefix: &str) -> PathBuf {
    std::env::temp_dir().join(format!("formation-{prefix}"))
}

/// A long run with `--progress lines`, once it has reported a tick.
fn start<S: AsRef<std::ffi::OsStr>>(extra: &[S]) -> (Child, Progress) {
    let mut child = group_proc()
        .args(["run", "--json", "--progress", "lines"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start group_proc run");
    let mut progress = Progress::new(child.stderr.take().expect("stderr"));
    progress.wait_for_tick(1, DEADLINE);
    (child, progress)
}

/// What a dead run left: its files, its run folder, and a process that keeps it
/// looking alive (it has the run's `--prefix` on its command line, as a child of a dead
/// supervisor that is still finishing would) until it is let go.
struct DeadRun {
    prefix: String,
    files: Vec<PathBuf>,
    folder: PathBuf,
    guard: Child,
}

impl DeadRun {
    /// Starts a run and, once it has reported a tick, `kill -9`s the supervisor and
    /// every child of it at once, its guard too (which would otherwise remove what the
    /// run left as soon as the run looks dead: what `clean` is for is every process
    /// gone at once).
    fn leave() -> DeadRun {
        let (mut sup, _progress) = start(&["--until-s", "600"]);
        let kids: Vec<u32> = children_of(sup.id()).into_iter().map(|(p, _)| p).collect();
        assert_eq!(kids.len(), 4, "plant and three robots: {kids:?}");
        let guard_of_run = integration::guard_of(sup.id()).expect("the run's guard");
        let prefix = arg_of(kids[0], "--prefix").expect("children know the run's prefix");
        // before the kill, so that no other test's run start takes the leftovers first
        let guard = Command::new("sh")
            .args(["-c", "read line", "guard", "--prefix", &prefix])
            .stdin(Stdio::piped())
            .spawn()
            .expect("start the guard");
        for &pid in [sup.id(), guard_of_run].iter().chain(&kids) {
            signal(pid, Signal::SIGKILL);
        }
        sup.wait().unwrap();
        wait_all_gone(&kids, DEADLINE);
        wait_all_gone(&[guard_of_run], DEADLINE);
        let files = leftover_files(&prefix);
        let folder = run_folder(&prefix);
        assert!(!files.is_empty(), "kill -9 of the whole run left no files");
        assert!(
            folder.is_dir(),
            "kill -9 of the whole run left no run folder"
        );
        DeadRun {
            prefix,
            files,
            folder,
            guard,
        }
    }

    /// Every path it left, as `clean` names them.
    fn paths(&self) -> Vec<PathBuf> {
        let mut all = self.files.clone();
        all.push(self.folder.clone());
        all
    }

    /// Ends the guard: from now on no process of the run is alive.
    fn let_go(&mut self) {
        drop(self.guard.stdin.take());
        self.guard.wait().unwrap();
    }

    fn untouched(&self) -> bool {
        leftover_files(&self.prefix) == self.files && self.folder.is_dir()
    }

    fn gone(&self) -> bool {
        leftover_files(&self.prefix).is_empty() && !self.folder.exists()
    }
}

fn clean(dry_run: bool) -> String {
    let mut cmd = group_proc();
    cmd.arg("clean");
    if dry_run {
        cmd.arg("--dry-run");
    }
    let out = cmd.output().expect("run group_proc clean");
    assert!(out.status.success(), "{out:?}");
    String::from_utf8(out.stdout).expect("utf-8")
}

fn csv(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("timeseries.csv")).expect("timeseries.csv")
}

/// A supervisor the test stopped: if the test fails while it is stopped, it is resumed
/// and asked to end its run (its children would otherwise wait for it for good).
struct ResumeOnPanic(u32);

impl Drop for ResumeOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() && alive(self.0) {
            let _ = kill(Pid::from_raw(self.0 as i32), Signal::SIGCONT);
            let _ = kill(Pid::from_raw(self.0 as i32), Signal::SIGINT);
        }
    }
}

/// Two runs are killed whole, files and run folder left behind: `clean --dry-run` lists
/// them and removes nothing, `clean` removes them, a new run removes the second set as
/// it starts — while a live run (its supervisor stopped meanwhile, so it surely runs) is
/// left alone and ends byte for byte as the same run alone.
#[test]
fn dead_runs_leftovers_are_removed_and_a_live_run_is_untouched() {
    let _turn = machine();
    let dir = temp_dir("stale-live");
    let live_args = |out: &Path| {
        ["--until-s", "200", "--out"]
            .map(str::to_owned)
            .into_iter()
            .chain([out.display().to_string()])
            .collect::<Vec<_>>()
    };
    let (live, live_progress) = start(&live_args(&dir.join("beside")));
    let plant = children_of(live.id())
        .into_iter()
        .find(|(_, c)| c == "plant_proc")
        .expect("the live run's plant")
        .0;
    // the supervisor stopped: the run is surely live (and not over) while the rest of
    // the test runs; its plant waits on the telemetry it does not take (up to 10 s)
    signal(live.id(), Signal::SIGSTOP);
    let _resume = ResumeOnPanic(live.id());
    let live_prefix = arg_of(plant, "--prefix").expect("the live run's prefix");
    let live_files = leftover_files(&live_prefix);
    assert!(!live_files.is_empty());

    let mut a = DeadRun::leave();
    let guarded = clean(true);
    assert!(
        !guarded.contains(&a.prefix),
        "a run with a live process is not stale: {guarded}"
    );
    a.let_go();
    let listed = clean(true);
    for p in a.paths() {
        assert!(
            listed.contains(&format!("would remove {}\n", p.display())),
            "{} not listed: {listed}",
            p.display()
        );
    }
    assert!(a.untouched(), "a dry run removed something");
    let removed = clean(false);
    for p in a.paths() {
        assert!(
            removed.contains(&format!("removed {}\n", p.display())),
            "{} not listed: {removed}",
            p.display()
        );
    }
    assert!(a.gone(), "left: {:?}", leftover_files(&a.prefix));

    let mut b = DeadRun::leave();
    b.let_go();
    let next = group_proc()
        .args(["run", "--json", "--until-s", "1"])
        .output()
        .unwrap();
    succeeded(&next);
    let stderr = String::from_utf8_lossy(&next.stderr);
    assert!(stderr.contains("group_proc: removed"), "{stderr}");
    assert!(b.gone(), "left: {:?}", leftover_files(&b.prefix));

    for out in [&guarded, &listed, &removed] {
        assert!(!out.contains(&live_prefix), "the live run listed: {out}");
    }
    assert_eq!(
        leftover_files(&live_prefix),
        live_files,
        "the live run's files"
    );
    let mut live = live;
    assert!(live.try_wait().unwrap().is_none(), "the live run ended");
    assert!(alive(plant));
    signal(live.id(), Signal::SIGCONT);
    let beside = live.wait_with_output().unwrap();
    assert!(
        beside.status.success(),
        "the live run: {:?} {:?}",
        beside.status,
        live_progress.rest()
    );
    let alone = group_proc()
        .args(["run", "--json"])
        .args(live_args(&dir.join("alone")))
        .output()
        .unwrap();
    succeeded(&alone);
    assert!(
        csv(&dir.join("beside")) == csv(&dir.join("alone")),
        "the run beside the cleaning differs from the same run alone"
    );
    assert!(leftover_files(&live_prefix).is_empty());
}

/// With nothing stale left, `clean` and `clean --dry-run` say so and list nothing.
#[test]
fn clean_on_a_clean_machine_says_nothing_to_remove() {
    let _turn = machine();
    clean(false);
    for dry_run in [true, false] {
        let out = clean(dry_run);
        assert!(out.starts_with("nothing to remove"), "{out}");
        assert_eq!(out.lines().count(), 1, "{out}");
    }
}

/// A second run into an `--out` folder in use is refused (exit 2, naming the first
/// run's pid) and the first is unharmed; a finished run's folder needs `--force`.
#[test]
fn one_run_at_a_time_per_out_folder_and_finished_results_need_force() {
    let dir = temp_dir("one-out");
    let out = dir.join("out");
    let out_arg = out.display().to_string();
    let (first, progress) = start(&["--until-s", "60", "--out", &out_arg]);
    let second = group_proc()
        .args(["run", "--json", "--until-s", "1", "--out", &out_arg])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("pid {}", first.id())),
        "the other run is named: {stderr}"
    );
    let done = first.wait_with_output().unwrap();
    drop(progress);
    let s = succeeded(&done);
    let rows = s["ticks"].as_u64().unwrap();
    assert_eq!(rows, 6000);
    let text = String::from_utf8(csv(&out)).unwrap();
    assert_eq!(
        text.lines().count() as u64,
        rows + 1,
        "header + one row a tick"
    );

    let before = csv(&out);
    let refused = group_proc()
        .args(["run", "--json", "--until-s", "1", "--out", &out_arg])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--force"), "{stderr}");
    assert!(csv(&out) == before, "a refused run changed the results");

    let forced = group_proc()
        .args([
            "run",
            "--json",
            "--until-s",
            "1",
            "--force",
            "--out",
            &out_arg,
        ])
        .output()
        .unwrap();
    let s = succeeded(&forced);
    assert_eq!(s["ticks"], 100);
    let text = String::from_utf8(csv(&out)).unwrap();
    assert_eq!(text.lines().count(), 101, "the new run's rows only");
}

/// `group_proc guard` as a host agent starts it: told `part <prefix>`, then its stdin
/// ends without `done` (the agent died); returns once it has exited.
fn guard_of_a_dead_agent(tell: &str) -> std::process::ExitStatus {
    use std::io::Write;
    let mut guard = group_proc()
        .arg("guard")
        .stdin(Stdio::piped())
        .spawn()
        .expect("start the guard");
    let mut stdin = guard.stdin.take().expect("the guard's stdin");
    stdin.write_all(tell.as_bytes()).expect("tell the guard");
    drop(stdin);
    let until = std::time::Instant::now() + DEADLINE;
    loop {
        if let Some(status) = guard.try_wait().expect("look at the guard") {
            return status;
        }
        assert!(std::time::Instant::now() < until, "the guard did not exit");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A host agent killed after its processes left has its part of the run removed by its
/// guard, although the run's prefix names a live process (it names the supervisor, on
/// another host; here pid 1): what holds a part here decides, and another host's part
/// of the same run is left alone. A guard told of no part leaves the files, as the
/// machine-wide clean-up does while the run's creator lives.
#[test]
fn a_dead_agents_guard_removes_its_part_of_the_run_and_nothing_else() {
    let _turn = machine();
    let run = format!("fm_1_{:x}_0_", std::process::id());
    let part = format!("{run}h1_");
    let shm = Path::new("/dev/shm");
    let ours = shm.join(format!("{part}iox2_guard_test.data"));
    let theirs = shm.join(format!("{run}h0_iox2_guard_test.data"));
    for f in [&ours, &theirs] {
        std::fs::write(f, "x").expect("a file of the run");
    }
    assert!(guard_of_a_dead_agent("").success());
    assert!(
        ours.exists(),
        "a guard told of no part removed a live-named run's file"
    );
    assert!(guard_of_a_dead_agent(&format!("part {part}\n")).success());
    assert!(!ours.exists(), "the dead agent's part is still there");
    assert!(theirs.exists(), "another host's part was removed");
    std::fs::remove_file(&theirs).expect("remove the other part's file");
}
