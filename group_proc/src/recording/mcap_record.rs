//! `run.mcap`: a run's channels ([`crate::channels`]) written as MCAP, the format
//! Foxglove, rerun and `ros2 bag` open.
//!
//! Layout: the header names `group_proc`, its version and commit; a `provenance`
//! metadata record ([`Provenance`]) and a `run` record (scenario, mode) follow, then the
//! resolved scenario as the attachment `scenario.toml`, the messages in zstd chunks of
//! 1 MiB, at the end `summary.json` as a second attachment, and the summary section with
//! its indexes and statistics. Every chunk, the data section and the summary section
//! carry a CRC, which `replay` checks.
//!
//! Lockstep: log time and publish time are both simulated time, so two runs of a
//! scenario write the same bytes except for the provenance record (start time, command
//! line, machine, commit) and summary.json's wall time. Real time: publish time is the
//! wall clock (ns since the Unix epoch) when the row was recorded.

use crate::recording::channels::{Catalogue, Outgoing, Row};
use crate::recording::provenance::{Provenance, GIT_COMMIT, VERSION};
use crate::running::record::RowSink;
use shared_types::scenario::Scenario;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// The metadata record holding the [`Provenance`].
pub const PROVENANCE: &str = "provenance";
/// The metadata record describing the run (`scenario`, `mode`, `in_process`).
pub const RUN: &str = "run";
/// The attachment holding the resolved scenario.
pub const SCENARIO_ATTACHMENT: &str = "scenario.toml";
/// The attachment holding the run's summary.
pub const SUMMARY_ATTACHMENT: &str = "summary.json";

/// How a run was made, as its `run` metadata says.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    /// Real time (else lockstep).
    pub realtime: bool,
    /// In one process.
    pub in_process: bool,
}

/// Writes `run.mcap` as rows come.
pub struct McapRecording {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    catalogue: Catalogue,
    /// MCAP channel id per catalogue index.
    channel_ids: Vec<u16>,
    /// Per channel: the next message's sequence number.
    sequence: Vec<u32>,
    realtime: bool,
    out: Vec<Outgoing>,
}

/// An MCAP error as an I/O error naming the file: the run reports it as a failed
/// output, and a full disk must say that run.mcap, not the CSV, could not be written.
fn io_err(path: &Path) -> impl Fn(mcap::McapError) -> io::Error + '_ {
    move |e| match e {
        mcap::McapError::Io(e) => io::Error::new(e.kind(), format!("{}: {e}", path.display())),
        e => io::Error::other(format!("{}: {e}", path.display())),
    }
}

impl McapRecording {
    /// Creates `path` and writes everything known before the first row.
    pub fn create(
        path: &Path,
        scenario: &Scenario,
        pairs: &[(u32, u32)],
        provenance: &Provenance,
        scenario_toml: &str,
        info: &RunInfo,
    ) -> io::Result<Self> {
        let err = io_err(path);
        let file = BufWriter::new(File::create(path)?);
        let mut writer = mcap::WriteOptions::new()
            .library(format!(
                "group_proc {VERSION} (git {GIT_COMMIT}); {}",
                mcap::LIBRARY_IDENTIFIER
            ))
            // one thread: the output is then the same for the same input, and the
            // recorder does not take a core from the robots
            .compression_threads(0)
            .create(file)
            .map_err(&err)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: PROVENANCE.to_owned(),
                metadata: provenance_map(provenance),
            })
            .map_err(&err)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN.to_owned(),
                metadata: BTreeMap::from([
                    ("scenario".to_owned(), scenario.name.clone()),
                    (
                        "mode".to_owned(),
                        if info.realtime {
                            "realtime"
                        } else {
                            "lockstep"
                        }
                        .to_owned(),
                    ),
                    ("in_process".to_owned(), info.in_process.to_string()),
                    ("dt_s".to_owned(), scenario.dt_s.to_string()),
                    ("ticks_planned".to_owned(), scenario.ticks().to_string()),
                ]),
            })
            .map_err(&err)?;
        writer
            .attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: SCENARIO_ATTACHMENT.to_owned(),
                media_type: "application/toml".to_owned(),
                data: scenario_toml.as_bytes().into(),
            })
            .map_err(&err)?;
        let catalogue = Catalogue::new(scenario, pairs);
        let mut channel_ids = Vec::new();
        for spec in catalogue.specs() {
            let schema = writer
                .add_schema(spec.schema_name, "jsonschema", spec.schema.as_bytes())
                .map_err(&err)?;
            let metadata = BTreeMap::from([("state".to_owned(), spec.state.to_string())]);
            channel_ids.push(
                writer
                    .add_channel(schema, &spec.topic, "json", &metadata)
                    .map_err(&err)?,
            );
        }
        Ok(Self {
            sequence: vec![0; channel_ids.len()],
            writer,
            path: path.to_owned(),
            catalogue,
            channel_ids,
            realtime: info.realtime,
            out: Vec::new(),
        })
    }
}

/// The provenance as MCAP metadata: strings only, the command line as a JSON array.
fn provenance_map(p: &Provenance) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("version".to_owned(), p.version.clone()),
        ("git_commit".to_owned(), p.git_commit.clone()),
        (
            "command_line".to_owned(),
            serde_json::to_string(&p.command_line).unwrap_or_default(),
        ),
        ("start_time_utc".to_owned(), p.start_time_utc.clone()),
        ("cpu".to_owned(), p.machine.cpu.clone()),
        ("cores".to_owned(), p.machine.cores.to_string()),
        ("kernel".to_owned(), p.machine.kernel.clone()),
        ("scenario_sha256".to_owned(), p.scenario_sha256.clone()),
    ])
}

impl RowSink for McapRecording {
    fn row(&mut self, row: &Row) -> io::Result<()> {
        self.out.clear();
        self.catalogue.messages(row, &mut self.out);
        let wall = self.realtime.then(|| {
            SystemTime::now()
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64)
        });
        let err = io_err(&self.path);
        for m in &self.out {
            let header = mcap::records::MessageHeader {
                channel_id: self.channel_ids[m.channel],
                sequence: self.sequence[m.channel],
                log_time: m.log_time_ns,
                publish_time: wall.unwrap_or(m.log_time_ns),
            };
            self.sequence[m.channel] = self.sequence[m.channel].wrapping_add(1);
            self.writer
                .write_to_known_channel(&header, &m.data)
                .map_err(&err)?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>, summary_json: Option<&str>) -> io::Result<()> {
        let err = io_err(&self.path);
        if let Some(text) = summary_json {
            self.writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: SUMMARY_ATTACHMENT.to_owned(),
                    media_type: "application/json".to_owned(),
                    data: text.as_bytes().into(),
                })
                .map_err(&err)?;
        }
        self.writer.finish().map_err(&err)?;
        use std::io::Write;
        self.writer.into_inner().flush()
    }
}
