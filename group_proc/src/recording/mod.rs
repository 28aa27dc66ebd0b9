//! What a run leaves to look at again: `run.mcap` for Foxglove and other robotics tools,
//! the same channels live, where the results come from, and `replay`.
//!
//! * [`channels`] — the channels (topics, schemas) and the messages of one row
//! * [`schemas`] — the messages' JSON types: Foxglove's well-known ones and ours
//! * [`mcap_record`] — `run.mcap`, written as rows come
//! * [`live`] — `run --foxglove`: the channels over the Foxglove WebSocket protocol
//! * [`provenance`] — version, commit, command line, start time, machine, scenario hash
//! * [`replay`] — `group_proc replay`: check a recording, re-run it, compare to the bit

pub mod channels;
pub mod live;
pub mod mcap_record;
pub mod provenance;
pub mod replay;
pub mod schemas;

use crate::running::record::Recorder;
use shared_types::scenario::Scenario;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// Where a run's rows go besides the CSV.
pub struct Outputs<'a> {
    /// The `--out` folder: `run.mcap` goes there.
    pub out: Option<&'a Path>,
    /// `--foxglove`: serve live on this address.
    pub foxglove: Option<SocketAddr>,
    /// `--foxglove-wait`: hold the run until every channel has a subscriber.
    pub foxglove_wait: bool,
    /// Real time (else lockstep).
    pub realtime: bool,
    /// In one process.
    pub in_process: bool,
}

/// What keeps a run's recording or live view from starting.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// `run.mcap` cannot be created or begun: check the --out folder's disk.
    #[error("cannot write {path}: {source}")]
    Mcap {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The live view cannot start.
    #[error(transparent)]
    Live(#[from] live::LiveError),
}

/// Adds the sinks `outputs` asks for to `recorder`: `run.mcap` (with the provenance and
/// the resolved scenario) and the live view, which (with `foxglove_wait`) this waits
/// for before returning.
pub fn attach(
    mut recorder: Recorder,
    s: &Scenario,
    scenario_toml: &str,
    provenance: &provenance::Provenance,
    outputs: &Outputs,
    interrupt: &AtomicBool,
) -> Result<Recorder, OutputError> {
    let pairs = recorder.pairs();
    if let Some(dir) = outputs.out {
        let path = dir.join("run.mcap");
        let info = mcap_record::RunInfo {
            realtime: outputs.realtime,
            in_process: outputs.in_process,
        };
        let mcap =
            mcap_record::McapRecording::create(&path, s, &pairs, provenance, scenario_toml, &info)
                .map_err(|source| OutputError::Mcap {
                    path: path.display().to_string(),
                    source,
                })?;
        recorder = recorder.with_sink(Box::new(mcap));
    }
    if let Some(addr) = outputs.foxglove {
        let live = live::LiveView::start(addr, s, &pairs, outputs.realtime)?;
        eprintln!(
            "group_proc: live view on ws://{} (Foxglove: Open connection → Foxglove WebSocket)",
            live.addr()
        );
        if outputs.foxglove_wait {
            live.wait_for_subscribers(interrupt)?;
        }
        recorder = recorder.with_sink(Box::new(live));
    }
    Ok(recorder)
}
