//! The scenario format: one TOML file describes a whole run (model.md §12, §15, §16).
//!
//! The types here are the file format itself (serde, `deny_unknown_fields`, every field
//! documented with its unit and default). Parsing checks the syntax (errors carry line
//! and column); [`Scenario::validate`] checks the meaning and lists every problem.
//! The supervisor writes the scenario it resolved (after command-line overrides) into
//! the run's folder, and every child process reads that file, so all of them act on the
//! same numbers — floats are written in shortest round-trip form, so nothing is lost.

use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fmt;

use crate::MAX_ROBOTS;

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

/// Which layers of control run (model.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControlMode {
    /// L1 (estimator + extended consensus) over L2 (kinematic + dynamic): the paper's "with".
    #[default]
    Full,
    /// L2 alone on each robot's own clock-based reference: the paper's "without".
    TrackingOnly,
    /// Slot velocities through the inverse model, no feedback at all.
    Feedforward,
}

impl ControlMode {
    /// The name used on the command line and in summaries.
    pub fn as_str(&self) -> &'static str {
        match self {
            ControlMode::Full => "full",
            ControlMode::TrackingOnly => "tracking-only",
            ControlMode::Feedforward => "feedforward",
        }
    }
}

impl fmt::Display for ControlMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Direction of travel around a circle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// Counter-clockwise (positive turn rate).
    #[default]
    Ccw,
    /// Clockwise.
    Cw,
}

/// The virtual structure's desired trajectory ξ_d(t) (model.md §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Trajectory {
    /// A straight line at constant speed.
    Line {
        /// Start point (x, y), m.
        start_m: [f64; 2],
        /// Direction of travel, degrees from +x, counter-clockwise.
        heading_deg: f64,
        /// Speed along the line, m/s (negative drives backwards).
        speed_mps: f64,
        /// Length of the line, m; the reference holds at its end.
        length_m: f64,
    },
    /// An arc of a circle at constant speed.
    Circle {
        /// Centre (x, y), m.
        centre_m: [f64; 2],
        /// Radius, m.
        radius_m: f64,
        /// Angle of the start point seen from the centre, degrees from +x.
        start_angle_deg: f64,
        /// How much of the circle to drive, degrees (> 0); the reference holds at its end.
        sweep_deg: f64,
        /// Speed along the arc, m/s (> 0).
        speed_mps: f64,
        /// `ccw` or `cw`.
        #[serde(default)]
        direction: Direction,
    },
    /// The lemniscate of Bernoulli with phase linear in time: φ(t) = phase0 + rate·t,
    /// (X, Y) = (a cos φ, a sin φ cos φ) / (1 + sin²φ), rotated by `rot_deg` and moved to
    /// `centre_m`. The heading is the velocity's direction (well defined at the crossing,
    /// an inflection).
    Lemniscate {
        /// Centre (the crossing), m. Default (0, 0).
        #[serde(default)]
        centre_m: [f64; 2],
        /// Half-width a, m (> 0).
        a_m: f64,
        /// Phase rate, rad/s (negative runs it the other way round).
        rate_radps: f64,
        /// Phase at the start, rad. Default −π/2: start at the crossing.
        #[serde(default = "default_phase0")]
        phase0_rad: f64,
        /// Turns to drive. Default 1.
        #[serde(default = "default_turns")]
        turns: f64,
        /// Rotation of the figure, degrees. Default 0.
        #[serde(default)]
        rot_deg: f64,
    },
    /// A smooth path through points (m) at about `speed_mps`: a cubic Hermite spline in
    /// time, each leg lasting its chord length over the speed, tangents from the
    /// neighbouring points (Catmull-Rom). The speed is only approximately constant: it
    /// dips or swells a little where the path bends.
    Waypoints {
        /// At least two points (x, y), m; consecutive points distinct.
        points_m: Vec<[f64; 2]>,
        /// Speed along the chords, m/s (> 0).
        speed_mps: f64,
    },
}

fn default_phase0() -> f64 {
    -std::f64::consts::FRAC_PI_2
}

fn default_turns() -> f64 {
    1.0
}

impl Trajectory {
    /// How long the trajectory lasts at its speed, s.
    pub fn duration_s(&self) -> f64 {
        match self {
            Trajectory::Line {
                speed_mps,
                length_m,
                ..
            } => length_m / speed_mps.abs(),
            Trajectory::Circle {
                radius_m,
                sweep_deg,
                speed_mps,
                ..
            } => sweep_deg.to_radians() * radius_m / speed_mps,
            Trajectory::Lemniscate {
                rate_radps, turns, ..
            } => turns * std::f64::consts::TAU / rate_radps.abs(),
            Trajectory::Waypoints {
                points_m,
                speed_mps,
            } => {
                points_m
                    .windows(2)
                    .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
                    .sum::<f64>()
                    / speed_mps
            }
        }
    }
}

/// Controller gains (model.md §15); every one can be set per scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Gains {
    /// ζ, kinematic damping, in (0, 1). Default 0.9.
    pub zeta: f64,
    /// g, kinematic gain, m⁻². Default 200.
    pub g: f64,
    /// k_v, dynamic linear gain, s⁻¹. Default 10.
    pub k_v: f64,
    /// k_ω, dynamic angular gain, s⁻¹. Default 10.
    pub k_w: f64,
    /// γ, estimator gain, s⁻¹. Default 2.
    pub gamma: f64,
    /// α, governor restoring gain, s⁻¹. Default 0.1.
    pub alpha: f64,
    /// k_ij, consensus coupling, s⁻¹ (the same for every link). Default 2.
    pub k_ij: f64,
    /// κ, formation feedback, m⁻¹; 0 switches it off. Default 0.
    pub kappa: f64,
    /// Slot speed below which θ_r and the kinematic gains are held, m/s. Default 0.02.
    pub hold_speed_mps: f64,
    /// Online adaptation of the dynamic controller's model σ̂ (model.md §10). Default
    /// off (σ̂ fixed). A robot may switch it on or off for itself.
    pub adaptation: bool,
    /// Γ, the adaptation gain of σ̂1, σ̂2, σ̂3, σ̂4, each ≥ 0 (0 keeps that one fixed).
    /// Default [`ADAPTATION_GAIN`].
    pub adaptation_gain: [f64; 4],
    /// λ ≥ 0, the leak of the adaptation towards the starting model σ̂. Default
    /// [`ADAPTATION_LEAK`].
    pub adaptation_leak: f64,
}

/// The default adaptation gain Γ (model.md §10 gives the measurements behind it).
pub const ADAPTATION_GAIN: [f64; 4] = [0.0, 0.0, 30.0, 30.0];
/// The default adaptation leak λ (model.md §10).
pub const ADAPTATION_LEAK: f64 = 0.0;

/// One robot's adaptation law, resolved from `[gains]` and its own overrides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptationGains {
    /// Γ per parameter.
    pub gain: [f64; 4],
    /// λ.
    pub leak: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            zeta: 0.9,
            g: 200.0,
            k_v: 10.0,
            k_w: 10.0,
            gamma: 2.0,
            alpha: 0.1,
            k_ij: 2.0,
            kappa: 0.0,
            hold_speed_mps: 0.02,
            adaptation: false,
            adaptation_gain: ADAPTATION_GAIN,
            adaptation_leak: ADAPTATION_LEAK,
        }
    }
}

/// Model and limits of one robot base (model.md §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Base {
    /// Plant parameters σ1 (s), σ2 (s), σ3, σ4. Default Pioneer-class values.
    pub sigma: [f64; 4],
    /// The controller's model σ̂; default: equal to `sigma`.
    pub sigma_hat: Option<[f64; 4]>,
    /// Linear command limit v_max, m/s. Default 0.7.
    pub v_max_mps: f64,
    /// Angular command limit ω_max, rad/s. Default π.
    pub w_max_radps: f64,
    /// Drive-train efficiency ρ, in (0, 1]. Default 1.
    pub efficiency: f64,
    /// The plant brakes a robot whose commands stop for this long, s. Default 0.5.
    pub cmd_timeout_s: f64,
}

impl Default for Base {
    fn default() -> Self {
        Self {
            sigma: [0.24089, 0.2424, 0.99629, 1.0915],
            sigma_hat: None,
            v_max_mps: 0.7,
            w_max_radps: std::f64::consts::PI,
            efficiency: 1.0,
            cmd_timeout_s: 0.5,
        }
    }
}

impl Base {
    /// σ̂, the controller's model: `sigma_hat` if given, else the plant's σ.
    pub fn model(&self) -> [f64; 4] {
        self.sigma_hat.unwrap_or(self.sigma)
    }
}

/// The communication model of every directed link (model.md §6, §16).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Links {
    /// Mean delay of every message, ticks (≥ 1). Default 1.
    pub delay_ticks: u32,
    /// Each message's delay is drawn uniformly from delay ± jitter ticks (seeded);
    /// delay − jitter must stay ≥ 1. Default 0.
    pub jitter_ticks: u32,
    /// Probability that a message is lost, in [0, 1). Default 0.
    pub loss: f64,
    /// A link is dead once its newest message arrived this long ago, s. Default 0.5.
    pub timeout_s: f64,
    /// Delay compensation in the estimator (model.md §6). Default on.
    pub compensation: bool,
}

impl Default for Links {
    fn default() -> Self {
        Self {
            delay_ticks: 1,
            jitter_ticks: 0,
            loss: 0.0,
            timeout_s: 0.5,
            compensation: true,
        }
    }
}

/// Who hears whom. `complete` (everyone), `ring` and `chain` (by robot id order),
/// `star` (the first robot at the hub), or `edges` (the scenario's `edges` list).
/// Links are bidirectional.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Topology {
    /// Every robot hears every other.
    #[default]
    Complete,
    /// Robot k hears k − 1 and k + 1, the last and the first close the ring.
    Ring,
    /// Robot k hears k − 1 and k + 1.
    Chain,
    /// The first robot hears everyone; the others hear only it.
    Star,
    /// Exactly the pairs listed in the scenario's `edges`.
    Edges,
}

/// Clock synchronization (model.md §8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sync {
    /// Run the clock-sync protocol; off, each robot uses its hardware clock. Default on.
    pub enabled: bool,
    /// κ_s, clock consensus gain, s⁻¹. Default 2.
    pub kappa_s: f64,
    /// The robot with a disciplined clock (it keeps a = 0); none: the group's mean.
    pub clock_reference: Option<u32>,
}

impl Default for Sync {
    fn default() -> Self {
        Self {
            enabled: true,
            kappa_s: 2.0,
            clock_reference: None,
        }
    }
}

/// Generated formations (model.md §16): slots numbered by the robots' rank in id order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FormationKind {
    /// Abreast, across the direction of motion: centre out, left first.
    Line,
    /// One behind the other, front to back.
    Column,
    /// The apex first, then alternating left and right, each rank a step further back
    /// and out (arms at ±45° behind the apex).
    Wedge,
    /// Row by row from the front, left to right, rows of ⌈√N⌉.
    Grid,
    /// On a circle: robot 1 in front (angle 0), then counter-clockwise.
    Ring,
}

/// A formation generator: slots for the robots that give none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Formation {
    /// The shape.
    pub kind: FormationKind,
    /// Distance between neighbouring slots (line, column, wedge, grid), m. Default 0.5.
    #[serde(default = "default_spacing")]
    pub spacing_m: f64,
    /// Radius of a ring, m. Default 1.
    #[serde(default = "default_radius")]
    pub radius_m: f64,
    /// With no `[[robots]]` at all: make robots 1..=count, on their slots.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u32>,
}

fn default_spacing() -> f64 {
    0.5
}

fn default_radius() -> f64 {
    1.0
}

impl Formation {
    /// The slot of the robot of rank `k` (0-based) in a group of `n`.
    pub fn slot(&self, k: usize, n: usize) -> [f64; 2] {
        let s = self.spacing_m;
        match self.kind {
            FormationKind::Line => {
                let step = k.div_ceil(2) as f64 * s;
                [0.0, if k % 2 == 1 { step } else { -step }]
            }
            FormationKind::Column => [-(k as f64) * s, 0.0],
            FormationKind::Wedge => {
                let rank = k.div_ceil(2) as f64 * s;
                [-rank, if k % 2 == 1 { rank } else { -rank }]
            }
            FormationKind::Grid => {
                let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
                let (row, col) = (k / cols, k % cols);
                [
                    -(row as f64) * s,
                    ((cols - 1) as f64 / 2.0 - col as f64) * s,
                ]
            }
            FormationKind::Ring => {
                let a = std::f64::consts::TAU * k as f64 / n.max(1) as f64;
                [self.radius_m * a.cos(), self.radius_m * a.sin()]
            }
        }
    }
}

/// One directed link whose model differs from `[links]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkOverride {
    /// Sender.
    pub from: u32,
    /// Receiver.
    pub to: u32,
    /// Mean delay, ticks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_ticks: Option<u32>,
    /// Delay spread, ± ticks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jitter_ticks: Option<u32>,
    /// Loss probability.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss: Option<f64>,
}

/// A robot's initial state (x, y, θ, v, ω).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, degrees.
    #[serde(default)]
    pub theta_deg: f64,
    /// Linear velocity, m/s.
    #[serde(default)]
    pub v_mps: f64,
    /// Angular velocity, rad/s.
    #[serde(default)]
    pub w_radps: f64,
}

/// One robot of the group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Robot id, 1..=64, unique.
    pub id: u32,
    /// Slot f_i in the structure frame (x forward, y left), m; default: from the
    /// scenario's `[formation]` generator, by the robot's rank in id order.
    #[serde(default)]
    pub slot_m: Option<[f64; 2]>,
    /// Initial state; default: at rest on its slot, heading along the structure.
    #[serde(default)]
    pub initial: Option<Initial>,
    /// This robot's base, if it differs from the scenario's `[base]`.
    #[serde(default)]
    pub base: Option<Base>,
    /// Hardware clock offset o_i, s. Default 0.
    #[serde(default)]
    pub clock_offset_s: f64,
    /// Hardware clock drift δ_i, parts per million. Default 0.
    #[serde(default)]
    pub clock_drift_ppm: f64,
    /// Adaptation of σ̂ for this robot alone, on or off; default: `[gains] adaptation`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation: Option<bool>,
    /// This robot's Γ; default: `[gains] adaptation_gain`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation_gain: Option<[f64; 4]>,
    /// This robot's λ; default: `[gains] adaptation_leak`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation_leak: Option<f64>,
}

/// Something that happens at a simulated time (model.md §14).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Event {
    /// The robot's drive-train efficiency ρ becomes `value`.
    Efficiency {
        /// When, s of simulated time.
        t_s: f64,
        /// Which robot.
        robot: u32,
        /// New ρ, in (0, 1].
        value: f64,
    },
    /// The robot's linear limit v_max becomes `value`, m/s.
    VMax {
        /// When, s of simulated time.
        t_s: f64,
        /// Which robot.
        robot: u32,
        /// New v_max, m/s (> 0).
        value: f64,
    },
    /// The supervisor sends SIGKILL to the robot's process: from this tick on it is gone,
    /// its base gets no commands (the watchdog brakes it), its neighbours lose its link.
    Kill {
        /// When, s of simulated time.
        t_s: f64,
        /// Which robot.
        robot: u32,
    },
    /// A fresh process of a killed robot rejoins at this tick: pose and velocity from the
    /// plant, its estimate from its neighbours', its reference point where it stands.
    Restart {
        /// When, s of simulated time.
        t_s: f64,
        /// Which robot.
        robot: u32,
    },
}

impl Event {
    /// When the event happens, s of simulated time.
    pub fn t_s(&self) -> f64 {
        match self {
            Event::Efficiency { t_s, .. }
            | Event::VMax { t_s, .. }
            | Event::Kill { t_s, .. }
            | Event::Restart { t_s, .. } => *t_s,
        }
    }

    /// The robot the event concerns.
    pub fn robot(&self) -> u32 {
        match self {
            Event::Efficiency { robot, .. }
            | Event::VMax { robot, .. }
            | Event::Kill { robot, .. }
            | Event::Restart { robot, .. } => *robot,
        }
    }
}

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

    /// Every problem with the scenario's values, one line each (empty: it is usable).
    pub fn validate(&self) -> Vec<String> {
        let mut p = Vec::new();
        let mut check = |ok: bool, msg: String| {
            if !ok {
                p.push(msg);
            }
        };
        check(
            self.dt_s.is_finite() && (1e-4..=0.1).contains(&self.dt_s),
            format!("dt_s = {}: must be within 0.0001..=0.1 s", self.dt_s),
        );
        check(
            self.t_start_s.is_finite() && (0.0..=3600.0).contains(&self.t_start_s),
            format!("t_start_s = {}: must be within 0..=3600 s", self.t_start_s),
        );
        let duration = self.duration_s();
        check(
            duration.is_finite() && duration > 0.0 && duration <= 86_400.0,
            format!("duration_s = {duration}: must be within (0, 86400] s"),
        );
        if self.dt_s.is_finite() && self.dt_s > 0.0 && duration.is_finite() && duration > 0.0 {
            check(
                self.ticks() >= 1,
                format!(
                    "duration_s = {duration} with dt_s = {}: rounds to 0 ticks; a run needs at least one tick (duration ≥ dt/2)",
                    self.dt_s
                ),
            );
            check(
                duration / self.dt_s <= 1e8,
                format!(
                    "duration_s / dt_s = {}: at most 1e8 ticks",
                    duration / self.dt_s
                ),
            );
        }
        validate_names(self, &mut check);
        validate_trajectory(&self.trajectory, &mut check);
        validate_gains(&self.gains, &mut check);
        validate_adaptation(self, &mut check);
        validate_base("base", &self.base, &mut check);
        let l = &self.links;
        check(
            l.delay_ticks >= 1,
            format!("links.delay_ticks = {}: must be ≥ 1", l.delay_ticks),
        );
        check(
            l.jitter_ticks < l.delay_ticks.max(1),
            format!(
                "links.jitter_ticks = {}: must be below delay_ticks = {} (every delay ≥ 1 tick)",
                l.jitter_ticks, l.delay_ticks
            ),
        );
        check(
            l.delay_ticks.saturating_add(l.jitter_ticks) <= 1000,
            format!(
                "links.delay_ticks + links.jitter_ticks = {}: at most 1000",
                l.delay_ticks.saturating_add(l.jitter_ticks)
            ),
        );
        check(
            l.loss.is_finite() && (0.0..1.0).contains(&l.loss),
            format!("links.loss = {}: must be within [0, 1)", l.loss),
        );
        check(
            l.timeout_s.is_finite() && l.timeout_s > 0.0 && l.timeout_s <= 60.0,
            format!(
                "links.timeout_s = {}: must be within (0, 60] s",
                l.timeout_s
            ),
        );
        check(
            self.sync.kappa_s.is_finite() && self.sync.kappa_s >= 0.0,
            format!("sync.kappa_s = {}: must be ≥ 0", self.sync.kappa_s),
        );
        let n = self.robots.len();
        check(
            (1..=MAX_ROBOTS).contains(&n),
            format!("robots: {n} given, a group has 1..={MAX_ROBOTS}"),
        );
        let mut ids = BTreeSet::new();
        for r in &self.robots {
            check(
                (1..=MAX_ROBOTS as u32).contains(&r.id),
                format!("robots.id = {}: must be within 1..={MAX_ROBOTS}", r.id),
            );
            check(
                ids.insert(r.id),
                format!("robots.id = {}: appears twice, ids must be unique", r.id),
            );
            match r.slot_m {
                None => check(
                    false,
                    format!(
                        "robot {}: no slot_m and no [formation] to generate one",
                        r.id
                    ),
                ),
                Some(slot) => check(
                    slot.iter().all(|v| v.is_finite() && v.abs() <= 1e4),
                    format!(
                        "robot {}: slot_m = {slot:?}: must be finite, within ±1e4 m",
                        r.id
                    ),
                ),
            }
            if let Some(i) = &r.initial {
                check(
                    [i.x_m, i.y_m, i.theta_deg, i.v_mps, i.w_radps]
                        .iter()
                        .all(|v| v.is_finite() && v.abs() <= 1e6),
                    format!("robot {}: initial state must be finite", r.id),
                );
            }
            if let Some(b) = &r.base {
                validate_base(&format!("robot {}: base", r.id), b, &mut check);
            }
            check(
                r.clock_offset_s.is_finite() && r.clock_offset_s.abs() <= 3600.0,
                format!(
                    "robot {}: clock_offset_s = {}: must be within ±3600 s",
                    r.id, r.clock_offset_s
                ),
            );
            check(
                r.clock_drift_ppm.is_finite() && r.clock_drift_ppm.abs() <= 1e4,
                format!(
                    "robot {}: clock_drift_ppm = {}: must be within ±10000",
                    r.id, r.clock_drift_ppm
                ),
            );
        }
        for (a, ra) in self.robots.iter().enumerate() {
            for rb in &self.robots[a + 1..] {
                let (Some(sa), Some(sb)) = (ra.slot_m, rb.slot_m) else {
                    continue;
                };
                check(
                    (sa[0] - sb[0]).hypot(sa[1] - sb[1]) > 1e-3,
                    format!(
                        "robots {} and {}: slots {sa:?} and {sb:?} coincide; slots must be distinct",
                        ra.id, rb.id
                    ),
                );
            }
        }
        if let Some(f) = &self.formation {
            if let Some(count) = f.count {
                check(
                    count <= MAX_ROBOTS as u32,
                    format!("formation.count = {count}: a group has 1..={MAX_ROBOTS} robots"),
                );
            }
            check(
                f.spacing_m.is_finite() && f.spacing_m >= 0.01 && f.spacing_m <= 1e3,
                format!(
                    "formation.spacing_m = {}: must be within 0.01..=1000 m",
                    f.spacing_m
                ),
            );
            check(
                f.radius_m.is_finite() && f.radius_m >= 0.01 && f.radius_m <= 1e3,
                format!(
                    "formation.radius_m = {}: must be within 0.01..=1000 m",
                    f.radius_m
                ),
            );
        }
        for o in &self.link_overrides {
            check(
                ids.contains(&o.from) && ids.contains(&o.to) && o.from != o.to,
                format!(
                    "link {} → {}: must join two different robots of the group",
                    o.from, o.to
                ),
            );
            let m = self.link_model(o.from, o.to);
            check(
                m.delay_ticks >= 1 && m.jitter_ticks < m.delay_ticks && m.delay_ticks <= 1000,
                format!(
                    "link {} → {}: delay_ticks = {}, jitter_ticks = {}: need 1 ≤ delay ≤ 1000 and jitter < delay",
                    o.from, o.to, m.delay_ticks, m.jitter_ticks
                ),
            );
            check(
                m.loss.is_finite() && (0.0..1.0).contains(&m.loss),
                format!(
                    "link {} → {}: loss = {}: must be within [0, 1)",
                    o.from, o.to, m.loss
                ),
            );
        }
        if self.topology == Topology::Edges {
            check(
                !self.edges.is_empty(),
                "topology = \"edges\" needs a non-empty `edges` list of [i, j] pairs".to_owned(),
            );
        }
        for &[a, b] in &self.edges {
            check(
                ids.contains(&a) && ids.contains(&b) && a != b,
                format!("edges: [{a}, {b}] must join two different robots of the group"),
            );
        }
        if self.control == ControlMode::Full && ids.len() > 1 && !self.connected() {
            check(
                false,
                format!(
                    "topology = {:?}: the graph is not connected, so the group layer cannot agree; add links",
                    self.topology
                ),
            );
        }
        if let Some(reference) = self.sync.clock_reference {
            check(
                ids.contains(&reference),
                format!("sync.clock_reference = {reference}: no robot has that id"),
            );
        }
        for e in &self.events {
            let t = e.t_s();
            check(
                t.is_finite() && t >= 0.0 && t < duration,
                format!("event at t_s = {t}: must be within the run, [0, {duration}) s"),
            );
            check(
                ids.contains(&e.robot()),
                format!("event at t_s = {t}: robot {} does not exist", e.robot()),
            );
            match e {
                Event::Efficiency { value, .. } => check(
                    value.is_finite() && *value > 0.0 && *value <= 1.0,
                    format!(
                        "efficiency event at t_s = {t}: value = {value}: must be within (0, 1]"
                    ),
                ),
                Event::VMax { value, .. } => check(
                    value.is_finite() && *value > 0.0 && *value <= 100.0,
                    format!(
                        "v-max event at t_s = {t}: value = {value}: must be within (0, 100] m/s"
                    ),
                ),
                Event::Kill { .. } | Event::Restart { .. } => {}
            }
        }
        self.validate_lifecycle(&mut check);
        if self.dt_s.is_finite() && (1e-4..=0.1).contains(&self.dt_s) {
            self.validate_loops(&mut check);
        }
        if let Some(placement) = &self.placement {
            placement.validate(&ids, &mut check);
            for e in &self.events {
                check(
                    !matches!(e, Event::Kill { .. } | Event::Restart { .. }),
                    format!(
                        "{} event at t_s = {}: scheduled kills and restarts need every robot on one host (no [placement]); to cut a host off, cut its link",
                        if matches!(e, Event::Kill { .. }) { "kill" } else { "restart" },
                        e.t_s()
                    ),
                );
            }
        }
        p
    }

    /// The bounds where the discrete controllers and the plant's integration stay stable
    /// at this tick (docs/scenarios.md, "Stability bounds", gives each one's reason).
    /// Every update of the runtime is one explicit step of dt, so a gain is only
    /// meaningful while gain × dt stays small: past it a value that should decay grows,
    /// tick by tick, until it is no longer finite.
    fn validate_loops(&self, check: &mut impl FnMut(bool, String)) {
        let dt = self.dt_s;
        let g = &self.gains;
        let d_max = self.max_neighbours() as f64;
        within_one_tick(
            check,
            g.gamma * dt,
            format!("gains.gamma × dt_s = {} × {dt}", g.gamma),
            "the estimator's pull must not overshoot the value it pulls towards",
            1.0 / dt,
            "gains.gamma",
        );
        if d_max > 0.0 || g.alpha > 0.0 {
            let rate = g.alpha + g.k_ij * d_max;
            within_one_tick(
                check,
                rate * dt,
                format!(
                    "(gains.alpha + gains.k_ij × {d_max} neighbours) × dt_s = ({} + {} × {d_max}) × {dt}",
                    g.alpha, g.k_ij
                ),
                "the governor's restoring and coupling pull must not overshoot",
                (1.0 / dt - g.alpha) / d_max.max(1.0),
                "gains.k_ij",
            );
        }
        if self.sync.enabled && d_max > 0.0 {
            within_one_tick(
                check,
                self.sync.kappa_s * dt * d_max,
                format!(
                    "sync.kappa_s × dt_s × {d_max} neighbours = {} × {dt} × {d_max}",
                    self.sync.kappa_s
                ),
                "each clock-consensus step must stay a weighted mean of the (delayed) clocks, or the corrections grow without bound",
                1.0 / (dt * d_max),
                "sync.kappa_s",
            );
        }
        validate_base_loops("base", &self.base, g, dt, check);
        for r in &self.robots {
            if let Some(b) = &r.base {
                validate_base_loops(&format!("robot {}: base", r.id), b, g, dt, check);
            }
        }
        let longest = self
            .robot_ids()
            .iter()
            .flat_map(|&to| self.neighbours(to).into_iter().map(move |from| (from, to)))
            .map(|(from, to)| {
                let l = self.link_model(from, to);
                l.delay_ticks.saturating_add(l.jitter_ticks)
            })
            .max()
            .unwrap_or(
                self.links
                    .delay_ticks
                    .saturating_add(self.links.jitter_ticks),
            );
        let oldest_s = f64::from(longest) * dt;
        check(
            !self.links.timeout_s.is_finite() || self.links.timeout_s > oldest_s,
            format!(
                "links.timeout_s = {}: must exceed the longest link delay, {longest} ticks = {oldest_s} s (delay compensation reaches back only timeout_s, and every message arrives that old)",
                self.links.timeout_s
            ),
        );
    }

    /// Kills and restarts must alternate per robot, in time order, a tick apart at least.
    fn validate_lifecycle(&self, check: &mut impl FnMut(bool, String)) {
        let mut lifecycle: Vec<(f64, bool, u32)> = self
            .events
            .iter()
            .filter_map(|e| match e {
                Event::Kill { t_s, robot } => Some((*t_s, true, *robot)),
                Event::Restart { t_s, robot } => Some((*t_s, false, *robot)),
                _ => None,
            })
            .collect();
        lifecycle.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut killed_at = std::collections::BTreeMap::new();
        for (t, kill, robot) in lifecycle {
            if kill {
                check(
                    killed_at.insert(robot, t).is_none(),
                    format!("kill at t_s = {t}: robot {robot} is already dead (restart it first)"),
                );
            } else {
                match killed_at.remove(&robot) {
                    None => check(
                        false,
                        format!("restart at t_s = {t}: robot {robot} is not dead (kill it first)"),
                    ),
                    Some(k) => check(
                        self.tick_of(t) > self.tick_of(k),
                        format!(
                            "restart at t_s = {t}: must come at least a tick after robot {robot}'s kill at {k} s"
                        ),
                    ),
                }
            }
        }
    }

    /// The largest number of neighbours any robot has.
    pub fn max_neighbours(&self) -> usize {
        self.robot_ids()
            .into_iter()
            .map(|id| self.neighbours(id).len())
            .max()
            .unwrap_or(0)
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

/// Checks that `product` (a rate × dt) is at most 1, the bound of an explicit step that
/// never overshoots; `what` spells the product, `why` the reason, and the message says
/// the largest value `field` may take at this tick.
fn within_one_tick(
    check: &mut impl FnMut(bool, String),
    product: f64,
    what: String,
    why: &str,
    largest: f64,
    field: &str,
) {
    // a non-finite input is reported by its own range check
    check(
        !product.is_finite() || product <= 1.0,
        format!("{what} = {product}: must be ≤ 1 ({why}); at this dt, {field} ≤ {largest:.4}"),
    );
}

/// σ1, σ2 (time constants, s) and σ3, σ4 (dimensionless) of a meaningful base.
const SIGMA_TIME_S: std::ops::RangeInclusive<f64> = 1e-3..=100.0;
const SIGMA_GAIN: std::ops::RangeInclusive<f64> = 0.1..=10.0;

/// RK4's stability interval on the negative real axis is [−2.785, 0]: the plant's own
/// decay rates σ3/σ1 and σ4/σ2 times dt must stay inside it, with a margin.
pub const RK4_RATE_DT_MAX: f64 = 2.5;

/// The per-base bounds at tick `dt`: the plant's integration, the dynamic controller's
/// velocity loops and the kinematic controller's gains at full speed.
fn validate_base_loops(
    what: &str,
    b: &Base,
    g: &Gains,
    dt: f64,
    check: &mut impl FnMut(bool, String),
) {
    let [s1, s2, s3, s4] = b.sigma;
    let [h1, h2, h3, h4] = b.model();
    for (name, rate) in [("σ3/σ1", s3 / s1), ("σ4/σ2", s4 / s2)] {
        check(
            !rate.is_finite() || rate * dt <= RK4_RATE_DT_MAX,
            format!(
                "{what}.sigma: {name} × dt_s = {} × {dt} = {}: must be ≤ {RK4_RATE_DT_MAX} (the plant's RK4 step is unstable for a base faster than the tick; lower dt_s or raise σ1, σ2)",
                rate, rate * dt
            ),
        );
    }
    // closed-loop decay rate of the velocity error: (σ̂1 k_v + σ3 − σ̂3) / σ1
    for (name, gain, own, model, time, model_time) in [
        ("linear", g.k_v, s3, h3, s1, h1),
        ("angular", g.k_w, s4, h4, s2, h2),
    ] {
        let rate = (model_time * gain + own - model) / time;
        check(
            !rate.is_finite() || (rate > 0.0 && rate * dt <= 1.0),
            format!(
                "{what}: the {name} velocity loop decays at (σ̂·k + σ − σ̂)/σ = {rate} s⁻¹; rate × dt_s = {} must be within (0, 1] (lower k_{}, or bring sigma_hat closer to sigma)",
                rate * dt,
                if name == "linear" { "v" } else { "w" }
            ),
        );
    }
    let k1 = 2.0 * g.zeta * g.g.sqrt() * b.v_max_mps;
    check(
        !k1.is_finite() || k1 * dt <= 1.0,
        format!(
            "{what}: the kinematic gain at full speed, 2·zeta·√g·v_max_mps = {k1} s⁻¹; × dt_s = {} must be ≤ 1 (the tracking correction of one tick must not overshoot; lower g or v_max_mps)",
            k1 * dt
        ),
    );
    check(
        !b.w_max_radps.is_finite() || b.w_max_radps * dt <= 1.0,
        format!(
            "{what}.w_max_radps × dt_s = {}: must be ≤ 1 rad (a heading that turns further in one tick cannot be followed, its rate wraps)",
            b.w_max_radps * dt
        ),
    );
}

/// Names reach terminals, CSV headers and SVG (XML) files: control characters (ESC,
/// BEL, NUL, …) would garble the first and make the last invalid, so none are allowed.
fn validate_names(s: &Scenario, check: &mut impl FnMut(bool, String)) {
    for (field, text) in [("name", &s.name), ("description", &s.description)] {
        check(
            !text.chars().any(char::is_control),
            format!("{field} = {text:?}: must not contain control characters"),
        );
    }
}

fn validate_trajectory(t: &Trajectory, check: &mut impl FnMut(bool, String)) {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite() && x.abs() <= 1e6);
    match t {
        Trajectory::Line {
            start_m,
            heading_deg,
            speed_mps,
            length_m,
        } => {
            check(
                finite(start_m) && heading_deg.is_finite(),
                "trajectory: start_m and heading_deg must be finite".to_owned(),
            );
            check(
                speed_mps.is_finite() && speed_mps.abs() >= 1e-3 && speed_mps.abs() <= 10.0,
                format!(
                    "trajectory.speed_mps = {speed_mps}: |speed| must be within 0.001..=10 m/s"
                ),
            );
            check(
                length_m.is_finite() && *length_m > 0.0 && *length_m <= 1e6,
                format!("trajectory.length_m = {length_m}: must be within (0, 1e6] m"),
            );
        }
        Trajectory::Circle {
            centre_m,
            radius_m,
            start_angle_deg,
            sweep_deg,
            speed_mps,
            ..
        } => {
            check(
                finite(centre_m) && start_angle_deg.is_finite(),
                "trajectory: centre_m and start_angle_deg must be finite".to_owned(),
            );
            check(
                radius_m.is_finite() && *radius_m >= 0.01 && *radius_m <= 1e5,
                format!("trajectory.radius_m = {radius_m}: must be within 0.01..=1e5 m"),
            );
            check(
                sweep_deg.is_finite() && *sweep_deg > 0.0 && *sweep_deg <= 360.0 * 1000.0,
                format!("trajectory.sweep_deg = {sweep_deg}: must be > 0 (and at most 1000 turns)"),
            );
            check(
                speed_mps.is_finite() && *speed_mps >= 1e-3 && *speed_mps <= 10.0,
                format!("trajectory.speed_mps = {speed_mps}: must be within 0.001..=10 m/s"),
            );
        }
        Trajectory::Lemniscate {
            centre_m,
            a_m,
            rate_radps,
            phase0_rad,
            turns,
            rot_deg,
        } => {
            check(
                finite(centre_m) && phase0_rad.is_finite() && rot_deg.is_finite(),
                "trajectory: centre_m, phase0_rad and rot_deg must be finite".to_owned(),
            );
            check(
                a_m.is_finite() && *a_m >= 0.01 && *a_m <= 1e5,
                format!("trajectory.a_m = {a_m}: must be within 0.01..=1e5 m"),
            );
            check(
                rate_radps.is_finite() && rate_radps.abs() >= 1e-4 && rate_radps.abs() <= 10.0,
                format!(
                    "trajectory.rate_radps = {rate_radps}: |rate| must be within 1e-4..=10 rad/s"
                ),
            );
            check(
                turns.is_finite() && *turns > 0.0 && *turns <= 1000.0,
                format!("trajectory.turns = {turns}: must be within (0, 1000]"),
            );
        }
        Trajectory::Waypoints {
            points_m,
            speed_mps,
        } => {
            check(
                (2..=10_000).contains(&points_m.len()),
                format!(
                    "trajectory.points_m: {} points, need 2..=10000",
                    points_m.len()
                ),
            );
            check(
                points_m.iter().all(|p| finite(p)),
                "trajectory.points_m: every point must be finite, within ±1e6 m".to_owned(),
            );
            check(
                points_m
                    .windows(2)
                    .all(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) > 1e-3),
                "trajectory.points_m: consecutive points must be at least 1 mm apart".to_owned(),
            );
            check(
                speed_mps.is_finite() && *speed_mps >= 1e-3 && *speed_mps <= 10.0,
                format!("trajectory.speed_mps = {speed_mps}: must be within 0.001..=10 m/s"),
            );
        }
    }
}

fn validate_gains(g: &Gains, check: &mut impl FnMut(bool, String)) {
    check(
        g.zeta.is_finite() && g.zeta > 0.0 && g.zeta < 1.0,
        format!("gains.zeta = {}: must be within (0, 1)", g.zeta),
    );
    for (name, v) in [
        ("g", g.g),
        ("k_v", g.k_v),
        ("k_w", g.k_w),
        ("gamma", g.gamma),
        ("alpha", g.alpha),
    ] {
        check(
            v.is_finite() && v > 0.0 && v <= 1e6,
            format!("gains.{name} = {v}: must be > 0 (and at most 1e6)"),
        );
    }
    for (name, v) in [
        ("k_ij", g.k_ij),
        ("kappa", g.kappa),
        ("hold_speed_mps", g.hold_speed_mps),
    ] {
        check(
            v.is_finite() && (0.0..=1e6).contains(&v),
            format!("gains.{name} = {v}: must be ≥ 0 (and at most 1e6)"),
        );
    }
}

/// The adaptation law's gains, scenario-wide and per robot (model.md §10): Γ ≥ 0 and
/// λ ≥ 0, finite; and the leak's own explicit step, Γ_k λ dt, must not overshoot σ̂₀.
fn validate_adaptation(s: &Scenario, check: &mut impl FnMut(bool, String)) {
    let mut law = |what: &str, gain: &[f64; 4], leak: f64| {
        check(
            gain.iter()
                .all(|g| g.is_finite() && (0.0..=1e6).contains(g)),
            format!("{what}adaptation_gain = {gain:?}: every Γ must be within 0..=1e6"),
        );
        check(
            leak.is_finite() && (0.0..=1e3).contains(&leak),
            format!("{what}adaptation_leak = {leak}: λ must be within 0..=1000"),
        );
        let fastest = gain.iter().fold(0.0f64, |m, g| m.max(*g)) * leak * s.dt_s;
        check(
            !fastest.is_finite() || fastest <= 1.0,
            format!(
                "{what}adaptation_gain × adaptation_leak × dt_s = {fastest}: must be ≤ 1 (the leak's step must not overshoot the starting model); lower Γ or λ"
            ),
        );
    };
    let g = &s.gains;
    law("gains.", &g.adaptation_gain, g.adaptation_leak);
    for r in &s.robots {
        if r.adaptation_gain.is_some() || r.adaptation_leak.is_some() {
            law(
                &format!("robot {}: ", r.id),
                &r.adaptation_gain.unwrap_or(g.adaptation_gain),
                r.adaptation_leak.unwrap_or(g.adaptation_leak),
            );
        }
    }
}

fn validate_base(what: &str, b: &Base, check: &mut impl FnMut(bool, String)) {
    let meaningful = |s: &[f64; 4]| {
        SIGMA_TIME_S.contains(&s[0])
            && SIGMA_TIME_S.contains(&s[1])
            && SIGMA_GAIN.contains(&s[2])
            && SIGMA_GAIN.contains(&s[3])
    };
    check(
        meaningful(&b.sigma),
        format!(
            "{what}.sigma = {:?}: σ1, σ2 must be within 0.001..=100 s and σ3, σ4 within 0.1..=10",
            b.sigma
        ),
    );
    if let Some(s) = &b.sigma_hat {
        check(
            meaningful(s),
            format!(
                "{what}.sigma_hat = {s:?}: σ̂1, σ̂2 must be within 0.001..=100 s and σ̂3, σ̂4 within 0.1..=10"
            ),
        );
    }
    check(
        b.v_max_mps.is_finite() && b.v_max_mps > 0.0 && b.v_max_mps <= 100.0,
        format!(
            "{what}.v_max_mps = {}: must be within (0, 100] m/s",
            b.v_max_mps
        ),
    );
    check(
        b.w_max_radps.is_finite() && b.w_max_radps > 0.0 && b.w_max_radps <= 1000.0,
        format!(
            "{what}.w_max_radps = {}: must be within (0, 1000] rad/s",
            b.w_max_radps
        ),
    );
    check(
        b.efficiency.is_finite() && b.efficiency > 0.0 && b.efficiency <= 1.0,
        format!(
            "{what}.efficiency = {}: must be within (0, 1]",
            b.efficiency
        ),
    );
    check(
        b.cmd_timeout_s.is_finite() && b.cmd_timeout_s > 0.0 && b.cmd_timeout_s <= 60.0,
        format!(
            "{what}.cmd_timeout_s = {}: must be within (0, 60] s",
            b.cmd_timeout_s
        ),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
[trajectory]
kind = "line"
start_m = [0.0, 0.0]
heading_deg = 0.0
speed_mps = 0.1
length_m = 1.0
[[robots]]
id = 1
slot_m = [0.0, 0.0]
[[robots]]
id = 2
slot_m = [0.0, 0.5]
"#;

    #[test]
    fn a_minimal_scenario_takes_the_spec_defaults() {
        let s = Scenario::from_toml(MINIMAL, "t.toml").unwrap();
        assert_eq!(s.dt_s, 0.01);
        assert_eq!(s.ticks(), 1000);
        assert_eq!(s.gains, Gains::default());
        assert_eq!(s.links.delay_ticks, 1);
        assert_eq!(s.neighbours(1), vec![2]);
    }

    #[test]
    fn a_syntax_error_names_line_and_column() {
        let bad = MINIMAL.replace("slot_m = [0.0, 0.5]", "slot_m = [0.0, \"left\"]");
        let e = Scenario::from_toml(&bad, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("bad.toml:14:"), "{e}");
        assert!(e.contains("expected f64"), "{e}");
        assert!(!e.contains('\n'), "{e}");
        // Inside a tagged table (trajectory, events) serde reports the table's position.
        let bad = MINIMAL.replace("speed_mps = 0.1", "speed_mps = \"fast\"");
        let e = Scenario::from_toml(&bad, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("bad.toml:3:1:"), "{e}");
    }

    #[test]
    fn unknown_fields_are_refused() {
        let bad = MINIMAL.replace("name = \"t\"", "name = \"t\"\nspeeed = 3");
        let e = Scenario::from_toml(&bad, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("speeed"), "{e}");
        let bad = MINIMAL.replace("length_m = 1.0", "length_m = 1.0\nwidth = 2");
        let e = Scenario::from_toml(&bad, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("width"), "{e}");
    }

    #[test]
    fn every_bad_value_is_reported() {
        let bad = MINIMAL
            .replace("id = 2", "id = 1")
            .replace("length_m = 1.0", "length_m = -1.0");
        let Err(ScenarioError::Invalid { problems, .. }) = Scenario::from_toml(&bad, "b") else {
            panic!("expected an invalid scenario");
        };
        assert_eq!(problems.len(), 3, "{problems:?}");
        assert!(problems.iter().any(|p| p.contains("duration_s")));
        assert!(problems.iter().any(|p| p.contains("length_m")));
        assert!(problems.iter().any(|p| p.contains("appears twice")));
    }

    #[test]
    fn gains_are_bounded_by_the_tick_and_the_neighbours() {
        let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
        s.gains.gamma = 100.0;
        assert!(s.validate().is_empty(), "γ·dt = 1 is the bound itself");
        s.gains.gamma = 100.5;
        assert!(s.validate().iter().any(|p| p.contains("gains.gamma ≤ 100")));
        s.gains.gamma = 2.0;
        // a complete graph of 64 at the default κ_s: 2 × 0.01 × 63 > 1
        let text = MINIMAL.split("[[robots]]").next().unwrap().to_owned()
            + "[formation]\nkind = \"grid\"\ncount = 64\n";
        let big = Scenario::from_toml(&text, "big").unwrap_err().to_string();
        assert!(big.contains("sync.kappa_s ≤ 1.5873"), "{big}");
        assert!(big.contains("gains.k_ij ≤ 1.5857"), "{big}");
        // the bounds scale with the tick
        s.dt_s = 0.001;
        s.gains.gamma = 1000.0;
        assert!(s.validate().is_empty(), "{:?}", s.validate());
    }

    #[test]
    fn adaptation_is_resolved_per_robot_over_the_scenarios_gains() {
        let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
        assert_eq!(s.adaptation_of(1), None, "off by default");
        s.gains.adaptation = true;
        s.gains.adaptation_leak = 0.5;
        s.robots[1].adaptation_gain = Some([1.0, 2.0, 3.0, 4.0]);
        assert_eq!(
            s.adaptation_of(1),
            Some(AdaptationGains {
                gain: ADAPTATION_GAIN,
                leak: 0.5
            })
        );
        assert_eq!(s.adaptation_of(2).unwrap().gain, [1.0, 2.0, 3.0, 4.0]);
        s.robots[0].adaptation = Some(false);
        assert_eq!(s.adaptation_of(1), None, "a robot may switch it off");
        let back = Scenario::from_toml(&s.to_toml().unwrap(), "back").unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn bad_adaptation_gains_are_refused_per_robot_with_the_bound() {
        let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
        s.robots[1].adaptation_leak = Some(-1.0);
        s.gains.adaptation_gain = [f64::INFINITY, 0.0, 0.0, 0.0];
        let p = s.validate();
        assert!(
            p.iter()
                .any(|p| p.starts_with("gains.adaptation_gain = [inf, 0.0, 0.0, 0.0]")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|p| p.starts_with("robot 2: adaptation_leak = -1: λ must be within")),
            "{p:?}"
        );
        s.gains.adaptation_gain = [0.0, 0.0, 200.0, 30.0];
        s.robots[1].adaptation_leak = Some(1.0);
        assert!(s
            .validate()
            .iter()
            .any(|p| p
                .contains("robot 2: adaptation_gain × adaptation_leak × dt_s = 2: must be ≤ 1")));
        s.robots[1].adaptation_leak = Some(0.5);
        assert!(s.validate().is_empty(), "{:?}", s.validate());
    }

    #[test]
    fn a_formation_count_beyond_the_limit_is_refused_not_cut() {
        let text = MINIMAL.split("[[robots]]").next().unwrap().to_owned()
            + "[formation]\nkind = \"ring\"\ncount = 65\n";
        let e = Scenario::from_toml(&text, "t").unwrap_err().to_string();
        assert!(
            e.contains("formation.count = 65: a group has 1..=64"),
            "{e}"
        );
    }

    #[test]
    fn writing_and_reading_back_is_exact() {
        let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
        s.gains.gamma = 0.1 + 0.2;
        s.base.w_max_radps = std::f64::consts::PI;
        let text = s.to_toml().unwrap();
        let back = Scenario::from_toml(&text, "back").unwrap();
        assert_eq!(back, s);
        assert_eq!(back.gains.gamma.to_bits(), (0.1f64 + 0.2).to_bits());
    }

    #[test]
    fn generated_formations_number_their_slots_as_spec_says() {
        let f = |kind| Formation {
            kind,
            spacing_m: 1.0,
            radius_m: 2.0,
            count: None,
        };
        let line: Vec<_> = (0..5).map(|k| f(FormationKind::Line).slot(k, 5)).collect();
        assert_eq!(
            line,
            [[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 2.0], [0.0, -2.0]]
        );
        let column: Vec<_> = (0..3)
            .map(|k| f(FormationKind::Column).slot(k, 3))
            .collect();
        assert_eq!(column, [[0.0, 0.0], [-1.0, 0.0], [-2.0, 0.0]]);
        let wedge: Vec<_> = (0..5).map(|k| f(FormationKind::Wedge).slot(k, 5)).collect();
        assert_eq!(
            wedge,
            [
                [0.0, 0.0],
                [-1.0, 1.0],
                [-1.0, -1.0],
                [-2.0, 2.0],
                [-2.0, -2.0]
            ]
        );
        let grid: Vec<_> = (0..5).map(|k| f(FormationKind::Grid).slot(k, 5)).collect();
        assert_eq!(
            grid,
            [
                [0.0, 1.0],
                [0.0, 0.0],
                [0.0, -1.0],
                [-1.0, 1.0],
                [-1.0, 0.0]
            ]
        );
        let ring = f(FormationKind::Ring);
        assert_eq!(ring.slot(0, 4), [2.0, 0.0]);
        let q = ring.slot(1, 4);
        assert!(
            q[0].abs() < 1e-12 && (q[1] - 2.0).abs() < 1e-12,
            "counter-clockwise: {q:?}"
        );
    }

    #[test]
    fn a_formation_with_a_count_makes_the_robots() {
        let text = MINIMAL.split("[[robots]]").next().unwrap().to_owned()
            + "[formation]\nkind = \"ring\"\nradius_m = 1.5\ncount = 16\n";
        let s = Scenario::from_toml(&text, "ring").unwrap();
        assert_eq!(s.robot_ids(), (1..=16).collect::<Vec<_>>());
        assert_eq!(s.slot(1), [1.5, 0.0]);
        // written back, the slots are explicit and the robots are not made twice
        let back = Scenario::from_toml(&s.to_toml().unwrap(), "back").unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn link_overrides_change_one_direction_only() {
        let text = MINIMAL.to_owned() + "[[link]]\nfrom = 1\nto = 2\ndelay_ticks = 7\nloss = 0.5\n";
        let s = Scenario::from_toml(&text, "links").unwrap();
        assert_eq!(s.link_model(1, 2).delay_ticks, 7);
        assert_eq!(s.link_model(1, 2).loss, 0.5);
        assert_eq!(s.link_model(2, 1).delay_ticks, 1);
        let bad = MINIMAL.to_owned() + "[[link]]\nfrom = 1\nto = 9\n";
        assert!(Scenario::from_toml(&bad, "bad")
            .unwrap_err()
            .to_string()
            .contains("link 1 → 9"));
    }

    #[test]
    fn topologies_follow_robot_ids() {
        let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
        for id in 3..=5 {
            s.robots.push(RobotSpec {
                id,
                slot_m: Some([id as f64, 0.0]),
                initial: None,
                base: None,
                clock_offset_s: 0.0,
                clock_drift_ppm: 0.0,
                adaptation: None,
                adaptation_gain: None,
                adaptation_leak: None,
            });
        }
        s.topology = Topology::Ring;
        assert_eq!(s.neighbours(1), vec![2, 5]);
        assert_eq!(s.neighbours(3), vec![2, 4]);
        s.topology = Topology::Chain;
        assert_eq!(s.neighbours(5), vec![4]);
        s.topology = Topology::Star;
        assert_eq!(s.neighbours(1), vec![2, 3, 4, 5]);
        assert_eq!(s.neighbours(4), vec![1]);
        s.topology = Topology::Edges;
        s.edges = vec![[1, 3], [3, 2], [4, 5]];
        assert_eq!(s.neighbours(3), vec![1, 2]);
        assert!(!s.connected());
        assert!(s.validate().iter().any(|p| p.contains("not connected")));
        s.edges.push([2, 4]);
        assert!(s.connected());
        assert!(s.validate().is_empty(), "{:?}", s.validate());
    }
}
