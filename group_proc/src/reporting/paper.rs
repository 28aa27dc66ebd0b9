//! `group_proc paper`: the paper's two experiments, our saturation case and the model
//! mismatch with σ̂ fixed and adapted, every variant as a real multi-process run, in one
//! table with the paper's figures beside ours.

use crate::reporting::summary::Summary;
use crate::running::{self, RunError, RunRequest};
use shared_types::scenario::ControlMode;
use std::fmt::Write;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// One row of the comparison: a scenario and how it is run.
#[derive(Debug, Clone, Copy)]
pub struct PaperRun {
    /// Embedded scenario.
    pub scenario: &'static str,
    /// Control mode.
    pub control: ControlMode,
    /// Clock synchronization (off: hardware clocks).
    pub sync: bool,
    /// Delay compensation.
    pub compensation: bool,
    /// Formation feedback κ (0: off).
    pub kappa: f64,
    /// Online adaptation of σ̂ (model.md §10).
    pub adaptation: bool,
}

const fn variant(scenario: &'static str, control: ControlMode, sync: bool, kappa: f64) -> PaperRun {
    PaperRun {
        scenario,
        control,
        sync,
        compensation: sync,
        kappa,
        adaptation: false,
    }
}

const fn adaptive(scenario: &'static str) -> PaperRun {
    PaperRun {
        adaptation: true,
        ..variant(scenario, ControlMode::Full, true, 0.0)
    }
}

/// Every run of the comparison, in table order.
pub const RUNS: [PaperRun; 10] = [
    variant("paper-circle", ControlMode::Feedforward, true, 0.0),
    variant("paper-circle", ControlMode::TrackingOnly, true, 0.0),
    variant("paper-circle", ControlMode::Full, true, 0.0),
    variant("paper-lab", ControlMode::TrackingOnly, false, 0.0),
    variant("paper-lab", ControlMode::Full, true, 0.0),
    variant("saturation", ControlMode::TrackingOnly, true, 0.0),
    variant("saturation", ControlMode::Full, true, 0.0),
    variant("saturation", ControlMode::Full, true, 20.0),
    variant("mismatch", ControlMode::Full, true, 0.0),
    adaptive("mismatch"),
];

/// The paper's rows (max |e_dij| mm per pair 12/13/23, max e_Ri m per robot, start).
struct PaperRow {
    scenario: &'static str,
    label: &'static str,
    e_d: [Option<f64>; 3],
    e_r: [Option<f64>; 3],
    /// Shown in place of our skew and sync columns.
    note: &'static str,
    /// Printed before our runs of this control (`without` before the L2-only rows).
    before: &'static str,
}

const PAPER: [PaperRow; 4] = [
    PaperRow {
        scenario: "paper-circle",
        label: "paper without",
        e_d: [Some(55.8), Some(1.0), Some(23.9)],
        e_r: [None, Some(0.58), None],
        note: "",
        before: "feedforward",
    },
    PaperRow {
        scenario: "paper-circle",
        label: "paper with",
        e_d: [Some(3.6), Some(3.0), Some(5.5)],
        e_r: [Some(0.034), Some(0.042), Some(0.035)],
        note: "",
        before: "full",
    },
    PaperRow {
        scenario: "paper-lab",
        label: "paper without",
        e_d: [Some(39.6), Some(10.9), Some(27.8)],
        e_r: [Some(0.05), Some(0.06), Some(0.04)],
        note: "",
        before: "tracking-only",
    },
    PaperRow {
        scenario: "paper-lab",
        label: "paper with",
        e_d: [Some(9.6), Some(5.1), Some(8.7)],
        e_r: [Some(0.049), Some(0.036), Some(0.037)],
        note: "synchronous",
        before: "full",
    },
];

/// Runs every variant as a multi-process run; with `out`, each writes its files and
/// figures into `out/<scenario>--<variant>/`. `progress` gets a line as each run ends
/// ([`progress_line`]).
pub fn run_all(
    out: Option<&Path>,
    mut progress: impl FnMut(&str),
) -> Result<Vec<Summary>, RunError> {
    let mut summaries = Vec::new();
    for (k, r) in RUNS.iter().enumerate() {
        let mut args = RunRequest::quiet(r.scenario);
        args.overrides.control = Some(r.control);
        args.overrides.kappa = Some(r.kappa);
        args.overrides.no_sync = !r.sync;
        args.overrides.no_compensation = !r.compensation;
        args.overrides.adaptation = Some(r.adaptation);
        let s = args.scenario()?;
        let adapted = if r.adaptation { "-adaptive" } else { "" };
        let name = format!(
            "{}--{}{adapted}",
            s.name,
            crate::reporting::summary::variant(&s)
        );
        progress(&name);
        args.out = out.map(|d| d.join(&name));
        // the subfolders are this command's own: an earlier `paper`'s results are replaced
        args.force = true;
        let started = std::time::Instant::now();
        let summary = running::run(&args, Arc::new(AtomicBool::new(false)))?.summary;
        progress(&progress_line(k + 1, &name, &summary, started.elapsed()));
        summaries.push(summary);
    }
    Ok(summaries)
}

/// The line `paper` prints when run `k` (from 1) of [`RUNS`] is done.
pub fn progress_line(k: usize, name: &str, s: &Summary, wall: std::time::Duration) -> String {
    format!(
        "paper: run {k} of {}: {name} done, {} ticks in {:.1} s",
        RUNS.len(),
        s.ticks,
        wall.as_secs_f64()
    )
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_owned(), |v| format!("{v:.digits$}"))
}

/// The comparison table, with two lines on where our "without" differs from the paper's.
pub fn table(summaries: &[Summary]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<13} {:<21} {:>8} {:>8} {:>8}  {:>7} {:>7} {:>7}  {:>6} {:>6} {:>6}  {:>11} {:>8}",
        "scenario",
        "variant",
        "e_d12",
        "e_d13",
        "e_d23",
        "e_s12",
        "e_s13",
        "e_s23",
        "e_R1",
        "e_R2",
        "e_R3",
        "skew s",
        "sync ms"
    );
    let _ = writeln!(
        out,
        "{:<13} {:<21} {:>8} {:>8} {:>8}  {:>7} {:>7} {:>7}  {:>6} {:>6} {:>6}  {:>11} {:>8}",
        "", "", "max mm", "", "", "cruise", "max mm", "", "max m", "", "", "start", "max"
    );
    let mut last_scenario = String::new();
    for s in summaries {
        if s.scenario != last_scenario {
            let _ = writeln!(out);
            last_scenario.clone_from(&s.scenario);
        }
        for p in PAPER
            .iter()
            .filter(|p| p.scenario == s.scenario && p.before == s.variant)
        {
            let _ = writeln!(
                out,
                "{:<13} {:<21} {:>8} {:>8} {:>8}  {:>7} {:>7} {:>7}  {:>6} {:>6} {:>6}  {:>11} {:>8}",
                s.scenario,
                p.label,
                cell(p.e_d[0], 1),
                cell(p.e_d[1], 1),
                cell(p.e_d[2], 1),
                "—",
                "—",
                "—",
                cell(p.e_r[0], 3),
                cell(p.e_r[1], 3),
                cell(p.e_r[2], 3),
                if p.note.is_empty() { "—" } else { p.note },
                "—"
            );
        }
        let f = &s.figures;
        let ed = |k: usize| f.pairs.get(k).map(|p| p.distance_error_max_mm);
        let es = |k: usize| f.pairs.get(k).map(|p| p.shape_error_max_cruise_mm);
        let er = |k: usize| f.robots.get(k).map(|r| r.tracking_error_max_m);
        let label = if s.scenario == "mismatch" {
            let model = if s.adapting_robots.is_empty() {
                "fixed"
            } else {
                "adaptive"
            };
            format!("{}, {model} σ̂", s.variant)
        } else if s.time_sync || s.scenario != "paper-lab" {
            s.variant.to_owned()
        } else {
            format!("{} no-sync", s.variant)
        };
        let _ = writeln!(
            out,
            "{:<13} {:<21} {:>8} {:>8} {:>8}  {:>7} {:>7} {:>7}  {:>6} {:>6} {:>6}  {:>11.3} {:>8.2}",
            s.scenario,
            label,
            cell(ed(0), 3),
            cell(ed(1), 3),
            cell(ed(2), 3),
            cell(es(0), 2),
            cell(es(1), 2),
            cell(es(2), 2),
            cell(er(0), 3),
            cell(er(1), 3),
            cell(er(2), 3),
            f.start_skew_s,
            f.sync_error_max_s * 1e3
        );
    }
    let mismatch: Vec<String> = summaries
        .iter()
        .filter(|s| s.scenario == "mismatch")
        .map(|s| {
            let rms = s.figures.robots.iter().map(|r| r.tracking_error_rms_m);
            let model = if s.adapting_robots.is_empty() {
                "fixed"
            } else {
                "adaptive"
            };
            format!("{model} σ̂ {:.1} mm", rms.fold(0.0, f64::max) * 1e3)
        })
        .collect();
    if !mismatch.is_empty() {
        let _ = writeln!(
            out,
            "\nmismatch: max e_R is the start step either way; the largest RMS e_R of a robot shows the lag that adaptation removes: {}.",
            mismatch.join(", ")
        );
    }
    let _ = writeln!(
        out,
        "\nWhere our \"without\" differs from the paper's: under position feedback robot 2's 5 % drive loss, or robot 1's 0.3 s late start, is an along-track\n\
         lag perpendicular to the line-abreast baselines, so e_d moves only to second order and e_s shows it; only feed-forward opens e_d like the paper's real robots."
    );
    out
}
