//! The scenario format: one TOML file describes a whole run (model.md §12, §15, §16).
//!
//! The types here are the file format itself (serde, `deny_unknown_fields`, every field
//! documented with its unit and default). Parsing checks the syntax (errors carry line
//! and column); [`Scenario::validate`] checks the meaning and lists every problem.
//! The supervisor writes the scenario it resolved (after command-line overrides) into
//! the run's folder, and every child process reads that file, so all of them act on the
//! same numbers — floats are written in shortest round-trip form, so nothing is lost.
//!
//! * [`sections`] — the file's sections: trajectory, gains, bases, links, formation,
//!   robots, events
//! * `validate` — what a usable scenario is: ranges, graph, lifecycle, stability bounds

use crate::MAX_ROBOTS;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// A scenario that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The text is not valid TOML or does not fit the format; fix the place named.
    #[error("{source_name}:{line}:{column}: {message}")]
    Syntax {
        /// File name (or `<embedded NAME>`).
        source_name: String,
        /// 1-based line of the problem.
        line: usize,
        /// 1-based column of the problem.
        column: usize,
        /// What the parser expected.
        message: String,
    },
    /// The file parses, but some values make no sense; each entry names a field, its
    /// value and what would be valid.
    #[error("{source_name}: {}", .problems.join("; "))]
    Invalid {
        /// File name (or `<embedded NAME>`).
        source_name: String,
        /// One line per problem.
        problems: Vec<String>,
    },
    /// The scenario could not be written back as TOML (a bug: report it).
    #[error("cannot write the scenario as TOML: {0}")]
    Write(String),
}

mod sections;
#[cfg(test)]
mod tests;
mod validate;

pub use sections::*;
pub use validate::RK4_RATE_DT_MAX;

/// A whole run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in summaries and file names.
    pub name: String,
    /// One line saying what the scenario shows.
    #[serde(default)]
    pub description: String,
    /// Tick, s. Default 0.01.
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Group time at which the robots start their reference, s. Default 0.
    #[serde(default)]
    pub t_start_s: f64,
    /// Length of the run, s; default: t_start plus the trajectory's duration.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Seed of every random stream (link loss and jitter). Default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Which layers of control run. Default `full`.
    #[serde(default)]
    pub control: ControlMode,
    /// Who hears whom. Default `complete`.
    #[serde(default)]
    pub topology: Topology,
    /// With `topology = "edges"`: the links, as pairs of robot ids (both directions).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub edges: Vec<[u32; 2]>,
    /// The virtual structure's path.
    pub trajectory: Trajectory,
    /// Controller gains.
    #[serde(default)]
    pub gains: Gains,
    /// Every robot's base unless a robot gives its own.
    #[serde(default)]
    pub base: Base,
    /// The communication model of every link.
    #[serde(default)]
    pub links: Links,
    /// Links whose model differs (`[[link]]`: from, to, delay_ticks, jitter_ticks, loss).
    #[serde(default, rename = "link", skip_serializing_if = "Vec::is_empty")]
    pub link_overrides: Vec<LinkOverride>,
    /// Generates the slots of robots that give none (and the robots themselves, with
    /// `count`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub formation: Option<Formation>,
    /// Clock synchronization.
    #[serde(default)]
    pub sync: Sync,
    /// The group, in any order (may be left out with `[formation] count`).
    #[serde(default)]
    pub robots: Vec<RobotSpec>,
    /// Faults and changes at given times.
    #[serde(default)]
    pub events: Vec<Event>,
    /// Which host runs which robot, for a run across several computers (see
    /// [`crate::placement`]); without it every process runs on this machine.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placement: Option<crate::placement::Placement>,
}

fn default_dt() -> f64 {
    0.01
}

fn default_seed() -> u64 {
    1
}

/// Where in `text` the byte `offset` is, as 1-based (line, column).
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

impl Scenario {
    /// Parses and validates a scenario; `source_name` labels the errors.
    pub fn from_toml(text: &str, source_name: &str) -> Result<Scenario, ScenarioError> {
        let mut scenario: Scenario = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((1, 1), |s| line_column(text, s.start));
            ScenarioError::Syntax {
                source_name: source_name.to_owned(),
                line,
                column,
                message: e.message().trim().replace('\n', " "),
            }
        })?;
        scenario.generate_formation();
        let problems = scenario.validate();
        if problems.is_empty() {
            Ok(scenario)
        } else {
            Err(ScenarioError::Invalid {
                source_name: source_name.to_owned(),
                problems,
            })
        }
    }

    /// Applies the `[formation]` generator: robots 1..=count if the file lists none, and
    /// a slot for every robot that gives none, by its rank in id order.
    pub fn generate_formation(&mut self) {
        let Some(f) = self.formation.clone() else {
            return;
        };
        // a count beyond the limit stays in place for `validate` to refuse (never cut)
        if f.count.is_some_and(|c| c > MAX_ROBOTS as u32) {
            return;
        }
        if self.robots.is_empty() {
            for id in 1..=f.count.unwrap_or(0) {
                self.robots.push(RobotSpec {
                    id,
                    slot_m: None,
                    initial: None,
                    base: None,
                    clock_offset_s: 0.0,
                    clock_drift_ppm: 0.0,
                    adaptation: None,
                    adaptation_gain: None,
                    adaptation_leak: None,
                });
            }
        }
        if let Some(form) = self.formation.as_mut() {
            form.count = None;
        }
        let ids = self.robot_ids();
        let n = ids.len();
        for r in &mut self.robots {
            if r.slot_m.is_none() {
                let rank = ids.iter().position(|&i| i == r.id).unwrap_or(0);
                r.slot_m = Some(f.slot(rank, n));
            }
        }
    }

    /// Robot `id`'s slot f_i, m (the origin for an unknown robot).
    pub fn slot(&self, id: u32) -> [f64; 2] {
        self.robot(id).and_then(|r| r.slot_m).unwrap_or([0.0, 0.0])
    }

    /// The model of link `from` → `to`: `[links]` with its `[[link]]` override, if any.
    pub fn link_model(&self, from: u32, to: u32) -> Links {
        let mut l = self.links.clone();
        for o in self
            .link_overrides
            .iter()
            .filter(|o| o.from == from && o.to == to)
        {
            if let Some(d) = o.delay_ticks {
                l.delay_ticks = d;
            }
            if let Some(j) = o.jitter_ticks {
                l.jitter_ticks = j;
            }
            if let Some(p) = o.loss {
                l.loss = p;
            }
        }
        l
    }

    /// The scenario as TOML, floats in shortest round-trip form.
    pub fn to_toml(&self) -> Result<String, ScenarioError> {
        toml::to_string(self).map_err(|e| ScenarioError::Write(e.to_string()))
    }

    /// The largest number of neighbours any robot has.
    pub fn max_neighbours(&self) -> usize {
        self.robot_ids()
            .into_iter()
            .map(|id| self.neighbours(id).len())
            .max()
            .unwrap_or(0)
    }

    /// Whether the robots run formation feedback (κ > 0 with the group layer, model.md
    /// §7): only then do their peer messages carry the group's error table.
    pub fn formation_feedback(&self) -> bool {
        self.gains.kappa > 0.0 && self.control == ControlMode::Full
    }

    /// The most entries robot `id`'s peer messages can have: an echo per neighbour and,
    /// with formation feedback, an error entry per robot of the group. Every process of
    /// a run computes the same from the scenario (the sender's shared memory and the
    /// bridge's check of a frame from elsewhere).
    pub fn peer_entries(&self, id: u32) -> usize {
        let errors = if self.formation_feedback() {
            self.robots.len()
        } else {
            0
        };
        self.neighbours(id).len() + errors
    }

    /// Whether every robot can reach every other over the links.
    pub fn connected(&self) -> bool {
        let ids = self.robot_ids();
        let Some(&first) = ids.first() else {
            return true;
        };
        let mut seen = BTreeSet::from([first]);
        let mut todo = vec![first];
        while let Some(r) = todo.pop() {
            for n in self.neighbours(r) {
                if seen.insert(n) {
                    todo.push(n);
                }
            }
        }
        seen.len() == ids.len()
    }

    /// Length of the run, s.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
            .unwrap_or_else(|| self.t_start_s + self.trajectory.duration_s())
    }

    /// Number of ticks, round(T/dt); ticks are k = 0 … ticks − 1.
    pub fn ticks(&self) -> u64 {
        (self.duration_s() / self.dt_s).round() as u64
    }

    /// The tick at which something at simulated time `t_s` acts: round(t/dt).
    pub fn tick_of(&self, t_s: f64) -> u64 {
        (t_s / self.dt_s).round() as u64
    }

    /// Robot ids in increasing order.
    pub fn robot_ids(&self) -> Vec<u32> {
        let mut ids: Vec<u32> = self.robots.iter().map(|r| r.id).collect();
        ids.sort_unstable();
        ids
    }

    /// The robot with id `id`.
    pub fn robot(&self, id: u32) -> Option<&RobotSpec> {
        self.robots.iter().find(|r| r.id == id)
    }

    /// Robot `id`'s base: its own, or the scenario's.
    pub fn base_of(&self, id: u32) -> &Base {
        self.robot(id)
            .and_then(|r| r.base.as_ref())
            .unwrap_or(&self.base)
    }

    /// Robot `id`'s adaptation law, if it adapts σ̂ (model.md §10): `[gains]` with the
    /// robot's own overrides.
    pub fn adaptation_of(&self, id: u32) -> Option<AdaptationGains> {
        let g = &self.gains;
        let r = self.robot(id);
        let on = r.and_then(|r| r.adaptation).unwrap_or(g.adaptation);
        on.then(|| AdaptationGains {
            gain: r
                .and_then(|r| r.adaptation_gain)
                .unwrap_or(g.adaptation_gain),
            leak: r
                .and_then(|r| r.adaptation_leak)
                .unwrap_or(g.adaptation_leak),
        })
    }

    /// The robots robot `id` hears, in increasing id order.
    pub fn neighbours(&self, id: u32) -> Vec<u32> {
        let ids = self.robot_ids();
        let n = ids.len();
        let Some(pos) = ids.iter().position(|&r| r == id) else {
            return Vec::new();
        };
        let mut out: Vec<u32> = match self.topology {
            Topology::Complete => ids.iter().copied().filter(|&r| r != id).collect(),
            Topology::Chain | Topology::Ring => {
                let mut v = Vec::new();
                if pos > 0 {
                    v.push(ids[pos - 1]);
                }
                if pos + 1 < n {
                    v.push(ids[pos + 1]);
                }
                if self.topology == Topology::Ring && n > 2 {
                    if pos == 0 {
                        v.push(ids[n - 1]);
                    }
                    if pos == n - 1 {
                        v.push(ids[0]);
                    }
                }
                v
            }
            Topology::Star => {
                if pos == 0 {
                    ids[1..].to_vec()
                } else {
                    vec![ids[0]]
                }
            }
            Topology::Edges => self
                .edges
                .iter()
                .filter_map(|&[a, b]| match (a == id, b == id) {
                    (true, false) => Some(b),
                    (false, true) => Some(a),
                    _ => None,
                })
                .filter(|r| ids.contains(r))
                .collect(),
        };
        out.sort_unstable();
        out.dedup();
        out
    }
}
