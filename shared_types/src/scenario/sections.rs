//! The sections of a scenario file, each a serde type with its units and defaults.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Which layers of control run (model.md §7; `--control`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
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
    /// Γ, the learning rates of σ̂1, σ̂2, σ̂3, σ̂4 in s⁻¹, each ≥ 0 (0 keeps that one
    /// fixed).
    /// Default [`ADAPTATION_GAIN`].
    pub adaptation_gain: [f64; 4],
    /// λ ≥ 0, the leak of the adaptation towards the starting model σ̂. Default
    /// [`ADAPTATION_LEAK`].
    pub adaptation_leak: f64,
}

/// The default adaptation gain Γ (model.md §10 gives the measurements behind it).
pub const ADAPTATION_GAIN: [f64; 4] = [0.0, 0.0, 0.3, 0.3];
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
