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

use super::schemas::{
    Color, FrameTransform, FrameTransforms, LinePrimitive, MetricsJson, PairJson, PlantJson, Pose,
    PoseInFrame, Quaternion, SceneEntity, SceneUpdate, TelemetryJson, Time, TimingJson, Vector3,
    LINE_LIST, LINE_STRIP,
};
pub use super::schemas::{Log, RobotStateJson};
use crate::reporting::metrics::{EventKind, RunEvent};
use robot_proc::reference::Reference;
use schemars::JsonSchema;
use shared_types::messages::{
    PlantTelemetry, RobotTelemetry, GONE, LIMITED_ANGULAR, LIMITED_LINEAR, NO_COMMAND, WATCHDOG,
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
    ///
    /// Over 80 lines because it is the channel catalogue's one writer: one block per
    /// channel, in the catalogue's order, so that adding a channel is one block here
    /// next to its neighbours and the order the tests and replay rely on is visible.
    pub fn messages(&mut self, row: &Row, out: &mut Vec<Outgoing>) {
        let plant = row.plant;
        let ns = nanos(plant.head.tick as f64 * self.dt);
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
                tick: plant.head.tick,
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
        let t = plant.head.tick as f64 * self.dt;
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
                let slot = pose(r.head.slot[0], r.head.slot[1], r.head.xi[2]);
                push(self.robot(i, PerRobot::Slot), ns, &slot);
                let reference = pose(r.head.x_ref, r.head.y_ref, r.head.theta_ref);
                push(self.robot(i, PerRobot::Reference), ns, &reference);
            }
            let state = RobotStateJson {
                tick: plant.head.tick,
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
