//! The paper's metrics and ours, accumulated one tick at a time (model.md §11).
//!
//! * distance error e_dij = L_ij − ‖r_i − r_j‖ (mm): max |·|, final, RMS;
//! * shape error e_sij = ‖(r_i − r_j) − R(θ_d(λ̄)) (f_i − f_j)‖ (mm): max, RMS, and max
//!   over the cruise (t_start + 1 s to the end of the reference);
//! * tracking error e_Ri = ‖r_i − r_id(ξ_d(t − t_start))‖ against the true reference at
//!   true time (m), 0 before t_start;
//! * sync error max_ij |τ_i − τ_j| (max after the start, final), start skew (the spread
//!   of the instants the robots begin to move) and the reference start skew, the largest
//!   kinematic demand per robot, and the per-link counters the robots report.

use robot_proc::reference::Reference;
use robot_proc::structure::slot;
use serde::Serialize;
use shared_types::geometry::{rotation, Vec2};
use shared_types::messages::{
    PlantTelemetry, RobotTelemetry, GONE, TELEMETRY_INVALID_COMMAND, TELEMETRY_STARTED, WATCHDOG,
};
use shared_types::scenario::Scenario;

/// max |x| and the sum of squares of a series.
#[derive(Debug, Clone, Copy, Default)]
struct Series {
    max_abs: f64,
    sum_sq: f64,
    n: u64,
    last: f64,
}

impl Series {
    fn push(&mut self, x: f64) {
        self.max_abs = self.max_abs.max(x.abs());
        self.sum_sq += x * x;
        self.n += 1;
        self.last = x;
    }

    fn rms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.sum_sq / self.n as f64).sqrt()
        }
    }
}

/// What kind of thing happened (its name in the summary is the kebab-case one).
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum EventKind {
    /// A scheduled kill of a robot's process.
    Kill,
    /// A process died unplanned (robot 0: the plant).
    Death,
    /// A fresh process took a robot over (scheduled, or after a death).
    Restart,
    /// The plant braked a robot whose commands stopped.
    Watchdog,
    /// A robot stopped hearing a neighbour.
    LinkDown,
    /// … and hears it again.
    LinkUp,
    /// Across hosts: the first host lost that host's bridge.
    HostDown,
    /// … and found it again.
    HostUp,
    /// Lockstep: no row for the stall timeout; `robot` is the first one the plant waits
    /// for (0: the plant itself).
    Stall,
    /// Real time: the plant fell far behind its deadlines and re-anchored them.
    PlantStall,
    /// A robot's controller yielded a non-finite command and sent zero instead (once
    /// per onset).
    InvalidCommand,
}

impl EventKind {
    /// The name in the summary and the table.
    pub fn as_str(&self) -> &'static str {
        match self {
            EventKind::Kill => "kill",
            EventKind::Death => "death",
            EventKind::Restart => "restart",
            EventKind::Watchdog => "watchdog",
            EventKind::LinkDown => "link-down",
            EventKind::LinkUp => "link-up",
            EventKind::HostDown => "host-down",
            EventKind::HostUp => "host-up",
            EventKind::Stall => "stall",
            EventKind::PlantStall => "plant-stall",
            EventKind::InvalidCommand => "invalid-command",
        }
    }
}

impl std::fmt::Display for EventKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Something that happened during a run, at a tick (model.md §14).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RunEvent {
    /// The tick.
    pub tick: u64,
    /// Its simulated time, s.
    pub t_s: f64,
    /// What happened.
    pub kind: EventKind,
    /// The robot concerned (the receiver, for link events; 0: the plant).
    pub robot: u32,
    /// Link events: the sender.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub from: Option<u32>,
    /// Link events: the receiver.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub to: Option<u32>,
    /// `host-down`, `host-up` (across hosts: the first host's bridge lost or found
    /// that host's bridge): the host.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub host: Option<String>,
}

/// Across hosts: one host's bridge, as last reported.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct HostSummary {
    /// The host's name in the placement.
    pub name: String,
    /// Its robots.
    pub robots: Vec<u32>,
    /// Whether the first host heard its bridge at the end.
    pub up_at_end: bool,
    /// How often it went down during the run (its `host-down` events).
    pub downs: u32,
    /// Frames its bridge took from Zenoh into iceoryx2.
    pub frames_in: u64,
    /// Frames its bridge sent to Zenoh.
    pub frames_out: u64,
    /// Frames its bridge dropped as invalid (garbage, wrong sender, NaN, …).
    pub rejected_frames: u64,
    /// Valid frames it dropped as stale (a tick already forwarded).
    pub stale_frames: u64,
    /// Lockstep: frames its bridge knows were lost in flight (any ends the run).
    pub lost_frames: u64,
    /// Peer messages, bridge to bridge, one way, µs (hosts sharing one clock only).
    pub oneway_p50_us: f64,
    /// … p99.
    pub oneway_p99_us: f64,
    /// First host only: state out → command back through the bridges, µs.
    pub cycle_p50_us: f64,
    /// … p99.
    pub cycle_p99_us: f64,
}

/// One robot's figures.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotSummary {
    /// Robot id.
    pub id: u32,
    /// max e_Ri, m.
    pub tracking_error_max_m: f64,
    /// RMS e_Ri, m.
    pub tracking_error_rms_m: f64,
    /// Largest |u_kv| the kinematic controller demanded, m/s.
    pub u_kv_max_mps: f64,
    /// First tick at which the robot had started its reference (null: never).
    pub start_tick: Option<u64>,
    /// First tick at which the robot moved, |v| > [`MOVING_MPS`] (null: never).
    pub motion_start_tick: Option<u64>,
    /// τ_i − t at the robot's last report: how far its synchronized clock is from true
    /// time (the `clock_reference`'s clock is true time), s.
    pub clock_error_final_s: f64,
    /// Whether the robot took part in the last tick.
    pub alive_at_end: bool,
}

/// One pair's figures.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PairSummary {
    /// Lower robot id.
    pub i: u32,
    /// Higher robot id.
    pub j: u32,
    /// max |e_dij|, mm.
    pub distance_error_max_mm: f64,
    /// e_dij at the last tick, mm.
    pub distance_error_final_mm: f64,
    /// RMS e_dij, mm.
    pub distance_error_rms_mm: f64,
    /// max e_sij, mm.
    pub shape_error_max_mm: f64,
    /// RMS e_sij, mm.
    pub shape_error_rms_mm: f64,
    /// max e_sij over the cruise (from t_start + 1 s to the end of the reference), mm.
    pub shape_error_max_cruise_mm: f64,
}

/// One directed link's counters, as its receiver reported them last.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LinkSummary {
    /// Sender.
    pub from: u32,
    /// Receiver.
    pub to: u32,
    /// Messages that reached the receiver's hold queue and came due.
    pub sent: u32,
    /// Of those, dropped by the link model.
    pub dropped: u32,
    /// Largest measured message age Δt_ij, s.
    pub age_max_s: f64,
}

/// Everything the metrics say about a run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Figures {
    /// Per robot.
    pub robots: Vec<RobotSummary>,
    /// Per unordered pair.
    pub pairs: Vec<PairSummary>,
    /// Per directed link.
    pub links: Vec<LinkSummary>,
    /// Spread of the instants at which the robots begin to move (first |v| >
    /// [`MOVING_MPS`]), s (model.md §11).
    pub start_skew_s: f64,
    /// The same in ticks.
    pub start_skew_ticks: u64,
    /// Spread of the instants at which the robots' references start (τ_i ≥ t_start), s.
    pub reference_start_skew_s: f64,
    /// The same in ticks.
    pub reference_start_skew_ticks: u64,
    /// max_ij |τ_i − τ_j| from t_start on, s.
    pub sync_error_max_s: f64,
    /// max_ij |τ_i − τ_j| at the last tick, s.
    pub sync_error_final_s: f64,
    /// Messages refused by the receivers (robots' peer messages, the plant's commands).
    pub rejected_messages: u64,
    /// What happened, in tick order.
    pub events: Vec<RunEvent>,
    /// Real time: ticks that missed their deadline.
    pub deadline_misses: u64,
    /// Real time: `deadline_misses` over the ticks run.
    pub deadline_miss_fraction: f64,
    /// Closed-loop cycle latency (state k published → command k at the plant), µs.
    pub cycle_latency_us: CycleLatency,
    /// Across hosts: every host's bridge.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub hosts: Vec<HostSummary>,
}

/// Percentiles of the closed-loop cycle latency, µs.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct CycleLatency {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

struct PairAcc {
    i: usize,
    j: usize,
    length: f64,
    df: Vec2,
    distance: Series,
    shape: Series,
    shape_cruise: Series,
}

/// A robot has begun to move once its odometry's |v| exceeds this, m/s (model.md §11).
pub const MOVING_MPS: f64 = 1e-3;

/// Latest minus earliest of the ticks given (0 for none).
fn spread(ticks: &[Option<u64>]) -> u64 {
    let known = ticks.iter().flatten();
    match (known.clone().min(), known.max()) {
        (Some(lo), Some(hi)) => hi - lo,
        _ => 0,
    }
}

/// The sync error of one tick, max_ij |τ_i − τ_j| over the robots that reported, s.
pub fn sync_spread(robots: &[Option<RobotTelemetry>]) -> Option<f64> {
    let taus = robots.iter().flatten().map(|r| r.head.tau_s);
    let lo = taus.clone().reduce(f64::min)?;
    let hi = taus.reduce(f64::max)?;
    Some(hi - lo)
}

/// Accumulates the metrics of a run, row by row.
pub struct Metrics {
    ids: Vec<u32>,
    slots: Vec<Vec2>,
    reference: Reference,
    dt: f64,
    t_start: f64,
    cruise: (f64, f64),
    tracking: Vec<Series>,
    u_kv: Vec<f64>,
    start_tick: Vec<Option<u64>>,
    motion_tick: Vec<Option<u64>>,
    pairs: Vec<PairAcc>,
    sync_max: f64,
    sync_last: f64,
    rejected_robots: Vec<u64>,
    rejected_plant: u64,
    clock_error: Vec<f64>,
    last_plant: Option<(u64, u64, CycleLatency)>,
    link_stats: std::collections::BTreeMap<(u32, u32), LinkSummary>,
    scheduled_kills: Vec<(u64, u32)>,
    events: Vec<RunEvent>,
    alive: Vec<bool>,
    /// Per robot: the plant's incarnation count in the last row.
    incarnation: Vec<u32>,
    /// The plant's stall count in the last row.
    plant_stalls: u32,
    watchdog: Vec<bool>,
    /// Per robot: its last command was marked invalid (an event is its onset).
    invalid_command: Vec<bool>,
    links_prev: Vec<Option<u64>>,
    links_down: Vec<u64>,
    hosts: Vec<HostSummary>,
    /// Per host: heard at least once (a host is down only after it was up).
    hosts_heard: Vec<bool>,
    ticks: u64,
}

impl Metrics {
    /// Metrics for `scenario`'s group.
    pub fn new(s: &Scenario) -> Self {
        let ids = s.robot_ids();
        let slots: Vec<Vec2> = ids
            .iter()
            .map(|&id| {
                let f = s.slot(id);
                Vec2::new(f[0], f[1])
            })
            .collect();
        let mut pairs = Vec::new();
        for i in 0..ids.len() {
            for j in i + 1..ids.len() {
                let df = slots[i] - slots[j];
                pairs.push(PairAcc {
                    i,
                    j,
                    length: df.norm(),
                    df,
                    distance: Series::default(),
                    shape: Series::default(),
                    shape_cruise: Series::default(),
                });
            }
        }
        let reference = Reference::new(&s.trajectory);
        let n = ids.len();
        Self {
            cruise: (s.t_start_s + 1.0, s.t_start_s + reference.duration_s()),
            ids,
            slots,
            reference,
            dt: s.dt_s,
            t_start: s.t_start_s,
            tracking: vec![Series::default(); n],
            u_kv: vec![0.0; n],
            start_tick: vec![None; n],
            motion_tick: vec![None; n],
            pairs,
            sync_max: 0.0,
            sync_last: 0.0,
            rejected_robots: vec![0; n],
            rejected_plant: 0,
            clock_error: vec![0.0; n],
            last_plant: None,
            link_stats: Default::default(),
            scheduled_kills: s
                .events
                .iter()
                .filter_map(|e| match e {
                    shared_types::scenario::Event::Kill { t_s, robot } => {
                        Some((s.tick_of(*t_s), *robot))
                    }
                    _ => None,
                })
                .collect(),
            events: Vec::new(),
            alive: vec![true; n],
            incarnation: vec![1; n],
            plant_stalls: 0,
            watchdog: vec![false; n],
            invalid_command: vec![false; n],
            links_prev: vec![None; n],
            links_down: vec![0; n],
            ticks: s.ticks(),
            hosts_heard: vec![false; s.placement.as_ref().map_or(0, |p| p.hosts.len())],
            hosts: s
                .placement
                .iter()
                .flat_map(|p| &p.hosts)
                .map(|h| HostSummary {
                    name: h.name.clone(),
                    robots: h.robots.clone(),
                    up_at_end: false,
                    ..HostSummary::default()
                })
                .collect(),
        }
    }

    /// e_Ri of every robot at `t` (0 before t_start), from the plant's positions.
    pub fn tracking_errors(&self, t: f64, plant: &PlantTelemetry) -> Vec<f64> {
        let truth = self.reference.sample(t - self.t_start);
        self.ids
            .iter()
            .zip(&self.slots)
            .map(|(&id, f)| {
                if t < self.t_start {
                    return 0.0;
                }
                let rec = &plant.records[id as usize - 1];
                (Vec2::new(rec.x, rec.y) - slot(&truth.xi, f)).norm()
            })
            .collect()
    }

    /// e_dij of every pair (in `pairs()` order), m.
    pub fn distance_errors(&self, plant: &PlantTelemetry) -> Vec<f64> {
        let pos = self.positions(plant);
        self.pairs
            .iter()
            .map(|p| p.length - (pos[p.i] - pos[p.j]).norm())
            .collect()
    }

    fn positions(&self, plant: &PlantTelemetry) -> Vec<Vec2> {
        self.ids
            .iter()
            .map(|&id| {
                let r = &plant.records[id as usize - 1];
                Vec2::new(r.x, r.y)
            })
            .collect()
    }

    /// The pairs as (i, j) robot ids.
    pub fn pairs(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.pairs.iter().map(|p| (self.ids[p.i], self.ids[p.j]))
    }

    /// Takes one tick: the plant's record and each robot's telemetry (None for a robot
    /// that did not report). `e_r` and `e_d` are [`Metrics::tracking_errors`] and
    /// [`Metrics::distance_errors`] of the same tick.
    ///
    /// One pass over the tick on purpose (over 80 lines): every running figure
    /// (maxima, sums for the RMS, the start instants, events, link and host counts) is
    /// updated from the same row, in the order model.md §11 defines them.
    pub fn push(
        &mut self,
        plant: &PlantTelemetry,
        robots: &[Option<RobotTelemetry>],
        e_r: &[f64],
        e_d: &[f64],
    ) {
        let t = plant.head.tick as f64 * self.dt;
        self.lifecycle(plant);
        for (i, e) in e_r.iter().enumerate() {
            if self.alive[i] {
                self.tracking[i].push(*e);
            }
        }
        for (i, &id) in self.ids.iter().enumerate() {
            let moving = plant.records[id as usize - 1].v.abs() > MOVING_MPS;
            if moving && self.motion_tick[i].is_none() {
                self.motion_tick[i] = Some(plant.head.tick);
            }
        }
        let lambdas: Vec<f64> = robots.iter().flatten().map(|r| r.head.lambda_s).collect();
        let lambda_bar = if lambdas.is_empty() {
            t - self.t_start
        } else {
            lambdas.iter().sum::<f64>() / lambdas.len() as f64
        };
        let heading = self.reference.sample(lambda_bar).xi.theta;
        let rot = rotation(heading);
        let pos = self.positions(plant);
        let cruise = t >= self.cruise.0 && t <= self.cruise.1;
        for (p, ed) in self.pairs.iter_mut().zip(e_d) {
            // over the survivors: a pair counts while both take part
            if !(self.alive[p.i] && self.alive[p.j]) {
                continue;
            }
            p.distance.push(ed * 1e3);
            let es = ((pos[p.i] - pos[p.j]) - rot * p.df).norm() * 1e3;
            p.shape.push(es);
            if cruise {
                p.shape_cruise.push(es);
            }
        }
        self.rejected_plant = plant.head.rejected_commands;
        self.last_plant = Some((
            plant.head.tick,
            plant.head.deadline_misses,
            CycleLatency {
                p50: plant.head.cycle_p50_us,
                p99: plant.head.cycle_p99_us,
                max: plant.head.cycle_max_us,
            },
        ));
        for (i, r) in robots.iter().enumerate() {
            let Some(r) = r else { continue };
            self.rejected_robots[i] = r.head.rejected_messages;
            self.link_events(i, r);
            self.invalid_command_event(i, r);
            self.clock_error[i] = r.head.tau_s - t;
            self.u_kv[i] = self.u_kv[i].max(r.head.u_kv.abs());
            if r.head.flags & TELEMETRY_STARTED != 0 && self.start_tick[i].is_none() {
                self.start_tick[i] = Some(r.head.tick);
            }
        }
        if let Some(spread) = sync_spread(robots) {
            self.sync_last = spread;
            if t >= self.t_start {
                self.sync_max = self.sync_max.max(spread);
            }
        }
        for r in robots.iter().flatten() {
            for l in &r.links {
                if l.sent > 0 {
                    let from = l.from;
                    self.link_stats.insert(
                        (from, r.head.robot),
                        LinkSummary {
                            from,
                            to: r.head.robot,
                            sent: l.sent,
                            dropped: l.dropped,
                            age_max_s: l.age_max_s,
                        },
                    );
                }
            }
        }
    }

    /// Records an event seen outside the telemetry (the supervisor's: a stall).
    pub fn note(&mut self, tick: u64, kind: EventKind, robot: u32) {
        self.event(tick, kind, robot, None);
    }

    fn event(&mut self, tick: u64, kind: EventKind, robot: u32, link: Option<(u32, u32)>) {
        self.events.push(RunEvent {
            tick,
            t_s: tick as f64 * self.dt,
            kind,
            robot,
            from: link.map(|l| l.0),
            to: link.map(|l| l.1),
            host: None,
        });
    }

    /// Across hosts: the hosts that were up and are down now.
    pub fn hosts_down(&self) -> Vec<String> {
        self.hosts
            .iter()
            .zip(&self.hosts_heard)
            .filter(|(h, heard)| **heard && !h.up_at_end)
            .map(|(h, _)| h.name.clone())
            .collect()
    }

    /// Across hosts (lockstep): the hosts whose bridge knows frames were lost in flight.
    pub fn hosts_lost(&self) -> Vec<String> {
        self.hosts
            .iter()
            .filter(|h| h.lost_frames > 0)
            .map(|h| h.name.clone())
            .collect()
    }

    /// Across hosts: the bridges' report as of the run's tick `tick` (the one after
    /// the newest plant record); a host that went down or came back is an event.
    pub fn hosts(&mut self, tick: u64, s: &shared_types::messages::BridgeStatus) {
        // A host counts from when it was first heard until the run's last tick begins:
        // a host whose robots have sent their last commands is done and parts (its
        // robots leave at once, its agent then ends its bridge), maybe before the
        // plant's record of that tick is here.
        let running = tick + 1 < self.ticks;
        for (k, h) in self.hosts.iter_mut().enumerate() {
            let Some(e) = s.entries.get(k) else { break };
            let up = e.up == 1;
            let heard = &mut self.hosts_heard[k];
            let mut downs = h.downs;
            if up != h.up_at_end && *heard && running {
                downs += u32::from(!up);
                self.events.push(RunEvent {
                    tick,
                    t_s: tick as f64 * self.dt,
                    kind: if up {
                        EventKind::HostUp
                    } else {
                        EventKind::HostDown
                    },
                    robot: 0,
                    from: None,
                    to: None,
                    host: Some(h.name.clone()),
                });
            }
            *heard |= up;
            // from the last tick on the hosts part: the run's end, not a host lost (a
            // clean run showed `up_at_end: false` with `downs: 0`)
            let up_at_end = if running { up } else { up || h.up_at_end };
            *h = HostSummary {
                name: std::mem::take(&mut h.name),
                robots: std::mem::take(&mut h.robots),
                up_at_end,
                downs,
                frames_in: e.frames_in,
                frames_out: e.frames_out,
                rejected_frames: e.rejected,
                stale_frames: e.stale,
                lost_frames: e.lost,
                oneway_p50_us: e.oneway_p50_us,
                oneway_p99_us: e.oneway_p99_us,
                cycle_p50_us: e.cycle_p50_us,
                cycle_p99_us: e.cycle_p99_us,
            };
        }
    }

    /// Who took part in this tick (the plant's GONE flags and incarnations), the
    /// watchdog's brakes and the plant's stalls. A process that died and was replaced
    /// between two rows (before the first, say) shows only in its incarnation: that is a
    /// death and a restart.
    fn lifecycle(&mut self, plant: &PlantTelemetry) {
        let tick = plant.head.tick;
        for i in 0..self.ids.len() {
            let id = self.ids[i];
            let record = &plant.records[id as usize - 1];
            let alive = record.flags & GONE == 0;
            let replaced = record.incarnation > self.incarnation[i];
            self.incarnation[i] = record.incarnation;
            if self.alive[i] && (!alive || replaced) {
                let kind = if self.scheduled_kills.contains(&(tick, id)) {
                    EventKind::Kill
                } else {
                    EventKind::Death
                };
                self.event(tick, kind, id, None);
            }
            if alive && (!self.alive[i] || replaced) {
                self.links_prev[i] = None;
                self.links_down[i] = 0;
                self.event(tick, EventKind::Restart, id, None);
            }
            self.alive[i] = alive;
            let braking = record.flags & WATCHDOG != 0;
            if braking && !self.watchdog[i] {
                self.event(tick, EventKind::Watchdog, id, None);
            }
            self.watchdog[i] = braking;
        }
        if plant.head.stalls > self.plant_stalls {
            self.event(tick, EventKind::PlantStall, 0, None);
        }
        self.plant_stalls = plant.head.stalls;
    }

    /// `invalid-command` when robot i's controller starts yielding non-finite commands
    /// (once per onset, as `watchdog`: a diverged controller stays diverged).
    fn invalid_command_event(&mut self, i: usize, r: &RobotTelemetry) {
        let invalid = r.head.flags & TELEMETRY_INVALID_COMMAND != 0;
        if invalid && !self.invalid_command[i] {
            self.event(r.head.tick, EventKind::InvalidCommand, r.head.robot, None);
        }
        self.invalid_command[i] = invalid;
    }

    /// Link-down and link-up as robot i sees its incoming links (a link's first coming
    /// up at the start is not an event).
    fn link_events(&mut self, i: usize, r: &RobotTelemetry) {
        let now = r.head.links_alive;
        if let Some(prev) = self.links_prev[i] {
            let down = prev & !now;
            let up = now & !prev & self.links_down[i];
            for bit in 0..64u32 {
                if down & (1 << bit) != 0 {
                    self.event(
                        r.head.tick,
                        EventKind::LinkDown,
                        r.head.robot,
                        Some((bit + 1, r.head.robot)),
                    );
                }
                if up & (1 << bit) != 0 {
                    self.event(
                        r.head.tick,
                        EventKind::LinkUp,
                        r.head.robot,
                        Some((bit + 1, r.head.robot)),
                    );
                }
            }
            self.links_down[i] = (self.links_down[i] | down) & !up;
        }
        self.links_prev[i] = Some(now);
    }

    /// The events so far, in the order they were recorded.
    pub fn events(&self) -> &[RunEvent] {
        &self.events
    }

    /// Deadline misses the plant reported last.
    pub fn deadline_misses(&self) -> u64 {
        self.last_plant.map_or(0, |p| p.1)
    }

    /// Whether robot `id` runs on a host that was up and is down at the end: nothing says
    /// its process still lives (its agent, killed, never reported it ended), so it did
    /// not take part in the last tick as far as the run knows.
    fn on_a_lost_host(&self, id: u32) -> bool {
        self.hosts
            .iter()
            .zip(&self.hosts_heard)
            .any(|(h, heard)| *heard && !h.up_at_end && h.robots.contains(&id))
    }

    /// Records that the plant process died at `tick` (the run ends there).
    pub fn plant_died(&mut self, tick: u64) {
        self.event(tick, EventKind::Death, 0, None);
    }

    /// The figures so far.
    pub fn figures(&self) -> Figures {
        let skew_ticks = spread(&self.motion_tick);
        let reference_skew_ticks = spread(&self.start_tick);
        let links: Vec<LinkSummary> = self.link_stats.values().cloned().collect();
        let mut events = self.events.clone();
        events.sort_by_key(|e| e.tick);
        Figures {
            robots: self
                .ids
                .iter()
                .enumerate()
                .map(|(i, &id)| RobotSummary {
                    id,
                    tracking_error_max_m: self.tracking[i].max_abs,
                    tracking_error_rms_m: self.tracking[i].rms(),
                    u_kv_max_mps: self.u_kv[i],
                    start_tick: self.start_tick[i],
                    motion_start_tick: self.motion_tick[i],
                    clock_error_final_s: self.clock_error[i],
                    alive_at_end: self.alive[i] && !self.on_a_lost_host(id),
                })
                .collect(),
            pairs: self
                .pairs
                .iter()
                .map(|p| PairSummary {
                    i: self.ids[p.i],
                    j: self.ids[p.j],
                    distance_error_max_mm: p.distance.max_abs,
                    distance_error_final_mm: p.distance.last,
                    distance_error_rms_mm: p.distance.rms(),
                    shape_error_max_mm: p.shape.max_abs,
                    shape_error_rms_mm: p.shape.rms(),
                    shape_error_max_cruise_mm: p.shape_cruise.max_abs,
                })
                .collect(),
            links,
            start_skew_s: skew_ticks as f64 * self.dt,
            start_skew_ticks: skew_ticks,
            reference_start_skew_s: reference_skew_ticks as f64 * self.dt,
            reference_start_skew_ticks: reference_skew_ticks,
            sync_error_max_s: self.sync_max,
            sync_error_final_s: self.sync_last,
            rejected_messages: self.rejected_plant + self.rejected_robots.iter().sum::<u64>(),
            events,
            deadline_misses: self.deadline_misses(),
            deadline_miss_fraction: self
                .last_plant
                .map_or(0.0, |(tick, misses, _)| misses as f64 / (tick + 1) as f64),
            cycle_latency_us: self.last_plant.map_or_else(CycleLatency::default, |p| p.2),
            hosts: self.hosts.clone(),
        }
    }
}
