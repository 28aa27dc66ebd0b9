//! Fault injection by killing processes (model.md §14), each with the real binaries. Wall
//! clock bounds here are generous deadlines that fail clearly, not timings.

use integration::{
    arg_of, children_of, group_proc, leftover_files, scenario_file, summary, temp_dir,
    wait_all_gone, Progress,
};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

const KILL_3: &str = "[[events]]\nkind = \"kill\"\nt_s = 30.0\nrobot = 3\n";
const KILL_AND_RESTART_2: &str = "[[events]]\nkind = \"kill\"\nt_s = 30.0\nrobot = 2\n\n\
    [[events]]\nkind = \"restart\"\nt_s = 40.0\nrobot = 2\n";
const DEADLINE: Duration = Duration::from_secs(5);

struct Run {
    summary: Value,
    csv: Vec<Vec<String>>,
    header: Vec<String>,
    raw: Vec<u8>,
}

impl Run {
    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    }

    fn value(&self, row: usize, name: &str) -> f64 {
        self.csv[row][self.col(name)].parse().unwrap()
    }

    fn events(&self, kind: &str) -> Vec<&Value> {
        self.summary["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["kind"] == kind)
            .collect()
    }
}

/// Runs `cmd` (a supervisor) to its end: its pid, and what it printed.
fn run_to_end(cmd: &mut Command) -> (u32, std::process::Output) {
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    (pid, child.wait_with_output().unwrap())
}

/// Runs a scenario file to `out` and checks that nothing of the run is left.
fn run(scenario: &Path, out: &Path, extra: &[&str]) -> Run {
    let (pid, output) = run_to_end(
        group_proc()
            .args(["run", "--json", "--scenario"])
            .arg(scenario)
            .arg("--out")
            .arg(out)
            .args(extra),
    );
    assert!(
        output.status.success(),
        "{:?}: {}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let s = summary(&output.stdout);
    if s["in_process"] == false {
        assert_nothing_left(pid, s["service_prefix"].as_str().unwrap());
    }
    read(out, s)
}

fn read(out: &Path, summary: Value) -> Run {
    let raw = std::fs::read(out.join("timeseries.csv")).unwrap();
    let text = String::from_utf8(raw.clone()).unwrap();
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let csv = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    Run {
        summary,
        csv,
        header,
        raw,
    }
}

fn assert_nothing_left(supervisor: u32, prefix: &str) {
    assert!(children_of(supervisor).is_empty(), "children left");
    assert!(!prefix.is_empty());
    assert_eq!(
        leftover_files(prefix),
        Vec::<PathBuf>::new(),
        "files of {prefix} left"
    );
}

/// Robot 3 is killed at t = 30 s: the run completes, robots 1–2 keep their distance
/// within 5 mm, robot 3's base is braked to a stop by the plant's watchdog, and the
/// summary lists the kill.
#[test]
fn a_killed_robot_is_braked_and_the_survivors_keep_their_formation() {
    let dir = temp_dir("kill-3");
    let r = run(
        &scenario_file(&dir, "paper-circle", "kill-3", KILL_3),
        &dir.join("out"),
        &[],
    );
    let s = &r.summary;
    assert_eq!(s["ticks"], 9425);
    let kills = r.events("kill");
    assert_eq!(kills.len(), 1, "{}", s["events"]);
    assert_eq!(
        (kills[0]["tick"].as_u64(), kills[0]["robot"].as_u64()),
        (Some(3000), Some(3))
    );
    let watchdog = r.events("watchdog");
    assert!(
        watchdog
            .iter()
            .any(|e| e["robot"] == 3 && e["tick"].as_u64().unwrap() >= 3000),
        "{}",
        s["events"]
    );
    assert_eq!(s["robots"][2]["alive_at_end"], false);
    assert_eq!(s["robots"][0]["alive_at_end"], true);
    let e12 = s["pairs"][0]["distance_error_max_mm"].as_f64().unwrap();
    assert!(e12 <= 5.0, "e_d12 {e12} mm");
    let last = r.csv.len() - 1;
    assert!(
        r.value(last, "v3_m_s").abs() < 1e-3,
        "robot 3 still moves: {}",
        r.value(last, "v3_m_s")
    );
    assert_eq!(r.value(last, "alive3"), 0.0);
    assert_eq!(r.value(2999, "alive3"), 1.0);
    assert_eq!(r.value(3000, "alive3"), 0.0, "gone from its kill tick on");
    assert_eq!(r.csv.len(), 9425, "every tick up to the end");
    for k in (0..r.csv.len()).step_by(250) {
        let e = r.value(k, "e_d1_2_mm");
        assert!(e.abs() <= 5.0, "tick {k}: e_d12 {e} mm");
    }
}

/// Robot 2 is killed at 30 s and a fresh process takes it over at 40 s: it rejoins, and
/// by t = 50 s every pair of live robots is back within 5 mm.
#[test]
fn a_restarted_robot_rejoins_the_formation() {
    let dir = temp_dir("restart-2");
    let file = scenario_file(&dir, "paper-circle", "restart-2", KILL_AND_RESTART_2);
    let r = run(&file, &dir.join("out"), &[]);
    let restarts = r.events("restart");
    assert_eq!(restarts.len(), 1, "{}", r.summary["events"]);
    assert_eq!(restarts[0]["tick"], 4000);
    assert_eq!(r.summary["robots"][1]["alive_at_end"], true);
    assert_eq!(r.value(3999, "alive2"), 0.0);
    assert_eq!(r.value(4000, "alive2"), 1.0);
    let mut worst = 0.0f64;
    for k in 5000..r.csv.len() {
        for pair in ["e_d1_2_mm", "e_d1_3_mm", "e_d2_3_mm"] {
            worst = worst.max(r.value(k, pair).abs());
        }
    }
    assert!(worst < 5.0, "after t = 50 s: max |e_d| {worst} mm");
}

/// The same kills and restarts at the same ticks give the same run, byte for byte (and
/// the in-process engine follows the same protocol).
#[test]
fn scheduled_kills_and_restarts_are_deterministic() {
    let dir = temp_dir("kill-det");
    let file = scenario_file(&dir, "paper-circle", "kill-det", KILL_AND_RESTART_2);
    let a = run(&file, &dir.join("a"), &[]);
    let b = run(&file, &dir.join("b"), &[]);
    assert!(a.raw == b.raw, "two runs with the same kills differ");
    let c = run(&file, &dir.join("c"), &["--in-process"]);
    assert!(a.raw == c.raw, "multi-process and in-process differ");
}

/// The pid of robot `id`'s process among `supervisor`'s children.
fn robot_pid(supervisor: u32, id: u32) -> u32 {
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(pid) = children_of(supervisor)
            .into_iter()
            .filter(|(_, c)| c == "robot_proc")
            .map(|(p, _)| p)
            .find(|&p| arg_of(p, "--robot").as_deref() == Some(&id.to_string()))
        {
            return pid;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "robot {id} never started"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn spawn_long_run(extra: &[&str]) -> (std::process::Child, Progress) {
    let mut child = group_proc()
        .args(["run", "--json", "--progress", "lines", "--until-s", "200"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let progress = Progress::new(child.stderr.take().unwrap());
    (child, progress)
}

/// Someone runs `kill -9` on a robot process at a tick chosen from a seed within the
/// first 70 % of the run; over several seeds the run completes every time and the
/// summary records the death at or after that tick.
#[test]
fn an_external_kill_9_of_a_robot_is_survived() {
    let ticks = 20_000u64;
    for seed in [1u64, 7, 42] {
        // xorshift: a tick in [200, 0.7 · ticks)
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let chosen = 200 + x % (ticks * 7 / 10 - 200);
        let victim = 1 + (x >> 32) as u32 % 3;
        let (child, mut progress) = spawn_long_run(&[]);
        let sup = child.id();
        let pid = robot_pid(sup, victim);
        progress.wait_for_tick(chosen, Duration::from_secs(60));
        Command::new("kill")
            .args(["-9", &pid.to_string()])
            .status()
            .unwrap();
        let out = child.wait_with_output().unwrap();
        let stderr = progress.rest();
        assert!(
            out.status.success(),
            "seed {seed}: {:?} {stderr:?}",
            out.status
        );
        let s = summary(&out.stdout);
        assert_eq!(s["ticks"], ticks, "seed {seed}: the run completes");
        let deaths: Vec<&Value> = s["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["kind"] == "death")
            .collect();
        assert_eq!(deaths.len(), 1, "seed {seed}: {}", s["events"]);
        assert_eq!(deaths[0]["robot"], victim);
        let at = deaths[0]["tick"].as_u64().unwrap();
        assert!(
            at >= chosen,
            "seed {seed}: death recorded at {at}, killed after {chosen}"
        );
        assert_eq!(s["robots"][victim as usize - 1]["alive_at_end"], false);
        assert_nothing_left(sup, s["service_prefix"].as_str().unwrap());
    }
}

/// With `--restart-policy on-failure` a robot killed from outside comes back.
#[test]
fn on_failure_a_dead_robot_is_restarted() {
    let (child, mut progress) = spawn_long_run(&["--restart-policy", "on-failure"]);
    let sup = child.id();
    let pid = robot_pid(sup, 2);
    progress.wait_for_tick(3000, Duration::from_secs(60));
    Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{:?} {:?}",
        out.status,
        progress.rest()
    );
    let s = summary(&out.stdout);
    let kinds: Vec<&str> = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["robot"] == 2)
        .map(|e| e["kind"].as_str().unwrap())
        .collect();
    assert!(
        kinds.contains(&"death") && kinds.contains(&"restart"),
        "{kinds:?}"
    );
    assert_eq!(s["robots"][1]["alive_at_end"], true);
    assert_nothing_left(sup, s["service_prefix"].as_str().unwrap());
}

/// `kill -9` on the plant ends the run with a clear message and a non-zero exit; what
/// was recorded is kept.
#[test]
fn a_dead_plant_ends_the_run_cleanly() {
    let dir = temp_dir("plant-dies");
    let (child, mut progress) = spawn_long_run(&["--out", dir.to_str().unwrap()]);
    let sup = child.id();
    progress.wait_for_tick(2000, Duration::from_secs(60));
    let plant = children_of(sup)
        .into_iter()
        .find(|(_, c)| c == "plant_proc")
        .map(|(p, _)| p)
        .expect("plant_proc running");
    Command::new("kill")
        .args(["-9", &plant.to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = progress.rest().join("\n");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("plant_proc died"), "{stderr}");
    let s = summary(&out.stdout);
    assert_eq!(s["ended"], "plant-died");
    let rows = s["ticks"].as_u64().unwrap();
    assert!(rows >= 2000, "recorded {rows} ticks");
    let csv = std::fs::read_to_string(dir.join("timeseries.csv")).unwrap();
    assert_eq!(
        csv.lines().count() as u64,
        rows + 1,
        "every recorded tick is in the file"
    );
    assert_nothing_left(sup, s["service_prefix"].as_str().unwrap());
}

/// Ctrl-C on the supervisor: children stop, telemetry is flushed, shared memory is
/// removed, exit code 130.
#[test]
fn ctrl_c_stops_every_child_and_keeps_the_record() {
    let dir = temp_dir("ctrl-c");
    let (child, mut progress) = spawn_long_run(&["--out", dir.to_str().unwrap()]);
    let sup = child.id();
    progress.wait_for_tick(1000, Duration::from_secs(60));
    let kids: Vec<u32> = children_of(sup).into_iter().map(|(p, _)| p).collect();
    assert_eq!(kids.len(), 4);
    Command::new("kill")
        .args(["-INT", &sup.to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{:?}", progress.rest());
    let took = wait_all_gone(&kids, DEADLINE);
    eprintln!("Ctrl-C: every child gone {took:?} after the supervisor exited");
    let s = summary(&out.stdout);
    assert_eq!(s["interrupted"], true);
    let rows = s["ticks"].as_u64().unwrap();
    assert!((1000..20_000).contains(&rows), "{rows}");
    let csv = std::fs::read_to_string(dir.join("timeseries.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, rows + 1);
    assert_nothing_left(sup, s["service_prefix"].as_str().unwrap());
}

/// SIGKILL on the supervisor: every child notices its parent's death and exits, and the
/// last one out removes the run's iceoryx2 resources — no orphans, no files.
#[test]
fn a_killed_supervisor_leaves_no_orphans_and_no_shared_memory() {
    let (mut child, mut progress) = spawn_long_run(&[]);
    let sup = child.id();
    progress.wait_for_tick(1000, Duration::from_secs(60));
    let kids: Vec<u32> = children_of(sup).into_iter().map(|(p, _)| p).collect();
    assert_eq!(kids.len(), 4);
    let prefix = arg_of(kids[0], "--prefix").expect("children know the run's prefix");
    child.kill().unwrap();
    child.wait().unwrap();
    let took = wait_all_gone(&kids, DEADLINE);
    eprintln!("supervisor SIGKILL: every child gone {took:?} later");
    // the last child removes the files before it exits
    assert_eq!(
        leftover_files(&prefix),
        Vec::<PathBuf>::new(),
        "files of {prefix} left"
    );
    assert!(
        !std::env::temp_dir()
            .join(format!("formation-{prefix}"))
            .exists(),
        "the run's folder is left"
    );
}

/// Scenario: every child fails at start-up — stand-ins for `plant_proc` and
/// `robot_proc` beside a copy of `group_proc` (which runs the binaries beside it), the 32
/// robots exiting 1 at once and the plant after a delay, swept from 0 to 80 ms so that
/// its death lands anywhere in the supervisor's round of 32 robot deaths. Expected:
/// every run ends `plant-died`, exit 1, and leaves nothing behind. A plant that died
/// between the round's look at it and its look at everyone once made a run "completed",
/// exit 0, 0 rows (6 of 12 runs at 40 ms); with that fix taken out, this test failed 3
/// times in 4 (it is a sweep of a race, not a proof of its absence).
#[test]
fn children_that_all_fail_at_start_up_end_the_run_as_a_dead_plant() {
    use std::os::unix::fs::PermissionsExt;
    let dir = temp_dir("all-fail");
    let bin = dir.join("bin");
    std::fs::create_dir(&bin).unwrap();
    std::fs::copy(
        integration::bin_dir().join("group_proc"),
        bin.join("group_proc"),
    )
    .unwrap();
    let stand_in = |name: &str, script: &str| {
        let path = bin.join(name);
        std::fs::write(&path, format!("#!/bin/sh\n{script}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    };
    stand_in("robot_proc", "exit 1");
    let scenario = dir.join("ring-32.toml");
    let ring = group_proc::running::scenarios::EMBEDDED
        .iter()
        .find(|e| e.name == "ring-16")
        .expect("embedded ring-16")
        .text
        .replacen("count = 16", "count = 32", 1);
    std::fs::write(&scenario, ring).unwrap();
    for delay_ms in [0, 5, 10, 20, 30, 40, 60, 80] {
        for _ in 0..3 {
            stand_in(
                "plant_proc",
                &format!("sleep {}\nexit 1", delay_ms as f64 / 1000.0),
            );
            let (sup, out) = run_to_end(
                Command::new(bin.join("group_proc"))
                    .args(["run", "--json", "--until-s", "1", "--scenario"])
                    .arg(&scenario),
            );
            let stderr = String::from_utf8_lossy(&out.stderr);
            let s = summary(&out.stdout);
            assert_eq!(
                (out.status.code(), s["ended"].as_str()),
                (Some(1), Some("plant-died")),
                "plant after {delay_ms} ms: {s:#} {stderr}"
            );
            assert!(stderr.contains("plant_proc died"), "{stderr}");
            assert_nothing_left(sup, s["service_prefix"].as_str().unwrap());
        }
    }
}
