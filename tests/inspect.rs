//! Logs and inspection (issue 14, items 4 and 5): `-q` and `-v`, every process's log file
//! in `--out DIR/logs/`, complete after a Ctrl-C; `--prefix` and the run's
//! `iceoryx2.toml`, with which iceoryx2's own API lists the services of a live run.

use iceoryx2::prelude::*;
use integration::{children_of, group_proc, leftover_files, temp_dir, wait_all_gone, Progress};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const DEADLINE: Duration = Duration::from_secs(60);

/// The log files of a 3-robot run, by name.
const LOGS: [&str; 5] = [
    "group_proc.log",
    "plant_proc.log",
    "robot_proc-1.log",
    "robot_proc-2.log",
    "robot_proc-3.log",
];

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig} {pid}");
}

/// A prefix no other test or run uses.
fn fresh_prefix(tag: &str) -> String {
    format!("t{tag}{}_", std::process::id())
}

/// `-q`: a run that succeeds prints nothing on stderr; its report is on stdout.
#[test]
fn quiet_prints_nothing_on_stderr_when_the_run_succeeds() {
    let dir = temp_dir("quiet");
    let out = group_proc()
        .args(["run", "-q", "--until-s", "2", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{:?}", out.status);
    assert_eq!(String::from_utf8_lossy(&out.stderr), "", "stderr under -q");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("200 ticks"), "the report stays: {stdout}");
    // the log file still has it all
    let log = std::fs::read_to_string(dir.join("out/logs/group_proc.log")).unwrap();
    assert!(log.contains("service prefix"), "{log}");
}

/// Without -v/-q stderr has the runtime's user-facing lines only: here, the one that
/// names the run's prefix; `-v` adds every process's start and stop, in full.
#[test]
fn verbose_shows_every_process_start_and_stop() {
    let plain = group_proc()
        .args(["run", "--json", "--until-s", "1"])
        .output()
        .unwrap();
    assert!(plain.status.success());
    let plain = String::from_utf8_lossy(&plain.stderr).into_owned();
    let lines: Vec<&str> = plain.lines().collect();
    assert_eq!(lines.len(), 1, "{plain}");
    assert!(
        lines[0].starts_with("group_proc: service prefix fm_"),
        "{plain}"
    );

    let out = group_proc()
        .args(["-v", "run", "--json", "--until-s", "1"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let has = |process: &str, what: &str| {
        stderr
            .lines()
            .any(|l| l.contains(&format!(" process={process} ")) && l.contains(what))
    };
    for p in [
        "plant_proc",
        "robot_proc robot=1",
        "robot_proc robot=2",
        "robot_proc robot=3",
    ] {
        assert!(has(p, ": started"), "{p} start: {stderr}");
        assert!(has(p, ": exiting: finished (exit 0)"), "{p} stop: {stderr}");
    }
    assert!(has("group_proc", "started plant_proc"), "{stderr}");
    assert!(has("group_proc", "exiting with code 0"), "{stderr}");
    // every line in full: UTC time first, then the level
    for l in stderr.lines() {
        let (time, rest) = l.split_once(' ').unwrap_or_default();
        assert!(time.ends_with('Z') && time.contains('T'), "{l}");
        assert!(
            ["TRACE", "DEBUG", "INFO", "WARN", "ERROR"]
                .iter()
                .any(|lv| rest.trim_start().starts_with(lv)),
            "{l}"
        );
    }
}

/// Ctrl-C (SIGINT to the supervisor) in the middle of a run: every process's log file
/// is there and ends with its process's last words.
#[test]
fn every_log_file_is_complete_after_ctrl_c() {
    let dir = temp_dir("logs-ctrl-c");
    let out_dir = dir.join("out");
    let mut child = group_proc()
        .args([
            "run",
            "--json",
            "--progress",
            "lines",
            "--until-s",
            "200",
            "--out",
        ])
        .arg(&out_dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sup = child.id();
    let mut progress = Progress::new(child.stderr.take().unwrap());
    progress.wait_for_tick(500, DEADLINE);
    let kids: Vec<u32> = children_of(sup).into_iter().map(|(p, _)| p).collect();
    assert_eq!(kids.len(), 4);
    signal(sup, "-INT");
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{:?}", progress.rest());
    wait_all_gone(&kids, DEADLINE);
    let logs = out_dir.join("logs");
    let last_line = |name: &str| -> String {
        let text =
            std::fs::read_to_string(logs.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(text.ends_with('\n'), "{name} ends mid-line");
        for l in text.lines() {
            assert!(l.contains(" process="), "{name}: {l}");
        }
        text.lines().last().unwrap_or_default().to_owned()
    };
    let sup_last = last_line(LOGS[0]);
    assert!(sup_last.contains("exiting with code 130"), "{sup_last}");
    for name in &LOGS[1..] {
        let l = last_line(name);
        assert!(l.contains("exiting: stopped (exit 3)"), "{name}: {l}");
    }
}

/// Lists the services of the configuration in `file` through iceoryx2's own API.
fn services_of(file: &Path) -> Vec<String> {
    let path = FilePath::new(file.to_str().unwrap().as_bytes()).unwrap();
    let config = Config::from_file(&path).unwrap();
    let mut names = Vec::new();
    ipc::Service::list(&config, |s| {
        names.push(s.static_details.name().to_string());
        CallbackProgression::Continue
    })
    .unwrap();
    names.sort();
    names
}

/// `run --prefix P --out DIR`: the prefix is said as the run starts, `DIR/config/
/// iceoryx2.toml` has it, and with that file iceoryx2 lists the live run's services —
/// here a lockstep run paused by stopping its plant (SIGSTOP, then SIGCONT). Meanwhile
/// a second run with the same prefix is refused (exit 2); after the run nothing of the
/// prefix is left.
#[test]
fn a_chosen_prefix_and_the_written_config_let_iceoryx2_list_the_live_run() {
    let dir = temp_dir("prefix");
    let out_dir = dir.join("out");
    let prefix = fresh_prefix("px");
    let mut child = group_proc()
        .args([
            "run",
            "--json",
            "--progress",
            "lines",
            "--prefix",
            &prefix,
            "--out",
        ])
        .arg(&out_dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sup = child.id();
    let mut progress = Progress::new(child.stderr.take().unwrap());
    progress.wait_for_tick(100, DEADLINE);
    let said = format!("group_proc: service prefix {prefix};");
    assert!(
        progress.lines.iter().any(|l| l.starts_with(&said)),
        "{:?}",
        progress.lines
    );
    let plant = children_of(sup)
        .into_iter()
        .find(|(_, name)| name == "plant_proc")
        .map(|(pid, _)| pid)
        .expect("the plant");
    signal(plant, "-STOP");

    let file: PathBuf = out_dir.join("config/iceoryx2.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains(&format!("prefix = \"{prefix}\"")), "{text}");
    let expected = [
        format!("{prefix}/state/1"),
        format!("{prefix}/cmd/3"),
        format!("{prefix}/peer/2"),
        format!("{prefix}/telemetry/plant"),
        format!("{prefix}/event/tick"),
    ];
    // the services exist from before the first child started: poll, with a bound
    let until = Instant::now() + DEADLINE;
    let listed = loop {
        let names = services_of(&file);
        if expected.iter().all(|e| names.contains(e)) || Instant::now() > until {
            break names;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    for e in &expected {
        assert!(listed.contains(e), "{e} not in {listed:?}");
    }
    assert!(listed.iter().all(|n| n.starts_with(&prefix)), "{listed:?}");
    // the run folder has the same file
    let run_dir = std::env::temp_dir().join(format!("formation-{prefix}"));
    assert_eq!(
        std::fs::read_to_string(run_dir.join("config/iceoryx2.toml")).unwrap(),
        text
    );

    let second = group_proc()
        .args(["run", "--json", "--until-s", "1", "--prefix", &prefix])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(err.contains("in use by a live run"), "{err}");

    signal(plant, "-CONT");
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}: {:?}", progress.rest());
    assert!(children_of(sup).is_empty());
    assert_eq!(leftover_files(&prefix), Vec::<PathBuf>::new());
    assert!(!run_dir.exists(), "the run folder is removed");
    // the prefix is free again
    let again = group_proc()
        .args(["run", "-q", "--json", "--until-s", "1", "--prefix", &prefix])
        .output()
        .unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
}

/// A prefix with characters iceoryx2 cannot take, or one reserved, is bad input.
#[test]
fn a_bad_prefix_is_refused_with_a_clear_error() {
    for (prefix, says) in [
        ("Bad/Prefix", "invalid run prefix"),
        ("fm_1_2_3_", "reserved"),
        ("", "invalid run prefix"),
    ] {
        let out = group_proc()
            .args(["run", "--until-s", "1", "--prefix", prefix])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{prefix:?}: {err}");
        assert!(err.contains(says), "{prefix:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}
