//! The messages of a run's channels, as JSON: Foxglove's well-known schemas
//! (`foxglove.PoseInFrame`, `FrameTransforms`, `SceneUpdate`, `Log`, in their JSON
//! form) and the runtime's own (`formation.*`). Each derives its JSON schema
//! (schemars), so every field's doc comment, with its unit, is in the schema.

use super::channels::{nanos, WORLD};
use crate::reporting::metrics::{EventKind, RunEvent};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared_types::messages::{
    PlantTelemetry, RobotTelemetry, TELEMETRY_INVALID_COMMAND, TELEMETRY_STARTED,
};

// ---- Foxglove's well-known schemas, in their JSON form -------------------------------

/// foxglove.Time: a timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Time {
    /// Whole seconds.
    pub sec: u32,
    /// Nanoseconds past `sec`.
    pub nsec: u32,
}

impl Time {
    pub(crate) fn from_nanos(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000) as u32,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// foxglove.Vector3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Vector3 {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

impl Vector3 {
    pub(crate) fn planar(x: f64, y: f64) -> Self {
        Self { x, y, z: 0.0 }
    }
}

/// foxglove.Quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// A turn by `theta` about z.
    pub(crate) fn yaw(theta: f64) -> Self {
        let (s, c) = (theta / 2.0).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

/// foxglove.Pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    /// Position, m.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// foxglove.PoseInFrame: a pose in a named frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PoseInFrame {
    /// When.
    pub timestamp: Time,
    /// The frame (`world`).
    pub frame_id: String,
    /// The pose.
    pub pose: Pose,
}

/// foxglove.FrameTransform: one frame's pose in its parent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FrameTransform {
    /// When.
    pub timestamp: Time,
    /// The parent frame.
    pub parent_frame_id: String,
    /// The child frame (`robot<i>`, `formation`).
    pub child_frame_id: String,
    /// The child's origin in the parent, m.
    pub translation: Vector3,
    /// The child's orientation in the parent.
    pub rotation: Quaternion,
}

/// foxglove.FrameTransforms: several transforms of one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FrameTransforms {
    /// The transforms.
    pub transforms: Vec<FrameTransform>,
}

/// foxglove.Color, components in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Opacity.
    pub a: f64,
}

impl Color {
    pub(crate) const BLUE: Color = Color {
        r: 0.2,
        g: 0.4,
        b: 1.0,
        a: 1.0,
    };
    pub(crate) const GREY: Color = Color {
        r: 0.6,
        g: 0.6,
        b: 0.6,
        a: 0.8,
    };
}

/// foxglove.LinePrimitive's `type`: a strip through the points.
pub(crate) const LINE_STRIP: u8 = 0;
/// … a segment per pair of points.
pub(crate) const LINE_LIST: u8 = 2;

/// foxglove.LinePrimitive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinePrimitive {
    /// 0 strip, 1 loop, 2 list.
    #[serde(rename = "type")]
    pub kind: u8,
    /// Origin of the points.
    pub pose: Pose,
    /// Width, m.
    pub thickness: f64,
    /// Whether the width is in pixels.
    pub scale_invariant: bool,
    /// The points, m.
    pub points: Vec<Vector3>,
    /// The colour of the whole line.
    pub color: Color,
    /// Per-point colours (none).
    pub colors: Vec<Color>,
    /// Indices into `points` (none: all in order).
    pub indices: Vec<u32>,
}

impl LinePrimitive {
    pub(crate) fn new(kind: u8, points: Vec<Vector3>, color: Color) -> Self {
        Self {
            kind,
            pose: Pose {
                position: Vector3::planar(0.0, 0.0),
                orientation: Quaternion::yaw(0.0),
            },
            thickness: 0.02,
            scale_invariant: false,
            points,
            color,
            colors: Vec::new(),
            indices: Vec::new(),
        }
    }
}

/// foxglove.SceneEntity (lines only; the other primitive lists stay empty).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SceneEntity {
    /// When.
    pub timestamp: Time,
    /// The frame.
    pub frame_id: String,
    /// The entity's id: a newer entity of the same id replaces it.
    pub id: String,
    /// How long it is shown (0: until replaced).
    pub lifetime: Time,
    /// Whether it moves with its frame.
    pub frame_locked: bool,
    /// Key-value pairs (none).
    pub metadata: Vec<serde_json::Value>,
    /// Arrows (none).
    pub arrows: Vec<serde_json::Value>,
    /// Cubes (none).
    pub cubes: Vec<serde_json::Value>,
    /// Spheres (none).
    pub spheres: Vec<serde_json::Value>,
    /// Cylinders (none).
    pub cylinders: Vec<serde_json::Value>,
    /// Lines.
    pub lines: Vec<LinePrimitive>,
    /// Triangles (none).
    pub triangles: Vec<serde_json::Value>,
    /// Texts (none).
    pub texts: Vec<serde_json::Value>,
    /// Models (none).
    pub models: Vec<serde_json::Value>,
}

impl SceneEntity {
    pub(crate) fn lines(id: &str, timestamp: Time, line: LinePrimitive) -> Self {
        Self {
            timestamp,
            frame_id: WORLD.to_owned(),
            id: id.to_owned(),
            lifetime: Time { sec: 0, nsec: 0 },
            frame_locked: false,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: vec![line],
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

/// foxglove.SceneUpdate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SceneUpdate {
    /// Entities to remove (none).
    pub deletions: Vec<serde_json::Value>,
    /// Entities to add or replace.
    pub entities: Vec<SceneEntity>,
}

/// foxglove.Log: one event of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Log {
    /// When (simulated time).
    pub timestamp: Time,
    /// 2 info, 3 warning.
    pub level: u8,
    /// What happened, for people.
    pub message: String,
    /// The event's kind (`kill`, `link-down`, …; see summary.json's `events`).
    pub name: String,
    /// Unused.
    pub file: String,
    /// Unused.
    pub line: u32,
}

impl Log {
    pub(crate) fn of(e: &RunEvent) -> Self {
        let who = match (e.from, e.to, &e.host) {
            (Some(a), Some(b), _) => format!("link {a}→{b}"),
            (_, _, Some(h)) => format!("host {h}"),
            _ if e.robot == 0 => "plant".to_owned(),
            _ => format!("robot {}", e.robot),
        };
        let info = matches!(
            e.kind,
            EventKind::Restart | EventKind::LinkUp | EventKind::HostUp
        );
        Self {
            timestamp: Time::from_nanos(nanos(e.t_s)),
            level: if info { 2 } else { 3 },
            message: format!("{} {who} at tick {}", e.kind, e.tick),
            name: e.kind.as_str().to_owned(),
            file: String::new(),
            line: 0,
        }
    }
}

// ---- the runtime's own channels ------------------------------------------------------

/// `/plant`: the plant's counters of one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlantJson {
    /// Tick k.
    pub tick: u64,
    /// Simulated time k·dt, s.
    pub t_s: f64,
    /// Robots in the run.
    pub robots: u32,
    /// Commands the plant refused so far.
    pub rejected_commands: u64,
}

impl PlantJson {
    pub(crate) fn of(p: &PlantTelemetry) -> Self {
        Self {
            tick: p.head.tick,
            t_s: p.head.t_s,
            robots: p.head.robots,
            rejected_commands: p.head.rejected_commands,
        }
    }
}

/// `/plant/timing`: the plant's wall-clock measurements (real time; not reproduced by
/// a re-run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TimingJson {
    /// Tick k.
    pub tick: u64,
    /// Times so far the plant fell far behind and re-anchored its deadlines.
    pub stalls: u32,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Closed-loop cycle latency so far, p50, µs.
    pub cycle_p50_us: f64,
    /// … p99, µs.
    pub cycle_p99_us: f64,
    /// … max, µs.
    pub cycle_max_us: f64,
}

impl TimingJson {
    pub(crate) fn of(p: &PlantTelemetry) -> Self {
        Self {
            tick: p.head.tick,
            stalls: p.head.stalls,
            deadline_misses: p.head.deadline_misses,
            cycle_p50_us: p.head.cycle_p50_us,
            cycle_p99_us: p.head.cycle_p99_us,
            cycle_max_us: p.head.cycle_max_us,
        }
    }
}

/// One pair's distance error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PairJson {
    /// The lower robot id.
    pub i: u32,
    /// The higher robot id.
    pub j: u32,
    /// e_dij = L_ij − ‖r_i − r_j‖, mm (timeseries.csv's `e_d<i>_<j>_mm`).
    pub distance_error_mm: f64,
}

/// `/metrics`: the group's figures of one tick (model.md §11).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MetricsJson {
    /// Tick k.
    pub tick: u64,
    /// max_ij |τ_i − τ_j| over the robots that reported, ms.
    pub sync_error_ms: Option<f64>,
    /// Every pair, in timeseries.csv's column order.
    pub pairs: Vec<PairJson>,
}

/// `/robot<i>/state`: the plant's true state of robot i (timeseries.csv's columns).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotStateJson {
    /// Tick k.
    pub tick: u64,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading θ, rad.
    pub theta: f64,
    /// Linear velocity v, m/s.
    pub v: f64,
    /// Angular velocity ω, rad/s.
    pub omega: f64,
    /// The state's flag bits.
    pub flags: u32,
    /// The plant clamped the linear command.
    pub limited_linear: bool,
    /// The plant clamped the angular command.
    pub limited_angular: bool,
    /// The watchdog brakes the base.
    pub watchdog: bool,
    /// No command was expected from the robot this tick.
    pub no_command: bool,
    /// The robot takes part (not gone).
    pub alive: bool,
    /// How many processes have driven the robot so far.
    pub incarnation: u32,
    /// Tracking error e_Ri against the true reference, m.
    pub tracking_error_m: f64,
}

/// One link j → i as robot i saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinkJson {
    /// The sender j.
    pub from: u32,
    /// g_ij: the link is alive.
    pub alive: bool,
    /// Messages that came due so far.
    pub sent: u32,
    /// … of which the link model dropped.
    pub dropped: u32,
    /// Largest age of a delivered message so far, s.
    pub age_max_s: f64,
}

/// `/robot<i>/telemetry`: everything robot i reports each tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TelemetryJson {
    /// Tick k.
    pub tick: u64,
    /// The telemetry's flag bits.
    pub flags: u32,
    /// The robot has started its reference.
    pub started: bool,
    /// This tick's command was invalid (zero sent instead).
    pub invalid_command: bool,
    /// Hardware clock c_i, s.
    pub clock_s: f64,
    /// Synchronized clock τ_i, s.
    pub tau_s: f64,
    /// Clock correction a_i = τ_i − c_i, s.
    pub clock_correction_s: f64,
    /// Reference time λ_i, s.
    pub lambda_s: f64,
    /// Reference point x_r, m.
    pub x_ref: f64,
    /// Reference point y_r, m.
    pub y_ref: f64,
    /// Reference heading θ_r, rad.
    pub theta_ref: f64,
    /// Kinematic demand u_kv, m/s.
    pub u_kv: f64,
    /// Kinematic demand u_kω, rad/s.
    pub u_kw: f64,
    /// Command u_v (before the plant's clamp), m/s.
    pub u_v: f64,
    /// Command u_ω, rad/s.
    pub u_w: f64,
    /// Estimate ξ_i = (x, y, θ), m, m, rad.
    pub xi: [f64; 3],
    /// Own slot r_id, m.
    pub slot: [f64; 2],
    /// The dynamic controller's model σ̂1 (s), σ̂2 (s), σ̂3, σ̂4 (model.md §10).
    pub sigma_hat: [f64; 4],
    /// Peer messages refused so far.
    pub rejected_messages: u64,
    /// Live links (Σ_j g_ij).
    pub links_alive: u32,
    /// Each neighbour's link.
    pub links: Vec<LinkJson>,
}

impl TelemetryJson {
    pub(crate) fn of(r: &RobotTelemetry, hears: &[u32]) -> Self {
        let bit = |j: u32| r.head.links_alive & (1u64 << (j - 1)) != 0;
        Self {
            tick: r.head.tick,
            flags: r.head.flags,
            started: r.head.flags & TELEMETRY_STARTED != 0,
            invalid_command: r.head.flags & TELEMETRY_INVALID_COMMAND != 0,
            clock_s: r.head.clock_s,
            tau_s: r.head.tau_s,
            clock_correction_s: r.head.tau_s - r.head.clock_s,
            lambda_s: r.head.lambda_s,
            x_ref: r.head.x_ref,
            y_ref: r.head.y_ref,
            theta_ref: r.head.theta_ref,
            u_kv: r.head.u_kv,
            u_kw: r.head.u_kw,
            u_v: r.head.u_v,
            u_w: r.head.u_w,
            xi: r.head.xi,
            slot: r.head.slot,
            sigma_hat: r.head.sigma_hat,
            rejected_messages: r.head.rejected_messages,
            links_alive: r.head.links_alive.count_ones(),
            links: hears
                .iter()
                .map(|&j| {
                    // (a link the robot did not report: nothing counted)
                    let l = r.link(j).copied().unwrap_or_default();
                    LinkJson {
                        from: j,
                        alive: bit(j),
                        sent: l.sent,
                        dropped: l.dropped,
                        age_max_s: l.age_max_s,
                    }
                })
                .collect(),
        }
    }
}
