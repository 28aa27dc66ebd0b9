//! The supervisor's side of a run across hosts: asking each host's agent to start its
//! part, hearing what becomes of it, and stopping it.
//!
//! The supervisor opens a Zenoh session to every agent endpoint of the placement and
//! holds a liveliness token for as long as it runs — an agent that loses it stops its
//! processes once it has been gone for their orphan timeout (30 s by default), so no
//! robot outlives its supervisor on any host by more than that.

use crate::hosts::net::{self, AgentStatus, LaunchRequest, NetError};
use crate::hosts::seal;
use shared_types::placement::Placement;
use shared_types::services::{keys, RunPrefix};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A remote host could not be started.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] NetError),
    /// No agent answered, or it refused.
    #[error("host {host}: {detail}")]
    Launch {
        /// The host.
        host: String,
        /// What happened.
        detail: String,
    },
}

struct RemoteHost {
    name: String,
    done: bool,
    /// Its key: what its agent says is sealed with it.
    key: seal::HostKey,
}

/// The other hosts of a run, as the supervisor sees them.
pub struct Remote {
    session: zenoh::Session,
    _token: zenoh::liveliness::LivelinessToken,
    _status: Vec<zenoh::pubsub::Subscriber<()>>,
    rx: mpsc::Receiver<(usize, Vec<u8>)>,
    run: RunPrefix,
    hosts: Vec<RemoteHost>,
    /// The supervisor's host's key: it seals the stops.
    own: seal::HostKey,
    /// Agent statuses ignored: not sealed by their host.
    forged: u64,
}

impl Remote {
    /// Asks every host but the first to start its part of run `run`, whose frames are
    /// sealed with `key`: `request` is what every agent is asked, its `host` filled in
    /// for each.
    pub fn launch(
        placement: &Placement,
        run: &RunPrefix,
        key: &seal::RunKey,
        request: LaunchRequest,
        links: &net::Links,
    ) -> Result<Remote, RemoteError> {
        let own = key.host(&placement.first().name);
        let agents: Vec<String> = placement.hosts[1..]
            .iter()
            .filter_map(|h| h.agent.clone())
            .collect();
        let acl = match links {
            net::Links::Tls(id) => {
                Some(crate::hosts::acl::Policy::run(placement, &id.members, run))
            }
            net::Links::Insecure => None,
        };
        let session = net::open(&[], &agents, placement.lease_ms, links, acl.as_ref())?;
        let token = net::token(&session, keys::supervisor(run))?;
        let (tx, rx) = mpsc::channel();
        let mut status = Vec::new();
        let mut hosts = Vec::new();
        for (k, h) in placement.hosts.iter().enumerate().skip(1) {
            let tx = tx.clone();
            let status_key = keys::agent_status(run, &h.name);
            status.push(net::subscribe(&session, status_key, move |b| {
                let _ = tx.send((k - 1, b));
            })?);
            hosts.push(RemoteHost {
                name: h.name.clone(),
                done: false,
                key: key.host(&h.name),
            });
        }
        for h in &placement.hosts[1..] {
            let request = LaunchRequest {
                host: h.name.clone(),
                ..request.clone()
            };
            let limit = Duration::from_secs_f64(placement.agent_wait_s);
            if let Err(e) = ask(&session, h, &request, links, limit) {
                // the hosts already started stop at once rather than after their orphan
                // timeout
                for started in placement.hosts[1..].iter().take_while(|x| x.name != h.name) {
                    let stop = keys::agent_stop(run, &started.name);
                    let _ = seal::put(&session, &stop, &own, b"stop".to_vec());
                }
                return Err(e);
            }
        }
        Ok(Remote {
            session,
            _token: token,
            _status: status,
            rx,
            run: run.clone(),
            hosts,
            own,
            forged: 0,
        })
    }

    /// What the agents said since the last call: (host, status).
    pub fn poll(&mut self) -> Vec<(String, AgentStatus)> {
        let mut out = Vec::new();
        while let Ok((k, bytes)) = self.rx.try_recv() {
            let key = keys::agent_status(&self.run, &self.hosts[k].name);
            let Some(json) = self.hosts[k].key.open(&key, &bytes) else {
                self.forged += 1;
                tracing::warn!(
                    "ignored a status on {key} not sealed by host {}'s agent ({} so far): forged, or of another run",
                    self.hosts[k].name,
                    self.forged
                );
                continue;
            };
            let Ok(status) = serde_json::from_slice::<AgentStatus>(json) else {
                continue;
            };
            if status == AgentStatus::Done {
                self.hosts[k].done = true;
            }
            out.push((self.hosts[k].name.clone(), status));
        }
        out
    }

    /// Whether every agent has reported its part of the run over.
    pub fn all_done(&self) -> bool {
        self.hosts.iter().all(|h| h.done)
    }

    /// Asks every agent to stop the run's processes.
    pub fn stop(&self) {
        for h in &self.hosts {
            let stop = keys::agent_stop(&self.run, &h.name);
            let _ = seal::put(&self.session, &stop, &self.own, b"stop".to_vec());
        }
    }
}

impl Drop for Remote {
    fn drop(&mut self) {
        if !self.all_done() {
            self.stop();
        }
        crate::hosts::net::close(&self.session);
    }
}

/// Sends `request` to host `h`'s agent, again and again until it answers (the session
/// may still be connecting) or `limit` (the placement's `agent_wait_s`) passes. Each
/// request waits its full 2 s for the answer, the last one too: an agent that started
/// the run is not taken for silent because the wait ran out (so `limit` may be
/// overrun by up to 2 s).
fn ask(
    session: &zenoh::Session,
    h: &shared_types::placement::Host,
    request: &LaunchRequest,
    links: &net::Links,
    limit: Duration,
) -> Result<(), RemoteError> {
    let fail = |detail: String| RemoteError::Launch {
        host: h.name.clone(),
        detail,
    };
    let payload = serde_json::to_vec(request).map_err(|e| fail(e.to_string()))?;
    let started = Instant::now();
    let key = keys::agent(&h.name);
    while started.elapsed() < limit {
        let replies = session
            .get(key.clone())
            .payload(payload.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| fail(e.to_string()))?;
        // the first reply decides; none within the timeout: not connected yet, or no
        // agent there yet — ask again
        match replies.recv() {
            Ok(reply) => match reply.result() {
                Ok(_) => return Ok(()),
                Err(e) => {
                    let why = e.payload().try_to_string().map(|s| s.into_owned());
                    return Err(fail(format!(
                        "its agent refused the run: {}",
                        why.unwrap_or_else(|_| "(no reason given)".into())
                    )));
                }
            },
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
    let how = match links {
        net::Links::Tls(_) => {
            "--certs DIR with ca.crt, members.toml and its own certificate of this run's CA: an agent of another CA, or without --certs, cannot be reached"
        }
        net::Links::Insecure => "--insecure, as this run",
    };
    Err(fail(format!(
        "no agent answered at {} within {} s (placement.agent_wait_s); start `group_proc host --name {} --listen {}` there, with {how}",
        h.agent.as_deref().unwrap_or("?"),
        limit.as_secs_f64(),
        h.name,
        h.agent.as_deref().unwrap_or("<endpoint>")
    )))
}

/// The supervisor's links for a run under `placement`: its first host's identity, with
/// every host of the placement certified by the same run CA; plain TCP with a warning
/// (on every run) when asked for.
pub fn run_links(
    placement: &Placement,
    security: &net::Security,
) -> Result<net::Links, RemoteError> {
    let links = security.links(&placement.first().name)?;
    match &links {
        net::Links::Insecure => tracing::warn!("{}", net::INSECURE_WARNING),
        net::Links::Tls(id) => {
            let first = &placement.first().name;
            if !id.members.supervisors.contains(first) {
                return Err(RemoteError::Launch {
                    host: first.clone(),
                    detail: format!(
                        "the run's certificates let only {:?} supervise (members.toml), and the agents would refuse this host's launches; make the certificates with this host first in --hosts, or --supervisor {first}",
                        id.members.supervisors
                    ),
                });
            }
            let missing: Vec<&str> = placement
                .hosts
                .iter()
                .map(|h| h.name.as_str())
                .filter(|h| !id.members.hosts.iter().any(|m| m == h))
                .collect();
            if !missing.is_empty() {
                return Err(RemoteError::Launch {
                    host: missing.join(", "),
                    detail: format!(
                        "no certificate in the run's certificates folder (it certifies hosts {:?}); make a folder for every host of the placement with `group_proc certs DIR --hosts {}`",
                        id.members.hosts,
                        placement
                            .hosts
                            .iter()
                            .map(|h| h.name.as_str())
                            .collect::<Vec<_>>()
                            .join(",")
                    ),
                });
            }
        }
    }
    Ok(links)
}
