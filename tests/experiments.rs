//! The paper's experiments side by side with ours (`group_proc paper`), time sync, the
//! link model and the estimator's delay compensation.

use group_proc::running::scenarios;
use integration::{capture, group_proc, run_json, summary, temp_dir};
use robot_proc::reference::Reference;
use serde_json::Value;
use shared_types::geometry::Xi;
use std::path::Path;
use std::sync::OnceLock;

/// `group_proc paper --json`, run once for the tests below.
fn paper() -> &'static [Value] {
    static RUNS: OnceLock<Vec<Value>> = OnceLock::new();
    RUNS.get_or_init(|| {
        let out = group_proc().args(["paper", "--json"]).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        // stderr is not a terminal here: still one progress line per run, in order
        let progress: Vec<&str> = stderr
            .lines()
            .filter(|l| l.starts_with("paper: run "))
            .collect();
        assert_eq!(
            progress.len(),
            group_proc::reporting::paper::RUNS.len(),
            "{stderr}"
        );
        for (k, line) in progress.iter().enumerate() {
            let head = format!(
                "paper: run {} of {}: ",
                k + 1,
                group_proc::reporting::paper::RUNS.len()
            );
            assert!(
                line.starts_with(&head) && line.contains(" done, "),
                "{line}"
            );
        }
        let v = summary(&out.stdout);
        v.as_array().expect("a JSON array").clone()
    })
}

fn row(scenario: &str, variant: &str) -> &'static Value {
    paper()
        .iter()
        .find(|s| s["scenario"] == scenario && s["variant"] == variant)
        .unwrap_or_else(|| panic!("no {scenario} {variant} run"))
}

fn pairs(s: &Value, key: &str) -> Vec<(String, f64)> {
    s["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (format!("{}-{}", p["i"], p["j"]), p[key].as_f64().unwrap()))
        .collect()
}

fn robots(s: &Value, key: &str) -> Vec<(u64, f64)> {
    s["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["id"].as_u64().unwrap(), r[key].as_f64().unwrap()))
        .collect()
}

#[test]
fn paper_runs_every_variant_with_the_summary_contract() {
    let runs = paper();
    let names: Vec<String> = runs
        .iter()
        .map(|s| {
            format!(
                "{} {}",
                s["scenario"].as_str().unwrap(),
                s["variant"].as_str().unwrap()
            )
        })
        .collect();
    assert_eq!(
        names,
        [
            "paper-circle feedforward",
            "paper-circle tracking-only",
            "paper-circle full",
            "paper-lab tracking-only",
            "paper-lab full",
            "saturation tracking-only",
            "saturation full",
            "saturation full-kappa",
            "mismatch full",
            "mismatch full"
        ]
    );
    for s in runs {
        assert_eq!(s["in_process"], false, "real multi-process runs");
        assert_eq!(s["robot_processes"], 3);
        for key in [
            "scenario",
            "mode",
            "control",
            "dt_s",
            "ticks",
            "sim_time_s",
            "wall_time_s",
            "variant",
            "start_skew_s",
            "start_skew_ticks",
            "sync_error_max_s",
            "sync_error_final_s",
            "time_sync",
            "delay_compensation",
            "formation_feedback_kappa",
            "links",
        ] {
            assert!(!s[key].is_null(), "{key} missing in {s}");
        }
        for p in s["pairs"].as_array().unwrap() {
            for key in [
                "distance_error_max_mm",
                "distance_error_final_mm",
                "distance_error_rms_mm",
                "shape_error_max_mm",
                "shape_error_max_cruise_mm",
            ] {
                assert!(p[key].is_f64(), "{key} missing in {p}");
            }
        }
        for r in s["robots"].as_array().unwrap() {
            for key in [
                "tracking_error_max_m",
                "tracking_error_rms_m",
                "u_kv_max_mps",
            ] {
                assert!(r[key].is_f64(), "{key} missing in {r}");
            }
        }
        let links = s["links"].as_array().unwrap();
        assert_eq!(links.len(), 6, "every directed link of 3 robots");
        for l in links {
            for key in ["from", "to", "sent", "dropped", "age_max_s"] {
                assert!(!l[key].is_null(), "{key} missing in {l}");
            }
        }
    }
}

/// The two mismatch rows (model.md §10): σ̂ fixed, then adapted by every robot; the
/// adaptive run tracks better and says which robots adapted.
#[test]
fn paper_shows_the_mismatch_with_fixed_and_with_adaptive_sigma_hat() {
    let rows: Vec<&Value> = paper()
        .iter()
        .filter(|s| s["scenario"] == "mismatch")
        .collect();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["adapting_robots"], serde_json::json!([]));
    assert_eq!(rows[1]["adapting_robots"], serde_json::json!([1, 2, 3]));
    let rms = |s: &Value| robots(s, "tracking_error_rms_m");
    for ((id, fixed), (_, adaptive)) in rms(rows[0]).into_iter().zip(rms(rows[1])) {
        assert!(
            adaptive < fixed,
            "robot {id}: rms e_R {adaptive} m against {fixed} m"
        );
    }
}

/// model.md §12 paper-lab with L1, sync and compensation: every pair within 0.5 mm (the
/// paper: 5.1–9.6 mm), every robot within 36 mm, a synchronous start, sync error under
/// 5 ms after the start and 1 ms at the end, every clock on robot 3's.
#[test]
fn paper_lab_with_sync_starts_together_and_beats_the_paper() {
    let s = row("paper-lab", "full");
    assert_eq!(s["time_sync"], true);
    assert_eq!(s["delay_compensation"], true);
    for (pair, ed) in pairs(s, "distance_error_max_mm") {
        assert!(ed <= 0.5, "pair {pair}: {ed} mm");
    }
    for (pair, es) in pairs(s, "shape_error_max_cruise_mm") {
        assert!(es <= 1.0, "pair {pair}: cruise e_s {es} mm");
    }
    for (id, er) in robots(s, "tracking_error_max_m") {
        assert!(er <= 0.036, "robot {id}: {er} m");
    }
    assert!(
        s["start_skew_ticks"].as_u64().unwrap() <= 1,
        "{}",
        s["start_skew_ticks"]
    );
    let sync_max = s["sync_error_max_s"].as_f64().unwrap();
    let sync_end = s["sync_error_final_s"].as_f64().unwrap();
    assert!(sync_max <= 0.005, "{sync_max} s");
    assert!(sync_end <= 0.001, "{sync_end} s");
    for (id, off) in robots(s, "clock_error_final_s") {
        assert!(
            off.abs() <= 0.001,
            "robot {id}'s clock is {off} s off robot 3's"
        );
    }
    let dropped: u64 = s["links"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["dropped"].as_u64().unwrap())
        .sum();
    assert!(dropped > 0, "2 % loss drops messages");
}

/// Without sync robot 1 starts 0.3 s late and slides along-track: e_s13 shows it.
#[test]
fn paper_lab_without_sync_starts_robot_1_late() {
    let s = row("paper-lab", "tracking-only");
    assert_eq!(s["time_sync"], false);
    assert_eq!(s["delay_compensation"], false);
    let skew = s["start_skew_s"].as_f64().unwrap();
    assert!((0.28..=0.32).contains(&skew), "start skew {skew} s");
    let e13 = pairs(s, "shape_error_max_mm")[1].1;
    assert!(e13 >= 20.0, "e_s13 {e13} mm");
}

#[test]
fn full_control_beats_the_paper_on_its_circle_too() {
    let s = row("paper-circle", "full");
    for (pair, ed) in pairs(s, "distance_error_max_mm") {
        assert!(ed <= 0.36, "pair {pair}: {ed} mm");
    }
    for (id, er) in robots(s, "tracking_error_max_m") {
        assert!(er <= 0.010, "robot {id}: {er} m");
    }
}

/// Robot 2 capped at 90 % of what its slot needs from t = 60 s: alone it falls behind,
/// the group layer holds the shape, formation feedback holds it tenfold better.
#[test]
fn saturation_is_held_by_the_group_layer_and_better_by_formation_feedback() {
    let e12 = |v: &str| pairs(row("saturation", v), "distance_error_max_mm")[0].1;
    assert!(e12("tracking-only") >= 50.0, "{}", e12("tracking-only"));
    assert!(e12("full") <= 5.0, "{}", e12("full"));
    assert!(e12("full-kappa") <= 0.5, "{}", e12("full-kappa"));
    assert_eq!(
        row("saturation", "full-kappa")["formation_feedback_kappa"],
        20.0
    );
    for (id, u) in robots(row("saturation", "full"), "u_kv_max_mps") {
        assert!(
            u > 0.0 && u < 1.0,
            "robot {id}'s largest kinematic demand {u} m/s"
        );
    }
}

/// Anti-windup (model.md §7): while robot 2's base limits it, its coupling term is frozen, so
/// its reference point never runs more than 0.1 m from its slot.
#[test]
fn anti_windup_keeps_the_saturated_robots_point_near_its_slot() {
    let s = scenarios::load("saturation").unwrap();
    let cap = capture(&s);
    let worst = cap
        .robots
        .values()
        .filter(|t| t.head.robot == 2)
        .map(|t| (t.head.x_ref - t.head.slot[0]).hypot(t.head.y_ref - t.head.slot[1]))
        .fold(0.0, f64::max);
    assert!(worst <= 0.1, "p_2 ran {worst} m from its slot");
    let limited = cap
        .plant
        .values()
        .filter(|p| p.records[1].flags & shared_types::messages::LIMITED_LINEAR != 0)
        .count();
    assert!(
        limited > 1000,
        "robot 2's base limited it for {limited} ticks only"
    );
}

fn csv(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("timeseries.csv")).unwrap()
}

fn lab_run(dir: &Path, extra: &[&str]) -> Value {
    let dir = dir.display().to_string();
    let args = ["run", "--scenario", "paper-lab", "--json", "--out", &dir];
    run_json(args.iter().chain(extra))
}

/// Loss and jitter come from seeded per-link streams drawn in send order, so they do
/// not depend on process scheduling.
#[test]
fn lossy_jittery_runs_are_deterministic_for_a_seed_and_differ_across_seeds() {
    let (a, b, c, d) = (
        temp_dir("lab-a"),
        temp_dir("lab-b"),
        temp_dir("lab-c"),
        temp_dir("lab-d"),
    );
    let sa = lab_run(&a, &[]);
    lab_run(&b, &[]);
    lab_run(&c, &["--in-process"]);
    let sd = lab_run(&d, &["--seed", "2", "--in-process"]);
    assert!(csv(&a) == csv(&b), "two multi-process runs differ");
    assert!(csv(&a) == csv(&c), "multi-process and in-process differ");
    assert!(csv(&a) != csv(&d), "another seed, the same run");
    assert_ne!(sa["links"], sd["links"], "another seed, other drops");
}

/// The estimator on a circle with 100 ms links: with compensation every robot's ξ_i
/// stays within 1 mm of ξ_d; without, it lags by 5 mm or more. (From t = 1 s: at the
/// start the reference steps to 0.1 m/s, and every estimate is one tick, 1 mm, behind.)
#[test]
fn delay_compensation_keeps_the_estimate_on_the_reference() {
    let lag = |compensation: bool| {
        let mut s = scenarios::load("paper-circle").unwrap();
        s.links.delay_ticks = 10;
        s.links.compensation = compensation;
        let reference = Reference::new(&s.trajectory);
        capture(&s)
            .robots
            .values()
            .filter(|t| t.head.tau_s >= 1.0)
            .map(|t| {
                let xi = Xi::from_array(t.head.xi);
                let truth = reference.sample(t.head.tau_s - s.t_start_s).xi;
                (xi.x - truth.x).hypot(xi.y - truth.y)
            })
            .fold(0.0, f64::max)
    };
    let (on, off) = (lag(true), lag(false));
    eprintln!("estimate vs ξ_d with 100 ms links: {on:.2e} m compensated, {off:.2e} m not");
    assert!(on <= 0.001, "{on}");
    assert!(off >= 0.005, "{off}");
}
