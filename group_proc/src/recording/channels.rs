//! The channels of a run as `run.mcap` records them and `--foxglove` serves them: their
//! topics and schemas, and the messages one recorded row makes.
//!
//! Messages are JSON with JSON-schema channels. Where one of Foxglove's well-known
//! schemas fits, the channel uses its name and layout, so that a recording opens with
//! the robots, their slots and the path in a 3D panel: `foxglove.PoseInFrame` (robot,
//! slot and reference poses), `foxglove.FrameTransforms` (`/tf`), `foxglove.SceneUpdate`
//! (the reference path and the communication graph), `foxglove.Log` (events). Every
//! telemetry field has its own JSON-schema channel, so it can be plotted.
//!
//! Floats go out in serde_json's shortest round-trip form, the CSV's in Rust's: both
//! parse back to the same f64, so a recording and `timeseries.csv` agree to the bit.
//! Log time is simulated time, k·dt, in nanoseconds.
//!
//! Channels are either *state* (a function of the scenario alone in lockstep: replay
//! compares them to the bit) or *timing* (wall-clock measurements: `/plant/timing` and
//! the supervisor's `stall`/`plant-stall` events, which replay does not compare).

use crate::reporting::metrics::{EventKind, RunEvent};
use robot_proc::reference::Reference;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared_types::messages::{
    PlantTelemetry, RobotTelemetry, GONE, LIMITED_ANGULAR, LIMITED_LINEAR, NO_COMMAND,
    TELEMETRY_INVALID_COMMAND, TELEMETRY_STARTED, WATCHDOG,
};
use shared_types::scenario::Scenario;

/// One channel: where it goes and what its messages look like.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSpec {
    /// The topic, e.g. `/robot2/pose`.
    pub topic: String,
    /// The schema's name (`foxglove.PoseInFrame`, `formation.RobotTelemetry`, …).
    pub schema_name: &'static str,
    /// The JSON schema, as JSON text.
    pub schema: String,
    /// Whether lockstep reproduces it to the bit (see the module's doc).
    pub state: bool,
}

/// A message for channel `channel` (an index into [`Catalogue::specs`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// Index of its channel.
    pub channel: usize,
    /// Log time, ns of simulated time.
    pub log_time_ns: u64,
    /// The JSON text.
    pub data: Vec<u8>,
}

/// One row as the recorder assembled it.
pub struct Row<'a> {
    /// The plant's record of the tick.
    pub plant: &'a PlantTelemetry,
    /// Each robot's telemetry, in id order (None: it did not report).
    pub robots: &'a [Option<RobotTelemetry>],
    /// e_Ri per robot, m.
    pub e_r: &'a [f64],
    /// e_dij per pair, m.
    pub e_d: &'a [f64],
    /// max_ij |τ_i − τ_j| of the robots that reported, s.
    pub sync_spread_s: Option<f64>,
    /// Events recorded since the previous row.
    pub events: &'a [RunEvent],
}

/// The channels without a robot, in index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Global {
    Plant,
    Timing,
    Metrics,
    Tf,
    Scene,
    Events,
}

const GLOBALS: [Global; 6] = [
    Global::Plant,
    Global::Timing,
    Global::Metrics,
    Global::Tf,
    Global::Scene,
    Global::Events,
];

/// The channels of one robot, in index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PerRobot {
    Pose,
    Slot,
    Reference,
    State,
    Telemetry,
}

const PER_ROBOT: [PerRobot; 5] = [
    PerRobot::Pose,
    PerRobot::Slot,
    PerRobot::Reference,
    PerRobot::State,
    PerRobot::Telemetry,
];

/// The frame every pose is given in.
pub const WORLD: &str = "world";

/// Points of the reference path drawn in the scene.
const PATH_POINTS: usize = 400;

/// A run's channels, and the messages of its rows.
pub struct Catalogue {
    ids: Vec<u32>,
    /// Per robot: the ids it hears (its links, in telemetry order).
    hears: Vec<Vec<u32>>,
    pairs: Vec<(u32, u32)>,
    /// Undirected links as index pairs into `ids`, for the scene's graph.
    edges: Vec<(usize, usize)>,
    reference: Reference,
    t_start: f64,
    dt: f64,
    specs: Vec<ChannelSpec>,
    /// The scenario's name.
    scenario: String,
    /// The first row's messages (the path, the opening event) went out.
    opened: bool,
}

impl Catalogue {
    /// The channels of a run of `s`; `pairs` in the metrics' order.
    pub fn new(s: &Scenario, pairs: &[(u32, u32)]) -> Self {
        let ids = s.robot_ids();
        let hears: Vec<Vec<u32>> = ids.iter().map(|&id| s.neighbours(id)).collect();
        let mut edges = Vec::new();
        for (i, h) in hears.iter().enumerate() {
            for j in h.iter().filter_map(|n| ids.iter().position(|id| id == n)) {
                if i < j {
                    edges.push((i, j));
                }
            }
        }
        let mut specs: Vec<ChannelSpec> = GLOBALS.iter().map(|g| global_spec(*g)).collect();
        for id in &ids {
            specs.extend(PER_ROBOT.iter().map(|k| robot_spec(*id, *k)));
        }
        Self {
            ids,
            hears,
            pairs: pairs.to_vec(),
            edges,
            reference: Reference::new(&s.trajectory),
            t_start: s.t_start_s,
            dt: s.dt_s,
            specs,
            scenario: s.name.clone(),
            opened: false,
        }
    }

    /// The tick, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Every channel, in index order.
    pub fn specs(&self) -> &[ChannelSpec] {
        &self.specs
    }

    fn global(&self, g: Global) -> usize {
        GLOBALS.iter().position(|x| *x == g).unwrap_or(0)
    }

    fn robot(&self, i: usize, k: PerRobot) -> usize {
        GLOBALS.len() + i * PER_ROBOT.len() + PER_ROBOT.iter().position(|x| *x == k).unwrap_or(0)
    }

    /// The messages of one row, appended to `out` in channel order (the path once, with
    /// the first row).
    pub fn messages(&mut self, row: &Row, out: &mut Vec<Outgoing>) {
        let plant = row.plant;
        let ns = nanos(plant.tick as f64 * self.dt);
        let stamp = Time::from_nanos(ns);
        let mut push = |channel: usize, log_time_ns: u64, value: &dyn erased::Json| {
            out.push(Outgoing {
                channel,
                log_time_ns,
                data: value.to_json(),
            });
        };
        push(self.global(Global::Plant), ns, &PlantJson::of(plant));
        push(self.global(Global::Timing), ns, &TimingJson::of(plant));
        push(
            self.global(Global::Metrics),
            ns,
            &MetricsJson {
                tick: plant.tick,
                sync_error_ms: row.sync_spread_s.map(|s| s * 1e3),
                pairs: self
                    .pairs
                    .iter()
                    .zip(row.e_d)
                    .map(|(&(i, j), e)| PairJson {
                        i,
                        j,
                        distance_error_mm: e * 1e3,
                    })
                    .collect(),
            },
        );
        let t = plant.tick as f64 * self.dt;
        let truth = self.reference.sample(t - self.t_start).xi;
        let mut transforms = vec![FrameTransform {
            timestamp: stamp,
            parent_frame_id: WORLD.to_owned(),
            child_frame_id: "formation".to_owned(),
            translation: Vector3::planar(truth.x, truth.y),
            rotation: Quaternion::yaw(truth.theta),
        }];
        for id in &self.ids {
            let p = &plant.records[*id as usize - 1];
            transforms.push(FrameTransform {
                timestamp: stamp,
                parent_frame_id: WORLD.to_owned(),
                child_frame_id: format!("robot{id}"),
                translation: Vector3::planar(p.x, p.y),
                rotation: Quaternion::yaw(p.theta),
            });
        }
        push(self.global(Global::Tf), ns, &FrameTransforms { transforms });
        let first = !self.opened;
        let mut entities = vec![self.graph(plant, stamp)];
        if first {
            entities.push(self.path(stamp));
        }
        push(
            self.global(Global::Scene),
            ns,
            &SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
        );
        if first {
            self.opened = true;
            push(self.global(Global::Events), ns, &self.opening(stamp));
        }
        for e in row.events {
            push(self.global(Global::Events), nanos(e.t_s), &Log::of(e));
        }
        for (i, id) in self.ids.iter().enumerate() {
            let p = &plant.records[*id as usize - 1];
            let pose = |x: f64, y: f64, theta: f64| PoseInFrame {
                timestamp: stamp,
                frame_id: WORLD.to_owned(),
                pose: Pose {
                    position: Vector3::planar(x, y),
                    orientation: Quaternion::yaw(theta),
                },
            };
            push(self.robot(i, PerRobot::Pose), ns, &pose(p.x, p.y, p.theta));
            if let Some(r) = &row.robots[i] {
                let slot = pose(r.slot[0], r.slot[1], r.xi[2]);
                push(self.robot(i, PerRobot::Slot), ns, &slot);
                let reference = pose(r.x_ref, r.y_ref, r.theta_ref);
                push(self.robot(i, PerRobot::Reference), ns, &reference);
            }
            let state = RobotStateJson {
                tick: plant.tick,
                x: p.x,
                y: p.y,
                theta: p.theta,
                v: p.v,
                omega: p.omega,
                flags: p.flags,
                limited_linear: p.flags & LIMITED_LINEAR != 0,
                limited_angular: p.flags & LIMITED_ANGULAR != 0,
                watchdog: p.flags & WATCHDOG != 0,
                no_command: p.flags & NO_COMMAND != 0,
                alive: p.flags & GONE == 0,
                incarnation: p.incarnation,
                tracking_error_m: row.e_r[i],
            };
            push(self.robot(i, PerRobot::State), ns, &state);
            if let Some(r) = &row.robots[i] {
                let telemetry = TelemetryJson::of(r, &self.hears[i]);
                push(self.robot(i, PerRobot::Telemetry), ns, &telemetry);
            }
        }
    }

    /// Only the events of a row (the live view's rows between two display frames).
    pub fn events(&self, row: &Row, out: &mut Vec<Outgoing>) {
        for e in row.events {
            out.push(Outgoing {
                channel: self.global(Global::Events),
                log_time_ns: nanos(e.t_s),
                data: serde_json::to_vec(&Log::of(e)).unwrap_or_default(),
            });
        }
    }

    /// The first `/events` message: what runs.
    fn opening(&self, timestamp: Time) -> Log {
        Log {
            timestamp,
            level: 2,
            message: format!(
                "{}: {} robots, dt {} s, reference from t_start = {} s",
                self.scenario,
                self.ids.len(),
                self.dt,
                self.t_start
            ),
            name: "run-start".to_owned(),
            file: String::new(),
            line: 0,
        }
    }

    /// The communication graph between the robots' current positions.
    fn graph(&self, plant: &PlantTelemetry, stamp: Time) -> SceneEntity {
        let at = |i: usize| {
            let p = &plant.records[self.ids[i] as usize - 1];
            Vector3::planar(p.x, p.y)
        };
        let points = self.edges.iter().flat_map(|&(i, j)| [at(i), at(j)]);
        SceneEntity::lines(
            "links",
            stamp,
            LinePrimitive::new(LINE_LIST, points.collect(), Color::GREY),
        )
    }

    /// The reference path of the structure's origin, sampled over the whole trajectory.
    fn path(&self, stamp: Time) -> SceneEntity {
        let duration = self.reference.duration_s();
        let points = (0..=PATH_POINTS)
            .map(|k| {
                let xi = self
                    .reference
                    .sample(duration * k as f64 / PATH_POINTS as f64)
                    .xi;
                Vector3::planar(xi.x, xi.y)
            })
            .collect();
        SceneEntity::lines(
            "reference-path",
            stamp,
            LinePrimitive::new(LINE_STRIP, points, Color::BLUE),
        )
    }
}

/// Seconds as whole nanoseconds (simulated time is never negative).
pub fn nanos(t_s: f64) -> u64 {
    (t_s * 1e9).round().max(0.0) as u64
}

fn global_spec(g: Global) -> ChannelSpec {
    let (topic, name, schema, state) = match g {
        Global::Plant => ("/plant", "formation.Plant", schema::<PlantJson>(), true),
        Global::Timing => (
            "/plant/timing",
            "formation.PlantTiming",
            schema::<TimingJson>(),
            false,
        ),
        Global::Metrics => (
            "/metrics",
            "formation.Metrics",
            schema::<MetricsJson>(),
            true,
        ),
        Global::Tf => (
            "/tf",
            "foxglove.FrameTransforms",
            schema::<FrameTransforms>(),
            true,
        ),
        Global::Scene => (
            "/scene",
            "foxglove.SceneUpdate",
            schema::<SceneUpdate>(),
            true,
        ),
        // the supervisor's stall events are wall-clock observations; replay skips them
        Global::Events => ("/events", "foxglove.Log", schema::<Log>(), true),
    };
    ChannelSpec {
        topic: topic.to_owned(),
        schema_name: name,
        schema,
        state,
    }
}

fn robot_spec(id: u32, k: PerRobot) -> ChannelSpec {
    let (leaf, name, schema) = match k {
        PerRobot::Pose => ("pose", "foxglove.PoseInFrame", schema::<PoseInFrame>()),
        PerRobot::Slot => ("slot", "foxglove.PoseInFrame", schema::<PoseInFrame>()),
        PerRobot::Reference => ("reference", "foxglove.PoseInFrame", schema::<PoseInFrame>()),
        PerRobot::State => ("state", "formation.RobotState", schema::<RobotStateJson>()),
        PerRobot::Telemetry => (
            "telemetry",
            "formation.RobotTelemetry",
            schema::<TelemetryJson>(),
        ),
    };
    ChannelSpec {
        topic: format!("/robot{id}/{leaf}"),
        schema_name: name,
        schema,
        state: true,
    }
}

fn schema<T: JsonSchema>() -> String {
    serde_json::to_string(&schemars::schema_for!(T)).unwrap_or_default()
}

/// Whether an `/events` message is a wall-clock observation (a stall), which a re-run
/// need not reproduce.
pub fn is_timing_event(log: &Log) -> bool {
    log.name == EventKind::Stall.as_str() || log.name == EventKind::PlantStall.as_str()
}

/// Serializing the message types through one `dyn`.
mod erased {
    /// A message that can be written as JSON.
    pub trait Json {
        /// Its JSON text.
        fn to_json(&self) -> Vec<u8>;
    }

    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> Vec<u8> {
            // plain structs of numbers, strings and vectors: serializing cannot fail
            serde_json::to_vec(self).unwrap_or_default()
        }
    }
}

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
    fn from_nanos(ns: u64) -> Self {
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
    fn planar(x: f64, y: f64) -> Self {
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
    fn yaw(theta: f64) -> Self {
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
    const BLUE: Color = Color {
        r: 0.2,
        g: 0.4,
        b: 1.0,
        a: 1.0,
    };
    const GREY: Color = Color {
        r: 0.6,
        g: 0.6,
        b: 0.6,
        a: 0.8,
    };
}

/// foxglove.LinePrimitive's `type`: a strip through the points.
const LINE_STRIP: u8 = 0;
/// … a segment per pair of points.
const LINE_LIST: u8 = 2;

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
    fn new(kind: u8, points: Vec<Vector3>, color: Color) -> Self {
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
    fn lines(id: &str, timestamp: Time, line: LinePrimitive) -> Self {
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
    fn of(e: &RunEvent) -> Self {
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
    fn of(p: &PlantTelemetry) -> Self {
        Self {
            tick: p.tick,
            t_s: p.t_s,
            robots: p.robots,
            rejected_commands: p.rejected_commands,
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
    fn of(p: &PlantTelemetry) -> Self {
        Self {
            tick: p.tick,
            stalls: p.stalls,
            deadline_misses: p.deadline_misses,
            cycle_p50_us: p.cycle_p50_us,
            cycle_p99_us: p.cycle_p99_us,
            cycle_max_us: p.cycle_max_us,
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
    /// Peer messages refused so far.
    pub rejected_messages: u64,
    /// Live links (Σ_j g_ij).
    pub links_alive: u32,
    /// Each neighbour's link.
    pub links: Vec<LinkJson>,
}

impl TelemetryJson {
    fn of(r: &RobotTelemetry, hears: &[u32]) -> Self {
        let bit = |j: u32| r.links_alive & (1u64 << (j - 1)) != 0;
        Self {
            tick: r.tick,
            flags: r.flags,
            started: r.flags & TELEMETRY_STARTED != 0,
            invalid_command: r.flags & TELEMETRY_INVALID_COMMAND != 0,
            clock_s: r.clock_s,
            tau_s: r.tau_s,
            clock_correction_s: r.tau_s - r.clock_s,
            lambda_s: r.lambda_s,
            x_ref: r.x_ref,
            y_ref: r.y_ref,
            theta_ref: r.theta_ref,
            u_kv: r.u_kv,
            u_kw: r.u_kw,
            u_v: r.u_v,
            u_w: r.u_w,
            xi: r.xi,
            slot: r.slot,
            rejected_messages: r.rejected_messages,
            links_alive: r.links_alive.count_ones(),
            links: hears
                .iter()
                .map(|&j| {
                    let l = &r.links[j as usize - 1];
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

#[cfg(test)]
mod tests {
    use super::*;

    fn catalogue() -> Catalogue {
        let s = crate::running::scenarios::load("paper-circle").unwrap();
        Catalogue::new(&s, &[(1, 2), (1, 3), (2, 3)])
    }

    #[test]
    fn every_robot_has_its_pose_slot_reference_state_and_telemetry() {
        let c = catalogue();
        let topics: Vec<&str> = c.specs().iter().map(|s| s.topic.as_str()).collect();
        for id in 1..=3 {
            for leaf in ["pose", "slot", "reference", "state", "telemetry"] {
                assert!(topics.contains(&format!("/robot{id}/{leaf}").as_str()));
            }
        }
        assert_eq!(topics.len(), GLOBALS.len() + 3 * PER_ROBOT.len());
        let pose = &c.specs()[c.robot(1, PerRobot::Pose)];
        assert_eq!(
            (pose.topic.as_str(), pose.schema_name),
            ("/robot2/pose", "foxglove.PoseInFrame")
        );
        // every schema is a JSON object schema
        for s in c.specs() {
            let v: serde_json::Value = serde_json::from_str(&s.schema).unwrap();
            assert_eq!(v["type"], "object", "{}", s.topic);
        }
    }

    #[test]
    fn a_yaw_quaternion_turns_about_z() {
        let q = Quaternion::yaw(std::f64::consts::FRAC_PI_2);
        approx::assert_relative_eq!(q.z, std::f64::consts::FRAC_1_SQRT_2);
        approx::assert_relative_eq!(q.w, std::f64::consts::FRAC_1_SQRT_2);
        assert_eq!(
            Time::from_nanos(1_500_000_000),
            Time {
                sec: 1,
                nsec: 5e8 as u32
            }
        );
    }
}
