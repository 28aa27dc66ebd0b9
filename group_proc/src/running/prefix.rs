//! `run --prefix NAME`: a service prefix chosen by the user (to find the run with `iox2`,
//! say), checked before the run claims it.
//!
//! A run's prefix names every one of its services and files, and the run removes every
//! file that starts with it when it ends, so a chosen prefix must not overlap another
//! run's: neither may start with the other. Prefixes starting `fm_` are the generated
//! ones ([`RunPrefix::unique`]), and `iox2_` is iceoryx2's default; both are reserved.
//! Files of an earlier run with the same prefix whose processes are all dead are
//! removed, as `group_proc clean` does for generated prefixes (`clean` itself knows only
//! those: a run with a chosen prefix killed whole is cleaned up by the next run with it).

use super::stale;
use shared_types::services::{InvalidPrefix, RunPrefix};
use shared_types::transport::{self, SHM_ROOT};
use std::path::PathBuf;

/// Why a `--prefix` cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum PrefixError {
    /// Characters iceoryx2 file names cannot take, or too long.
    #[error("--prefix: {0}")]
    Invalid(#[from] InvalidPrefix),
    /// A prefix reserved for generated prefixes or iceoryx2's default.
    #[error("--prefix {prefix}: prefixes that overlap {reserved:?} are reserved ({why}); choose another")]
    Reserved {
        /// The prefix given.
        prefix: String,
        /// The reserved prefix it overlaps.
        reserved: &'static str,
        /// Whose it is.
        why: &'static str,
    },
    /// A live run uses this prefix, or one that overlaps it.
    #[error("--prefix {prefix}: in use by a live run ({what}); wait for it to end or choose another prefix")]
    InUse {
        /// The prefix given.
        prefix: String,
        /// What uses it.
        what: String,
    },
}

/// The reserved prefixes, and whose they are.
const RESERVED: [(&str, &str); 2] = [
    ("fm_", "the runs' generated prefixes"),
    ("iox2_", "iceoryx2's default prefix"),
];

/// Whether either prefix starts with the other.
fn overlap(a: &str, b: &str) -> bool {
    a.starts_with(b) || b.starts_with(a)
}

/// Files and folders under `/dev/shm` (the iceoryx2 root included) whose names start with a
/// prefix that overlaps `prefix`, with that name.
fn overlapping_files(prefix: &str) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    walk(std::path::Path::new(SHM_ROOT), prefix, &mut out);
    out
}

fn walk(dir: &std::path::Path, prefix: &str, out: &mut Vec<(String, PathBuf)>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(prefix) {
            out.push((name, e.path()));
        } else if e.file_type().is_ok_and(|t| t.is_dir()) {
            walk(&e.path(), prefix, out);
        }
    }
}

/// Checks `name` as a run's prefix (see the module's doc) and removes what a dead run
/// of the same prefix left; returns the prefix and how many leftovers were removed.
pub fn claim(name: &str) -> Result<(RunPrefix, usize), PrefixError> {
    let prefix = RunPrefix::new(name)?;
    if let Some((reserved, why)) = RESERVED.iter().find(|(r, _)| overlap(name, r)) {
        return Err(PrefixError::Reserved {
            prefix: name.to_owned(),
            reserved,
            why,
        });
    }
    let in_use = |what: String| PrefixError::InUse {
        prefix: name.to_owned(),
        what,
    };
    // run folders of live runs whose prefix overlaps
    if let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) {
        for e in entries.flatten() {
            let file = e.file_name().to_string_lossy().into_owned();
            let Some(other) = file.strip_prefix(stale::RUN_DIR_PREFIX) else {
                continue;
            };
            if overlap(name, other) && stale::held(&e.path()) {
                return Err(in_use(format!(
                    "its folder {} is locked",
                    e.path().display()
                )));
            }
        }
    }
    // processes started with an overlapping --prefix or --run (not this one: its own
    // command line names the prefix)
    let me = std::process::id();
    if let Some((pid, other)) = stale::processes_with_prefixes()
        .into_iter()
        .find(|(pid, p)| *pid != me && overlap(name, p))
    {
        return Err(in_use(format!("process {pid} has --prefix {other}")));
    }
    if stale::nodes_alive(name) {
        return Err(in_use("an iceoryx2 node of it is alive".to_owned()));
    }
    // what is left is a dead run's: the files of this very prefix (an overlapping one's
    // are another run's, left alone and refused)
    let files = overlapping_files(name);
    if let Some((other, _)) = files.iter().find(|(n, _)| !n.starts_with(name)) {
        return Err(in_use(format!("its files such as {other} are there")));
    }
    stale::remove_dead_nodes(name);
    let mut removed = transport::remove_run_files(&prefix);
    let dir = stale::run_dir_path(&prefix);
    if dir.exists() && transport::remove_path(&dir) {
        removed += 1;
    }
    Ok((prefix, removed))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_characters_and_reserved_prefixes_are_refused() {
        for bad in ["", "Run1", "a b", "a/b", "ü", &"x".repeat(41)] {
            assert!(
                matches!(claim(bad), Err(PrefixError::Invalid(_))),
                "{bad:?}"
            );
        }
        for reserved in ["fm_", "fm_1_2_3_", "f", "iox2", "iox2_x"] {
            let e = claim(reserved).unwrap_err();
            assert!(matches!(e, PrefixError::Reserved { .. }), "{reserved}: {e}");
        }
    }

    #[test]
    fn a_prefix_whose_folder_is_locked_is_in_use_and_so_is_an_overlapping_one() {
        let name = format!("tpx{}_", std::process::id());
        let dir = stale::run_dir_path(&RunPrefix::new(&name).unwrap());
        let held = stale::RunDir::create(&dir).unwrap();
        for p in [name.clone(), format!("{name}more_"), name[..4].to_owned()] {
            let e = claim(&p).unwrap_err();
            assert!(matches!(e, PrefixError::InUse { .. }), "{p}: {e}");
            assert!(e.to_string().contains("locked"), "{e}");
        }
        drop(held);
        let (prefix, _) = claim(&name).unwrap();
        assert_eq!(prefix.as_str(), name);
    }
}
