//! The scenarios shipped inside the binary, and how a scenario argument is resolved.
//!
//! `--scenario NAME` picks an embedded scenario; anything that names an existing file (or
//! ends in `.toml`) is read from disk. Resolution fills in what the children must not
//! have to work out for themselves: every robot's initial state.

use robot_proc::reference::Reference;
use robot_proc::structure::{slot, slot_rate};
use shared_types::geometry::Vec2;
use shared_types::scenario::{Initial, Scenario, ScenarioError};
use std::path::Path;

/// An embedded scenario: its name, and its TOML text.
pub struct Embedded {
    /// The name `--scenario` takes.
    pub name: &'static str,
    /// The file's text.
    pub text: &'static str,
}

/// Every scenario that ships with the runtime; the first is the default of `run`.
pub const EMBEDDED: &[Embedded] = &[
    Embedded {
        name: "paper-circle",
        text: include_str!("../../../scenarios/paper-circle.toml"),
    },
    Embedded {
        name: "paper-lab",
        text: include_str!("../../../scenarios/paper-lab.toml"),
    },
    Embedded {
        name: "kill-restart",
        text: include_str!("../../../scenarios/kill-restart.toml"),
    },
    Embedded {
        name: "ring-16",
        text: include_str!("../../../scenarios/ring-16.toml"),
    },
    Embedded {
        name: "saturation",
        text: include_str!("../../../scenarios/saturation.toml"),
    },
    Embedded {
        name: "mismatch",
        text: include_str!("../../../scenarios/mismatch.toml"),
    },
    Embedded {
        name: "second-base",
        text: include_str!("../../../scenarios/second-base.toml"),
    },
];

/// The default scenario's name.
pub const DEFAULT: &str = "paper-circle";

/// A scenario argument that names nothing usable.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// Neither an embedded scenario nor a file; `group_proc scenarios` lists the names.
    #[error("unknown scenario {0:?}: {hint}not an embedded scenario ({names}) and no such file", hint = did_you_mean(.0), names = names())]
    Unknown(String),
    /// The file exists but cannot be read.
    #[error("cannot read scenario file {path}: {source}")]
    Read {
        /// The path given.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The path names something that is not a regular file (a directory, a FIFO, a
    /// socket, a device, or a symbolic link that never ends in a file).
    #[error("scenario {path} is {what}, not a regular file")]
    NotAFile {
        /// The path given.
        path: String,
        /// What it is instead ("a directory", "a FIFO", …).
        what: &'static str,
    },
    /// The file is not UTF-8 text; the position is the first bad byte's.
    #[error(
        "{path}:{line}:{column}: not UTF-8 text (byte 0x{byte:02x}); save the scenario as UTF-8"
    )]
    NotUtf8 {
        /// The path given.
        path: String,
        /// 1-based line of the first bad byte.
        line: usize,
        /// 1-based column (in characters) of the first bad byte.
        column: usize,
        /// The first bad byte.
        byte: u8,
    },
    /// The text is not a valid scenario.
    #[error(transparent)]
    Invalid(#[from] ScenarioError),
}

fn names() -> String {
    EMBEDDED
        .iter()
        .map(|e| e.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Loads an embedded scenario by name, or a scenario file by path, and resolves it.
pub fn load(arg: &str) -> Result<Scenario, LoadError> {
    if let Some(e) = EMBEDDED.iter().find(|e| e.name == arg) {
        let s = Scenario::from_toml(e.text, &format!("<embedded {}>", e.name))?;
        return Ok(resolve(s));
    }
    let path = Path::new(arg);
    // anything at the path (even a dangling or looping link) is the user's file
    if path.symlink_metadata().is_ok() || arg.ends_with(".toml") {
        let text = read_scenario_file(path, arg)?;
        let s = Scenario::from_toml(&text, arg)?;
        return Ok(resolve(s));
    }
    Err(LoadError::Unknown(arg.to_owned()))
}

/// "did you mean paper-lab? " when `arg` is a near miss of an embedded scenario's name
/// (or of its file name), else nothing.
fn did_you_mean(arg: &str) -> String {
    let stem = arg.strip_suffix(".toml").unwrap_or(arg);
    let stem = stem.rsplit('/').next().unwrap_or(stem);
    EMBEDDED
        .iter()
        .map(|e| (strsim::jaro_winkler(stem, e.name), e.name))
        .filter(|(score, _)| *score > 0.8)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, name)| format!("did you mean {name}? "))
        .unwrap_or_default()
}

/// Reads a scenario file as UTF-8 text. The file type is checked first, from the
/// metadata: opening a FIFO would block until a writer comes, and a directory or a
/// link loop deserves its own name rather than an OS error.
fn read_scenario_file(path: &Path, arg: &str) -> Result<String, LoadError> {
    let read_error = |source| LoadError::Read {
        path: arg.to_owned(),
        source,
    };
    let not_a_file = |what| LoadError::NotAFile {
        path: arg.to_owned(),
        what,
    };
    match std::fs::metadata(path) {
        Ok(meta) => {
            if let Some(what) = not_regular(&meta.file_type()) {
                return Err(not_a_file(what));
            }
        }
        Err(e) if e.raw_os_error() == Some(nix::libc::ELOOP) => {
            return Err(not_a_file("a symbolic link that loops"));
        }
        Err(e) if path.symlink_metadata().is_ok() && e.kind() == std::io::ErrorKind::NotFound => {
            return Err(not_a_file("a symbolic link to nothing"));
        }
        Err(e) => return Err(read_error(e)),
    }
    let bytes = std::fs::read(path).map_err(read_error)?;
    String::from_utf8(bytes).map_err(|e| {
        let bytes = e.as_bytes();
        let at = e.utf8_error().valid_up_to();
        let (line, column) = position(&bytes[..at]);
        LoadError::NotUtf8 {
            path: arg.to_owned(),
            line,
            column,
            byte: bytes[at],
        }
    })
}

/// What a file type is when it is not a regular file.
fn not_regular(t: &std::fs::FileType) -> Option<&'static str> {
    use std::os::unix::fs::FileTypeExt;
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("a directory")
    } else if t.is_fifo() {
        Some("a FIFO")
    } else if t.is_socket() {
        Some("a socket")
    } else if t.is_block_device() || t.is_char_device() {
        Some("a device")
    } else {
        Some("an unknown kind of file")
    }
}

/// The 1-based (line, column) just after `valid`, the UTF-8 text before a bad byte.
fn position(valid: &[u8]) -> (usize, usize) {
    // `valid` is UTF-8 by construction (it is what came before the first bad byte)
    let text = std::str::from_utf8(valid).unwrap_or_default();
    let line = text.matches('\n').count() + 1;
    let column = text.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// Fills in every robot's initial state that the file leaves out: at rest on its slot
/// of ξ_d(0), heading along the slot's velocity once the reference moves (the
/// structure's heading where the slot does not move). model.md §16.
pub fn resolve(mut s: Scenario) -> Scenario {
    let reference = Reference::new(&s.trajectory);
    let start = reference.sample(0.0);
    let moving = reference.sample(s.dt_s);
    for r in &mut s.robots {
        if r.initial.is_some() {
            continue;
        }
        let f = r.slot_m.unwrap_or_default();
        let f = Vec2::new(f[0], f[1]);
        let p = slot(&start.xi, &f);
        let v = slot_rate(&moving.xi, &moving.xi_dot, &f);
        let heading = if v.norm() > 1e-9 {
            let h = v.y.atan2(v.x);
            if moving.v < 0.0 {
                shared_types::geometry::wrap_angle(h + std::f64::consts::PI)
            } else {
                h
            }
        } else {
            start.xi.theta
        };
        r.initial = Some(Initial {
            x_m: p.x,
            y_m: p.y,
            theta_deg: heading.to_degrees(),
            v_mps: 0.0,
            w_radps: 0.0,
        });
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_embedded_scenario_parses_and_validates() {
        for e in EMBEDDED {
            let s = load(e.name).unwrap_or_else(|err| panic!("{}: {err}", e.name));
            assert_eq!(s.name, e.name);
            assert!(s.robots.iter().all(|r| r.initial.is_some()));
        }
    }

    #[test]
    fn paper_circle_has_the_papers_length() {
        let s = load(DEFAULT).unwrap();
        assert_eq!(s.ticks(), 9425);
        assert_eq!(s.robots.len(), 3);
    }

    #[test]
    fn unknown_names_are_refused_with_the_list() {
        let e = load("no-such-scenario").unwrap_err().to_string();
        assert!(e.contains("paper-circle"), "{e}");
    }

    #[test]
    fn missing_initial_states_start_on_the_slots() {
        let mut s = load(DEFAULT).unwrap();
        for r in &mut s.robots {
            r.initial = None;
        }
        let s = resolve(s);
        let i2 = s.robot(2).unwrap().initial.unwrap();
        assert!((i2.x_m - 0.0).abs() < 1e-12 && (i2.y_m - 0.5).abs() < 1e-12);
        assert!(i2.theta_deg.abs() < 1.0);
    }
}
