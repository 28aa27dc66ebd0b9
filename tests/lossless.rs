//! Nothing lost, nothing silent: the record of a disturbed run, deaths before a robot is
//! ready, stalls, a real-time plant after a stall, bounded memory. Each with the real
//! binaries; the wall-clock bounds are generous deadlines that fail clearly.

use integration::{arg_of, children_of, group_proc, summary, temp_dir, wait_all_gone};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

fn signal(pid: u32, sig: nix::sys::signal::Signal) {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig).unwrap();
}

/// Starts `group_proc run --json --out out` with `args`, stdout and stderr piped.
fn start(out: &Path, args: &[&str]) -> Child {
    group_proc()
        .args(["run", "--json", "--out"])
        .arg(out)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Polls for `what` until `deadline`, then panics naming it.
fn wait_for<T>(what: &str, deadline: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let until = Instant::now() + deadline;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < until, "no {what} within {deadline:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The pid of robot `id`'s process among `supervisor`'s children, once it exists.
fn robot_pid(supervisor: u32, id: u32) -> u32 {
    wait_for("robot process", Duration::from_secs(20), || {
        children_of(supervisor)
            .into_iter()
            .find(|(p, c)| c == "robot_proc" && arg_of(*p, "--robot") == Some(id.to_string()))
            .map(|(p, _)| p)
    })
}

fn plant_pid(supervisor: u32) -> u32 {
    wait_for("plant process", Duration::from_secs(20), || {
        children_of(supervisor)
            .into_iter()
            .find(|(_, c)| c == "plant_proc")
            .map(|(p, _)| p)
    })
}

struct Done {
    code: Option<i32>,
    summary: Option<Value>,
    stderr: String,
    csv: Vec<u8>,
}

impl Done {
    fn rows(&self) -> u64 {
        self.csv
            .split(|&b| b == b'\n')
            .filter(|l| !l.is_empty())
            .count() as u64
            - 1
    }

    fn summary(&self) -> &Value {
        self.summary.as_ref().expect("a summary")
    }

    fn events(&self, kind: &str) -> Vec<(u64, u64)> {
        self.summary()["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["kind"] == kind)
            .map(|e| (e["tick"].as_u64().unwrap(), e["robot"].as_u64().unwrap()))
            .collect()
    }
}

fn finish(child: Child, out: &Path) -> Done {
    let o = child.wait_with_output().unwrap();
    Done {
        code: o.status.code(),
        summary: serde_json::from_slice(&o.stdout).ok(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        csv: std::fs::read(out.join("timeseries.csv")).unwrap_or_default(),
    }
}

fn undisturbed(args: &[&str]) -> Vec<u8> {
    let dir = temp_dir("undisturbed");
    let out = dir.join("out");
    let d = finish(start(&out, args), &out);
    assert_eq!(d.code, Some(0), "{}", d.stderr);
    d.csv
}

/// A lockstep supervisor stopped while the plant runs ahead: the plant waits at the end
/// of its record window; every row arrives and the CSV equals the undisturbed run's.
#[test]
fn a_stopped_supervisor_loses_no_row_in_lockstep() {
    let args = ["--until-s", "40"];
    let reference = undisturbed(&args);
    let dir = temp_dir("stop-supervisor");
    let out = dir.join("out");
    let child = start(&out, &args);
    let sup = child.id();
    // once the plant runs (its process exists), stop the supervisor for longer than the
    // plant needs to fill any buffer
    plant_pid(sup);
    signal(sup, nix::sys::signal::Signal::SIGSTOP);
    std::thread::sleep(Duration::from_millis(600));
    signal(sup, nix::sys::signal::Signal::SIGCONT);
    let d = finish(child, &out);
    assert_eq!(d.code, Some(0), "{}", d.stderr);
    assert_eq!(d.summary()["ticks"], 4000);
    assert_eq!(d.rows(), 4000);
    assert_eq!(d.summary()["lost_rows"], 0);
    assert!(
        d.csv == reference,
        "the CSV differs from the undisturbed run's"
    );
}

/// Short runs, back to back: every one has all its rows (the processes stay until the
/// supervisor has recorded them).
#[test]
fn short_runs_have_every_row() {
    for _ in 0..12 {
        let dir = temp_dir("short");
        let out = dir.join("out");
        let d = finish(start(&out, &["--until-s", "0.2"]), &out);
        assert_eq!(d.code, Some(0), "{}", d.stderr);
        assert_eq!(d.summary()["ticks"], 20);
        assert_eq!(d.rows(), 20);
    }
}

/// Real time at 1 kHz with the supervisor stopped for longer than the record window:
/// the plant does not wait for it, the rows it could not take are counted as lost, the
/// run says so and exits 1, and `ticks` is the number of rows written.
#[test]
fn rows_a_lagging_real_time_recorder_lost_are_counted_and_fail_the_run() {
    let dir = temp_dir("rt-lost");
    let out = dir.join("out");
    let child = start(&out, &["--realtime", "--dt-s", "0.001", "--until-s", "4"]);
    let sup = child.id();
    plant_pid(sup);
    std::thread::sleep(Duration::from_millis(300));
    signal(sup, nix::sys::signal::Signal::SIGSTOP);
    std::thread::sleep(Duration::from_millis(2000));
    signal(sup, nix::sys::signal::Signal::SIGCONT);
    let d = finish(child, &out);
    assert_eq!(d.code, Some(1), "{}", d.stderr);
    let s = d.summary();
    let lost = s["lost_rows"].as_u64().unwrap();
    assert!(lost > 0, "{s:#}");
    assert_eq!(s["ticks"].as_u64().unwrap(), d.rows());
    assert_eq!(d.rows() + lost, 4000);
    assert!(
        d.stderr.lines().any(|l| l.contains("rows were lost")),
        "{}",
        d.stderr
    );
}

/// A robot killed before it is ready (its first milliseconds): the death is an event
/// naming it, noticed at once, and the restart policy applies as for a death mid-run —
/// in lockstep and in real time.
#[test]
fn a_robot_that_dies_before_it_is_ready_is_a_death_and_the_policy_applies() {
    for realtime in [false, true] {
        for policy in ["never", "on-failure"] {
            let dir = temp_dir("early-death");
            let out = dir.join("out");
            // long enough for a restarted process to be admitted before the end
            let until = if realtime { "3" } else { "200" };
            let mut args = vec!["--until-s", until, "--restart-policy", policy];
            if realtime {
                args.push("--realtime");
            }
            // the binaries are built (once per test run) before the clock starts: after
            // a cold start that no-op build alone took over 20 s
            integration::bin_dir();
            let started = Instant::now();
            let child = start(&out, &args);
            let victim = robot_pid(child.id(), 2);
            signal(victim, nix::sys::signal::Signal::SIGKILL);
            let d = finish(child, &out);
            let what = format!("{policy}, realtime {realtime}: {}", d.stderr);
            assert_eq!(d.code, Some(0), "{what}");
            // a death that cost the old 60 s wait would show
            let limit = Duration::from_secs(20);
            assert!(started.elapsed() < limit, "{what}");
            assert_eq!(d.rows(), if realtime { 300 } else { 20000 }, "{what}");
            // killed as its process appeared: before it was ready (tick 0), or — lockstep
            // is fast — in the first ticks
            let deaths = d.events("death");
            assert_eq!(deaths.len(), 1, "{what}");
            let (died, robot) = deaths[0];
            assert!(robot == 2 && died < 100, "{what}: {deaths:?}");
            let robot2 = &d.summary()["robots"][1];
            if policy == "never" {
                assert_eq!(robot2["alive_at_end"], false, "{what}");
                assert!(d.events("restart").is_empty(), "{what}");
            } else {
                assert_eq!(robot2["alive_at_end"], true, "{what}");
                let restarts = d.events("restart");
                assert!(
                    restarts.len() == 1 && restarts[0].1 == 2 && restarts[0].0 >= died,
                    "{what}: {restarts:?}"
                );
            }
            for other in [0, 2] {
                assert_eq!(d.summary()["robots"][other]["alive_at_end"], true, "{what}");
            }
        }
    }
}

/// A robot stopped in lockstep stalls the run: after the stall timeout one line names
/// the robot, its pid and its state, repeated at most once a timeout, and a `stall`
/// event; after SIGCONT the run goes on and its CSV equals the undisturbed one's.
#[test]
fn a_stall_is_reported_with_the_process_it_waits_for_and_the_run_goes_on() {
    let args = ["--until-s", "200", "--stall-timeout-s", "1"];
    let reference = undisturbed(&args);
    let dir = temp_dir("stall");
    let out = dir.join("out");
    let mut child = start(&out, &[&args[..], &["--progress", "lines"]].concat());
    let sup = child.id();
    let victim = robot_pid(sup, 2);
    // once the run ticks, robot 2 takes part: stop it then
    let mut progress = integration::Progress::new(child.stderr.take().unwrap());
    progress.wait_for_tick(500, Duration::from_secs(60));
    signal(victim, nix::sys::signal::Signal::SIGSTOP);
    let stopped = Instant::now();
    let line = wait_for("stall line", Duration::from_secs(10), || {
        progress
            .next_line_within(Duration::from_millis(100))
            .filter(|l| l.contains("no progress"))
    });
    let noticed = stopped.elapsed();
    assert!(
        line.contains("robot 2")
            && line.contains(&format!("pid {victim}"))
            && line.contains("stopped"),
        "{line}"
    );
    assert!(noticed >= Duration::from_millis(900), "{noticed:?}");
    std::thread::sleep(Duration::from_millis(2500));
    signal(victim, nix::sys::signal::Signal::SIGCONT);
    let o = child.wait_with_output().unwrap();
    let lines = progress.rest();
    assert_eq!(o.status.code(), Some(0), "{lines:?}");
    let stall_lines = lines.iter().filter(|l| l.contains("no progress")).count();
    // 3.5 s stopped with a 1 s timeout: at most a line a second
    assert!((2..=4).contains(&stall_lines), "{lines:?}");
    let s = summary(&o.stdout);
    let stalls: Vec<&Value> = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "stall")
        .collect();
    assert_eq!(stalls.len(), 1, "{}", s["events"]);
    assert_eq!(stalls[0]["robot"], 2);
    let csv = std::fs::read(out.join("timeseries.csv")).unwrap();
    assert!(
        csv == reference,
        "the CSV differs from the undisturbed run's"
    );
}

/// A real-time plant stopped for a second does not run the overdue ticks back to back
/// on stale commands: it re-anchors its deadlines (one `plant-stall` event, the
/// skipped ticks counted as misses) and the formation stays as undisturbed.
#[test]
fn a_real_time_plant_after_a_stall_re_anchors_instead_of_bursting() {
    let dir = temp_dir("rt-plant-stall");
    let out = dir.join("out");
    let child = start(&out, &["--realtime", "--until-s", "4"]);
    let plant = plant_pid(child.id());
    std::thread::sleep(Duration::from_millis(1500));
    signal(plant, nix::sys::signal::Signal::SIGSTOP);
    std::thread::sleep(Duration::from_millis(1000));
    signal(plant, nix::sys::signal::Signal::SIGCONT);
    let d = finish(child, &out);
    assert_eq!(d.code, Some(0), "{}", d.stderr);
    assert_eq!(
        d.events("plant-stall").len(),
        1,
        "{}",
        d.summary()["events"]
    );
    let misses = d.summary()["deadline_misses"].as_u64().unwrap();
    assert!(misses >= 80, "{misses} misses for a 1 s stall at 100 Hz");
    let worst = d.summary()["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["distance_error_max_mm"].as_f64().unwrap())
        .fold(0.0, f64::max);
    // undisturbed: hundredths of a mm; a burst on stale commands: tens of mm
    assert!(worst < 1.0, "max |e_d| {worst} mm");
}

/// Recording streams in bounded memory: the supervisor's resident size hardly grows
/// between early and late in a long run with `--out`.
#[test]
fn the_supervisor_records_in_bounded_memory() {
    let dir = temp_dir("memory");
    let out = dir.join("out");
    let mut child = start(
        &out,
        &[
            "--until-s",
            "1500",
            "--progress",
            "lines",
            "--scenario",
            "paper-circle",
        ],
    );
    let sup = child.id();
    let mut progress = integration::Progress::new(child.stderr.take().unwrap());
    let rss = || -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{sup}/status")).unwrap();
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches(" kB").trim().parse().ok())
            .unwrap()
    };
    progress.wait_for_tick(20_000, Duration::from_secs(120));
    let early = rss();
    progress.wait_for_tick(140_000, Duration::from_secs(600));
    let late = rss();
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0));
    // 120,000 more rows held in memory would be tens of MB
    assert!(
        late < early + 8 * 1024,
        "supervisor RSS grew from {early} kB to {late} kB"
    );
    wait_all_gone(&[sup], Duration::from_secs(5));
}

/// A run over a million ticks says, in `validate` and before it starts, how many ticks
/// and about how much disk its record takes.
#[test]
fn a_long_run_says_its_size_before_it_starts() {
    let dir = temp_dir("long");
    let file = integration::scenario_file(&dir, "paper-circle", "long", "");
    let text = std::fs::read_to_string(&file)
        .unwrap()
        .replacen("dt_s = 0.01", "dt_s = 0.001", 1);
    std::fs::write(&file, text).unwrap();
    let v = group_proc().arg("validate").arg(&file).output().unwrap();
    let said = String::from_utf8_lossy(&v.stdout).into_owned();
    assert!(v.status.success(), "{said}");
    assert!(
        said.contains(" ticks of 0.001 s")
            && said.contains("timeseries.csv takes about")
            && said.contains("MB"),
        "{said}"
    );
    let mut child = group_proc()
        .args([
            "run",
            "--json",
            "--until-s",
            "2000",
            "--dt-s",
            "0.001",
            "--out",
        ])
        .arg(dir.join("out"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut progress = integration::Progress::new(child.stderr.take().unwrap());
    let line = wait_for("the size line", Duration::from_secs(10), || {
        progress.next_line_within(Duration::from_millis(100))
    });
    assert!(
        line.contains("2000000 ticks") && line.contains("GB"),
        "{line}"
    );
    signal(child.id(), nix::sys::signal::Signal::SIGINT);
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130));
}
