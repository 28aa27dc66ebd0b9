//! "Nothing lost, nothing silent": what validation refuses (with the bound and its
//! reason), what the runtime does with a controller that diverges anyway, and the
//! smaller inputs that used to be cut, hang, panic or fail without saying why.

use group_proc::running::scenarios::{self, EMBEDDED};
use integration::{group_proc, summary, temp_dir};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The output of `cmd`, or a failed test (the process killed) once `limit` has passed:
/// an input that validates must never hang a run.
fn within(mut cmd: Command, limit: Duration) -> Output {
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start group_proc");
    finish(child, limit)
}

/// Waits for `child` for at most `limit`; past it, kills it (its children follow by
/// their death signal) and fails.
fn finish(child: Child, limit: Duration) -> Output {
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(limit) {
        Ok(out) => out.expect("group_proc output"),
        Err(_) => {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pid as i32),
                nix::sys::signal::Signal::SIGKILL,
            );
            panic!("group_proc did not finish within {limit:?}");
        }
    }
}

/// Runs `group_proc args`, bounded; returns (exit code, stderr), never a panic.
fn exits_with(args: &[&str]) -> (i32, String) {
    let mut cmd = group_proc();
    cmd.args(args);
    let out = within(cmd, Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out.status.code().unwrap_or(-1), stderr)
}

/// An embedded scenario's text with `edit` applied, written to `dir/name.toml`.
fn edited(dir: &Path, base: &str, name: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let text = EMBEDDED
        .iter()
        .find(|e| e.name == base)
        .expect("embedded scenario")
        .text;
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, edit(text)).expect("write scenario");
    file
}

fn path(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

// ---- point 4 (a): the scenarios that validated and then hung are refused -----------

#[test]
fn the_scenarios_that_hung_a_run_are_refused_with_the_bound_and_its_reason() {
    let dir = temp_dir("hung");
    let base = |sigma: &'static str| {
        move |t: &str| t.replace("[links]", &format!("[base]\nsigma = {sigma}\n\n[links]"))
    };
    let cases: Vec<(PathBuf, &str)> = vec![
        (
            edited(
                &dir,
                "paper-circle",
                "fast-base",
                base("[0.001, 0.2424, 0.99629, 1.0915]"),
            ),
            "σ3/σ1 × dt_s",
        ),
        (
            edited(
                &dir,
                "paper-circle",
                "tiny-sigma",
                base("[1e-320, 0.2424, 0.99629, 1.0915]"),
            ),
            "σ1, σ2 must be within 0.001..=100 s",
        ),
        (
            edited(&dir, "paper-circle", "huge-kappa-s", |t| {
                format!("{t}\n[sync]\nkappa_s = 1e308\n")
            }),
            "sync.kappa_s × dt_s × 2 neighbours",
        ),
        (
            edited(&dir, "paper-lab", "kappa-s-100", |t| {
                t.replace("kappa_s = 2.0", "kappa_s = 100.0")
            }),
            "sync.kappa_s ≤ 50",
        ),
    ];
    for (file, needle) in &cases {
        for command in ["validate", "run"] {
            let args = if command == "validate" {
                vec![command, path(file)]
            } else {
                vec![command, "--scenario", path(file)]
            };
            let (code, err) = exits_with(&args);
            assert_eq!(code, 2, "{command} {file:?}: {err}");
            assert!(err.contains(needle), "{needle:?} missing: {err}");
        }
    }
}

#[test]
fn every_stability_bound_names_its_field_and_the_largest_valid_value() {
    let dir = temp_dir("bounds");
    let gains = |extra: &'static str| move |t: &str| format!("{t}\n{extra}\n");
    for (name, extra, needle) in [
        ("gamma", "[gains]\ngamma = 150.0", "gains.gamma ≤ 100"),
        ("k-ij", "[gains]\nk_ij = 60.0", "gains.k_ij ≤ 49.95"),
        ("k-v", "[gains]\nk_v = 200.0", "lower k_v"),
        ("g", "[gains]\ng = 10000.0", "lower g or v_max_mps"),
        (
            "model",
            "[base]\nsigma_hat = [0.24089, 0.2424, 9.0, 1.0915]",
            "bring sigma_hat closer to sigma",
        ),
        ("w-max", "[base]\nw_max_radps = 200.0", "w_max_radps × dt_s"),
    ] {
        let file = edited(&dir, "paper-circle", name, gains(extra));
        let (code, err) = exits_with(&["validate", path(&file)]);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(err.contains(needle), "{name}: {needle:?} missing: {err}");
    }
    let file = edited(&dir, "paper-lab", "timeout", |t| {
        t.replace("timeout_s = 0.5", "timeout_s = 0.1")
    });
    let (code, err) = exits_with(&["validate", path(&file)]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("links.timeout_s = 0.1: must exceed the longest link delay, 12 ticks"),
        "{err}"
    );
}

// ---- point 4 (b): a controller that diverges anyway never stops the group ----------

/// Robot 2's estimate becomes NaN at tick 50 (the runtime's test hook): in process and
/// as processes, the run goes to its end, robot 2 sends zero commands marked invalid,
/// the event says so once, and the two CSVs are the same to the byte.
#[test]
fn a_diverged_controller_sends_zero_commands_and_the_run_goes_on_in_both_modes() {
    let run = |in_process: bool| {
        let dir = temp_dir(if in_process { "nan-in" } else { "nan-procs" });
        let mut cmd = group_proc();
        cmd.env(robot_proc::robot::POISON_VAR, "2@50").args([
            "run",
            "--json",
            "--progress",
            "off",
            "--until-s",
            "3",
            "--out",
            path(&dir),
        ]);
        if in_process {
            cmd.arg("--in-process");
        }
        let out = within(cmd, Duration::from_secs(60));
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s = summary(&out.stdout);
        let csv = std::fs::read(dir.join("timeseries.csv")).expect("timeseries.csv");
        (s, csv)
    };
    let (inside, csv_inside) = run(true);
    let (procs, csv_procs) = run(false);
    for s in [&inside, &procs] {
        assert_eq!(s["ticks"], 300, "{s}");
        let invalid: Vec<_> = s["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["kind"] == "invalid-command")
            .map(|e| (e["tick"].as_u64().unwrap(), e["robot"].as_u64().unwrap()))
            .collect();
        assert_eq!(invalid, vec![(50, 2)], "once, at its onset: {s}");
        // its NaN estimates reach its neighbours, who refuse them
        assert!(s["rejected_messages"].as_u64().unwrap() > 0, "{s}");
    }
    assert!(
        csv_inside == csv_procs,
        "in process and as processes differ"
    );
    // its own reference is NaN (honestly recorded), but its base, braked by the zero
    // commands, stands still at a finite pose
    let text = String::from_utf8(csv_procs).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let last: Vec<f64> = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let column = |name: &str| last[header.iter().position(|h| *h == name).unwrap()];
    for name in ["x2_m", "y2_m", "theta2_rad", "v2_m_s", "w2_rad_s"] {
        assert!(column(name).is_finite(), "{name} = {}", column(name));
    }
    assert!(
        column("x_ref2_m").is_nan(),
        "robot 2's reference is its NaN estimate"
    );
    assert!(
        column("v2_m_s").abs() < 1e-3,
        "braked: v2 = {}",
        column("v2_m_s")
    );
    assert_eq!(column("alive2"), 1.0);
}

/// Numbers of the shipped scenarios (with `[gains]` and `[base]` spelled out, so their
/// fields can be mutated too) — every mutation that validates runs as a short
/// multi-process run that must end, well, within 20 s.
#[test]
fn every_accepted_mutation_of_a_shipped_scenario_runs_to_its_end() {
    let dir = temp_dir("mutations");
    let spelled_out = "\n[gains]\nzeta = 0.9\ng = 200.0\nk_v = 10.0\nk_w = 10.0\ngamma = 2.0\nalpha = 0.1\nk_ij = 2.0\nkappa = 0.0\nhold_speed_mps = 0.02\n\n[base]\nsigma = [0.24089, 0.2424, 0.99629, 1.0915]\nv_max_mps = 0.7\nw_max_radps = 3.14159\nefficiency = 1.0\ncmd_timeout_s = 0.5\n";
    let factor = prop_oneof![
        Just(0.0),
        Just(-1.0),
        Just(1e-6),
        Just(0.1),
        Just(0.5),
        Just(2.0),
        Just(5.0),
        Just(30.0),
        Just(1e3),
        Just(1e9),
        Just(1e300),
    ];
    let integer = prop_oneof![
        Just(0i64),
        Just(1),
        Just(2),
        Just(9),
        Just(64),
        Just(65),
        Just(1000),
        Just(i64::MAX),
    ];
    let strategy = (0..EMBEDDED.len(), any::<usize>(), factor, integer);
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 24,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    );
    let (accepted, case) = (Cell::new(0), Cell::new(0));
    let started = Instant::now();
    runner
        .run(&strategy, |(which, at, factor, integer)| {
            case.set(case.get() + 1);
            let text = format!("{}{spelled_out}", EMBEDDED[which].text);
            let mutated = mutate_number(&text, at, factor, integer);
            let file = dir.join(format!("case-{}.toml", case.get()));
            std::fs::write(&file, &mutated).unwrap();
            if scenarios::load(path(&file)).is_err() {
                return Ok(());
            }
            accepted.set(accepted.get() + 1);
            let mut cmd = group_proc();
            cmd.args([
                "run",
                "--scenario",
                path(&file),
                "--until-s",
                "0.5",
                "--json",
                "--progress",
                "off",
            ]);
            let out = within(cmd, Duration::from_secs(20));
            prop_assert!(
                out.status.success(),
                "{file:?} validates but its run failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            Ok(())
        })
        .unwrap();
    // the mutations must exercise runs, not only the validator
    let accepted = accepted.get();
    assert!(accepted >= 6, "only {accepted} of 24 mutations validated");
    eprintln!(
        "{accepted} of 24 mutations validated and ran, in {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

/// The `at`-th number of the values of `text` (not in strings or comments) scaled by
/// `factor`, or replaced by `integer` if it is an integer.
fn mutate_number(text: &str, at: usize, factor: f64, integer: i64) -> String {
    let mut spans = Vec::new();
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        if let Some(eq) = line.find(" = ") {
            let value = &line[eq + 3..];
            if !line.trim_start().starts_with('#') && !value.contains('"') {
                spans.extend(
                    number_spans(value)
                        .into_iter()
                        .map(|(a, b)| (offset + eq + 3 + a, offset + eq + 3 + b)),
                );
            }
        }
        offset += line.len();
    }
    let Some(&(a, b)) = spans.get(at % spans.len().max(1)) else {
        return text.to_owned();
    };
    let token = &text[a..b];
    let replacement = if token.contains(['.', 'e', 'E']) {
        format!("{:?}", token.parse::<f64>().unwrap_or(1.0) * factor)
    } else {
        integer.to_string()
    };
    format!("{}{replacement}{}", &text[..a], &text[b..])
}

/// Byte ranges of the numbers in `s`.
fn number_spans(s: &str) -> Vec<(usize, usize)> {
    let bytes = s.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let starts = bytes[i].is_ascii_digit()
            || (bytes[i] == b'-' && bytes.get(i + 1).is_some_and(u8::is_ascii_digit));
        let inside_word = i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        if starts && !inside_word {
            let start = i;
            i += 1;
            while i < bytes.len()
                && (bytes[i].is_ascii_digit()
                    || matches!(bytes[i], b'.' | b'e' | b'E' | b'_')
                    || (matches!(bytes[i], b'-' | b'+') && matches!(bytes[i - 1], b'e' | b'E')))
            {
                i += 1;
            }
            spans.push((start, i));
        } else {
            i += 1;
        }
    }
    spans
}

// ---- point 7: each a clear error ------------------------------------------------------

#[test]
fn a_formation_count_beyond_the_limit_is_refused_not_cut() {
    let dir = temp_dir("count");
    for count in ["65", "100000"] {
        let file = edited(&dir, "ring-16", &format!("count-{count}"), |t| {
            t.replace("count = 16", &format!("count = {count}"))
        });
        let (code, err) = exits_with(&["validate", path(&file)]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(&format!(
                "formation.count = {count}: a group has 1..=64 robots"
            )),
            "{err}"
        );
    }
}

#[test]
fn a_run_of_zero_ticks_is_refused() {
    for args in [
        &["run", "--until-s", "1e-9"][..],
        &["run", "--in-process", "--until-s", "0.004"][..],
    ] {
        let (code, err) = exits_with(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(
            err.contains("rounds to 0 ticks") && err.contains("at least one tick"),
            "{err}"
        );
    }
}

#[test]
fn a_seed_beyond_what_toml_can_hold_is_refused_at_parse() {
    let (code, err) = exits_with(&["run", "--seed", "9223372036854775808"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("0..=9223372036854775807"), "{err}");
    let (code, err) = exits_with(&[
        "run",
        "--in-process",
        "--until-s",
        "0.05",
        "--seed",
        "9223372036854775807",
    ]);
    assert_eq!(code, 0, "the largest seed runs: {err}");
}

#[test]
fn a_directory_fifo_or_link_loop_as_scenario_is_named_for_what_it_is() {
    let dir = temp_dir("not-a-file");
    let fifo = dir.join("pipe.toml");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success(), "mkfifo");
    let (a, b) = (dir.join("a.toml"), dir.join("b.toml"));
    std::os::unix::fs::symlink(&b, &a).unwrap();
    std::os::unix::fs::symlink(&a, &b).unwrap();
    let folder = dir.join("folder");
    std::fs::create_dir(&folder).unwrap();
    for (file, what) in [
        (&folder, "is a directory"),
        (&fifo, "is a FIFO"),
        (&a, "is a symbolic link that loops"),
    ] {
        // opening the FIFO would block: the bounded wait fails the test if it does
        let (code, err) = exits_with(&["run", "--scenario", path(file)]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(&format!("{} {what}, not a regular file", path(file))),
            "{err}"
        );
    }
}

#[test]
fn invalid_utf8_in_a_scenario_names_line_and_column() {
    let dir = temp_dir("utf8");
    let file = dir.join("latin1.toml");
    let mut bytes = b"name = \"x\"\n# caf".to_vec();
    bytes.extend([0xe9, b'\n']);
    std::fs::write(&file, bytes).unwrap();
    let (code, err) = exits_with(&["validate", path(&file)]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(&format!("{}:2:6: not UTF-8 text (byte 0xe9)", path(&file))),
        "{err}"
    );
}

/// A full disk: a 64 kB tmpfs mounted on the `--out` folder (the tests run as root, as
/// CI does), filled by the record — the error names the file; and `/dev/full` behind a
/// figure's name.
#[test]
fn a_full_disk_names_the_file_it_could_not_write() {
    for in_process in [true, false] {
        let dir = temp_dir("full");
        let mounted = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
            .arg(&dir)
            .status()
            .expect("run mount");
        assert!(
            mounted.success(),
            "mounting a tmpfs needs root (CI runs as root)"
        );
        let mut args = vec!["run", "--until-s", "20", "--json", "--out", path(&dir)];
        if in_process {
            args.push("--in-process");
        }
        let (code, err) = exits_with(&args);
        let _ = std::process::Command::new("umount").arg(&dir).status();
        assert_eq!(code, 1, "{err}");
        let named = path(&dir.join("timeseries.csv")).to_owned();
        assert!(
            err.contains(&named) && err.contains("No space left on device"),
            "{err}"
        );
    }
    let dir = temp_dir("full");
    std::os::unix::fs::symlink("/dev/full", dir.join("trajectories.svg")).unwrap();
    let (code, err) = exits_with(&[
        "run",
        "--until-s",
        "1",
        "--json",
        "--in-process",
        "--out",
        path(&dir),
    ]);
    assert_eq!(code, 1, "{err}");
    let named = path(&dir.join("trajectories.svg")).to_owned();
    assert!(
        err.contains(&named) && err.contains("No space left on device"),
        "{err}"
    );
}

/// 64 robots under `ulimit -n 256`: with the hard limit at 256 the run is refused with
/// what to raise it to; with only the soft limit at 256 it is raised and the run works.
#[test]
fn a_run_that_needs_more_descriptors_than_the_limit_is_refused_or_the_limit_raised() {
    let dir = temp_dir("nofile");
    let file = edited(&dir, "ring-16", "ring-64", |t| {
        t.replace("count = 16", "count = 64")
    });
    let under = |ulimit: &str| {
        let mut cmd = Command::new("sh");
        cmd.arg("-c")
            .arg(format!(
                "ulimit {ulimit} 256 && exec \"$0\" run --scenario \"$1\" --until-s 0.2 --json --progress off"
            ))
            .arg(integration::bin_dir().join("group_proc"))
            .arg(&file);
        within(cmd, Duration::from_secs(60))
    };
    let hard = under("-n");
    let err = String::from_utf8_lossy(&hard.stderr);
    assert_eq!(hard.status.code(), Some(1), "{err}");
    assert!(
        err.contains("hard limit (RLIMIT_NOFILE) is 256")
            && err.contains("raise it to at least 1088"),
        "{err}"
    );
    let (_, hard_limit) =
        nix::sys::resource::getrlimit(nix::sys::resource::Resource::RLIMIT_NOFILE).unwrap();
    if hard_limit
        < group_proc::running::limits::descriptors_needed(&scenarios::load(path(&file)).unwrap())
    {
        eprintln!("hard limit {hard_limit}: the raise cannot be tested here");
        return;
    }
    let soft = under("-Sn");
    assert!(
        soft.status.success(),
        "{}",
        String::from_utf8_lossy(&soft.stderr)
    );
    let s = summary(&soft.stdout);
    assert_eq!(s["robot_processes"], 64);
    assert_eq!(s["ticks"], 20);
}

#[test]
fn control_characters_in_names_are_refused() {
    let dir = temp_dir("control-chars");
    for (name, field) in [
        (
            "name = \"red\\u001b[31m\\u0007\"",
            "name = \"red\\u{1b}[31m\\u{7}\"",
        ),
        ("name = \"nul\\u0000\"", "name = \"nul\\0\""),
        (
            "description = \"bell\\u0007\"",
            "description = \"bell\\u{7}\"",
        ),
    ] {
        let file = edited(&dir, "paper-circle", "names", |t| {
            let key = if name.starts_with("name") {
                "name = "
            } else {
                "description = "
            };
            let line = t.lines().find(|l| l.starts_with(key)).unwrap();
            t.replace(line, name)
        });
        let (code, err) = exits_with(&["validate", path(&file)]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(&format!("{field}: must not contain control characters")),
            "{err}"
        );
    }
}

#[test]
fn an_unusable_out_folder_is_bad_input_with_the_path_named() {
    let dir = temp_dir("bad-out");
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let below = file.join("sub");
    for (out, why) in [
        (&file, "exists and is not a folder"),
        (&below, "cannot create the folder"),
    ] {
        let (code, err) = exits_with(&[
            "run",
            "--in-process",
            "--until-s",
            "0.1",
            "--out",
            path(out),
        ]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(&format!("--out {}: {why}", path(out))),
            "{err}"
        );
    }
}

#[test]
fn bench_refuses_group_sizes_it_cannot_run() {
    for robots in ["0", "65", "1,65"] {
        let (code, err) = exits_with(&["bench", "--latency-only", "--robots", robots]);
        assert_eq!(code, 2, "{robots}: {err}");
        assert!(
            err.contains("--robots") && err.contains("not in 1..=64"),
            "{err}"
        );
    }
    for (flag, value) in [
        ("--lockstep-s", "inf"),
        ("--lockstep-s", "NaN"),
        ("--realtime-s", "1e9"),
        ("--lockstep-s=-1", ""),
    ] {
        let args: Vec<&str> = ["bench", flag]
            .into_iter()
            .chain((!value.is_empty()).then_some(value))
            .collect();
        let (code, err) = exits_with(&args);
        assert_eq!(code, 2, "{flag} {value}: {err}");
        assert!(
            err.contains("give a number of seconds in [0, 86400]"),
            "{err}"
        );
    }
    let (code, err) = exits_with(&["bench", "--rounds", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--rounds"), "{err}");
}

/// A launch request whose run name leaves no room for the host suffix (38 characters)
/// is answered with the reason, and the agent goes on serving.
#[test]
fn a_host_agent_answers_a_run_name_too_long_and_keeps_serving() {
    let dir = temp_dir("agent-long-run");
    // held for the test: the agent binds its port with nobody able to take it first
    let ports = [(); 3].map(|()| integration::Port::reserve());
    let [a, b, agent] = [0, 1, 2].map(|k| ports[k].endpoint());
    let placement = format!(
        "[placement]\n[[placement.hosts]]\nname = \"a\"\nbridge = \"{a}\"\nrobots = [1, 2]\n\n[[placement.hosts]]\nname = \"b\"\nbridge = \"{b}\"\nagent = \"{agent}\"\nrobots = [3]\n"
    );
    let file = integration::scenario_file(&dir, "paper-lab", "lab-long", &placement);
    let scenario = scenarios::load(path(&file)).unwrap();
    let toml = scenario.to_toml().unwrap();
    let certs = dir.join("certs");
    group_proc::hosts::certs::make(
        &certs,
        &group_proc::hosts::certs::Members {
            hosts: vec!["a".into(), "b".into()],
            viewers: vec![],
            supervisors: vec!["a".into()],
        },
        1,
    )
    .unwrap();
    let links = group_proc::hosts::net::Security::Certs(certs.clone())
        .links("a")
        .unwrap();
    let mut host = group_proc()
        .args(["host", "--name", "b", "--listen", &agent, "--certs"])
        .arg(&certs)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let placement = scenario.placement.as_ref().unwrap();
    for len in [38, 40] {
        let run = shared_types::services::RunPrefix::new(&"r".repeat(len)).unwrap();
        let key = group_proc::hosts::seal::RunKey::generate().unwrap();
        let request = group_proc::hosts::net::LaunchRequest {
            run: run.to_string(),
            host: String::new(),
            scenario: toml.clone(),
            wait: shared_types::transport::WaitStrategy::Block,
            spin_us: 30,
            realtime: false,
            key: key.to_hex(),
        };
        let refused =
            group_proc::hosts::remote::Remote::launch(placement, &run, &key, request, &links)
                .err()
                .expect("the launch is refused");
        let why = refused.to_string();
        assert!(
            why.contains("host b") && why.contains("a run name has at most 37"),
            "{why}"
        );
        assert!(host.try_wait().unwrap().is_none(), "the agent exited");
    }
    let _ = host.kill();
    let _ = host.wait();
}
