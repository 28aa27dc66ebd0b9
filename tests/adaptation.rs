//! Online adaptation of σ̂ under model mismatch (model.md §10) and the start skew of
//! model.md §11: the acceptance tests of issue 15.

use group_proc::reporting::metrics::{Figures, Metrics};
use group_proc::running::record::{Recorder, TelemetrySink};
use group_proc::running::scenarios;
use integration::{group_proc, run_json, scenario_file, temp_dir};
use robot_proc::adaptation::PROJECTION;
use serde_json::Value;
use shared_types::messages::{PlantTelemetry, RobotTelemetry};
use shared_types::scenario::Scenario;
use std::ffi::OsString;
use std::path::Path;

/// `run --in-process --json --out dir` with `extra`; the summary, and the CSV's rows as
/// (header, values).
fn run_csv(dir: &Path, scenario: &str, extra: &[&str]) -> (Value, Vec<String>, Vec<Vec<f64>>) {
    let args: Vec<OsString> = ["run", "--json", "--progress", "off", "--scenario", scenario]
        .iter()
        .map(OsString::from)
        .chain(["--out".into(), dir.as_os_str().to_owned()])
        .chain(extra.iter().map(OsString::from))
        .collect();
    let s = run_json(args);
    let text = std::fs::read_to_string(dir.join("timeseries.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (s, header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

/// max e_Ri over t ≥ `from` s, per robot 1..=3, m.
fn tracking_after(header: &[String], rows: &[Vec<f64>], from: f64) -> Vec<f64> {
    (1..=3)
        .map(|id| {
            let c = column(header, &format!("e_R{id}_m"));
            rows.iter()
                .filter(|r| r[0] >= from)
                .map(|r| r[c])
                .fold(0.0, f64::max)
        })
        .collect()
}

fn distance_max(s: &Value) -> Vec<f64> {
    s["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["distance_error_max_mm"].as_f64().unwrap())
        .collect()
}

/// `mismatch` (every base's σ 1.5 × the controllers' σ̂): with adaptation the largest
/// tracking error after the start transient is at most half the fixed-σ̂ run's, no
/// pair's largest distance error grows (the normalised law keeps the formation rigid
/// while it learns, model.md §10), σ̂ moves, and the figure of σ̂_i(t) is drawn.
#[test]
fn adaptation_halves_the_tracking_error_under_mismatch_and_keeps_the_distances() {
    let (fixed_dir, adaptive_dir) = (temp_dir("mismatch-fixed"), temp_dir("mismatch-adaptive"));
    let (fixed, header, fixed_rows) = run_csv(&fixed_dir, "mismatch", &["--in-process"]);
    let (adaptive, _, adaptive_rows) = run_csv(
        &adaptive_dir,
        "mismatch",
        &["--in-process", "--adaptation", "on"],
    );
    assert_eq!(fixed["adapting_robots"], serde_json::json!([]));
    assert_eq!(adaptive["adapting_robots"], serde_json::json!([1, 2, 3]));
    let before = tracking_after(&header, &fixed_rows, 20.0);
    let after = tracking_after(&header, &adaptive_rows, 20.0);
    eprintln!("max e_R over t ≥ 20 s: fixed {before:?} m, adaptive {after:?} m");
    for (id, (b, a)) in before.iter().zip(&after).enumerate() {
        assert!(*b > 0.005, "robot {}: the mismatch shows ({b} m)", id + 1);
        assert!(a <= &(b / 2.0), "robot {}: {a} m against {b} m", id + 1);
    }
    let (ed_fixed, ed_adaptive) = (distance_max(&fixed), distance_max(&adaptive));
    eprintln!("max |e_d|: fixed {ed_fixed:?} mm, adaptive {ed_adaptive:?} mm");
    for (f, a) in ed_fixed.iter().zip(&ed_adaptive) {
        assert!(a <= f, "e_d grew: {a} mm against {f} mm");
    }
    // σ̂3 of robot 1 learned most of the way to its plant's 1.494 from the nominal 0.996
    let s3 = column(&header, "sigma_hat1_3");
    let last = adaptive_rows.last().unwrap()[s3];
    assert!((1.4..=1.6).contains(&last), "σ̂3 of robot 1 ends at {last}");
    assert_eq!(fixed_rows.last().unwrap()[s3], 0.99629, "fixed stays fixed");
    assert!(adaptive_dir.join("sigma_hat.svg").is_file());
    assert!(
        !fixed_dir.join("sigma_hat.svg").exists(),
        "no σ̂ figure where σ̂ is fixed"
    );
}

/// The second base (model.md §3, §12): the controllers' Pioneer-class σ̂ against a base
/// that is off in both directions; adaptation raises σ̂3, lowers σ̂4, halves the error.
#[test]
fn adaptation_learns_a_second_base_off_in_both_directions() {
    let (fixed, header, fixed_rows) =
        run_csv(&temp_dir("second-fixed"), "second-base", &["--in-process"]);
    let (_, _, rows) = run_csv(
        &temp_dir("second-adaptive"),
        "second-base",
        &["--in-process", "--adaptation", "on"],
    );
    assert_eq!(fixed["scenario"], "second-base");
    let (before, after) = (
        tracking_after(&header, &fixed_rows, 20.0),
        tracking_after(&header, &rows, 20.0),
    );
    for (b, a) in before.iter().zip(&after) {
        assert!(a <= &(b / 2.0), "{a} m against {b} m");
    }
    let last = rows.last().unwrap();
    assert!(last[column(&header, "sigma_hat2_3")] > 0.99629 * 1.1);
    assert!(last[column(&header, "sigma_hat2_4")] < 1.0915 * 0.95);
}

/// What a long run keeps, without holding its rows: per lap the largest e_R of any robot,
/// and every σ̂ against its projection bounds.
struct Laps {
    metrics: Metrics,
    dt: f64,
    lap_s: f64,
    laps: Vec<f64>,
    nominal: Vec<[f64; 4]>,
    outside: Vec<String>,
    robots: u64,
}

impl TelemetrySink for Laps {
    fn plant(&mut self, t: &PlantTelemetry) -> std::io::Result<()> {
        let time = t.head.tick as f64 * self.dt;
        let lap = (time / self.lap_s) as usize;
        let worst = self
            .metrics
            .tracking_errors(time, t)
            .into_iter()
            .fold(0.0, f64::max);
        if lap < self.laps.len() {
            self.laps[lap] = self.laps[lap].max(worst);
        }
        Ok(())
    }
    fn robot(&mut self, t: &RobotTelemetry) -> std::io::Result<()> {
        self.robots += 1;
        let nominal = self.nominal[t.head.robot as usize - 1];
        for (k, n) in nominal.iter().enumerate() {
            let (lo, hi) = (PROJECTION.0 * n, PROJECTION.1 * n);
            if !(lo..=hi).contains(&t.head.sigma_hat[k]) {
                self.outside.push(format!(
                    "tick {}: robot {} σ̂{} = {}",
                    t.head.tick,
                    t.head.robot,
                    k + 1,
                    t.head.sigma_hat[k]
                ));
            }
        }
        Ok(())
    }
}

/// Ten laps of the circle on the `mismatch` bases with adaptation: every σ̂ stays within
/// its projection bounds at every tick, and the last lap's largest tracking error is no
/// larger than the second lap's — no slow drift into trouble.
#[test]
fn ten_laps_with_adaptation_stay_in_bounds_and_do_not_drift() {
    let mut s = scenarios::load("mismatch").unwrap();
    let shared_types::scenario::Trajectory::Circle {
        sweep_deg,
        radius_m,
        speed_mps,
        ..
    } = &mut s.trajectory
    else {
        panic!("mismatch drives a circle");
    };
    *sweep_deg = 3600.0;
    let lap_s = std::f64::consts::TAU * *radius_m / *speed_mps;
    s.gains.adaptation = true;
    let mut laps = Laps {
        metrics: Metrics::new(&s),
        dt: s.dt_s,
        lap_s,
        laps: vec![0.0; 10],
        nominal: (1..=64).map(|id| s.base_of(id).model()).collect(),
        outside: Vec::new(),
        robots: 0,
    };
    let ticks = group_proc::running::engine::run(&s, None, &mut laps).unwrap();
    assert_eq!(laps.robots, 3 * ticks, "every robot reported every tick");
    assert!(laps.outside.is_empty(), "{:?}", &laps.outside[..]);
    eprintln!("largest e_R per lap, m: {:?}", laps.laps);
    assert!(
        laps.laps[9] <= laps.laps[1],
        "lap 10: {} m, lap 2: {} m",
        laps.laps[9],
        laps.laps[1]
    );
}

/// The figures of the `paper` table (max e_d, cruise e_s, max e_R, skew, sync error).
fn table_figures(f: &Figures) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for p in &f.pairs {
        out.push((format!("e_d{}{}", p.i, p.j), p.distance_error_max_mm));
        out.push((format!("e_s{}{}", p.i, p.j), p.shape_error_max_cruise_mm));
    }
    for r in &f.robots {
        out.push((format!("e_R{}", r.id), r.tracking_error_max_m));
    }
    out.push(("start skew".to_owned(), f.start_skew_s));
    out.push(("sync error".to_owned(), f.sync_error_max_s));
    out
}

fn figures_of(s: &Scenario) -> Figures {
    let mut recorder = Recorder::new(s, None).unwrap();
    group_proc::running::engine::run(s, None, &mut recorder).unwrap();
    recorder.finish().unwrap().figures
}

/// With no mismatch (paper-circle) adaptation must not hurt: no figure of the `paper`
/// table moves by more than 10 % (a figure that is 0 stays 0).
#[test]
fn adaptation_without_mismatch_changes_no_paper_figure_by_more_than_ten_percent() {
    let mut s = scenarios::load("paper-circle").unwrap();
    let fixed = table_figures(&figures_of(&s));
    s.gains.adaptation = true;
    let adaptive = table_figures(&figures_of(&s));
    for ((name, f), (_, a)) in fixed.iter().zip(&adaptive) {
        eprintln!("{name}: fixed {f:.6}, adaptive {a:.6}");
        assert!((a - f).abs() <= 0.1 * f.abs(), "{name}: {a} against {f}");
    }
}

/// The law with the leak towards the starting model (model.md §10): a leak leaves a
/// velocity error that Γ cannot remove, so the steady error grows with λ.
#[test]
fn a_leak_towards_the_starting_model_trades_the_gain_away() {
    let after = |leak: f64| {
        let mut s = scenarios::load("mismatch").unwrap();
        s.gains.adaptation = true;
        s.gains.adaptation_leak = leak;
        s.duration_s = Some(40.0);
        let mut metrics = Worst::new(&s, 30.0);
        group_proc::running::engine::run(&s, None, &mut metrics).unwrap();
        metrics.worst
    };
    let (none, small, large) = (after(0.0), after(0.01), after(0.1));
    eprintln!("max e_R over 30–40 s: λ = 0 {none} m, 0.01 {small} m, 0.1 {large} m");
    assert!(none < small && small < large, "{none} {small} {large}");
}

/// The largest e_R of any robot from `from` s on.
struct Worst {
    metrics: Metrics,
    dt: f64,
    from: f64,
    worst: f64,
}

impl Worst {
    fn new(s: &Scenario, from: f64) -> Self {
        Self {
            metrics: Metrics::new(s),
            dt: s.dt_s,
            from,
            worst: 0.0,
        }
    }
}

impl TelemetrySink for Worst {
    fn plant(&mut self, t: &PlantTelemetry) -> std::io::Result<()> {
        let time = t.head.tick as f64 * self.dt;
        if time >= self.from {
            let e = self.metrics.tracking_errors(time, t);
            self.worst = e.into_iter().fold(self.worst, f64::max);
        }
        Ok(())
    }
    fn robot(&mut self, _: &RobotTelemetry) -> std::io::Result<()> {
        Ok(())
    }
}

/// Deterministic with adaptation on: a lockstep run over processes equals the
/// in-process run byte for byte (σ̂ columns included).
#[test]
fn adaptive_runs_over_processes_equal_the_in_process_run_byte_for_byte() {
    let (a, b) = (temp_dir("adaptive-mp"), temp_dir("adaptive-ip"));
    let (sa, ..) = run_csv(&a, "mismatch", &["--adaptation", "on", "--until-s", "30"]);
    let (sb, ..) = run_csv(
        &b,
        "mismatch",
        &["--adaptation", "on", "--until-s", "30", "--in-process"],
    );
    assert_eq!(sa["in_process"], false);
    assert_eq!(sb["in_process"], true);
    let csv = |d: &Path| std::fs::read(d.join("timeseries.csv")).unwrap();
    let (ca, cb) = (csv(&a), csv(&b));
    assert_eq!(ca.iter().filter(|&&c| c == b'\n').count(), 3001);
    assert!(ca == cb, "multi-process and in-process runs differ");
}

/// Per robot: one robot adapts, the others keep σ̂ fixed (model.md §10).
#[test]
fn a_robot_can_adapt_alone() {
    let dir = temp_dir("one-adapts");
    let text = std::fs::read_to_string(scenario_file(&dir, "mismatch", "one", "")).unwrap();
    let path = dir.join("one-adapts.toml");
    std::fs::write(
        &path,
        text.replacen("id = 2\n", "id = 2\nadaptation = true\n", 1),
    )
    .unwrap();
    let (s, header, rows) = run_csv(
        &dir.join("out"),
        path.to_str().unwrap(),
        &["--in-process", "--until-s", "20"],
    );
    assert_eq!(s["adapting_robots"], serde_json::json!([2]));
    let last = rows.last().unwrap();
    assert_eq!(last[column(&header, "sigma_hat1_3")], 0.99629);
    assert!(last[column(&header, "sigma_hat2_3")] > 1.1);
}

/// Bad adaptation settings are refused with the field, its value and the valid range;
/// a bad `--adaptation` value is refused by the command line. Never a panic.
#[test]
fn bad_adaptation_settings_are_refused_clearly() {
    let dir = temp_dir("bad-adaptation");
    for (extra, says) in [
        (
            "[gains]\nadaptation = true\nadaptation_gain = [1.0, -2.0, 30.0, 30.0]\n",
            "gains.adaptation_gain = [1.0, -2.0, 30.0, 30.0]: every Γ must be within 0..=1e6",
        ),
        (
            "[gains]\nadaptation_leak = nan\n",
            "gains.adaptation_leak = NaN: λ must be within 0..=1000",
        ),
        (
            "[gains]\nadaptation_gain = [0.0, 0.0, 1000.0, 1000.0]\nadaptation_leak = 1.0\n",
            "must be ≤ 1 (the leak's step must not overshoot the starting model)",
        ),
    ] {
        let path = scenario_file(&dir, "mismatch", "bad", "");
        let text = std::fs::read_to_string(&path).unwrap();
        // [gains] before the first [[robots]] table, so it is a table of its own
        std::fs::write(
            &path,
            text.replacen("[[robots]]", &format!("{extra}\n[[robots]]"), 1),
        )
        .unwrap();
        let out = group_proc()
            .args(["run", "--in-process", "--scenario"])
            .arg(&path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let out = group_proc()
        .args(["run", "--in-process", "--adaptation", "sometimes"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--adaptation"), "{err}");
}

/// References that start apart, motion that starts together: paper-lab's clocks 0.3 s
/// apart, no synchronization, the group layer on. Robot 1's reference starts 0.3 s
/// late, but its neighbours' estimates pull its own along before that, so the instants
/// the robots begin to move (model.md §11) are closer together than their reference
/// starts.
#[test]
fn with_the_group_layer_motion_starts_closer_together_than_the_references() {
    let (s, ..) = run_csv(
        &temp_dir("skew"),
        "paper-lab",
        &["--in-process", "--no-sync", "--control", "full"],
    );
    let motion = s["start_skew_s"].as_f64().unwrap();
    let reference = s["reference_start_skew_s"].as_f64().unwrap();
    eprintln!("start skew {motion} s, reference start skew {reference} s");
    assert!((0.28..=0.32).contains(&reference), "{reference}");
    assert!(motion < reference, "{motion} against {reference}");
    for r in s["robots"].as_array().unwrap() {
        assert!(r["motion_start_tick"].as_u64().is_some(), "{r}");
    }
    // without the group layer nothing pulls: both skews are the clocks' 0.3 s
    let (alone, ..) = run_csv(
        &temp_dir("skew-alone"),
        "paper-lab",
        &["--in-process", "--no-sync", "--control", "tracking-only"],
    );
    assert_eq!(alone["start_skew_s"], alone["reference_start_skew_s"]);
}
