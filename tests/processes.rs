//! Real multi-process runs: the processes a run starts, what it leaves behind, and
//! determinism across processes.

use integration::{alive, children_of, group_proc, leftover_files, run_json, summary, temp_dir};
use std::ffi::OsString;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// paper-circle stretched to 300 s of simulated time (a few seconds of wall time), so
/// the test sees the children while they run; then every child is gone and the run's
/// shared memory with them.
#[test]
fn run_starts_one_plant_and_a_process_per_robot_and_leaves_nothing_behind() {
    let mut child = group_proc()
        .args(["run", "--json", "--until-s", "300"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let pid = child.id();
    let deadline = Instant::now() + Duration::from_secs(30);
    let seen = loop {
        let kids = children_of(pid);
        let robots = kids.iter().filter(|(_, c)| c == "robot_proc").count();
        let plants = kids.iter().filter(|(_, c)| c == "plant_proc").count();
        if robots == 3 && plants == 1 {
            break kids;
        }
        assert!(
            Instant::now() < deadline,
            "never saw 3 robot_proc + 1 plant_proc children of {pid}: {kids:?}"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before its children were seen"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(seen.len(), 4, "no other children: {seen:?}");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}", out.status);
    let s = summary(&out.stdout);
    assert_eq!(s["robot_processes"], 3);
    assert_eq!(s["ticks"], 30_000);
    for (p, name) in &seen {
        assert!(!alive(*p), "{name} ({p}) outlived the run");
    }
    let prefix = s["service_prefix"].as_str().unwrap();
    assert!(!prefix.is_empty());
    assert_eq!(leftover_files(prefix), Vec::<std::path::PathBuf>::new());
}

fn run_to(dir: &Path, extra: &[&str]) -> serde_json::Value {
    let args: Vec<OsString> = ["run", "--json", "--out"]
        .iter()
        .map(OsString::from)
        .chain([dir.as_os_str().to_owned()])
        .chain(extra.iter().map(OsString::from))
        .collect();
    let s = run_json(args);
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s, on_disk, "summary.json is what --json printed");
    s
}

#[test]
fn lockstep_runs_are_bit_for_bit_reproducible_across_processes_and_in_process() {
    let (a, b, c) = (temp_dir("det-a"), temp_dir("det-b"), temp_dir("det-c"));
    run_to(&a, &[]);
    run_to(&b, &[]);
    run_to(&c, &["--in-process"]);
    let csv = |d: &Path| std::fs::read(d.join("timeseries.csv")).unwrap();
    let (ca, cb, cc) = (csv(&a), csv(&b), csv(&c));
    assert_eq!(
        ca.iter().filter(|&&b| b == b'\n').count(),
        9426,
        "header + 9425 rows"
    );
    assert!(ca == cb, "two multi-process runs differ");
    assert!(ca == cc, "multi-process and in-process runs differ");
}

/// model.md §15 gains, group layer on: every pair within 0.36 mm (10× under the paper's best,
/// 3.6 mm), every robot within 10 mm of its slot (the paper: 34–42 mm).
#[test]
fn full_control_beats_the_papers_figures_tenfold() {
    let s = run_to(&temp_dir("full"), &["--control", "full"]);
    assert_eq!(s["control"], "full");
    assert_eq!(s["in_process"], false);
    for p in s["pairs"].as_array().unwrap() {
        let ed = p["distance_error_max_mm"].as_f64().unwrap();
        assert!(ed <= 0.36, "pair {}-{}: {ed} mm", p["i"], p["j"]);
    }
    for r in s["robots"].as_array().unwrap() {
        let er = r["tracking_error_max_m"].as_f64().unwrap();
        assert!(er <= 0.010, "robot {}: {er} m", r["id"]);
    }
}

/// Feed-forward only shows the paper's "without" pattern: the pairs with robot 2 open
/// up (its drive is 5 % weak), the outer pair barely moves.
#[test]
fn feedforward_shows_the_papers_without_pattern() {
    let s = run_to(&temp_dir("ff"), &["--control", "feedforward"]);
    assert_eq!(s["control"], "feedforward");
    let ed = |k: usize| s["pairs"][k]["distance_error_max_mm"].as_f64().unwrap();
    let (e12, e13, e23) = (ed(0), ed(1), ed(2));
    assert!(e12 > 20.0 && e23 > 20.0, "{e12} {e23}");
    assert!(e13 < e12 / 3.0 && e13 < e23 / 3.0, "{e12} {e13} {e23}");
}

#[test]
fn tracking_only_is_reported_as_such_and_keeps_the_shape_to_a_fraction_of_a_millimetre() {
    let s = run_to(
        &temp_dir("tracking"),
        &["--control", "tracking-only", "--in-process"],
    );
    assert_eq!(s["control"], "tracking-only");
    assert_eq!(s["in_process"], true);
    for p in s["pairs"].as_array().unwrap() {
        assert!(p["distance_error_max_mm"].as_f64().unwrap() < 1.0);
    }
}
