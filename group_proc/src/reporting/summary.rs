//! The summary of a run: the JSON contract of `run --json` and `summary.json`, and the
//! table `run` prints, with the paper's figures beside ours where the paper has them.

use crate::reporting::metrics::Figures;
use crate::running::supervisor::Ending;
use serde::Serialize;
use shared_types::scenario::{ControlMode, Scenario};
use std::fmt::Write;

/// One run, as `--json` prints it. Keys keep their names and units; more may be added.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// `lockstep` (the plant is the clock) or `realtime` (the wall clock is).
    pub mode: Mode,
    /// `full`, `tracking-only` or `feedforward`.
    pub control: ControlMode,
    /// The control variant: the control mode, or `full-kappa` with formation feedback.
    pub variant: &'static str,
    /// Whether the run used the in-process engine (no IPC).
    pub in_process: bool,
    /// Tick, s.
    pub dt_s: f64,
    /// Rows written: ticks run and recorded.
    pub ticks: u64,
    /// Ticks the plant ran whose row never reached the record (real time only; a run
    /// with lost rows exits with code 1).
    pub lost_rows: u64,
    /// Rows written without the record of a robot that took part in the tick (real time:
    /// it came too late); their reference fields are empty.
    pub incomplete_rows: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Wall time of the run itself (start-up to the last tick), s.
    pub wall_time_s: f64,
    /// Wall time from the start of the run (processes launched) to its first row, s:
    /// the start-up. Null without rows.
    pub startup_s: Option<f64>,
    /// Rows after the first over the wall time from the first row to the last: the
    /// rate once every process is up, without the start-up a short run is dominated
    /// by. Null for fewer than two rows.
    pub running_ticks_per_s: Option<f64>,
    /// Robot processes started (0 in process).
    pub robot_processes: u32,
    /// Seed of the link model's random streams.
    pub seed: u64,
    /// Clock synchronization on.
    pub time_sync: bool,
    /// Delay compensation in the estimator on.
    pub delay_compensation: bool,
    /// κ of the formation feedback (0: off).
    pub formation_feedback_kappa: f64,
    /// The robots that adapt their model σ̂ online (model.md §10); empty: σ̂ fixed.
    pub adapting_robots: Vec<u32>,
    /// Whether the run was interrupted (Ctrl-C) before its end.
    pub interrupted: bool,
    /// How the run ended: `completed`, `interrupted`, `plant-died`, `host-lost`.
    pub ended: Ended,
    /// Stopped (`--until-s`) before the scenario's own end: the paper's figures, which
    /// are for whole runs, are not shown beside it.
    pub shortened: bool,
    /// The run's iceoryx2 prefix (its files in /dev/shm and /dev/shm/iceoryx2 start with it);
    /// empty in process.
    pub service_prefix: String,
    /// Where the results come from: version, commit, command line, start time (UTC),
    /// machine, SHA-256 of the resolved scenario.
    pub provenance: crate::recording::provenance::Provenance,
    /// The figures.
    #[serde(flatten)]
    pub figures: Figures,
}

/// Who keeps the time of a run (model.md §13).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The plant is the clock: a tick ends when every command is in.
    Lockstep,
    /// The wall clock is: the plant ticks at 1/dt whatever arrived.
    Realtime,
}

/// How a run ended, as the summary says it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ended {
    /// Every process ran to the end.
    Completed,
    /// Ctrl-C or SIGTERM; what was recorded is kept.
    Interrupted,
    /// The plant process died.
    PlantDied,
    /// Lockstep across hosts: a host stayed unreachable.
    HostLost,
}

impl From<Ending> for Ended {
    fn from(e: Ending) -> Self {
        match e {
            Ending::Completed => Ended::Completed,
            Ending::Interrupted => Ended::Interrupted,
            Ending::PlantDied(_) => Ended::PlantDied,
            Ending::HostLost => Ended::HostLost,
        }
    }
}

impl Ended {
    /// The name in the JSON.
    pub fn as_str(&self) -> &'static str {
        match self {
            Ended::Completed => "completed",
            Ended::Interrupted => "interrupted",
            Ended::PlantDied => "plant-died",
            Ended::HostLost => "host-lost",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        })
    }
}

/// How a run went, besides its figures.
#[derive(Debug, Clone)]
pub struct RunFacts {
    /// In one process, without IPC.
    pub in_process: bool,
    /// On the wall clock.
    pub realtime: bool,
    /// Rows written.
    pub ticks: u64,
    /// Ticks whose row never came.
    pub lost_rows: u64,
    /// Rows written without a robot's record.
    pub incomplete_rows: u64,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// Start-up (to the first row), s.
    pub startup_s: Option<f64>,
    /// Ticks per second between the first row and the last.
    pub running_ticks_per_s: Option<f64>,
    /// How it ended.
    pub ending: Ending,
    /// The run's iceoryx2 prefix (empty in process).
    pub service_prefix: String,
    /// Stopped before the scenario's own end.
    pub shortened: bool,
    /// Where the results come from.
    pub provenance: crate::recording::provenance::Provenance,
}

impl Summary {
    /// The summary of a run of `scenario`.
    pub fn new(scenario: &Scenario, run: RunFacts, figures: Figures) -> Self {
        let RunFacts {
            in_process,
            realtime,
            ticks,
            lost_rows,
            incomplete_rows,
            wall_time_s,
            startup_s,
            running_ticks_per_s,
            ending,
            service_prefix,
            shortened,
            provenance,
        } = run;
        Self {
            scenario: scenario.name.clone(),
            mode: if realtime {
                Mode::Realtime
            } else {
                Mode::Lockstep
            },
            control: scenario.control,
            variant: variant(scenario),
            in_process,
            dt_s: scenario.dt_s,
            ticks,
            lost_rows,
            incomplete_rows,
            sim_time_s: ticks as f64 * scenario.dt_s,
            wall_time_s,
            startup_s,
            running_ticks_per_s,
            robot_processes: if in_process {
                0
            } else {
                scenario.robots.len() as u32
            },
            seed: scenario.seed,
            time_sync: scenario.sync.enabled,
            delay_compensation: scenario.links.compensation,
            formation_feedback_kappa: scenario.gains.kappa,
            adapting_robots: scenario
                .robot_ids()
                .into_iter()
                .filter(|&id| scenario.adaptation_of(id).is_some())
                .collect(),
            interrupted: ending == Ending::Interrupted,
            ended: ending.into(),
            shortened,
            service_prefix,
            provenance,
            figures,
        }
    }
}

/// The control variant of a scenario: its control mode, or `full-kappa` when formation
/// feedback is on.
pub fn variant(scenario: &Scenario) -> &'static str {
    if scenario.formation_feedback() {
        "full-kappa"
    } else {
        scenario.control.as_str()
    }
}

/// The paper's figures for a scenario (Siwek 2024, §4): max |e_dij| in mm per pair
/// (1–2, 1–3, 2–3) and max e_Ri in m per robot, without and with the group layer.
pub struct PaperFigures {
    /// Without L1: e_d per pair.
    pub without_ed_mm: [f64; 3],
    /// With L1: e_d per pair.
    pub with_ed_mm: [f64; 3],
    /// With L1: e_R per robot.
    pub with_er_m: [f64; 3],
}

/// The paper's anchors (model.md §12), where it has them.
pub fn paper_figures(scenario: &str) -> Option<PaperFigures> {
    match scenario {
        "paper-circle" => Some(PaperFigures {
            without_ed_mm: [55.8, 1.0, 23.9],
            with_ed_mm: [3.6, 3.0, 5.5],
            with_er_m: [0.034, 0.042, 0.035],
        }),
        "paper-lab" => Some(PaperFigures {
            without_ed_mm: [39.6, 10.9, 27.8],
            with_ed_mm: [9.6, 5.1, 8.7],
            with_er_m: [0.049, 0.036, 0.037],
        }),
        _ => None,
    }
}

/// The table `run` prints: a heading, the pairs, the robots, then what else the run
/// has to say (real-time latency, hosts, events) and a footer line.
pub fn table(s: &Summary) -> String {
    let mut out = String::new();
    heading(&mut out, s);
    // the paper's figures are for whole runs
    let paper = paper_figures(&s.scenario).filter(|_| !s.shortened);
    pairs(&mut out, s, paper.as_ref());
    robots(&mut out, s, paper.as_ref());
    if s.shortened && paper_figures(&s.scenario).is_some() {
        let _ = writeln!(
            out,
            "(stopped at {:.2} s: the paper's figures, for the whole run, are left out)",
            s.sim_time_s
        );
    }
    if s.mode == Mode::Realtime {
        realtime(&mut out, s);
    }
    hosts(&mut out, s);
    events(&mut out, s);
    let f = &s.figures;
    let _ = writeln!(
        out,
        "\nstart skew {:.3} s ({} ticks; references {:.3} s) · sync error max {:.2} ms after the start, {:.3} ms at the end · {} messages refused",
        f.start_skew_s,
        f.start_skew_ticks,
        f.reference_start_skew_s,
        f.sync_error_max_s * 1e3,
        f.sync_error_final_s * 1e3,
        f.rejected_messages
    );
    out
}

/// What ran, how it ended, and how fast.
fn heading(out: &mut String, s: &Summary) {
    let how = if s.in_process {
        "in one process".to_owned()
    } else {
        format!("{} robot processes + plant", s.robot_processes)
    };
    let ended = match s.ended {
        // (the exit code says it too: 1)
        Ended::Completed if s.lost_rows > 0 => format!(" · {} ROWS LOST", s.lost_rows),
        Ended::Completed => String::new(),
        other => format!(" · {}", other.as_str().to_uppercase()),
    };
    let _ = writeln!(
        out,
        "{} · control {} · {} · {how}{ended}",
        s.scenario, s.control, s.mode,
    );
    let running = match (s.startup_s, s.running_ticks_per_s) {
        (Some(up), Some(rate)) => format!("; {up:.2} s to the first tick, then {rate:.0} ticks/s"),
        _ => String::new(),
    };
    let _ = writeln!(
        out,
        "{} ticks = {:.2} s simulated in {:.2} s wall ({:.0} ticks/s{running})\n",
        s.ticks,
        s.sim_time_s,
        s.wall_time_s,
        s.ticks as f64 / s.wall_time_s.max(1e-9)
    );
}

/// One line per pair: distance and shape errors, the paper's beside them.
fn pairs(out: &mut String, s: &Summary, paper: Option<&PaperFigures>) {
    let pair_index = |i: u32, j: u32| match (i, j) {
        (1, 2) => Some(0),
        (1, 3) => Some(1),
        (2, 3) => Some(2),
        _ => None,
    };
    let _ = writeln!(
        out,
        "pair   max|e_d| mm  final mm   rms mm   max e_s mm  cruise e_s mm   paper with  paper without"
    );
    for p in &s.figures.pairs {
        let (with, without) = match (paper, pair_index(p.i, p.j)) {
            (Some(f), Some(k)) => (
                format!("{:.1}", f.with_ed_mm[k]),
                format!("{:.1}", f.without_ed_mm[k]),
            ),
            _ => ("—".to_owned(), "—".to_owned()),
        };
        let _ = writeln!(
            out,
            "{:<6} {:>11.3} {:>9.3} {:>8.3} {:>12.3} {:>14.3} {:>12} {:>14}",
            format!("{}–{}", p.i, p.j),
            p.distance_error_max_mm,
            p.distance_error_final_mm,
            p.distance_error_rms_mm,
            p.shape_error_max_mm,
            p.shape_error_max_cruise_mm,
            with,
            without
        );
    }
}

/// One line per robot: tracking error and command, the paper's beside them.
fn robots(out: &mut String, s: &Summary, paper: Option<&PaperFigures>) {
    let _ = writeln!(
        out,
        "\nrobot  max e_R m  rms e_R m  max u_kv m/s   paper with"
    );
    for r in &s.figures.robots {
        let with = match (paper, r.id) {
            (Some(f), 1..=3) => format!("{:.3}", f.with_er_m[r.id as usize - 1]),
            _ => "—".to_owned(),
        };
        let _ = writeln!(
            out,
            "{:<6} {:>9.4} {:>10.4} {:>13.3} {:>12}",
            r.id, r.tracking_error_max_m, r.tracking_error_rms_m, r.u_kv_max_mps, with
        );
    }
}

/// Deadline misses and cycle latency of a real-time run.
fn realtime(out: &mut String, s: &Summary) {
    let f = &s.figures;
    let _ = writeln!(
        out,
        "\nreal time at {:.0} Hz: {} deadline misses ({:.3} %) · cycle latency p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        1.0 / s.dt_s,
        f.deadline_misses,
        f.deadline_miss_fraction * 100.0,
        f.cycle_latency_us.p50,
        f.cycle_latency_us.p99,
        f.cycle_latency_us.max
    );
}

/// One line per other host of a run across hosts.
fn hosts(out: &mut String, s: &Summary) {
    for h in &s.figures.hosts {
        let _ = writeln!(
            out,
            "host {} (robots {:?}): {} frames in, {} out, {} refused, {} stale{} · went down {} times · one-way p50 {:.0} µs{}",
            h.name,
            h.robots,
            h.frames_in,
            h.frames_out,
            h.rejected_frames,
            h.stale_frames,
            if h.lost_frames > 0 {
                format!(", {} lost in flight", h.lost_frames)
            } else {
                String::new()
            },
            h.downs,
            h.oneway_p50_us,
            if h.cycle_p50_us > 0.0 {
                format!(", cycle through the bridges p50 {:.0} µs", h.cycle_p50_us)
            } else {
                String::new()
            }
        );
    }
}

/// The first dozen events, and how many more the JSON has.
fn events(out: &mut String, s: &Summary) {
    let all = &s.figures.events;
    if all.is_empty() {
        return;
    }
    let shown: Vec<String> = all
        .iter()
        .take(12)
        .map(|e| {
            let who = match (e.from, e.to, &e.host) {
                (Some(a), Some(b), _) => format!("{a}→{b}"),
                (_, _, Some(h)) => format!("host {h}"),
                _ if e.robot == 0 => "plant".to_owned(),
                _ => format!("robot {}", e.robot),
            };
            format!("{} {who} at {:.2} s", e.kind, e.t_s)
        })
        .collect();
    let _ = write!(out, "\nevents: {}", shown.join(", "));
    let more = all.len().saturating_sub(shown.len());
    if more > 0 {
        let _ = write!(out, ", and {more} more (see --json)");
    }
    let _ = writeln!(out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_names_in_the_table_are_the_names_in_the_json() {
        for e in [
            Ended::Completed,
            Ended::Interrupted,
            Ended::PlantDied,
            Ended::HostLost,
        ] {
            assert_eq!(serde_json::to_value(e).unwrap(), e.as_str());
        }
        for m in [Mode::Lockstep, Mode::Realtime] {
            assert_eq!(serde_json::to_value(m).unwrap(), m.to_string());
        }
    }

    #[test]
    fn a_completed_run_with_lost_rows_says_so_in_its_first_line() {
        let s = crate::running::scenarios::load(crate::running::scenarios::DEFAULT).unwrap();
        let first_line = |lost_rows, ending| {
            let facts = RunFacts {
                in_process: false,
                realtime: false,
                ticks: 10,
                lost_rows,
                incomplete_rows: 0,
                wall_time_s: 1.0,
                startup_s: None,
                running_ticks_per_s: None,
                ending,
                service_prefix: String::new(),
                shortened: true,
                provenance: crate::recording::provenance::Provenance::now(""),
            };
            let figures = crate::reporting::metrics::Metrics::new(&s).figures();
            let table = table(&Summary::new(&s, facts, figures));
            table.lines().next().unwrap().to_owned()
        };
        assert!(first_line(6000, Ending::Completed).ends_with(" · 6000 ROWS LOST"));
        assert!(first_line(0, Ending::Completed).ends_with("robot processes + plant"));
        assert!(first_line(0, Ending::PlantDied(3)).ends_with(" · PLANT-DIED"));
    }
}
