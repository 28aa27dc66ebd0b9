//! A run's certificates: `group_proc certs DIR` makes them, every Zenoh session of a run
//! reads its own from such a folder ([`Identity::load`]).
//!
//! One folder holds a run CA and, for each host and viewer, a certificate the CA signed
//! and its private key:
//!
//! | file | what | where it goes |
//! | --- | --- | --- |
//! | `ca.crt` | the run CA's certificate | every host and viewer |
//! | `ca.key` | the run CA's private key | nowhere: it stays in DIR |
//! | `members.toml` | the hosts and viewers the CA certified | every host |
//! | `<host>.crt`, `<host>.key` | host `<host>`'s certificate (common name `<host>`) | that host |
//! | `viewer.<name>.crt`, `.key` | a read-only viewer's (common name `viewer.<name>`) | that viewer |
//!
//! The certificates bind names, not addresses: a session knows its peer by the common
//! name of the certificate it showed (Zenoh's access control, [`super::acl`]), so the
//! host certificates carry no IP address and links skip the server-name check. Keys are
//! ECDSA P-384 (rcgen's default, signed with ring), written 0600 in a folder made 0700 and
//! fresh, never through a symbolic link.

use nix::fcntl::OFlag;
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The CA's certificate in a certificates folder.
pub const CA_CERT: &str = "ca.crt";
/// The CA's private key in a certificates folder.
pub const CA_KEY: &str = "ca.key";
/// The members' list in a certificates folder.
pub const MEMBERS: &str = "members.toml";
/// What a viewer's common name starts with (a host name cannot hold a dot).
pub const VIEWER_PREFIX: &str = "viewer.";

/// A certificates folder could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum CertError {
    /// A host or viewer name is not one a placement can hold.
    #[error("{what} name {name:?}: use 1-16 characters of a-z, 0-9 and -")]
    Name {
        /// `host` or `viewer`.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// A name was given twice, or no host at all.
    #[error("{0}")]
    Members(String),
    /// The folder exists (with something in it), is a link, or a file in it cannot be
    /// written or read.
    #[error("{path}: {detail}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
    /// rcgen could not make a key or a certificate.
    #[error("making {what}: {detail}")]
    Make {
        /// The certificate being made.
        what: String,
        /// rcgen's reason.
        detail: String,
    },
    /// This host (or viewer) has no certificate in the folder.
    #[error("{dir}: no certificate for {name:?} (the folder certifies hosts {hosts:?}); make one with `group_proc certs NEW_DIR --hosts ...` naming every host of the run")]
    NotAMember {
        /// The folder.
        dir: PathBuf,
        /// The name looked for.
        name: String,
        /// The hosts it has.
        hosts: Vec<String>,
    },
}

/// The hosts and viewers a run CA certified (`members.toml`): who may take part in a
/// run, and who may only watch.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Members {
    /// Host names: each is its certificate's common name.
    pub hosts: Vec<String>,
    /// Viewer names: each certificate's common name is `viewer.<name>`.
    #[serde(default)]
    pub viewers: Vec<String>,
    /// The hosts that may supervise a run (the first host of its placement): ask an
    /// agent to launch, stop a run, hold a run's supervisor token.
    pub supervisors: Vec<String>,
}

impl Members {
    /// The common names of the viewers' certificates.
    pub fn viewer_names(&self) -> Vec<String> {
        self.viewers
            .iter()
            .map(|v| format!("{VIEWER_PREFIX}{v}"))
            .collect()
    }

    /// Checks every name (the rule of a placement's host names) and that none repeats.
    pub fn check(&self) -> Result<(), CertError> {
        if self.hosts.is_empty() {
            return Err(CertError::Members(
                "no host: give the run's hosts, e.g. --hosts a,b".into(),
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        for (what, names) in [("host", &self.hosts), ("viewer", &self.viewers)] {
            for name in names {
                if !valid_name(name) {
                    return Err(CertError::Name {
                        what,
                        name: name.clone(),
                    });
                }
                if !seen.insert((what, name)) {
                    return Err(CertError::Members(format!(
                        "{what} {name:?} is named twice"
                    )));
                }
            }
        }
        if self.supervisors.is_empty() {
            return Err(CertError::Members(
                "no supervisor: name the host that runs the supervisor".into(),
            ));
        }
        if let Some(s) = self.supervisors.iter().find(|s| !self.hosts.contains(s)) {
            return Err(CertError::Members(format!(
                "supervisor {s:?} is not one of the hosts {:?}",
                self.hosts
            )));
        }
        Ok(())
    }
}

/// A placement's host-name rule: 1–16 characters of a–z, 0–9 and `-`.
fn valid_name(name: &str) -> bool {
    (1..=16).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

/// What [`make`] wrote.
#[derive(Debug)]
pub struct Made {
    /// Every file, in the order written.
    pub files: Vec<PathBuf>,
}

/// Makes a run CA and a certificate for every member in the new folder `dir`, valid
/// for `days` days from now. The folder must not exist, or be empty and this user's
/// own; it is made 0700 and every file 0600, created new and never through a link.
pub fn make(dir: &Path, members: &Members, days: u32) -> Result<Made, CertError> {
    members.check()?;
    fresh_folder(dir)?;
    let make_err = |what: &str| {
        let what = what.to_owned();
        move |e: rcgen::Error| CertError::Make {
            what: what.clone(),
            detail: e.to_string(),
        }
    };
    let now = time::OffsetDateTime::now_utc();
    // a day back: a peer whose clock is a little behind still accepts them
    let (from, until) = (
        now - time::Duration::days(1),
        now + time::Duration::days(i64::from(days)),
    );
    let ca_key = rcgen::KeyPair::generate().map_err(make_err("the CA's key"))?;
    let mut ca = rcgen::CertificateParams::default();
    ca.distinguished_name
        .push(rcgen::DnType::CommonName, "formation run CA");
    ca.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Constrained(0));
    ca.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::CrlSign,
    ];
    (ca.not_before, ca.not_after) = (from, until);
    let ca = rcgen::CertifiedIssuer::self_signed(ca, ca_key).map_err(make_err("the CA"))?;
    let mut files = vec![
        write_new(dir, CA_CERT, ca.pem().as_bytes())?,
        write_new(dir, CA_KEY, ca.key().serialize_pem().as_bytes())?,
    ];
    let toml = toml::to_string(members).map_err(|e| CertError::Members(e.to_string()))?;
    let header = "# The hosts and viewers of this run CA (group_proc certs). Every host needs\n\
                  # this file, ca.crt and its own <host>.crt and <host>.key; ca.key stays here.\n";
    files.push(write_new(
        dir,
        MEMBERS,
        format!("{header}{toml}").as_bytes(),
    )?);
    let hosts = members.hosts.iter().map(|h| (h.clone(), true));
    let viewers = members.viewer_names().into_iter().map(|v| (v, false));
    for (cn, host) in hosts.chain(viewers) {
        let key = rcgen::KeyPair::generate().map_err(make_err(&cn))?;
        let mut p = rcgen::CertificateParams::new(vec![cn.clone()]).map_err(make_err(&cn))?;
        p.distinguished_name
            .push(rcgen::DnType::CommonName, cn.as_str());
        p.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
        // a host listens and connects; a viewer only connects
        p.extended_key_usages = if host {
            vec![
                rcgen::ExtendedKeyUsagePurpose::ServerAuth,
                rcgen::ExtendedKeyUsagePurpose::ClientAuth,
            ]
        } else {
            vec![rcgen::ExtendedKeyUsagePurpose::ClientAuth]
        };
        p.use_authority_key_identifier_extension = true;
        (p.not_before, p.not_after) = (from, until);
        let cert = p.signed_by(&key, &ca).map_err(make_err(&cn))?;
        files.push(write_new(dir, &format!("{cn}.crt"), cert.pem().as_bytes())?);
        files.push(write_new(
            dir,
            &format!("{cn}.key"),
            key.serialize_pem().as_bytes(),
        )?);
    }
    Ok(Made { files })
}

/// Makes `dir` (0700), or takes it if it is an empty folder of this user's that only it
/// can enter; anything else there — a link (not followed), a file, a folder with files,
/// someone else's — is refused.
fn fresh_folder(dir: &Path) -> Result<(), CertError> {
    let io = |detail: String| CertError::Io {
        path: dir.to_path_buf(),
        detail,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io(e.to_string())),
    }
    private_folder(dir)?;
    let mut entries = std::fs::read_dir(dir).map_err(|e| io(e.to_string()))?;
    if entries.next().is_some() {
        return Err(io(
            "is not empty; certificates go into a new folder (a run CA is made once)".into(),
        ));
    }
    Ok(())
}

/// Whether `dir` is a folder of this user's (not a link) that nobody else may write.
fn private_folder(dir: &Path) -> Result<(), CertError> {
    let io = |detail: String| CertError::Io {
        path: dir.to_path_buf(),
        detail,
    };
    match crate::running::stale::refusal_of_folder(dir, 0o022) {
        Ok(None) => Ok(()),
        Ok(Some(why)) => Err(io(why)),
        Err(e) => Err(io(e.to_string())),
    }
}

/// Writes the new file `name` in `dir`, mode 0600: never over a file, never through a
/// link.
fn write_new(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf, CertError> {
    let path = dir.join(name);
    let io = |e: std::io::Error| CertError::Io {
        path: path.clone(),
        detail: e.to_string(),
    };
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .custom_flags(OFlag::O_NOFOLLOW.bits() | OFlag::O_CLOEXEC.bits())
        .open(&path)
        .map_err(io)?
        .write_all(bytes)
        .map_err(io)?;
    Ok(path)
}

/// One member's side of mutual TLS: the CA it trusts, its certificate and key, and the
/// run CA's members (for the access control).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// Its certificate's common name: a host name, or `viewer.<name>`.
    pub name: String,
    /// The run CA's certificate.
    pub ca: PathBuf,
    /// Its certificate.
    pub cert: PathBuf,
    /// Its private key.
    pub key: PathBuf,
    /// Who the CA certified.
    pub members: Members,
}

impl Identity {
    /// Host (or viewer common name) `name`'s identity from the certificates folder
    /// `dir`: `ca.crt`, `members.toml`, `<name>.crt` and `<name>.key` must be there,
    /// `name` among the members, and the key readable by this user only.
    pub fn load(dir: &Path, name: &str) -> Result<Identity, CertError> {
        let io = |path: &Path, detail: String| CertError::Io {
            path: path.to_path_buf(),
            detail,
        };
        let members_file = dir.join(MEMBERS);
        let text =
            std::fs::read_to_string(&members_file).map_err(|e| io(&members_file, e.to_string()))?;
        let members: Members =
            toml::from_str(&text).map_err(|e| io(&members_file, e.to_string()))?;
        members.check()?;
        let known = members.hosts.iter().any(|h| h == name)
            || members.viewer_names().iter().any(|v| v == name);
        if !known {
            return Err(CertError::NotAMember {
                dir: dir.to_path_buf(),
                name: name.to_owned(),
                hosts: members.hosts,
            });
        }
        let id = Identity {
            name: name.to_owned(),
            ca: dir.join(CA_CERT),
            cert: dir.join(format!("{name}.crt")),
            key: dir.join(format!("{name}.key")),
            members,
        };
        for file in [&id.ca, &id.cert] {
            let meta = std::fs::metadata(file).map_err(|e| io(file, e.to_string()))?;
            if !meta.is_file() {
                return Err(io(file, "is not a file".into()));
            }
        }
        let meta = std::fs::metadata(&id.key).map_err(|e| io(&id.key, e.to_string()))?;
        if !meta.is_file() || meta.mode() & 0o077 != 0 {
            return Err(io(
                &id.key,
                "a private key must be a file only its owner can read (chmod 600)".into(),
            ));
        }
        Ok(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn members() -> Members {
        Members {
            hosts: vec!["a".into(), "b".into()],
            viewers: vec!["lab".into()],
            supervisors: vec!["a".into()],
        }
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "formation-certs-test-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_folder_of_certificates_is_private_and_each_member_loads_from_it() {
        let dir = temp("make");
        let made = make(&dir, &members(), 30).expect("certificates");
        assert_eq!(made.files.len(), 3 + 2 * 3);
        let mode = |p: &Path| std::fs::symlink_metadata(p).expect("meta").mode() & 0o777;
        assert_eq!(mode(&dir), 0o700);
        assert!(made.files.iter().all(|f| mode(f) == 0o600));
        let b = Identity::load(&dir, "b").expect("b");
        assert_eq!(b.members, members());
        assert!(Identity::load(&dir, "viewer.lab").is_ok());
        let e = Identity::load(&dir, "c").expect_err("no c");
        assert!(e.to_string().contains("no certificate for \"c\""), "{e}");
        // made once: a second run into the same folder is refused, nothing overwritten
        let before = std::fs::read(dir.join(CA_KEY)).expect("key");
        assert!(make(&dir, &members(), 30).is_err());
        assert_eq!(std::fs::read(dir.join(CA_KEY)).expect("key"), before);
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn a_link_where_the_folder_goes_is_never_followed() {
        let dir = temp("link");
        let target = temp("link-target");
        std::fs::create_dir_all(&target).expect("target");
        std::os::unix::fs::symlink(&target, &dir).expect("plant");
        let e = make(&dir, &members(), 30).expect_err("refused");
        assert!(e.to_string().contains("symbolic link"), "{e}");
        assert_eq!(std::fs::read_dir(&target).expect("read").count(), 0);
        std::fs::remove_file(&dir).expect("unplant");
        std::fs::remove_dir_all(&target).expect("clean");
    }

    #[test]
    fn bad_names_and_repeats_are_refused() {
        for (hosts, viewers, supervisor, why) in [
            (vec![], vec![], "a", "no host"),
            (vec!["A"], vec![], "A", "host name"),
            (vec!["a.b"], vec![], "a.b", "host name"),
            (vec!["a", "a"], vec![], "a", "twice"),
            (vec!["a"], vec!["x/y"], "a", "viewer name"),
            (vec!["a"], vec![], "b", "not one of the hosts"),
        ] {
            let m = Members {
                hosts: hosts.into_iter().map(String::from).collect(),
                viewers: viewers.into_iter().map(String::from).collect(),
                supervisors: vec![supervisor.into()],
            };
            let e = m.check().expect_err("refused");
            assert!(e.to_string().contains(why), "{e}");
        }
    }

    #[test]
    fn a_key_others_can_read_is_refused() {
        let dir = temp("mode");
        make(&dir, &members(), 30).expect("certificates");
        let key = dir.join("a.key");
        std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o644))
            .expect("chmod");
        let e = Identity::load(&dir, "a").expect_err("refused");
        assert!(e.to_string().contains("chmod 600"), "{e}");
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
