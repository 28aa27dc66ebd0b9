//! `group_proc replay DIR/run.mcap`: a recording is a reproducible experiment.
//!
//! The recording is read whole and checked first — MCAP's magic at both ends, the CRC of
//! every chunk, of the data section, of the summary section and of every attachment, and
//! the SHA-256 of the embedded scenario against the one its provenance records — so that
//! an altered file is refused with the reason (exit 2) rather than compared. Then the
//! embedded scenario is re-run in lockstep by the in-process engine (equal to the bit to
//! a multi-process lockstep run, model.md §13) for as many ticks as were recorded, its
//! rows go through the same [`Catalogue`] as the recording's did, and every message of a
//! state channel is compared byte for byte with the recorded one. The wall-clock
//! channels (`/plant/timing`, the supervisor's stall events) are not compared.
//!
//! A lockstep recording is reproduced bit for bit or the replay fails (exit 1). A
//! real-time recording is not expected to be: its replay reports the lockstep figures
//! and the largest deviation of a robot's position from the lockstep run.

use crate::recording::channels::{self, Catalogue, Log, Outgoing, RobotStateJson, Row};
use crate::recording::mcap_record::{PROVENANCE, RUN, SCENARIO_ATTACHMENT};
use crate::running::record::{Recorder, RowSink};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use shared_types::scenario::{Scenario, ScenarioError};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::io;
use std::path::Path;
use std::rc::Rc;

/// Why a replay did not happen.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file cannot be read (missing, no permission): check the path. Exit code 2.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        source: io::Error,
    },
    /// The bytes are not the ones written (a CRC or hash mismatch, a truncated or
    /// foreign file): the recording cannot be trusted. Exit code 2.
    #[error("{path}: refused: {reason}")]
    Refused {
        /// The file.
        path: String,
        /// What did not check out.
        reason: String,
    },
    /// The embedded scenario is not one this build runs: replay with the version that
    /// recorded it (its provenance says which). Exit code 2.
    #[error("{path}: its scenario cannot be run: {source}")]
    Scenario {
        /// The file.
        path: String,
        /// The scenario's problem.
        source: ScenarioError,
    },
    /// The re-run itself failed. Exit code 1.
    #[error("the re-run failed: {0}")]
    Run(#[from] crate::running::engine::EngineError),
}

impl ReplayError {
    /// The process exit code.
    pub fn exit_code(&self) -> u8 {
        match self {
            ReplayError::Run(_) => 1,
            _ => 2,
        }
    }
}

/// One recorded message.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// Its channel's topic.
    pub topic: String,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Publish time, ns.
    pub publish_time_ns: u64,
    /// The JSON text.
    pub data: Vec<u8>,
}

/// A recording, checked and decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The metadata records by name (`provenance`, `run`).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The embedded resolved scenario.
    pub scenario_toml: String,
    /// Every message, in file order.
    pub messages: Vec<RecordedMessage>,
    /// The MCAP header's library string.
    pub library: String,
}

impl Recording {
    /// A value of the `run` metadata record.
    fn run(&self, key: &str) -> Option<&str> {
        self.metadata.get(RUN)?.get(key).map(String::as_str)
    }

    /// Whether it was recorded in real time.
    pub fn realtime(&self) -> bool {
        self.run("mode") == Some("realtime")
    }
}

/// Reads and checks `path` (see the module's doc).
pub fn read(path: &Path) -> Result<Recording, ReplayError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ReplayError::Read {
        path: name.clone(),
        source,
    })?;
    let refused = |reason: String| ReplayError::Refused {
        path: name.clone(),
        reason,
    };
    let recording = decode(&bytes).map_err(|e| refused(describe(&e)))?;
    let p = recording
        .metadata
        .get(PROVENANCE)
        .ok_or_else(|| refused("no provenance record: not a recording of group_proc".to_owned()))?;
    let recorded_hash = p.get("scenario_sha256").map(String::as_str);
    let hash = crate::recording::provenance::sha256_hex(recording.scenario_toml.as_bytes());
    if recorded_hash != Some(hash.as_str()) {
        return Err(refused(format!(
            "the embedded scenario's SHA-256 is {hash}, its provenance records {}",
            recorded_hash.unwrap_or("none")
        )));
    }
    Ok(recording)
}

/// An MCAP error in words a user can act on.
fn describe(e: &mcap::McapError) -> String {
    use mcap::McapError as E;
    match e {
        E::BadChunkCrc { saved, calculated } => format!(
            "a chunk's CRC does not match its content (recorded {saved:#010x}, computed {calculated:#010x}): the file was altered or damaged"
        ),
        E::BadDataCrc { saved, calculated } => format!(
            "the data section's CRC does not match (recorded {saved:#010x}, computed {calculated:#010x}): the file was altered or damaged"
        ),
        E::BadSummaryCrc { saved, calculated } => format!(
            "the summary section's CRC does not match (recorded {saved:#010x}, computed {calculated:#010x}): the file was altered or damaged"
        ),
        E::BadAttachmentCrc { saved, calculated } => format!(
            "an attachment's CRC does not match (recorded {saved:#010x}, computed {calculated:#010x}): the file was altered or damaged"
        ),
        e => format!("not a readable MCAP file ({e}): truncated, altered or not a recording"),
    }
}

/// Decodes every record of `bytes`, checking every CRC on the way.
fn decode(bytes: &[u8]) -> Result<Recording, mcap::McapError> {
    let options = LinearReaderOptions::default()
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_check_finishes_after_end_magic(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = bytes;
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut out = Recording {
        metadata: BTreeMap::new(),
        scenario_toml: String::new(),
        messages: Vec::new(),
        library: String::new(),
    };
    let mut scenario = None;
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { opcode, data } => match mcap::parse_record(opcode, data)? {
                mcap::records::Record::Header(h) => out.library = h.library,
                mcap::records::Record::Channel(c) => {
                    topics.insert(c.id, c.topic);
                }
                mcap::records::Record::Message { header, data } => {
                    let topic = topics.get(&header.channel_id).cloned().ok_or(
                        mcap::McapError::UnknownChannel(header.sequence, header.channel_id),
                    )?;
                    out.messages.push(RecordedMessage {
                        topic,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: data.into_owned(),
                    });
                }
                mcap::records::Record::Attachment { header, data, .. }
                    if header.name == SCENARIO_ATTACHMENT =>
                {
                    scenario = Some(String::from_utf8_lossy(&data).into_owned());
                }
                mcap::records::Record::Metadata(m) => {
                    out.metadata.insert(m.name, m.metadata);
                }
                _ => {}
            },
        }
    }
    out.scenario_toml = scenario.unwrap_or_default();
    Ok(out)
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Recorded messages of state channels compared.
    pub compared: u64,
    /// … of which equal to the byte.
    pub equal: u64,
    /// The first message that differs, or that one side lacks.
    pub first_difference: Option<String>,
    /// Messages of the re-run that the recording lacks.
    pub missing: u64,
    /// The largest distance between a recorded and a re-run robot position, m, with the
    /// robot and the simulated time, s.
    pub largest_deviation: Option<(f64, u32, f64)>,
    /// State channels compared.
    pub channels: usize,
    /// Ticks re-run.
    pub ticks: u64,
}

impl Comparison {
    /// Every recorded state was reproduced to the bit.
    pub fn bit_for_bit(&self) -> bool {
        self.compared > 0 && self.equal == self.compared && self.missing == 0
    }
}

/// A key for a message: its topic, its log time, and which of the messages with both.
type Key = (String, u64, u32);

/// Compares the re-run's rows with the recording, as they come.
struct Comparer {
    catalogue: Catalogue,
    /// Per topic: whether it is a state channel.
    state: HashMap<String, bool>,
    /// Robot id per `/robot<i>/state` topic.
    state_topics: HashMap<String, u32>,
    recorded: HashMap<Key, Vec<u8>>,
    seen: HashMap<(String, u64), u32>,
    out: Vec<Outgoing>,
    result: Rc<RefCell<Comparison>>,
}

/// Whether a message of `topic` is compared: state channels only, and of the events
/// not the wall-clock ones.
fn compared(state: &HashMap<String, bool>, topic: &str, data: &[u8]) -> bool {
    if !state.get(topic).copied().unwrap_or(false) {
        return false;
    }
    topic != "/events"
        || serde_json::from_slice::<Log>(data).map_or(true, |l| !channels::is_timing_event(&l))
}

impl Comparer {
    fn note(&self, what: String) {
        let mut r = self.result.borrow_mut();
        if r.first_difference.is_none() {
            r.first_difference = Some(what);
        }
    }

    fn deviation(&self, robot: u32, recorded: &[u8], replayed: &[u8]) {
        let (Ok(a), Ok(b)) = (
            serde_json::from_slice::<RobotStateJson>(recorded),
            serde_json::from_slice::<RobotStateJson>(replayed),
        ) else {
            return;
        };
        let d = (a.x - b.x).hypot(a.y - b.y);
        let mut r = self.result.borrow_mut();
        let t = a.tick as f64 * self.dt();
        if r.largest_deviation
            .is_none_or(|(m, _, _)| d > m || m.is_nan())
        {
            r.largest_deviation = Some((d, robot, t));
        }
    }

    fn dt(&self) -> f64 {
        self.catalogue.dt()
    }
}

impl RowSink for Comparer {
    fn row(&mut self, row: &Row) -> io::Result<()> {
        self.out.clear();
        self.catalogue.messages(row, &mut self.out);
        let out = std::mem::take(&mut self.out);
        for m in &out {
            let topic = self.catalogue.specs()[m.channel].topic.clone();
            if !compared(&self.state, &topic, &m.data) {
                continue;
            }
            let n = self.seen.entry((topic.clone(), m.log_time_ns)).or_insert(0);
            let key = (topic.clone(), m.log_time_ns, *n);
            *n += 1;
            let at = m.log_time_ns as f64 / 1e9;
            match self.recorded.remove(&key) {
                Some(data) => {
                    let same = data == m.data;
                    {
                        let mut r = self.result.borrow_mut();
                        r.compared += 1;
                        r.equal += u64::from(same);
                    }
                    if !same {
                        self.note(format!("{topic} at t = {at} s differs"));
                    }
                    if let Some(&robot) = self.state_topics.get(&topic) {
                        self.deviation(robot, &data, &m.data);
                    }
                }
                None => {
                    self.result.borrow_mut().missing += 1;
                    self.note(format!("{topic} at t = {at} s is not in the recording"));
                }
            }
        }
        self.out = out;
        Ok(())
    }

    fn finish(self: Box<Self>, _summary_json: Option<&str>) -> io::Result<()> {
        // recorded messages the re-run did not make
        let mut r = self.result.borrow_mut();
        r.compared += self.recorded.len() as u64;
        if let Some(((topic, t, _), _)) = self.recorded.iter().min_by_key(|(k, _)| k.1) {
            if r.first_difference.is_none() {
                r.first_difference = Some(format!(
                    "{topic} at t = {} s was recorded but not reproduced",
                    *t as f64 / 1e9
                ));
            }
        }
        Ok(())
    }
}

/// The outcome of a replay.
#[derive(Debug, Clone)]
pub struct Replay {
    /// The recording's scenario.
    pub scenario: Scenario,
    /// Recorded in real time.
    pub realtime: bool,
    /// What the comparison found.
    pub comparison: Comparison,
    /// The lockstep re-run's figures.
    pub figures: crate::reporting::metrics::Figures,
    /// Wall time of the re-run, s.
    pub wall_time_s: f64,
}

/// Re-runs `recording` and compares.
pub fn replay(recording: &Recording, path: &Path) -> Result<Replay, ReplayError> {
    let name = path.display().to_string();
    let scenario = Scenario::from_toml(&recording.scenario_toml, &name).map_err(|source| {
        ReplayError::Scenario {
            path: name.clone(),
            source,
        }
    })?;
    let mut recorder =
        Recorder::new(&scenario, None).map_err(crate::running::engine::EngineError::from)?;
    let catalogue = Catalogue::new(&scenario, &recorder.pairs());
    let state: HashMap<String, bool> = catalogue
        .specs()
        .iter()
        .map(|s| (s.topic.clone(), s.state))
        .collect();
    let mut recorded = HashMap::new();
    let mut seen: HashMap<(String, u64), u32> = HashMap::new();
    let mut last_tick_ns = None;
    for m in &recording.messages {
        if m.topic == "/plant" {
            last_tick_ns = last_tick_ns.max(Some(m.log_time_ns));
        }
        if !compared(&state, &m.topic, &m.data) {
            continue;
        }
        let n = seen.entry((m.topic.clone(), m.log_time_ns)).or_insert(0);
        recorded.insert((m.topic.clone(), m.log_time_ns, *n), m.data.clone());
        *n += 1;
    }
    // as many ticks as were recorded (an interrupted run stopped early)
    let ticks = last_tick_ns.map_or(0, |ns| (ns as f64 / 1e9 / scenario.dt_s).round() as u64 + 1);
    let result = Rc::new(RefCell::new(Comparison {
        compared: 0,
        equal: 0,
        first_difference: None,
        missing: 0,
        largest_deviation: None,
        channels: state.values().filter(|s| **s).count(),
        ticks,
    }));
    let state_topics = scenario
        .robot_ids()
        .into_iter()
        .map(|id| (format!("/robot{id}/state"), id))
        .collect();
    recorder = recorder.with_sink(Box::new(Comparer {
        catalogue,
        state,
        state_topics,
        recorded,
        seen: HashMap::new(),
        out: Vec::new(),
        result: result.clone(),
    }));
    let started = std::time::Instant::now();
    crate::running::engine::run(&scenario, Some(ticks), &mut recorder)?;
    let recorded = recorder
        .finish()
        .map_err(crate::running::engine::EngineError::from)?;
    let comparison = result.borrow().clone();
    Ok(Replay {
        realtime: recording.realtime(),
        scenario,
        comparison,
        figures: recorded.figures,
        wall_time_s: started.elapsed().as_secs_f64(),
    })
}

/// The report `replay` prints.
pub fn report(path: &Path, recording: &Recording, r: &Replay) -> String {
    let mut out = String::new();
    let p = recording.metadata.get(PROVENANCE);
    let get = |k: &str| p.and_then(|m| m.get(k)).map_or("?", String::as_str);
    let c = &r.comparison;
    let _ = writeln!(
        out,
        "replay of {}: {}, recorded {} by group_proc {} (git {}) at {}",
        path.display(),
        r.scenario.name,
        if r.realtime {
            "in real time"
        } else {
            "in lockstep"
        },
        get("version"),
        get("git_commit"),
        get("start_time_utc"),
    );
    let _ = writeln!(
        out,
        "{} ticks re-run in lockstep in {:.2} s; {} recorded messages on {} state channels compared (not compared: /plant/timing and stall events, wall-clock measurements)",
        c.ticks, r.wall_time_s, c.compared, c.channels
    );
    if c.bit_for_bit() {
        let _ = writeln!(
            out,
            "every recorded state is reproduced bit for bit ({} messages)",
            c.equal
        );
    } else {
        let _ = writeln!(
            out,
            "NOT reproduced bit for bit: {} of {} recorded messages equal, {} re-run messages not in the recording; first difference: {}",
            c.equal,
            c.compared,
            c.missing,
            c.first_difference.as_deref().unwrap_or("none")
        );
    }
    if let Some((m, robot, t)) = c.largest_deviation.filter(|_| !c.bit_for_bit()) {
        let _ = writeln!(
            out,
            "largest deviation of a robot's position from the lockstep re-run: {m:.3e} m (robot {robot}, t = {t:.2} s)"
        );
    }
    if r.realtime || !c.bit_for_bit() {
        let pairs: Vec<String> = r
            .figures
            .pairs
            .iter()
            .map(|p| format!("{}–{} {:.3}", p.i, p.j, p.distance_error_max_mm))
            .collect();
        let robots: Vec<String> = r
            .figures
            .robots
            .iter()
            .map(|x| format!("{} {:.4}", x.id, x.tracking_error_max_m))
            .collect();
        let _ = writeln!(
            out,
            "lockstep figures: max |e_d| mm {}; max e_R m {}",
            pairs.join(", "),
            robots.join(", ")
        );
    }
    out
}

/// `replay`: reads, checks, re-runs, reports; the exit code.
pub fn main(path: &Path) -> u8 {
    let result = read(path).and_then(|rec| replay(&rec, path).map(|r| (rec, r)));
    match result {
        Ok((recording, r)) => {
            print!("{}", report(path, &recording, &r));
            if r.realtime || r.comparison.bit_for_bit() {
                0
            } else {
                1
            }
        }
        Err(e) => {
            eprintln!("group_proc replay: {e}");
            e.exit_code()
        }
    }
}
