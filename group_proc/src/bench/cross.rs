//! `bench --cross-host`: the runtime across two hosts through the Zenoh bridges, next to
//! the same run on one host.
//!
//! The two hosts are two network namespaces joined by a veth pair when this process
//! may make them (root, iproute2), else two iceoryx2 domains on the loopback interface
//! (the report says which). Both share this machine's clock, so a frame's one-way time
//! from one bridge to the other is read from the stamps; the closed-loop cycle is timed
//! by the plant's host's bridge from a state it sends to the command that comes back.
//! The bridges' CPU is read from /proc: idle (both bridges up, nothing to forward) and
//! under paper-lab at 100 Hz.

use super::BenchError;
use crate::hosts::netns::Netns;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A one-way or cycle latency, µs.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct P50P99 {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
}

/// The cross-host benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct CrossHostReport {
    /// `network namespaces (veth)` or `loopback`.
    pub hosts: String,
    /// Seconds of each real-time run.
    pub run_s: f64,
    /// Same host, iceoryx2: the plant's closed-loop cycle (state published → the
    /// robot's command sent), paper-lab at 100 Hz.
    pub same_host_cycle_us: P50P99,
    /// Across hosts, the same figure (robots on both hosts).
    pub cross_host_plant_cycle_us: P50P99,
    /// Across hosts: a peer message, bridge a → bridge b.
    pub oneway_a_to_b_us: P50P99,
    /// … bridge b → bridge a.
    pub oneway_b_to_a_us: P50P99,
    /// Across hosts: a state out of bridge a → robot 3's command back at bridge a.
    pub bridge_cycle_us: P50P99,
    /// CPU of bridge a and bridge b, idle, as a fraction of one core.
    pub bridge_cpu_idle: [f64; 2],
    /// … under paper-lab at 100 Hz (the steady part of the run).
    pub bridge_cpu_100hz: [f64; 2],
    /// Across hosts: max |e_dij|, mm (to show the run was a good one).
    pub distance_error_max_mm: f64,
    /// Across hosts: deadline misses.
    pub deadline_misses: u64,
}

/// CPU time of process `pid` so far, s (0 when it is gone).
fn cpu_s(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    let Some(close) = stat.rfind(')') else {
        return 0.0;
    };
    let f: Vec<&str> = stat[close + 2..].split_whitespace().collect();
    let t = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (t(11) + t(12)) / 100.0 // USER_HZ
}

/// The live child of `parent` whose command line has `bridge`.
fn bridge_of(parent: u32) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_string_lossy().parse().ok()?;
        let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
        let close = stat.rfind(')')?;
        let ppid: u32 = stat[close + 2..].split_whitespace().nth(1)?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        let is_bridge = cmd.split(|&b| b == 0).any(|a| a == b"bridge");
        (ppid == parent && is_bridge).then_some(pid)
    })
}

/// CPU over wall of `pids` between now and `window` later.
fn cpu_over(pids: [u32; 2], window: Duration) -> [f64; 2] {
    let t0 = Instant::now();
    let c0 = pids.map(cpu_s);
    std::thread::sleep(window);
    let wall = t0.elapsed().as_secs_f64();
    let c1 = pids.map(cpu_s);
    [(c1[0] - c0[0]) / wall, (c1[1] - c0[1]) / wall]
}

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(Some(_))) {
            return;
        }
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.0.id() as i32),
            nix::sys::signal::Signal::SIGINT,
        );
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline && matches!(self.0.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn p(v: &serde_json::Value, p50: &str, p99: &str) -> P50P99 {
    P50P99 {
        p50: v[p50].as_f64().unwrap_or(0.0),
        p99: v[p99].as_f64().unwrap_or(0.0),
    }
}

/// Runs the cross-host benchmark: real-time runs of `run_s` seconds.
///
/// Long on purpose: it is the measurement protocol, read top to bottom — set up the
/// two hosts, one-host run, two-host run with the bridges' CPU sampled in its steady
/// part, idle bridges — and each step's figures feed the next step's report fields;
/// split, the order of the protocol would be spread over functions that only make
/// sense in this order.
pub fn run(run_s: f64, mut progress: impl FnMut(&str)) -> Result<CrossHostReport, BenchError> {
    let err = |e: String| BenchError::Peer(e);
    let exe = std::env::current_exe().map_err(|e| err(e.to_string()))?;
    let dir = std::env::temp_dir().join(format!("formation-bench-cross-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| err(e.to_string()))?;
    let ns = Netns::create().ok();
    let (hosts, addrs) = match &ns {
        Some(n) => ("network namespaces (veth)", [n.addrs[0], n.addrs[1]]),
        None => ("loopback", ["127.0.0.1", "127.0.0.1"]),
    };
    let ports = if ns.is_some() {
        [7447, 7447, 7446]
    } else {
        let free = || {
            std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .map(|a| a.port())
                .map_err(|e| err(e.to_string()))
        };
        [free()?, free()?, free()?]
    };
    let (a, b, agent_ep) = (
        format!("tcp/{}:{}", addrs[0], ports[0]),
        format!("tcp/{}:{}", addrs[1], ports[1]),
        format!("tcp/{}:{}", addrs[1], ports[2]),
    );
    let lab = crate::running::scenarios::load("paper-lab").map_err(|e| err(e.to_string()))?;
    let mut across = lab.clone();
    across.placement = Some(shared_types::placement::Placement {
        hosts: vec![
            shared_types::placement::Host {
                name: "a".into(),
                bridge: a,
                agent: None,
                robots: vec![1, 2],
            },
            shared_types::placement::Host {
                name: "b".into(),
                bridge: b,
                agent: Some(agent_ep.clone()),
                robots: vec![3],
            },
        ],
        lease_ms: 1000,
        agent_wait_s: 15.0,
    });
    let write = |name: &str, s: &shared_types::scenario::Scenario| -> Result<PathBuf, BenchError> {
        let path = dir.join(name);
        std::fs::write(&path, s.to_toml().map_err(|e| err(e.to_string()))?)
            .map_err(|e| err(e.to_string()))?;
        Ok(path)
    };
    let same_file = write("same.toml", &lab)?;
    let across_file = write("across.toml", &across)?;
    // the links as a run has them by default: mutual TLS, with certificates made here
    let certs = dir.join("certs");
    crate::hosts::certs::make(
        &certs,
        &crate::hosts::certs::Members {
            hosts: vec!["a".into(), "b".into()],
            viewers: vec![],
            supervisors: vec!["a".into()],
        },
        1,
    )
    .map_err(|e| err(e.to_string()))?;
    let certs_arg = certs.display().to_string();
    let in_ns = |k: usize| match &ns {
        Some(n) => n.command(k, &exe),
        None => Command::new(&exe),
    };
    let run_args = |file: &Path| -> Vec<String> {
        [
            "run",
            "--realtime",
            "--json",
            "--progress",
            "off",
            "--until-s",
            &run_s.to_string(),
            "--scenario",
            &file.display().to_string(),
            "--certs",
            &certs_arg,
        ]
        .map(String::from)
        .to_vec()
    };
    let summary = |out: std::process::Output| -> Result<serde_json::Value, BenchError> {
        if !out.status.success() {
            return Err(err(format!(
                "a benchmark run failed ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            )));
        }
        serde_json::from_slice(&out.stdout).map_err(|e| err(e.to_string()))
    };

    progress("paper-lab, real time, one host");
    let same = summary(
        in_ns(0)
            .args(run_args(&same_file))
            .stderr(Stdio::piped())
            .output()
            .map_err(|e| err(e.to_string()))?,
    )?;

    progress(&format!("paper-lab, real time, two hosts ({hosts})"));
    let agent = Killed(
        in_ns(1)
            .args(["host", "--name", "b", "--listen", &agent_ep])
            .args(["--certs", &certs_arg])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| err(e.to_string()))?,
    );
    let mut sup = Killed(
        in_ns(0)
            .args(run_args(&across_file))
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| err(e.to_string()))?,
    );
    // the bridges, once both are up; then the steady part of the run, to a second
    // before its end
    let started = Instant::now();
    let mut pids = None;
    while started.elapsed() < Duration::from_secs(10) {
        if let (Some(x), Some(y)) = (bridge_of(sup.0.id()), bridge_of(agent.0.id())) {
            pids = Some([x, y]);
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let pids = pids.ok_or_else(|| err("the bridges did not start".into()))?;
    std::thread::sleep(Duration::from_secs(2).saturating_sub(started.elapsed()));
    let window = Duration::from_secs_f64((run_s - 3.0).max(1.0));
    let busy = cpu_over(pids, window);
    let out = {
        use std::io::Read;
        let mut stdout = Vec::new();
        if let Some(mut o) = sup.0.stdout.take() {
            let _ = o.read_to_end(&mut stdout);
        }
        let status = sup.0.wait().map_err(|e| err(e.to_string()))?;
        std::process::Output {
            status,
            stdout,
            stderr: Vec::new(),
        }
    };
    let s = summary(out)?;
    let hosts_v = s["hosts"].as_array().cloned().unwrap_or_default();
    let host = |name: &str| {
        hosts_v
            .iter()
            .find(|h| h["name"] == name)
            .cloned()
            .unwrap_or_default()
    };
    let (ha, hb) = (host("a"), host("b"));

    progress("the bridges idle");
    let idle = idle_bridges(&across_file, &certs, &in_ns)?;
    drop(agent);

    let e_d = s["pairs"]
        .as_array()
        .map(|ps| {
            ps.iter()
                .filter_map(|p| p["distance_error_max_mm"].as_f64())
                .fold(0.0, |m: f64, v| m.max(v.abs()))
        })
        .unwrap_or(0.0);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(CrossHostReport {
        hosts: hosts.into(),
        run_s,
        same_host_cycle_us: p(&same["cycle_latency_us"], "p50", "p99"),
        cross_host_plant_cycle_us: p(&s["cycle_latency_us"], "p50", "p99"),
        oneway_a_to_b_us: p(&hb, "oneway_p50_us", "oneway_p99_us"),
        oneway_b_to_a_us: p(&ha, "oneway_p50_us", "oneway_p99_us"),
        bridge_cycle_us: p(&ha, "cycle_p50_us", "cycle_p99_us"),
        bridge_cpu_idle: idle,
        bridge_cpu_100hz: busy,
        distance_error_max_mm: e_d,
        deadline_misses: s["deadline_misses"].as_u64().unwrap_or(0),
    })
}

/// Both bridges of `scenario` started by hand, connected, with nothing to forward:
/// their CPU over 3 s.
fn idle_bridges(
    scenario: &Path,
    certs: &Path,
    in_ns: &dyn Fn(usize) -> Command,
) -> Result<[f64; 2], BenchError> {
    let err = |e: String| BenchError::Peer(e);
    let run = shared_types::services::RunPrefix::unique();
    let prefixes = (0..2)
        .map(|k| shared_types::placement::try_host_prefix(&run, k))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| err(e.to_string()))?;
    // the bridges read their run key next to the scenario
    let key_file = scenario
        .parent()
        .unwrap_or(Path::new("."))
        .join(crate::hosts::seal::KEY_FILE);
    let key = crate::hosts::seal::RunKey::generate().map_err(|e| err(e.to_string()))?;
    std::fs::write(&key_file, key.to_hex()).map_err(|e| err(e.to_string()))?;
    let mut bridges = Vec::new();
    for (k, (prefix, name)) in prefixes.iter().zip(["a", "b"]).enumerate() {
        let child = in_ns(k)
            .args(["bridge", "--scenario"])
            .arg(scenario)
            .args(["--prefix", prefix.as_str(), "--host", name, "--realtime"])
            .args(["--run", run.as_str()])
            .arg("--certs")
            .arg(certs)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| err(e.to_string()))?;
        bridges.push(Killed(child));
    }
    // let them connect, then measure
    std::thread::sleep(Duration::from_secs(1));
    let cpu = cpu_over(
        [bridges[0].0.id(), bridges[1].0.id()],
        Duration::from_secs(3),
    );
    drop(bridges);
    for prefix in &prefixes {
        shared_types::transport::remove_run_files(prefix);
    }
    Ok(cpu)
}

/// The report as a table (BENCHMARKS.md's cross-host table).
pub fn table(r: &CrossHostReport) -> String {
    let row = |what: &str, v: P50P99| format!("| {what} | {:.0} | {:.0} |\n", v.p50, v.p99);
    let mut out = format!(
        "hosts: {} · paper-lab, real time, 100 Hz, {} s per run\n\n| latency | p50 µs | p99 µs |\n|---|---:|---:|\n",
        r.hosts, r.run_s
    );
    out += &row(
        "one host: plant cycle (state → command)",
        r.same_host_cycle_us,
    );
    out += &row(
        "two hosts: plant cycle (robots on both)",
        r.cross_host_plant_cycle_us,
    );
    out += &row("two hosts: peer message, bridge a → b", r.oneway_a_to_b_us);
    out += &row("two hosts: peer message, bridge b → a", r.oneway_b_to_a_us);
    out += &row(
        "two hosts: state out → command back, at bridge a",
        r.bridge_cycle_us,
    );
    out += &format!(
        "\n| bridge CPU (share of one core) | host a | host b |\n|---|---:|---:|\n| idle | {:.3} | {:.3} |\n| paper-lab at 100 Hz | {:.3} | {:.3} |\n",
        r.bridge_cpu_idle[0], r.bridge_cpu_idle[1], r.bridge_cpu_100hz[0], r.bridge_cpu_100hz[1]
    );
    out += &format!(
        "\nacross hosts: max |e_d| {:.4} mm, {} deadline misses\n",
        r.distance_error_max_mm, r.deadline_misses
    );
    out
}
