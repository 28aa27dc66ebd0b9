//! `group_proc host`: the agent that runs one host's part of runs across hosts.
//!
//! The user starts it on every host but the supervisor's (`group_proc host --name b
//! --listen tcp/10.0.0.2:7446`); no SSH, no remote shell. It waits on its Zenoh
//! endpoint for a supervisor's launch request ([`LaunchRequest`]), writes the scenario
//! into a fresh run folder under a folder only it can write ([`stale::private_root`]), starts the host's bridge and its robot processes (each
//! tied to the agent by a death signal), and tells the supervisor what becomes of them
//! ([`AgentStatus`]). The run's processes end when the robots have run their ticks,
//! when the supervisor asks, or when the supervisor's liveliness token has been gone
//! for the orphan timeout (it died, or the link to it stayed down; a link that comes
//! back within it resumes the run) — then the agent stops them, reaps them and removes
//! the host's shared memory. A bridge that dies is started again (up to 10 times a
//! run).

use crate::hosts::acl::Policy;
use crate::hosts::net::{self, AgentStatus, CheckedLaunch, LaunchRequest, Links, NetError};
use crate::hosts::seal;
use crate::running::procs::{HostPart, Role, BRIDGE_RESTARTS};
use crate::running::stale;
use crate::running::supervisor::{sibling, SupervisorError};
use shared_types::services::keys;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How often the agent looks at its children and its queue.
const TICK: Duration = Duration::from_millis(50);

/// What stops the agent.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Zenoh failed.
    #[error(transparent)]
    Net(#[from] NetError),
    /// A process could not be started, or a file written.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    /// A process could not be started.
    #[error(transparent)]
    Spawn(#[from] crate::running::procs::SpawnError),
}

/// Options of `group_proc host`.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    /// This host's name in the scenarios' `[placement]`.
    pub name: String,
    /// The Zenoh endpoint to listen on.
    pub listen: String,
    /// Serve one run, then exit.
    pub once: bool,
    /// How long the supervisor may go unheard (dead, or its link down) before the
    /// agent stops the run's processes.
    pub orphan_timeout: Duration,
    /// Set on Ctrl-C / SIGTERM.
    pub interrupt: Arc<AtomicBool>,
    /// Where the agent's runs' bridge and robots write their logs (`--log-dir`).
    pub log_dir: Option<std::path::PathBuf>,
    /// How its links (and its runs' bridges') are secured.
    pub security: net::Security,
}

/// How many stops this agent ignored: not the supervisor's.
static FORGED_STOPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// How many launch requests this agent has refused.
static REFUSED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// A launch request that cannot be served: the requester is told why, and it is
/// counted.
fn refuse(query: &zenoh::query::Query, why: String) {
    let count = REFUSED.fetch_add(1, Ordering::SeqCst) + 1;
    tracing::warn!("refused a launch ({count} so far): {why}");
    let _ = query.reply_err(why).wait();
}

/// Serves launch requests until interrupted (or after one run with `once`).
pub fn serve(opts: &AgentOptions) -> Result<u8, AgentError> {
    let links = opts.security.links(&opts.name)?;
    let acl = match &links {
        Links::Tls(id) => Some(Policy::agent(&opts.name, &id.members)),
        Links::Insecure => {
            tracing::warn!("{}", net::INSECURE_WARNING);
            None
        }
    };
    let session = net::open(
        std::slice::from_ref(&opts.listen),
        &[],
        1000,
        &links,
        acl.as_ref(),
    )?;
    let key = keys::agent(&opts.name);
    let queryable = session
        .declare_queryable(key.clone())
        .wait()
        .map_err(|e| NetError::Key {
            what: "declare queryable",
            key: key.clone(),
            detail: e.to_string(),
        })?;
    tracing::info!("listening on {}; waiting for a run", opts.listen);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    loop {
        if opts.interrupt.load(Ordering::SeqCst) {
            return Ok(130);
        }
        let Ok(Some(query)) = queryable.recv_timeout(TICK) else {
            continue;
        };
        let bytes = query.payload().map(|p| p.to_bytes().into_owned());
        let run =
            match LaunchRequest::check(bytes.as_deref().unwrap_or_default(), &opts.name, cores) {
                Ok(run) => run,
                Err(why) => {
                    refuse(&query, why.to_string());
                    continue;
                }
            };
        match serve_run(&session, &queryable, query, run, opts)? {
            Served::Interrupted => {
                net::close(&session);
                return Ok(130);
            }
            // a launch refused is no run: `--once` waits on for one
            Served::Refused => continue,
            Served::Run if opts.once => {
                net::close(&session);
                return Ok(0);
            }
            Served::Run => {}
        }
        tracing::info!("waiting for a run");
    }
}

/// A launch request whose every field was checked.
type Prepared = CheckedLaunch;

/// What became of a launch that passed its checks.
enum Served {
    /// Its processes could not be started (the requester was told why).
    Refused,
    /// It ran to its end.
    Run,
    /// The agent was interrupted.
    Interrupted,
}

/// Runs one launch to its end.
fn serve_run(
    session: &zenoh::Session,
    queryable: &zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    query: zenoh::query::Query,
    p: Prepared,
    opts: &AgentOptions,
) -> Result<Served, AgentError> {
    // before anything of the part exists; dismissed when the agent is done with it (it
    // outlives `local`, whose drop removes the part's files)
    let mut guard = crate::running::guard::Guard::start();
    if let Some(g) = guard.as_mut() {
        g.watch_part(&p.prefix);
    }
    // everything that can fail before the processes run is told to the supervisor
    let mut local = match start_part(&p, opts) {
        Ok(s) => s,
        Err(e) => {
            refuse(
                &query,
                format!("host {} cannot start its part: {e}", opts.name),
            );
            return Ok(Served::Refused);
        }
    };
    let _ = query.reply(query.key_expr().clone(), "started").wait();
    drop(query);
    tracing::info!("run {} started: bridge and robots {:?}", p.run, p.robots);
    if opts.security == net::Security::Insecure {
        tracing::warn!("run {}: {}", p.run, net::INSECURE_WARNING);
    }
    let watch = SupervisorWatch::open(session, &p, opts)?;
    let status_key = keys::agent_status(&p.run, &opts.name);
    // what the agent tells the supervisor is sealed with this host's key
    let own = p.key.host(&opts.name);
    seal::put_json(session, &status_key, &own, &AgentStatus::Started)?;
    let mut bridge_restarts = 0;
    let interrupted = loop {
        answer_while_busy(queryable, &p, opts);
        report_ended_robots(session, &status_key, &own, &mut local);
        if !local.table.has_robots() {
            break false;
        }
        if let Some(status) = local.table.poll(Role::Bridge) {
            if bridge_restarts < BRIDGE_RESTARTS {
                bridge_restarts += 1;
                tracing::warn!("the bridge died ({status}); starting it again");
                local.table.restart(Role::Bridge)?;
            }
        }
        if opts.interrupt.load(Ordering::SeqCst) {
            break true;
        }
        if let Some(why) = watch.ended(opts) {
            tracing::info!("{why}");
            break false;
        }
    };
    drop(local);
    let _ = seal::put_json(session, &status_key, &own, &AgentStatus::Done);
    tracing::info!("run {} ended", p.run);
    Ok(if interrupted {
        Served::Interrupted
    } else {
        Served::Run
    })
}

/// Writes the run's scenario into a fresh private run folder and starts this host's
/// bridge and robots.
fn start_part(p: &Prepared, opts: &AgentOptions) -> Result<HostPart, SupervisorError> {
    let exe = std::env::current_exe().map_err(|source| SupervisorError::Io {
        path: "current executable".into(),
        source,
    })?;
    let robot_bin = sibling("robot_proc")?;
    // under the agent's own 0700 folder, never in the shared temp folder where anyone
    // could plant a link at the name a run is known to take
    let root = stale::private_root().map_err(|source| SupervisorError::Io {
        path: stale::private_root_path().display().to_string(),
        source,
    })?;
    let dir = root.join(format!("formation-{}", p.prefix));
    let io = |source| SupervisorError::Io {
        path: dir.display().to_string(),
        source,
    };
    let run_dir = stale::RunDir::create(&dir).map_err(io)?;
    let file = run_dir
        .write_new("scenario.toml", p.request.scenario.as_bytes())
        .map_err(io)?;
    // the bridge seals and checks frames with it (0600, like the folder: the agent's)
    run_dir
        .write_new(crate::hosts::seal::KEY_FILE, p.key.to_hex().as_bytes())
        .map_err(io)?;
    let common = shared_types::child::ChildArgs {
        scenario: file.clone(),
        prefix: p.prefix.to_string(),
        supervisor_pid: Some(std::process::id()),
        wait: p.request.wait,
        spin_us: p.request.spin_us,
        realtime: p.request.realtime,
        host: Some(opts.name.clone()),
        verbosity: shared_types::log::verbosity(),
        log_dir: opts.log_dir.clone(),
    }
    .to_args();
    // (made first: what fails after it is removed with it)
    let local = HostPart::new(p.prefix.clone(), run_dir);
    let mut local = local.holding(crate::running::node::HeldServices::open(
        &p.prefix,
        &p.with_neighbours,
        p.max_neighbours,
    )?);
    let mut bridge = vec!["bridge".to_owned()];
    bridge.extend(common.iter().cloned());
    bridge.extend(["--run".to_owned(), p.run.to_string()]);
    bridge.extend(opts.security.to_args());
    local.table.spawn(Role::Bridge, &exe, bridge)?;
    for &id in &p.robots {
        let mut args = common.clone();
        args.extend(["--robot".to_owned(), id.to_string()]);
        local.table.spawn(Role::Robot(id), &robot_bin, args)?;
    }
    Ok(local)
}

/// One run at a time: while this one runs, the same supervisor asking again (its first
/// answer was slow) is told "started" again, any other request is refused.
fn answer_while_busy(
    queryable: &zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    p: &Prepared,
    opts: &AgentOptions,
) {
    let Ok(Some(q)) = queryable.recv_timeout(TICK) else {
        return;
    };
    let same = q
        .payload()
        .and_then(|b| serde_json::from_slice::<LaunchRequest>(&b.to_bytes()).ok())
        .is_some_and(|r| r.run == p.request.run && r.host == p.request.host);
    if same {
        let _ = q.reply(q.key_expr().clone(), "started").wait();
    } else {
        refuse(&q, format!("host {} is busy with run {}", opts.name, p.run));
    }
}

/// Tells the supervisor of every robot process that ended, and forgets it.
fn report_ended_robots(
    session: &zenoh::Session,
    status_key: &str,
    own: &seal::HostKey,
    local: &mut HostPart,
) {
    for (id, status) in local.table.ended_robots() {
        local.table.remove(Role::Robot(id));
        // 0: ran to the end; 3: stopped when asked
        let success = status.success() || status.code() == Some(3);
        if !success {
            tracing::warn!("robot_proc {id} died ({status})");
        }
        let _ = seal::put_json(
            session,
            status_key,
            own,
            &AgentStatus::RobotExited {
                robot: id,
                success,
                finished: status.success(),
                status: status.to_string(),
            },
        );
    }
}

/// What ends a run early from the supervisor's side: its stop, or its liveliness
/// token gone for longer than the orphan timeout.
struct SupervisorWatch {
    run: String,
    stop: Arc<AtomicBool>,
    /// Since when the token has been missing (None: it is there).
    lost: Arc<std::sync::Mutex<Option<Instant>>>,
    _stop_sub: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::pubsub::Subscriber<()>,
}

impl SupervisorWatch {
    fn open(
        session: &zenoh::Session,
        p: &Prepared,
        opts: &AgentOptions,
    ) -> Result<Self, AgentError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        // only the supervisor's stop counts: sealed with its host's key on this key
        let supervisor = p.key.host(&p.supervisor_host);
        let stop_key = keys::agent_stop(&p.run, &opts.name);
        let on = stop_key.clone();
        let stop_sub = net::subscribe(session, stop_key, move |b| {
            if supervisor.open(&on, &b).is_some() {
                flag.store(true, Ordering::SeqCst);
            } else {
                let n = FORGED_STOPS.fetch_add(1, Ordering::SeqCst) + 1;
                tracing::warn!(
                    "ignored a stop on {on} not sealed by the supervisor ({n} so far): forged, or of another run"
                );
            }
        })?;
        // the token goes with the supervisor, but also with the link to it: only a token
        // gone for longer than the orphan timeout stops the run (a cut link may come
        // back) — counted from now until the token is first seen: a supervisor that
        // died before it was looked for is an orphaning too
        let lost = Arc::new(std::sync::Mutex::new(Some(Instant::now())));
        let flag = lost.clone();
        let token = net::watch(session, keys::supervisor(&p.run), move |_, alive| {
            if let Ok(mut lost) = flag.lock() {
                if alive {
                    *lost = None;
                } else {
                    lost.get_or_insert_with(Instant::now);
                }
            }
        })?;
        Ok(Self {
            run: p.run.to_string(),
            stop,
            lost,
            _stop_sub: stop_sub,
            _token: token,
        })
    }

    /// Why the run ends now, if it does.
    fn ended(&self, opts: &AgentOptions) -> Option<String> {
        if self.stop.load(Ordering::SeqCst) {
            return Some(format!("the supervisor stopped run {}", self.run));
        }
        let orphaned = self
            .lost
            .lock()
            .ok()
            .and_then(|l| *l)
            .is_some_and(|at| at.elapsed() > opts.orphan_timeout);
        orphaned.then(|| {
            format!(
                "the supervisor of run {} has not been heard for {:?}; stopping its processes",
                self.run, opts.orphan_timeout
            )
        })
    }
}
