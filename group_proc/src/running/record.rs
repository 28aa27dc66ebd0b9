//! Turns the telemetry streams of a run into rows: `timeseries.csv`, written as the run
//! goes, and the metrics.
//!
//! Telemetry arrives per publisher in tick order but interleaved between publishers, so
//! rows are assembled here and written in tick order once complete (the plant's record
//! and every robot's). Numbers are written in Rust's shortest round-trip form, so two
//! files are byte-identical exactly when the runs were identical to the bit.

use crate::reporting::metrics::{Figures, Metrics};
use shared_types::messages::{BridgeStatus, PlantTelemetry, RobotTelemetry, GONE, NO_COMMAND};
use shared_types::scenario::Scenario;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;
use std::time::Instant;

/// Something that takes the rows of a run as they are written (`run.mcap`, the live
/// view), besides the CSV.
pub trait RowSink {
    /// One row, in tick order.
    fn row(&mut self, row: &crate::recording::channels::Row) -> io::Result<()>;
    /// The run is over; `summary_json` is its summary.json, if it got that far.
    fn finish(self: Box<Self>, summary_json: Option<&str>) -> io::Result<()>;
}

/// Something that takes a run's telemetry.
pub trait TelemetrySink {
    /// The plant's record of one tick.
    fn plant(&mut self, t: &PlantTelemetry) -> io::Result<()>;
    /// One robot's record of one tick.
    fn robot(&mut self, t: &RobotTelemetry) -> io::Result<()>;
    /// Across hosts: the bridges' view of the hosts.
    fn bridge(&mut self, _s: &BridgeStatus) -> io::Result<()> {
        Ok(())
    }
}

struct Pending {
    plant: Option<PlantTelemetry>,
    robots: Vec<Option<RobotTelemetry>>,
}

/// Points per series a [`Trace`] keeps at most: past it every other point goes and the
/// stride doubles, so a run of any length is plotted from bounded memory.
pub const TRACE_POINTS: usize = 16_384;

/// The series the plots need, one entry per `stride` rows.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// Rows per point (a power of two; 1 until the run outgrows [`TRACE_POINTS`]).
    pub stride: u64,
    /// Rows seen so far.
    rows: u64,
    /// Robot ids, in column order.
    pub ids: Vec<u32>,
    /// The pairs (i, j), in column order.
    pub pairs: Vec<(u32, u32)>,
    /// Simulated time, s.
    pub t: Vec<f64>,
    /// Per robot: x, m.
    pub x: Vec<Vec<f64>>,
    /// Per robot: y, m.
    pub y: Vec<Vec<f64>>,
    /// Per robot: linear velocity v, m/s.
    pub v: Vec<Vec<f64>>,
    /// Per pair: e_dij, mm.
    pub e_d_mm: Vec<Vec<f64>>,
    /// max_ij |τ_i − τ_j| of the robots that reported, ms.
    pub sync_error_ms: Vec<f64>,
    /// Per robot and parameter k: σ̂_k (NaN where the robot did not report).
    pub sigma_hat: Vec<[Vec<f64>; 4]>,
}

/// What a finished recording holds.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// The metrics.
    pub figures: Figures,
    /// Rows written.
    pub rows: u64,
    /// The series for the plots, if asked for.
    pub trace: Option<Trace>,
    /// Ticks the plant ran whose row never reached the recorder (real time: the plant
    /// does not wait for a recorder that lags; lockstep: none, ever).
    pub lost_rows: u64,
    /// Rows written without the record of a robot that took part (real time: its record
    /// came too late or was dropped); its reference fields are empty there.
    pub incomplete_rows: u64,
    /// When the first row was written (wall clock; none without rows).
    pub first_row_at: Option<Instant>,
    /// Ticks per second from the first row to the last: by the plant's own stamps
    /// (the supervisor reads records in bursts), by the rows' writing where the plant
    /// stamps none (in process). None for fewer than two rows.
    pub running_ticks_per_s: Option<f64>,
}

impl Trace {
    /// Whether the next row is one to keep; thins the series when they are full.
    fn keep_next(&mut self) -> bool {
        let keep = self.rows.is_multiple_of(self.stride);
        self.rows += 1;
        if keep && self.t.len() >= TRACE_POINTS {
            self.stride *= 2;
            let half = |v: &mut Vec<f64>| {
                let mut i = 0;
                v.retain(|_| {
                    i += 1;
                    i % 2 == 1
                })
            };
            half(&mut self.t);
            half(&mut self.sync_error_ms);
            for v in self
                .x
                .iter_mut()
                .chain(&mut self.y)
                .chain(&mut self.v)
                .chain(&mut self.e_d_mm)
                .chain(self.sigma_hat.iter_mut().flatten())
            {
                half(v);
            }
            return (self.rows - 1).is_multiple_of(self.stride);
        }
        keep
    }
}

/// The per-robot columns of `timeseries.csv`, in order, with their units: each is
/// named `<name><robot id>_<unit>` (`x2_m`, `v2_m_s`), `alive<id>` (0 or 1) has none.
pub const ROBOT_COLUMNS: [(&str, &str); 9] = [
    ("x", "m"),
    ("y", "m"),
    ("theta", "rad"),
    ("v", "m_s"),
    ("w", "rad_s"),
    ("x_ref", "m"),
    ("y_ref", "m"),
    ("e_R", "m"),
    ("alive", ""),
];

/// The name of robot `id`'s column `name` (one of [`ROBOT_COLUMNS`]): `x2_m`, `alive2`.
pub fn robot_column(name: &str, id: u32) -> String {
    match ROBOT_COLUMNS.iter().find(|(n, _)| *n == name) {
        Some((_, "")) | None => format!("{name}{id}"),
        Some((_, unit)) => format!("{name}{id}_{unit}"),
    }
}

/// The header row of `timeseries.csv`: `t_s`, every robot's [`ROBOT_COLUMNS`], then
/// `e_d<i>_<j>_mm` per pair, then `sigma_hat<i>_<k>[_s]` per robot — one row, the unit the last part of each name (a
/// reader such as pandas takes it as it is).
pub fn header(ids: &[u32], pairs: &[(u32, u32)]) -> String {
    let mut header = String::from("t_s");
    for &id in ids {
        for (name, _) in ROBOT_COLUMNS {
            header.push(',');
            header.push_str(&robot_column(name, id));
        }
    }
    for (i, j) in pairs {
        header.push_str(&format!(",e_d{i}_{j}_mm"));
    }
    // the controllers' models last: σ̂ of robot i, parameter k (model.md §10); σ̂1 and
    // σ̂2 are time constants, σ̂3 and σ̂4 have no unit
    for &id in ids {
        for unit in SIGMA_HAT_UNITS {
            header.push_str(&format!(",sigma_hat{id}_{unit}"));
        }
    }
    header
}

/// The name endings of the σ̂ columns: parameter number, then its unit if it has one.
const SIGMA_HAT_UNITS: [&str; 4] = ["1_s", "2_s", "3", "4"];

/// Assembles rows, writes the CSV, feeds the metrics.
pub struct Recorder {
    ids: Vec<u32>,
    dt: f64,
    metrics: Metrics,
    csv: Option<BufWriter<File>>,
    trace: Option<Trace>,
    pending: BTreeMap<u64, Pending>,
    next_tick: u64,
    /// Real time: a row still missing a robot's record this many ticks after the
    /// newest plant record is written without it (a frame lost across hosts).
    late_rows: Option<u64>,
    written: u64,
    lost: u64,
    incomplete: u64,
    /// The newest plant record taken.
    newest_plant: Option<u64>,
    /// Per robot: the newest tick it reported.
    newest_robot: Vec<Option<u64>>,
    /// Per robot: rows up to this tick are not held back for its record (its process
    /// died).
    excused: Vec<Option<u64>>,
    /// Where rows go besides the CSV.
    sinks: Vec<Box<dyn RowSink>>,
    /// Events already handed to the sinks.
    events_sent: usize,
    /// The base's velocity-loop rate (`k_v`, s⁻¹): a remote robot's loop delayed by
    /// τ is well damped while k_v·τ stays under [`DELAY_DAMPED`].
    k_v: f64,
    /// Whether the cycle through the bridges was already said to be too long.
    warned_delay: bool,
    /// When the first and the newest row were written (wall clock).
    row_times: Option<(Instant, Instant)>,
    /// (tick, the plant's `published_ns`) of the first and the newest row.
    plant_stamps: Option<((u64, u64), (u64, u64))>,
}

/// k·τ of a first-order loop of rate k delayed by τ below which it stays well damped
/// (README, "Which link delays the group tolerates"); it is unstable past π/2.
pub const DELAY_DAMPED: f64 = 0.4;

impl Recorder {
    /// A recorder for `scenario`; with `csv`, rows go to that file as they complete.
    pub fn new(scenario: &Scenario, csv: Option<&Path>) -> io::Result<Self> {
        let metrics = Metrics::new(scenario);
        let ids = scenario.robot_ids();
        let n = ids.len();
        let csv = match csv {
            Some(path) => {
                let mut w = BufWriter::new(File::create(path)?);
                let pairs: Vec<(u32, u32)> = metrics.pairs().collect();
                writeln!(w, "{}", header(&ids, &pairs))?;
                Some(w)
            }
            None => None,
        };
        Ok(Self {
            dt: scenario.dt_s,
            ids,
            metrics,
            csv,
            trace: None,
            pending: BTreeMap::new(),
            next_tick: 0,
            late_rows: None,
            written: 0,
            lost: 0,
            incomplete: 0,
            newest_plant: None,
            newest_robot: vec![None; n],
            excused: vec![None; n],
            sinks: Vec::new(),
            events_sent: 0,
            k_v: scenario.gains.k_v,
            warned_delay: false,
            row_times: None,
            plant_stamps: None,
        })
    }

    /// Also hands every row to `sink`.
    pub fn with_sink(mut self, sink: Box<dyn RowSink>) -> Self {
        self.sinks.push(sink);
        self
    }

    /// The pairs (i, j), in column order.
    pub fn pairs(&self) -> Vec<(u32, u32)> {
        self.metrics.pairs().collect()
    }

    /// Also keeps the series the plots need, in memory.
    pub fn with_trace(mut self) -> Self {
        let n = self.ids.len();
        let pairs: Vec<(u32, u32)> = self.metrics.pairs().collect();
        self.trace = Some(Trace {
            stride: 1,
            ids: self.ids.clone(),
            e_d_mm: vec![Vec::new(); pairs.len()],
            pairs,
            x: vec![Vec::new(); n],
            y: vec![Vec::new(); n],
            v: vec![Vec::new(); n],
            sigma_hat: vec![Default::default(); n],
            ..Trace::default()
        });
        self
    }

    /// Real time: writes a row without a robot's record once the plant is a second
    /// (at least 100 ticks) further, rather than holding every later row back — in
    /// real time a record can be lost (a frame dropped on a congested link).
    pub fn closing_late_rows(mut self) -> Self {
        self.late_rows = Some(((1.0 / self.dt).ceil() as u64).max(100));
        self
    }

    /// The next tick to write: every row before it is written or known lost.
    pub fn rows(&self) -> u64 {
        self.next_tick
    }

    /// Rows written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// What the first unwritten row still waits for: `None` for the plant's record,
    /// else the robots whose record of that tick has not come.
    pub fn waiting_for(&self) -> Option<Vec<u32>> {
        let row = self.pending.get(&self.next_tick)?;
        row.plant.as_ref()?;
        Some(
            self.ids
                .iter()
                .zip(&row.robots)
                .filter(|(_, r)| r.is_none())
                .map(|(id, _)| *id)
                .collect(),
        )
    }

    /// The robots that sent a record of the first unwritten tick (the plant's record
    /// of it has not come: it waits for the others' commands).
    pub fn reported_next(&self) -> Vec<u32> {
        self.pending.get(&self.next_tick).map_or(Vec::new(), |row| {
            self.ids
                .iter()
                .zip(&row.robots)
                .filter(|(_, r)| r.is_some())
                .map(|(id, _)| *id)
                .collect()
        })
    }

    /// Whether robot `id` has reported tick `tick` (its last, say), recorded or not.
    pub fn robot_reported(&self, id: u32, tick: u64) -> bool {
        self.ids
            .iter()
            .position(|&r| r == id)
            .and_then(|i| self.newest_robot[i])
            .is_some_and(|k| k >= tick)
    }

    /// Records an event the supervisor saw (a stall, say) at the next row's tick.
    pub fn event(&mut self, kind: crate::reporting::metrics::EventKind, robot: u32) {
        let tick = self.next_tick;
        self.metrics.note(tick, kind, robot);
    }

    /// Across hosts: the hosts that were up and are down now.
    pub fn hosts_down(&self) -> Vec<String> {
        self.metrics.hosts_down()
    }

    /// Across hosts (lockstep): the hosts whose bridge knows frames were lost in flight.
    pub fn hosts_lost(&self) -> Vec<String> {
        self.metrics.hosts_lost()
    }

    /// Deadline misses so far (real time).
    pub fn deadline_misses(&self) -> u64 {
        self.metrics.deadline_misses()
    }

    /// Records that the plant process died: the run ends at the next row.
    pub fn plant_died(&mut self) {
        let tick = self.next_tick;
        self.metrics.plant_died(tick);
    }

    fn slot(&mut self, tick: u64) -> &mut Pending {
        let n = self.ids.len();
        self.pending.entry(tick).or_insert_with(|| Pending {
            plant: None,
            robots: vec![None; n],
        })
    }

    /// A row is complete once the plant's record is in (it comes after the tick's
    /// commands) and every robot that took part in the tick has reported — in real
    /// time (`late`) every robot not gone, even one whose command missed the tick: its
    /// record (a remote robot's, on a slow link) may still come, and the row waits for
    /// it until it is overdue.
    fn complete(ids: &[u32], excused: &[Option<u64>], p: &Pending, late: bool) -> bool {
        p.plant
            .as_ref()
            .is_some_and(|plant| Self::reported(ids, excused, plant, &p.robots, late))
    }

    /// Real time: the plant's records come in tick order, so ticks before the oldest
    /// plant record pending that have none never will (the plant dropped them): they
    /// are lost rows, and the robots' records of them go.
    fn skip_lost(&mut self) {
        let Some(first) = self
            .pending
            .iter()
            .find(|(_, p)| p.plant.is_some())
            .map(|(k, _)| *k)
        else {
            return;
        };
        if first > self.next_tick {
            self.pending.retain(|k, _| *k >= first);
            self.lost += first - self.next_tick;
            self.next_tick = first;
        }
    }

    /// Whether every robot that took part in `plant`'s tick has its record in `robots`.
    /// The robots (by index) that took part in `plant`'s tick and whose record is not
    /// in `robots`.
    /// With `late`, a robot whose command missed the tick counts as taking part.
    fn missing<'r>(
        ids: &'r [u32],
        plant: &'r PlantTelemetry,
        robots: &'r [Option<RobotTelemetry>],
        late: bool,
    ) -> impl Iterator<Item = usize> + 'r {
        let not = if late { GONE } else { GONE | NO_COMMAND };
        ids.iter()
            .zip(robots)
            .enumerate()
            .filter_map(move |(i, (id, r))| {
                let took_part = plant.records[*id as usize - 1].flags & not == 0;
                (r.is_none() && took_part).then_some(i)
            })
    }

    /// Whether every record the row waits for is in. A robot whose process died is not
    /// waited for in the ticks it may have taken part in (see [`Recorder::robot_died`]).
    fn reported(
        ids: &[u32],
        excused: &[Option<u64>],
        plant: &PlantTelemetry,
        robots: &[Option<RobotTelemetry>],
        late: bool,
    ) -> bool {
        Self::missing(ids, plant, robots, late)
            .all(|i| excused[i].is_some_and(|through| plant.head.tick <= through))
    }

    /// Robot `id`'s process died: the records it did not send (or that went with it,
    /// published before the recorder ever connected to it) will not come, so the rows of
    /// the ticks it may have taken part in — up to one past the newest plant record —
    /// are written without them, counted as incomplete.
    pub fn robot_died(&mut self, id: u32) -> io::Result<()> {
        let Some(i) = self.ids.iter().position(|&r| r == id) else {
            return Ok(());
        };
        let through = self.newest_plant.map_or(0, |k| k + 1);
        self.excused[i] = Some(self.excused[i].map_or(through, |t| t.max(through)));
        self.write_ready(false)
    }

    /// Robot `id`'s process ended by itself after its last tick: what it did not report
    /// by then will not come (real time: records a stopped or lagging recorder lost,
    /// which its publisher dropped), so no row is held for it any more. Otherwise the
    /// plant's last record, which waits for room in the record window, and the rows
    /// held for the gone robot wait for each other for good (seen in CI: a real-time
    /// recorder stopped for 2 s).
    pub fn robot_finished(&mut self, id: u32) -> io::Result<()> {
        let Some(i) = self.ids.iter().position(|&r| r == id) else {
            return Ok(());
        };
        self.excused[i] = Some(u64::MAX);
        self.write_ready(false)
    }

    fn write_ready(&mut self, force: bool) -> io::Result<()> {
        if self.late_rows.is_some() {
            self.skip_lost();
        }
        let newest = self.pending.last_key_value().map(|(k, _)| *k);
        while let Some(entry) = self.pending.first_entry() {
            let tick = *entry.key();
            // real time: a plant record further on means the ones before are not coming
            let overdue = self
                .late_rows
                .is_some_and(|late| newest.is_some_and(|newest| newest >= tick + late));
            if tick != self.next_tick && !force && !overdue {
                break;
            }
            let has_plant = entry.get().plant.is_some();
            // written: at the end (forced), once complete, or overdue with the plant's
            // record in (real time: a robot's record that never came)
            let ready = force
                || (overdue && has_plant)
                || Self::complete(
                    &self.ids,
                    &self.excused,
                    entry.get(),
                    self.late_rows.is_some(),
                );
            if !ready {
                if overdue && !has_plant {
                    // robots' records of a tick whose plant record was lost
                    entry.remove();
                    continue;
                }
                break;
            }
            let (tick, row) = entry.remove_entry();
            // (forced at the end: a tick whose plant record never came was not run, or
            // its record was lost: counted when a later row is written)
            let Some(plant) = row.plant else { continue };
            self.lost += tick - self.next_tick;
            self.next_tick = tick + 1;
            if Self::missing(&self.ids, &plant, &row.robots, false)
                .next()
                .is_some()
            {
                self.incomplete += 1;
            }
            self.write_row(&plant, &row.robots)?;
        }
        Ok(())
    }

    fn write_row(
        &mut self,
        plant: &PlantTelemetry,
        robots: &[Option<RobotTelemetry>],
    ) -> io::Result<()> {
        let t = plant.head.tick as f64 * self.dt;
        let e_r = self.metrics.tracking_errors(t, plant);
        let e_d = self.metrics.distance_errors(plant);
        self.metrics.push(plant, robots, &e_r, &e_d);
        self.written += 1;
        let now = Instant::now();
        self.row_times = Some(self.row_times.map_or((now, now), |(first, _)| (first, now)));
        let stamp = (plant.head.tick, plant.head.published_ns);
        self.plant_stamps = Some(
            self.plant_stamps
                .map_or((stamp, stamp), |(first, _)| (first, stamp)),
        );
        if !self.sinks.is_empty() {
            let events = &self.metrics.events()[self.events_sent..];
            let row = crate::recording::channels::Row {
                plant,
                robots,
                e_r: &e_r,
                e_d: &e_d,
                sync_spread_s: crate::reporting::metrics::sync_spread(robots),
                events,
            };
            for sink in &mut self.sinks {
                sink.row(&row)?;
            }
            self.events_sent += events.len();
        }
        let keep = self.trace.as_mut().is_some_and(Trace::keep_next);
        if let Some(tr) = self.trace.as_mut().filter(|_| keep) {
            tr.t.push(t);
            for (i, id) in self.ids.iter().enumerate() {
                let p = &plant.records[*id as usize - 1];
                tr.x[i].push(p.x);
                tr.y[i].push(p.y);
                tr.v[i].push(p.v);
                let sigma_hat = robots[i]
                    .as_ref()
                    .map_or([f64::NAN; 4], |r| r.head.sigma_hat);
                for (series, value) in tr.sigma_hat[i].iter_mut().zip(sigma_hat) {
                    series.push(value);
                }
            }
            for (k, e) in e_d.iter().enumerate() {
                tr.e_d_mm[k].push(e * 1e3);
            }
            tr.sync_error_ms
                .push(crate::reporting::metrics::sync_spread(robots).map_or(0.0, |s| s * 1e3));
        }
        let Some(w) = self.csv.as_mut() else {
            return Ok(());
        };
        let mut line = format!("{t:.6}");
        for (i, id) in self.ids.iter().enumerate() {
            let p = &plant.records[*id as usize - 1];
            line.push_str(&format!(",{},{},{},{},{}", p.x, p.y, p.theta, p.v, p.omega));
            match &robots[i] {
                Some(r) => line.push_str(&format!(",{},{}", r.head.x_ref, r.head.y_ref)),
                None => line.push_str(",,"),
            }
            let alive = p.flags & GONE == 0;
            line.push_str(&format!(",{},{}", e_r[i], u8::from(alive)));
        }
        for e in &e_d {
            line.push_str(&format!(",{}", e * 1e3));
        }
        for r in robots {
            match r {
                Some(r) => {
                    for s in r.head.sigma_hat {
                        line.push_str(&format!(",{s}"));
                    }
                }
                None => line.push_str(",,,,"),
            }
        }
        writeln!(w, "{line}")
    }

    /// Writes what is left (rows some robot never reported, with its fields empty),
    /// flushes the file, finishes the sinks and returns what was recorded.
    pub fn finish(self) -> io::Result<Recorded> {
        let (recorded, sinks) = self.finish_rows()?;
        for sink in sinks {
            sink.finish(None)?;
        }
        Ok(recorded)
    }

    /// As [`Recorder::finish`], but hands the sinks back unfinished, for the caller to
    /// finish with the run's summary.
    pub fn finish_rows(mut self) -> io::Result<(Recorded, Vec<Box<dyn RowSink>>)> {
        self.write_ready(true)?;
        if let Some(w) = self.csv.as_mut() {
            w.flush()?;
        }
        let sinks = std::mem::take(&mut self.sinks);
        Ok((self.recorded(), sinks))
    }

    fn recorded(self) -> Recorded {
        let running_ticks_per_s = self.running_ticks_per_s();
        Recorded {
            figures: self.metrics.figures(),
            rows: self.written,
            trace: self.trace,
            lost_rows: self.lost,
            incomplete_rows: self.incomplete,
            first_row_at: self.row_times.map(|(first, _)| first),
            running_ticks_per_s,
        }
    }

    fn running_ticks_per_s(&self) -> Option<f64> {
        let ((k0, ns0), (k1, ns1)) = self.plant_stamps?;
        if k1 <= k0 {
            return None;
        }
        let seconds = if ns0 > 0 && ns1 > ns0 {
            (ns1 - ns0) as f64 * 1e-9
        } else {
            let (first, last) = self.row_times?;
            (last - first).as_secs_f64()
        };
        Some((k1 - k0) as f64 / seconds.max(1e-9))
    }
}

impl TelemetrySink for Recorder {
    fn plant(&mut self, t: &PlantTelemetry) -> io::Result<()> {
        self.newest_plant = Some(
            self.newest_plant
                .map_or(t.head.tick, |k| k.max(t.head.tick)),
        );
        self.slot(t.head.tick).plant = Some(t.clone());
        self.write_ready(false)
    }

    fn robot(&mut self, t: &RobotTelemetry) -> io::Result<()> {
        let Some(i) = self.ids.iter().position(|&id| id == t.head.robot) else {
            return Ok(());
        };
        self.newest_robot[i] =
            Some(self.newest_robot[i].map_or(t.head.tick, |k| k.max(t.head.tick)));
        if t.head.tick < self.next_tick {
            // real time: a robot that reported after the plant closed the tick without it
            return Ok(());
        }
        self.slot(t.head.tick).robots[i] = Some(t.clone());
        self.write_ready(false)
    }

    fn bridge(&mut self, s: &BridgeStatus) -> io::Result<()> {
        // The report says how the hosts are now: it belongs to the run's tick now,
        // the one after the newest plant record, not to the next row to write. Rows
        // can lag behind in real time (a recorder that was not scheduled, a row that
        // waits for a robot's record), and the hosts part when the run is over: at the
        // row the recorder was on, that read as a host lost before the end (seen once,
        // under a loaded CI run: host-down at 29.30 s of a 30 s run). Host events can
        // so be ahead of the rows written; the summary sorts its events by tick.
        let tick = self
            .newest_plant
            .map_or(self.next_tick, |k| self.next_tick.max(k + 1));
        self.metrics.hosts(tick, s);
        // real time: a remote robot's command loop is delayed by the cycle through the
        // bridges (plant's host: state out, command back) and up to a tick
        let cycle_s = s.entries[0].cycle_p99_us * 1e-6;
        let tau = cycle_s + self.dt;
        // (after the first 2 s: the links' first cycles include their warm-up)
        let settled = tick as f64 * self.dt >= 2.0;
        if self.late_rows.is_some()
            && settled
            && cycle_s > 0.0
            && !self.warned_delay
            && self.k_v * tau > DELAY_DAMPED
        {
            self.warned_delay = true;
            tracing::warn!(
                "the command loop of the remote robots takes {:.0} ms (cycle through the bridges p99 {:.0} ms, plus a tick): with k_v = {} the group stays as on one host below {:.0} ms, and past {:.0} ms it cannot (README, \"Which link delays the group tolerates\")",
                tau * 1e3,
                cycle_s * 1e3,
                self.k_v,
                DELAY_DAMPED / self.k_v * 1e3,
                std::f64::consts::FRAC_PI_2 / self.k_v * 1e3
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every record of a short in-process run, in the order the engine made them.
    #[derive(Default)]
    struct Tape {
        plant: Vec<PlantTelemetry>,
        robots: Vec<RobotTelemetry>,
    }

    impl TelemetrySink for Tape {
        fn plant(&mut self, t: &PlantTelemetry) -> io::Result<()> {
            self.plant.push(t.clone());
            Ok(())
        }
        fn robot(&mut self, t: &RobotTelemetry) -> io::Result<()> {
            self.robots.push(t.clone());
            Ok(())
        }
    }

    #[test]
    fn the_csv_header_names_every_column_with_its_unit() {
        assert_eq!(
            header(&[1, 2], &[(1, 2)]),
            "t_s,x1_m,y1_m,theta1_rad,v1_m_s,w1_rad_s,x_ref1_m,y_ref1_m,e_R1_m,alive1,\
             x2_m,y2_m,theta2_rad,v2_m_s,w2_rad_s,x_ref2_m,y_ref2_m,e_R2_m,alive2,e_d1_2_mm,\
             sigma_hat1_1_s,sigma_hat1_2_s,sigma_hat1_3,sigma_hat1_4,\
             sigma_hat2_1_s,sigma_hat2_2_s,sigma_hat2_3,sigma_hat2_4"
        );
        assert_eq!(robot_column("v", 7), "v7_m_s");
        assert_eq!(robot_column("alive", 7), "alive7");
    }

    fn scenario(ticks: u64) -> Scenario {
        let mut s = crate::running::scenarios::load("paper-circle").unwrap();
        s.duration_s = Some(ticks as f64 * s.dt_s);
        s
    }

    fn tape(s: &Scenario) -> Tape {
        let mut t = Tape::default();
        crate::running::engine::run(s, None, &mut t).unwrap();
        t
    }

    #[test]
    fn the_running_rate_comes_from_the_plants_stamps_not_from_when_rows_are_read() {
        let s = scenario(50);
        let t = tape(&s);
        let mut r = Recorder::new(&s, None).unwrap();
        for x in &t.robots {
            r.robot(x).unwrap();
        }
        // the plant stamped its records 1 ms apart; the recorder reads them all at once
        for p in &t.plant {
            let mut stamped = p.clone();
            stamped.head.published_ns = 5_000_000_000 + p.head.tick * 1_000_000;
            r.plant(&stamped).unwrap();
        }
        let done = r.finish().unwrap();
        let rate = done.running_ticks_per_s.unwrap();
        assert!((rate - 1000.0).abs() < 1e-6, "{rate}");
        assert!(done.first_row_at.is_some());
        // one row has no rate
        let mut r = Recorder::new(&s, None).unwrap();
        for x in t.robots.iter().filter(|x| x.head.tick == 0) {
            r.robot(x).unwrap();
        }
        r.plant(&t.plant[0]).unwrap();
        let one = r.finish().unwrap();
        assert_eq!((one.rows, one.running_ticks_per_s), (1, None));
    }

    #[test]
    fn rows_are_no_longer_held_for_a_robot_whose_process_finished() {
        let s = scenario(50);
        let t = tape(&s);
        let mut r = Recorder::new(&s, None).unwrap().closing_late_rows();
        // robot 2's records from tick 20 on were lost; every other record is in
        for x in t
            .robots
            .iter()
            .filter(|x| x.head.robot != 2 || x.head.tick < 20)
        {
            r.robot(x).unwrap();
        }
        for p in &t.plant {
            r.plant(p).unwrap();
        }
        assert_eq!(r.written(), 20, "rows from 20 on wait for robot 2");
        r.robot_finished(2).unwrap();
        assert_eq!(r.written(), 50);
        let done = r.finish().unwrap();
        assert_eq!((done.rows, done.incomplete_rows), (50, 30));
    }

    #[test]
    fn every_record_in_makes_every_row() {
        let s = scenario(50);
        let t = tape(&s);
        let mut r = Recorder::new(&s, None).unwrap();
        // robots' records first, the plant's after: as the supervisor drains
        for x in &t.robots {
            r.robot(x).unwrap();
        }
        for p in &t.plant {
            r.plant(p).unwrap();
        }
        let done = r.finish().unwrap();
        assert_eq!(
            (done.rows, done.lost_rows, done.incomplete_rows),
            (50, 0, 0)
        );
    }

    #[test]
    fn real_time_rows_whose_plant_record_never_came_are_counted_lost() {
        let s = scenario(400);
        let t = tape(&s);
        let mut r = Recorder::new(&s, None).unwrap().closing_late_rows();
        for tick in 0..400u64 {
            for x in t.robots.iter().filter(|x| x.head.tick == tick) {
                r.robot(x).unwrap();
            }
            if !(100..130).contains(&tick) {
                r.plant(&t.plant[tick as usize]).unwrap();
            }
        }
        let done = r.finish().unwrap();
        assert_eq!(
            (done.rows, done.lost_rows, done.incomplete_rows),
            (370, 30, 0)
        );
    }

    #[test]
    fn real_time_keeps_a_robots_record_that_comes_after_its_late_command() {
        let s = scenario(40);
        let t = tape(&s);
        let dir =
            std::env::temp_dir().join(format!("formation-record-late-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("timeseries.csv");
        let mut r = Recorder::new(&s, Some(&csv)).unwrap().closing_late_rows();
        let of = |tick: u64, id: u32| {
            t.robots
                .iter()
                .find(|x| x.head.tick == tick && x.head.robot == id)
                .unwrap()
                .clone()
        };
        // robot 3's command missed ticks 10..15 (the plant says so), and its records of
        // them come five ticks late, after the plant's
        for tick in 0..40u64 {
            for id in [1, 2] {
                r.robot(&of(tick, id)).unwrap();
            }
            let mut plant = t.plant[tick as usize].clone();
            if (10..15).contains(&tick) {
                plant.records[2].flags |= NO_COMMAND;
            } else {
                r.robot(&of(tick, 3)).unwrap();
            }
            r.plant(&plant).unwrap();
            if (15..20).contains(&tick) {
                r.robot(&of(tick - 5, 3)).unwrap();
            }
        }
        let done = r.finish().unwrap();
        assert_eq!((done.rows, done.incomplete_rows), (40, 0));
        let text = std::fs::read_to_string(&csv).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = header.iter().position(|h| *h == "x_ref3_m").unwrap();
        for (k, line) in lines.enumerate() {
            let cell = line.split(',').nth(col).unwrap();
            assert!(!cell.is_empty(), "row {k}: robot 3's record was dropped");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_first_unwritten_row_says_what_it_waits_for() {
        let s = scenario(10);
        let t = tape(&s);
        let mut r = Recorder::new(&s, None).unwrap();
        let of = |tick: u64, id: u32| {
            t.robots
                .iter()
                .find(|x| x.head.tick == tick && x.head.robot == id)
                .unwrap()
                .clone()
        };
        assert_eq!(r.waiting_for(), None);
        assert!(r.reported_next().is_empty());
        r.robot(&of(0, 1)).unwrap();
        r.robot(&of(0, 3)).unwrap();
        // the plant's record has not come: it waits for robot 2's command
        assert_eq!(r.waiting_for(), None);
        assert_eq!(r.reported_next(), vec![1, 3]);
        r.plant(&t.plant[0]).unwrap();
        // now only the record of robot 2 holds the row back
        assert_eq!(r.waiting_for(), Some(vec![2]));
        r.robot(&of(0, 2)).unwrap();
        assert_eq!(r.rows(), 1);
        assert_eq!(r.written(), 1);
    }

    #[test]
    fn rows_waiting_for_a_dead_robots_record_are_written_without_it() {
        let s = scenario(10);
        let t = tape(&s);
        let mut r = Recorder::new(&s, None).unwrap();
        for tick in 0..5u64 {
            for x in t
                .robots
                .iter()
                .filter(|x| x.head.tick == tick && x.head.robot != 2)
            {
                r.robot(x).unwrap();
            }
            r.plant(&t.plant[tick as usize]).unwrap();
        }
        // robot 2's records never came: every row waits for them
        assert_eq!(r.rows(), 0);
        r.robot_died(2).unwrap();
        assert_eq!(r.rows(), 5);
        // later ticks are waited for again (a fresh process would report them)
        for tick in [5, 6] {
            for x in t
                .robots
                .iter()
                .filter(|x| x.head.tick == tick && x.head.robot != 2)
            {
                r.robot(x).unwrap();
            }
            r.plant(&t.plant[tick as usize]).unwrap();
        }
        // tick 5 was within one of the newest plant record when robot 2 died, tick 6 not
        assert_eq!(r.rows(), 6);
        let done = r.finish().unwrap();
        assert_eq!(done.incomplete_rows, 7);
    }

    /// The first bridge's report of a run with host b: b up or not.
    fn report(b_up: bool) -> BridgeStatus {
        let mut r = BridgeStatus {
            hosts: 2,
            reserved: 0,
            entries: Default::default(),
        };
        r.entries[0].up = 1;
        r.entries[1].up = u32::from(b_up);
        r
    }

    #[test]
    fn a_host_report_belongs_to_the_newest_plant_tick_not_to_a_row_that_lags() {
        let mut s = crate::hosts::lab_across_two_hosts();
        s.duration_s = Some(50.0 * s.dt_s);
        let t = tape(&s);
        let run = |plant_through: u64, b_up_at_end: bool| {
            let mut r = Recorder::new(&s, None).unwrap().closing_late_rows();
            r.bridge(&report(true)).unwrap();
            // robot 2's records from tick 20 on come late: rows wait at 20
            for x in t
                .robots
                .iter()
                .filter(|x| x.head.robot != 2 || x.head.tick < 20)
            {
                r.robot(x).unwrap();
            }
            for p in t.plant.iter().filter(|p| p.head.tick <= plant_through) {
                r.plant(p).unwrap();
            }
            assert_eq!(r.written(), 20);
            r.bridge(&report(b_up_at_end)).unwrap();
            for x in t
                .robots
                .iter()
                .filter(|x| x.head.robot == 2 && x.head.tick >= 20)
            {
                r.robot(x).unwrap();
            }
            for p in t.plant.iter().filter(|p| p.head.tick > plant_through) {
                r.plant(p).unwrap();
            }
            r.finish().unwrap().figures
        };
        // b went down at the plant's tick 31 while rows were at 20; and at 48, the
        // last tick but one, still a host lost
        for (through, at) in [(30, 31), (47, 48)] {
            let lost = run(through, false);
            let downs: Vec<u64> = lost.events.iter().map(|e| e.tick).collect();
            assert_eq!(downs, [at], "{:?}", lost.events);
            assert_eq!(lost.hosts[1].downs, 1);
        }
        // b parted once the plant's last tick began (its robot sent its last command
        // and left), or after the plant's last record: the run's end, not a host lost
        for through in [48, 49] {
            let parted = run(through, false);
            assert!(parted.events.is_empty(), "{through}: {:?}", parted.events);
            assert_eq!(parted.hosts[1].downs, 0, "{through}");
        }
    }

    #[test]
    fn the_plot_trace_stays_bounded_however_long_the_run() {
        let mut tr = Trace {
            stride: 1,
            ..Trace::default()
        };
        let mut kept = 0u64;
        for row in 0..200_000u64 {
            if tr.keep_next() {
                tr.t.push(row as f64);
                tr.sync_error_ms.push(0.0);
                kept += 1;
            }
            assert!(tr.t.len() <= TRACE_POINTS);
        }
        assert!(
            tr.stride.is_power_of_two() && tr.stride >= 8,
            "{}",
            tr.stride
        );
        assert!(tr.t.len() > TRACE_POINTS / 2, "{}", tr.t.len());
        assert!(kept > tr.t.len() as u64);
        // the points left are evenly spaced, a stride apart, from the first row
        let step = tr.t[1] - tr.t[0];
        assert!(tr.t.windows(2).all(|w| w[1] - w[0] == step), "uneven");
        assert_eq!(tr.t[0], 0.0);
    }
}
