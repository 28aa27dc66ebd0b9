//! Faults at any moment: seeded random kills (SIGKILL, SIGTERM) and pauses (SIGSTOP, then
//! SIGCONT) of a random process of a run — the supervisor, the plant, a robot, two
//! robots at once, or the plant and every robot together — at a random instant from
//! launch to the end, start-up included,
//! under both restart policies, in lockstep and in real time.
//!
//! Every run must end within 2 s of when its fault's consequence is knowable, either
//! with exit 0, every row in the CSV and the fault in the events (a lockstep run that was
//! only paused: byte-identical to the undisturbed run), or with exit 1 and a line naming
//! the dead process; afterwards no process and no file of that run may remain.
//!
//! `FORMATION_CHAOS_RUNS=N` runs N cases (default 52), `FORMATION_CHAOS_SEED=S` starts
//! from seed S; a failing case prints its seed, and that seed alone reproduces it.

use integration::{arg_of, children_of, cmdline, group_proc, summary, temp_dir};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// How much later than its consequence a run may end (the promise).
const ENDS_WITHIN: Duration = Duration::from_secs(2);

/// The robots of the runs' scenario (paper-circle), ids 1 to ROBOTS.
const ROBOTS: u32 = 3;

/// The runs' `--stall-timeout-s`.
const STALL_TIMEOUT_S: f64 = 0.25;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Victim {
    Supervisor,
    Plant,
    Robot(u32),
    TwoRobots,
    /// The plant and every robot at once (a run whose every child died before a row
    /// was recorded once ended "completed", exit 0: the plant's death came between the
    /// supervisor's look at it and its look at everyone).
    Everyone,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Kill,
    Term,
    /// SIGSTOP, then SIGCONT after this long.
    Pause(Duration),
}

#[derive(Debug, Clone, Copy)]
struct Case {
    /// Printed with the case when it fails (it draws everything else).
    #[allow(dead_code)]
    seed: u64,
    realtime: bool,
    on_failure: bool,
    victim: Victim,
    fault: Fault,
    /// From launch.
    at: Duration,
}

/// An undisturbed run of one mode: its CSV and how long it took.
struct Baseline {
    csv: Vec<u8>,
    wall: Duration,
}

fn run_args(realtime: bool) -> Vec<String> {
    let mut a: Vec<String> = ["run", "--json", "--scenario", "paper-circle", "--until-s"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.push(if realtime { "1" } else { "2" }.into());
    if realtime {
        a.push("--realtime".into());
    }
    a
}

fn baseline(realtime: bool) -> Baseline {
    let dir = temp_dir("chaos-base");
    let out = dir.join("out");
    // built before the clock starts (the once-per-run build is no part of a run)
    integration::bin_dir();
    let started = Instant::now();
    let o = group_proc()
        .args(run_args(realtime))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let wall = started.elapsed();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    Baseline {
        csv: std::fs::read(out.join("timeseries.csv")).unwrap(),
        wall,
    }
}

impl Case {
    fn draw(seed: u64, base_wall: [Duration; 2]) -> Case {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // the four (mode, policy) pairs in turn, so every run of 4 covers them all
        let realtime = seed % 2 == 1;
        let on_failure = (seed / 2) % 2 == 1;
        let victim = match rng.gen_range(0..11) {
            0 | 1 => Victim::Supervisor,
            2 | 3 => Victim::Plant,
            4 => Victim::TwoRobots,
            5 => Victim::Everyone,
            _ => Victim::Robot(rng.gen_range(1..=ROBOTS)),
        };
        let fault = match rng.gen_range(0..3) {
            0 => Fault::Kill,
            1 => Fault::Term,
            _ => Fault::Pause(Duration::from_millis(rng.gen_range(50..=800))),
        };
        let wall = base_wall[usize::from(realtime)];
        let at = wall.mul_f64(rng.gen_range(0.0..1.0));
        Case {
            seed,
            realtime,
            on_failure,
            victim,
            fault,
            at,
        }
    }
}

/// The pids of the victim among the supervisor's children (none yet: empty).
fn victims(supervisor: u32, victim: Victim) -> Vec<u32> {
    let kids = children_of(supervisor);
    let robot = |id: u32| {
        kids.iter()
            .find(|(pid, comm)| {
                comm == "robot_proc" && arg_of(*pid, "--robot") == Some(id.to_string())
            })
            .map(|(pid, _)| *pid)
    };
    match victim {
        Victim::Supervisor => vec![supervisor],
        Victim::Plant => kids
            .iter()
            .filter(|(_, c)| c == "plant_proc")
            .map(|(p, _)| *p)
            .collect(),
        Victim::Robot(id) => robot(id).into_iter().collect(),
        Victim::TwoRobots => {
            let both: Vec<u32> = [1, 2].into_iter().filter_map(robot).collect();
            if both.len() == 2 {
                both
            } else {
                Vec::new()
            }
        }
        Victim::Everyone => {
            let all: Vec<u32> = kids
                .iter()
                .filter(|(_, c)| c == "plant_proc" || c == "robot_proc")
                .map(|(p, _)| *p)
                .collect();
            if all.len() == ROBOTS as usize + 1 {
                all
            } else {
                Vec::new()
            }
        }
    }
}

fn signal(pids: &[u32], sig: nix::sys::signal::Signal) {
    for &p in pids {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(p as i32), sig);
    }
}

/// What one run did.
struct Outcome {
    status: std::process::ExitStatus,
    stdout: Vec<u8>,
    stderr: String,
    /// When the fault was done (the pause: when it ended), from launch; None if the
    /// victim never showed before the run ended.
    fault_done: Option<Duration>,
    ended: Duration,
    /// Every pid of the run seen while it went.
    pids: Vec<u32>,
    out: PathBuf,
    /// The run's folder, removed with the outcome.
    _dir: integration::TempDir,
}

fn perform(case: &Case, deadline: Duration) -> Outcome {
    let dir = temp_dir("chaos");
    let out = dir.join("out");
    let mut args = run_args(case.realtime);
    args.extend(["--out".into(), out.display().to_string()]);
    if case.on_failure {
        args.extend(["--restart-policy".into(), "on-failure".into()]);
    }
    // short, so that stalls are reported (and recorded) while the faults go on
    args.extend(["--stall-timeout-s".into(), STALL_TIMEOUT_S.to_string()]);
    let launched = Instant::now();
    let mut child: Child = group_proc()
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sup = child.id();
    let stdout = child.stdout.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    let read_out = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = std::io::Read::read_to_end(&mut { stdout }, &mut v);
        v
    });
    let read_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut { stderr }, &mut s);
        s
    });
    let mut pids = vec![sup];
    let mut fault_done = None;
    let mut paused: Option<(Vec<u32>, Instant)> = None;
    let status = loop {
        // the run's guard too: it must be gone as well once the run is over
        for p in children_of(sup)
            .into_iter()
            .map(|c| c.0)
            .chain(integration::guard_of(sup))
        {
            if !pids.contains(&p) {
                pids.push(p);
            }
        }
        if let Some((who, since)) = &paused {
            if let Fault::Pause(d) = case.fault {
                if since.elapsed() >= d {
                    signal(who, nix::sys::signal::Signal::SIGCONT);
                    fault_done = Some(launched.elapsed());
                    paused = None;
                }
            }
        }
        if fault_done.is_none() && paused.is_none() && launched.elapsed() >= case.at {
            let who = victims(sup, case.victim);
            if !who.is_empty() {
                match case.fault {
                    Fault::Kill => signal(&who, nix::sys::signal::Signal::SIGKILL),
                    Fault::Term => signal(&who, nix::sys::signal::Signal::SIGTERM),
                    Fault::Pause(_) => signal(&who, nix::sys::signal::Signal::SIGSTOP),
                }
                match case.fault {
                    Fault::Pause(_) => paused = Some((who, Instant::now())),
                    _ => fault_done = Some(launched.elapsed()),
                }
            }
        }
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if launched.elapsed() > deadline + Duration::from_secs(30) {
            signal(&pids, nix::sys::signal::Signal::SIGCONT);
            let _ = child.kill();
            panic!("{case:?}: the run hangs");
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let ended = launched.elapsed();
    Outcome {
        status,
        stdout: read_out.join().unwrap(),
        stderr: read_err.join().unwrap(),
        fault_done,
        ended,
        pids,
        out,
        _dir: dir,
    }
}

fn alive(pid: u32) -> bool {
    integration::alive(pid)
}

/// Files of the supervisor `pid`'s runs (every prefix it makes starts `fm_<pid hex>_`)
/// in /dev/shm and the iceoryx2 root, and its run folders in the temp folder.
fn files_of(pid: u32) -> Vec<PathBuf> {
    let prefix = format!("fm_{pid:x}_");
    let mut files = integration::leftover_files(&prefix);
    if let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) {
        files.extend(
            entries
                .flatten()
                .filter(|e| {
                    e.file_name()
                        .to_string_lossy()
                        .starts_with(&format!("formation-{prefix}"))
                })
                .map(|e| e.path()),
        );
    }
    files
}

fn check(case: &Case, o: &Outcome, base: &Baseline) -> Result<(), String> {
    use std::os::unix::process::ExitStatusExt;
    let pause = match case.fault {
        Fault::Pause(d) => d,
        _ => Duration::ZERO,
    };
    // the consequence of a fault is knowable when it is done (a pause: when it ends),
    // plus what is left of the run; a death costs a restart at most
    let knowable = o.fault_done.unwrap_or(o.ended).max(case.at) + base.wall + pause;
    if o.ended > knowable + ENDS_WITHIN {
        return Err(format!(
            "ended {:.2} s after launch, later than {:.2} s + {ENDS_WITHIN:?}",
            o.ended.as_secs_f64(),
            knowable.as_secs_f64()
        ));
    }
    // nothing of the run remains: processes at once (give the kernel's SIGTERM to the
    // orphans of a killed supervisor its round), files once they are gone
    let until = Instant::now() + ENDS_WITHIN;
    while o.pids.iter().any(|&p| alive(p)) || !files_of(o.pids[0]).is_empty() {
        if Instant::now() > until {
            let left: Vec<(u32, Vec<String>)> = o
                .pids
                .iter()
                .filter(|&&p| alive(p))
                .map(|&p| (p, cmdline(p)))
                .collect();
            if !left.is_empty() {
                return Err(format!("processes left: {left:?}"));
            }
            // a supervisor killed before any child started leaves its folder and
            // files to the next run's clean-up (the chaos case is over for it)
            let early =
                o.pids.len() == 1 && case.victim == Victim::Supervisor && case.fault == Fault::Kill;
            if !early {
                return Err(format!("files left: {:?}", files_of(o.pids[0])));
            }
            for p in files_of(o.pids[0]) {
                shared_types::transport::remove_path(&p);
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let code = o.status.code();
    let supervisor_signalled = o.status.signal().is_some();
    match (case.victim, case.fault) {
        (Victim::Supervisor, Fault::Kill) if o.fault_done.is_some() => {
            if !supervisor_signalled && code != Some(0) {
                return Err(format!("a SIGKILLed supervisor exited {:?}", o.status));
            }
            return Ok(());
        }
        (Victim::Supervisor, Fault::Term) if o.fault_done.is_some() => {
            // interrupted (130), or ended before the signal was handled (0), or killed
            // by it before the handler was installed
            if !(supervisor_signalled || code == Some(130) || code == Some(0)) {
                return Err(format!("SIGTERM: exit {:?}", o.status));
            }
            if code == Some(130) {
                let s = summary(&o.stdout);
                if s["ended"] != "interrupted" {
                    return Err(format!("exit 130 but ended = {}", s["ended"]));
                }
            }
            if code != Some(0) {
                return Ok(());
            }
        }
        _ => {}
    }
    let plant_killed = matches!(case.victim, Victim::Plant | Victim::Everyone)
        && matches!(case.fault, Fault::Kill | Fault::Term);
    match code {
        Some(0) => {}
        Some(1) if plant_killed && o.fault_done.is_some() => {
            let lines: Vec<&str> = o
                .stderr
                .lines()
                .filter(|l| l.contains("plant_proc died"))
                .collect();
            if lines.len() != 1 {
                return Err(format!(
                    "exit 1 without one line naming the plant: {}",
                    o.stderr
                ));
            }
            return Ok(());
        }
        _ => return Err(format!("exit {:?}: {}", o.status, o.stderr)),
    }
    // exit 0: every row, and the fault where it shows
    let s = summary(&o.stdout);
    let csv = std::fs::read(o.out.join("timeseries.csv")).map_err(|e| e.to_string())?;
    let rows = csv.split(|&b| b == b'\n').filter(|l| !l.is_empty()).count() as u64 - 1;
    let ticks = s["ticks"].as_u64().unwrap_or(0);
    let total = if case.realtime { 100 } else { 200 };
    if rows != ticks || ticks != total || s["ended"] != "completed" || s["lost_rows"] != 0 {
        return Err(format!(
            "rows {rows}, summary ticks {ticks} of {total}, ended {}, lost {}",
            s["ended"], s["lost_rows"]
        ));
    }
    let events: Vec<(String, u64)> = s["events"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|e| {
                    (
                        e["kind"].as_str().unwrap_or("").to_owned(),
                        e["robot"].as_u64().unwrap_or(0),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let died_late = |id: u32| {
        o.stderr.lines().any(|l| {
            l.contains(&format!("robot_proc {id} died")) && l.contains("after the last tick")
        })
    };
    let robots_killed: Vec<u32> = match case.victim {
        Victim::Robot(id) => vec![id],
        Victim::TwoRobots => vec![1, 2],
        Victim::Everyone => (1..=ROBOTS).collect(),
        _ => vec![],
    };
    match case.fault {
        Fault::Kill | Fault::Term if o.fault_done.is_some() => {
            for id in robots_killed {
                let seen = events
                    .iter()
                    .any(|(k, r)| k == "death" && *r == u64::from(id));
                // a SIGTERM that lands as the robot leaves after its last tick is taken
                // as the stop it was about to make: it exits 0, and the run (complete,
                // every row: checked above) shows it alive at the end
                let finished_first = case.fault == Fault::Term
                    && s["robots"][(id - 1) as usize]["alive_at_end"] == true;
                if !seen && !died_late(id) && !finished_first {
                    return Err(format!("robot {id} killed, no death event: {events:?}"));
                }
            }
        }
        Fault::Pause(_) if !case.realtime && csv != base.csv => {
            return Err("a paused lockstep run differs from the undisturbed one".into());
        }
        _ => {}
    }
    Ok(())
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn faults_at_any_moment_end_cleanly_and_lose_nothing() {
    let runs = env_u64("FORMATION_CHAOS_RUNS", 52);
    let first = env_u64("FORMATION_CHAOS_SEED", 1);
    let bases = [baseline(false), baseline(true)];
    let walls = [bases[0].wall, bases[1].wall];
    let mut failures = Vec::new();
    for seed in first..first + runs {
        let case = Case::draw(seed, walls);
        let base = &bases[usize::from(case.realtime)];
        let deadline = case.at + base.wall * 2 + Duration::from_secs(5);
        let o = perform(&case, deadline);
        if let Err(why) = check(&case, &o, base) {
            eprintln!(
                "chaos seed {seed} failed (FORMATION_CHAOS_SEED={seed} FORMATION_CHAOS_RUNS=1): {case:?}: {why}"
            );
            failures.push(seed);
        }
    }
    assert!(failures.is_empty(), "chaos seeds failed: {failures:?}");
}
