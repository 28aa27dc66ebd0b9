//! The scenario format: one TOML file describes a whole run (SPEC §12, §15, §16).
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

/// Which layers of control run (SPEC §7, §16).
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

/// The virtual structure's desired trajectory ξ_d(t) (SPEC §4).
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
        }
    }
}

/// Controller gains (SPEC §15); every one can be set per scenario.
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
        }
    }
}

/// Model and limits of one robot base (SPEC §3).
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

/// The communication model of every directed link (SPEC §6, §16).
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
    /// Delay compensation in the estimator (SPEC §6). Default on.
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

/// Clock synchronization (SPEC §8).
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
    /// Slot f_i in the structure frame (x forward, y left), m.
    pub slot_m: [f64; 2],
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
}

/// Something that happens at a simulated time (SPEC §14).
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
    /// The communication model.
    #[serde(default)]
    pub links: Links,
    /// Clock synchronization.
    #[serde(default)]
    pub sync: Sync,
    /// The group, in any order.
    pub robots: Vec<RobotSpec>,
    /// Faults and changes at given times.
    #[serde(default)]
    pub events: Vec<Event>,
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
        let scenario: Scenario = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((1, 1), |s| line_column(text, s.start));
            ScenarioError::Syntax {
                source_name: source_name.to_owned(),
                line,
                column,
                message: e.message().trim().replace('\n', " "),
            }
        })?;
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
        if self.dt_s.is_finite() && self.dt_s > 0.0 && duration.is_finite() {
            check(
                duration / self.dt_s <= 1e8,
                format!(
                    "duration_s / dt_s = {}: at most 1e8 ticks",
                    duration / self.dt_s
                ),
            );
        }
        validate_trajectory(&self.trajectory, &mut check);
        validate_gains(&self.gains, &mut check);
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
            check(
                r.slot_m.iter().all(|v| v.is_finite() && v.abs() <= 1e4),
                format!(
                    "robot {}: slot_m = {:?}: must be finite, within ±1e4 m",
                    r.id, r.slot_m
                ),
            );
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
                let d = ((ra.slot_m[0] - rb.slot_m[0]).powi(2)
                    + (ra.slot_m[1] - rb.slot_m[1]).powi(2))
                .sqrt();
                check(
                    d > 1e-3,
                    format!(
                        "robots {} and {}: slots {:?} and {:?} coincide; slots must be distinct",
                        ra.id, rb.id, ra.slot_m, rb.slot_m
                    ),
                );
            }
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
        p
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

fn validate_base(what: &str, b: &Base, check: &mut impl FnMut(bool, String)) {
    let positive = |s: &[f64; 4]| s.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= 1e3);
    check(
        positive(&b.sigma),
        format!(
            "{what}.sigma = {:?}: every σ must be within (0, 1000]",
            b.sigma
        ),
    );
    if let Some(s) = &b.sigma_hat {
        check(
            positive(s),
            format!("{what}.sigma_hat = {s:?}: every σ̂ must be within (0, 1000]"),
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
    fn topologies_follow_robot_ids() {
        let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
        for id in 3..=5 {
            s.robots.push(RobotSpec {
                id,
                slot_m: [id as f64, 0.0],
                initial: None,
                base: None,
                clock_offset_s: 0.0,
                clock_drift_ppm: 0.0,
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
