//! Where a run's results come from: the build, the command line, the time, the machine
//! and the exact scenario. `summary.json` and the header of `run.mcap` carry it, so a
//! result can be traced back to what produced it.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::time::SystemTime;

/// The git commit this binary was built from ("unknown" outside a checkout).
pub const GIT_COMMIT: &str = match option_env!("GROUP_PROC_GIT_COMMIT") {
    Some(c) => c,
    None => "unknown",
};

/// The crate version.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The machine a run ran on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// The CPU's model name (`/proc/cpuinfo`), "unknown" if unreadable.
    pub cpu: String,
    /// Cores this process may use.
    pub cores: u32,
    /// Kernel name and release, e.g. "Linux 6.1.0".
    pub kernel: String,
}

/// The provenance of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// `group_proc`'s version.
    pub version: String,
    /// The git commit of the build ("unknown" outside a checkout).
    pub git_commit: String,
    /// The command line, program name first.
    pub command_line: Vec<String>,
    /// When the run started, UTC, RFC 3339 (e.g. "2026-12-15T04:31:19.123456Z").
    pub start_time_utc: String,
    /// The machine.
    pub machine: Machine,
    /// SHA-256 of the resolved scenario as written to `scenario.toml` (lower-case hex).
    pub scenario_sha256: String,
}

impl Provenance {
    /// The provenance of a run starting now with the resolved scenario `scenario_toml`.
    pub fn now(scenario_toml: &str) -> Self {
        Self {
            version: VERSION.to_owned(),
            git_commit: GIT_COMMIT.to_owned(),
            command_line: std::env::args().collect(),
            start_time_utc: humantime::format_rfc3339_micros(SystemTime::now()).to_string(),
            machine: Machine::this(),
            scenario_sha256: sha256_hex(scenario_toml.as_bytes()),
        }
    }
}

impl Machine {
    /// The machine this process runs on.
    pub fn this() -> Self {
        let read = |p: &str| std::fs::read_to_string(p).ok();
        let cpu = read("/proc/cpuinfo")
            .and_then(|info| {
                info.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_owned())
            })
            .unwrap_or_else(|| "unknown".to_owned());
        let kernel = match (
            read("/proc/sys/kernel/ostype"),
            read("/proc/sys/kernel/osrelease"),
        ) {
            (Some(name), Some(release)) => format!("{} {}", name.trim(), release.trim()),
            _ => std::env::consts::OS.to_owned(),
        };
        Self {
            cpu,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get() as u32),
            kernel,
        }
    }
}

/// SHA-256 of `bytes`, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scenario_hash_is_sha256_of_its_text() {
        // FIPS 180-2's example: SHA-256("abc")
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_ne!(
            Provenance::now("a").scenario_sha256,
            Provenance::now("b").scenario_sha256
        );
    }

    #[test]
    fn provenance_names_the_build_the_time_and_the_machine() {
        let p = Provenance::now("");
        assert_eq!(p.version, env!("CARGO_PKG_VERSION"));
        assert!(
            p.git_commit == "unknown"
                || (p.git_commit.len() == 40
                    && p.git_commit.chars().all(|c| c.is_ascii_hexdigit())),
            "{}",
            p.git_commit
        );
        assert!(p.start_time_utc.ends_with('Z'), "{}", p.start_time_utc);
        assert!(humantime::parse_rfc3339(&p.start_time_utc).is_ok());
        assert!(p.machine.cores >= 1);
        assert!(!p.machine.kernel.is_empty() && !p.machine.cpu.is_empty());
        assert!(!p.command_line.is_empty());
    }
}
