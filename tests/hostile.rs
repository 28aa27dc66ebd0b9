//! Hostile input: mutated scenario files and random bytes never panic the parser, the
//! validator or the runtime; malformed messages injected into a live run are refused,
//! counted, and change nothing.

use group_proc::running::scenarios::{self, EMBEDDED};
use integration::{arg_of, children_of, group_proc, summary, temp_dir, Progress};
use proptest::prelude::*;
use shared_types::messages::{PeerEntry, PeerHeader, PeerMessage, VelocityCommand};
use shared_types::scenario::Scenario;
use shared_types::services::{self, RunPrefix};
use shared_types::transport::{self, Qos, Transport, WhenFull};
use std::process::Stdio;
use std::time::Duration;

/// Parses, validates, resolves and runs a few ticks in process: whatever the text, this
/// returns normally, and a refusal always says why.
fn take(text: &str) {
    match Scenario::from_toml(text, "fuzz.toml") {
        Err(e) => assert!(
            !e.to_string().trim().is_empty(),
            "an error without a message"
        ),
        Ok(s) => {
            assert!(s.validate().is_empty());
            let s = scenarios::resolve(s);
            let mut sink = integration::Capture::default();
            let _ = group_proc::running::engine::run(&s, Some(s.ticks().min(30)), &mut sink);
        }
    }
}

/// Ways to damage a scenario file.
#[derive(Debug, Clone)]
enum Damage {
    DropLine(usize),
    DuplicateLine(usize),
    ReplaceNumber(usize, String),
    Truncate(usize),
    Insert(usize, char),
    ReplaceValue(usize, String),
}

fn damage() -> impl Strategy<Value = Damage> {
    let number = prop_oneof![
        Just("nan".to_owned()),
        Just("inf".to_owned()),
        Just("-inf".to_owned()),
        Just("1e308".to_owned()),
        Just("-1e308".to_owned()),
        Just("0".to_owned()),
        Just("-0.0".to_owned()),
        Just("18446744073709551615".to_owned()),
        Just("-1".to_owned()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
        (0u32..100).prop_map(|v| v.to_string()),
    ];
    let value = prop_oneof![
        Just("\"\"".to_owned()),
        Just("[]".to_owned()),
        Just("{}".to_owned()),
        Just("true".to_owned()),
        Just("\"ring\"".to_owned()),
        Just("[[1, 2], [2, 99]]".to_owned()),
        Just("[1.0]".to_owned()),
        "[a-z\\-]{0,12}".prop_map(|s| format!("\"{s}\"")),
    ];
    prop_oneof![
        any::<usize>().prop_map(Damage::DropLine),
        any::<usize>().prop_map(Damage::DuplicateLine),
        (any::<usize>(), number).prop_map(|(i, n)| Damage::ReplaceNumber(i, n)),
        any::<usize>().prop_map(Damage::Truncate),
        (any::<usize>(), any::<char>()).prop_map(|(i, c)| Damage::Insert(i, c)),
        (any::<usize>(), value).prop_map(|(i, v)| Damage::ReplaceValue(i, v)),
    ]
}

fn apply(text: &str, d: &Damage) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    if lines.is_empty() {
        return String::new();
    }
    let n = lines.len();
    match d {
        Damage::DropLine(i) => {
            lines.remove(i % n);
        }
        Damage::DuplicateLine(i) => {
            let l = lines[i % n].clone();
            lines.insert(i % n, l);
        }
        Damage::ReplaceNumber(i, v) | Damage::ReplaceValue(i, v) => {
            // the value of the i-th `key = value` line
            let assignments: Vec<usize> = (0..lines.len())
                .filter(|&k| lines[k].contains(" = "))
                .collect();
            if let Some(&k) = assignments.get(i % assignments.len().max(1)) {
                let key = lines[k].split(" = ").next().unwrap_or("").to_owned();
                lines[k] = format!("{key} = {v}");
            }
        }
        Damage::Truncate(i) => {
            let joined = lines.join("\n");
            let mut cut = i % (joined.len() + 1);
            while !joined.is_char_boundary(cut) {
                cut -= 1;
            }
            return joined[..cut].to_owned();
        }
        Damage::Insert(i, c) => {
            let joined = lines.join("\n");
            let mut at = i % (joined.len() + 1);
            while !joined.is_char_boundary(at) {
                at -= 1;
            }
            return format!("{}{c}{}", &joined[..at], &joined[at..]);
        }
    }
    lines.join("\n")
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 2000,
        // the cases that failed once run first, every time: tests/hostile.proptest-regressions
        failure_persistence: Some(Box::new(
            proptest::test_runner::FileFailurePersistence::WithSource("proptest-regressions"),
        )),
        ..ProptestConfig::default()
    })]

    #[test]
    fn mutated_scenarios_never_panic(
        which in 0..EMBEDDED.len(),
        damages in proptest::collection::vec(damage(), 1..4),
    ) {
        let mut text = EMBEDDED[which].text.to_owned();
        for d in &damages {
            text = apply(&text, d);
        }
        take(&text);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        take(&String::from_utf8_lossy(&bytes));
    }
}

fn run_args(dir: &std::path::Path) -> Vec<String> {
    [
        "run",
        "--json",
        "--progress",
        "lines",
        "--until-s",
        "150",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([dir.display().to_string()])
    .collect()
}

/// Malformed messages published into a live run's services (after its first reported
/// tick) are refused and counted, and the run is byte for byte the run without them:
/// buffers are per publisher, so injected samples cannot push real ones out.
#[test]
fn injected_malformed_messages_are_counted_and_change_nothing() {
    let (clean, dirty) = (temp_dir("inject-clean"), temp_dir("inject-dirty"));
    let out = group_proc().args(run_args(&clean)).output().unwrap();
    assert!(out.status.success());
    assert_eq!(summary(&out.stdout)["rejected_messages"], 0);

    let mut child = group_proc()
        .args(run_args(&dirty))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut progress = Progress::new(child.stderr.take().unwrap());
    progress.wait_for_tick(1, Duration::from_secs(60));
    let plant = children_of(child.id())
        .into_iter()
        .find(|(_, c)| c == "plant_proc")
        .expect("plant_proc running")
        .0;
    let prefix = RunPrefix::new(&arg_of(plant, "--prefix").unwrap()).unwrap();
    // the supervisor removes the run's files when it is done, the injector's too
    transport::quiet_logs();
    let t = Transport::join(&prefix, "injector", false).unwrap();
    // paper-circle: a complete graph of three, two neighbours each
    let peer = t
        .sliced_publisher::<PeerHeader, PeerEntry>(
            &services::peer(&prefix, 1),
            Qos::peer(2),
            4,
            WhenFull::Wait,
        )
        .unwrap();
    let cmd = t
        .publisher::<VelocityCommand>(&services::cmd(&prefix, 1), Qos::CMD)
        .unwrap();
    // five bad peer messages "from robot 1" (robots 2 and 3 both receive them): a NaN,
    // an infinity, a tick to come, a slice longer than its header counts, an echo
    // about no robot …
    let mut nan = PeerMessage::empty(1);
    nan.header.xi[0] = f64::NAN;
    let mut inf = PeerMessage::empty(1);
    inf.header.e[1] = f64::INFINITY;
    let mut future = PeerMessage::empty(1);
    future.header.tick = u64::MAX / 2;
    let mut long = PeerMessage::empty(1);
    long.entries = vec![PeerEntry::default(); 3];
    long.header.echoes = 2;
    let mut stranger = PeerMessage::empty(1);
    stranger.entries = vec![PeerEntry::default()];
    stranger.header.echoes = 1;
    for m in [nan, inf, future, long, stranger] {
        peer.send_peer(&m.view()).unwrap();
    }
    // … and three bad commands on robot 1's command service
    let bad = VelocityCommand {
        tick: 0,
        robot: 1,
        flags: 0,
        u_v: f64::NAN,
        u_w: 0.0,
        sent_ns: 0,
    };
    let stranger = VelocityCommand {
        robot: 99,
        u_v: 0.1,
        ..bad
    };
    let late = VelocityCommand {
        tick: u64::MAX / 2,
        u_v: 0.1,
        ..bad
    };
    for c in [bad, stranger, late] {
        cmd.send(c).unwrap();
    }
    let output = child.wait_with_output().unwrap();
    drop((peer, cmd, t));
    assert!(output.status.success(), "{:?}", progress.rest());
    let s = summary(&output.stdout);
    assert_eq!(
        s["rejected_messages"],
        5 * 2 + 3,
        "every bad message counted, once per receiver"
    );
    let csv = |d: &std::path::Path| std::fs::read(d.join("timeseries.csv")).unwrap();
    assert!(
        csv(&clean) == csv(&dirty),
        "the injected messages changed the run"
    );
}

/// 16 robot processes + plant + supervisor (iceoryx2's node and port limits raised),
/// ring topology: the neighbouring pairs keep their distance within 5 mm.
#[test]
fn ring_16_runs_as_sixteen_robot_processes() {
    let out = group_proc()
        .args(["run", "--scenario", "ring-16", "--json", "--until-s", "40"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out.stdout);
    assert_eq!(s["robot_processes"], 16);
    assert_eq!(s["ticks"], 4000);
    let neighbouring: Vec<f64> = s["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| {
            let (i, j) = (p["i"].as_u64().unwrap(), p["j"].as_u64().unwrap());
            j - i == 1 || (i, j) == (1, 16)
        })
        .map(|p| p["distance_error_max_mm"].as_f64().unwrap())
        .collect();
    assert_eq!(neighbouring.len(), 16);
    for e in &neighbouring {
        assert!(*e < 5.0, "{neighbouring:?}");
    }
}

#[test]
fn every_shipped_scenario_parses_and_validates() {
    for e in EMBEDDED {
        let s = scenarios::load(e.name).unwrap_or_else(|err| panic!("{}: {err}", e.name));
        assert!(s.validate().is_empty(), "{}", e.name);
        let on_disk = std::fs::read_to_string(format!(
            "{}/../scenarios/{}.toml",
            env!("CARGO_MANIFEST_DIR"),
            e.name
        ))
        .unwrap();
        assert_eq!(on_disk, e.text, "{} is embedded as shipped", e.name);
    }
    let shipped = std::fs::read_dir(format!("{}/../scenarios", env!("CARGO_MANIFEST_DIR")))
        .unwrap()
        .count();
    assert_eq!(
        shipped,
        EMBEDDED.len(),
        "every file in scenarios/ is embedded"
    );
}
