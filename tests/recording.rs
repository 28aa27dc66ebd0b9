//! `run.mcap`: read by an independent reader (Python's `mcap` package), deterministic in
//! lockstep apart from its provenance, and replayed by `group_proc replay`.

use integration::{group_proc, python_with_mcap, temp_dir};
use std::path::Path;
use std::process::Output;

/// Runs `group_proc run` with `args` and `--out dir`, expecting success.
fn record(dir: &Path, args: &[&str]) {
    let out = group_proc()
        .args(["run", "--json", "--progress", "off", "--out"])
        .arg(dir)
        .args(args)
        .output()
        .expect("run group_proc");
    integration::succeeded(&out);
}

fn replay(file: &Path) -> Output {
    group_proc()
        .arg("replay")
        .arg(file)
        .output()
        .expect("run group_proc replay")
}

/// paper-circle with robot 2 killed at 1 s and restarted at 2 s.
fn faulty_scenario(dir: &Path) -> String {
    let extra = "[[events]]\nkind = \"kill\"\nt_s = 1.0\nrobot = 2\n\n\
                 [[events]]\nkind = \"restart\"\nt_s = 2.0\nrobot = 2\n";
    integration::scenario_file(dir, "paper-circle", "short-kill", extra)
        .display()
        .to_string()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A multi-process lockstep run with a kill and a restart (so /events has events),
/// checked by `tests/python/check_mcap.py`: summary section and indexes, the channel and
/// schema list, one pose message per tick per robot, poses equal to timeseries.csv.
#[test]
fn run_mcap_is_read_by_the_python_mcap_package_and_its_poses_equal_the_csv() {
    let dir = temp_dir("mcap-python");
    let scenario = faulty_scenario(&dir);
    record(&dir, &["--scenario", &scenario, "--until-s", "3"]);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_mcap.py");
    let out = std::process::Command::new(python_with_mcap())
        .arg(&script)
        .arg(&dir)
        .output()
        .expect("run the checker");
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    let last = stdout.lines().last().unwrap_or_default();
    let passed: u32 = last
        .strip_suffix(" passed, 0 failed")
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no closing count: {stdout}"));
    assert!(passed >= 20, "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two lockstep runs of one scenario record the same messages, metadata and scenario;
/// only the provenance's start time (and summary.json's wall time) differ.
#[test]
fn lockstep_recordings_differ_only_in_their_provenance() {
    let (a, b) = (temp_dir("mcap-det-a"), temp_dir("mcap-det-b"));
    for d in [&a, &b] {
        record(
            d,
            &["--scenario", "paper-lab", "--until-s", "6", "--in-process"],
        );
    }
    let ra = group_proc::recording::replay::read(&a.join("run.mcap")).expect("read a");
    let rb = group_proc::recording::replay::read(&b.join("run.mcap")).expect("read b");
    assert!(ra.messages.len() > 1000, "{}", ra.messages.len());
    assert!(ra.messages == rb.messages, "the messages differ");
    assert_eq!(ra.scenario_toml, rb.scenario_toml);
    assert_eq!(ra.metadata["run"], rb.metadata["run"]);
    let (pa, pb) = (&ra.metadata["provenance"], &rb.metadata["provenance"]);
    let differing: Vec<&String> = pa.keys().filter(|k| pa[*k] != pb[*k]).collect();
    assert!(
        differing
            .iter()
            .all(|k| ["start_time_utc", "command_line"].contains(&k.as_str())),
        "{differing:?}"
    );
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A multi-process lockstep recording with faults is reproduced bit for bit by the
/// in-process re-run (exit 0).
#[test]
fn replay_reproduces_a_lockstep_recording_bit_for_bit() {
    let dir = temp_dir("mcap-replay");
    let scenario = faulty_scenario(&dir);
    record(&dir, &["--scenario", &scenario, "--until-s", "3"]);
    let out = replay(&dir.join("run.mcap"));
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}{}", text(&out.stderr));
    assert!(
        stdout.contains("every recorded state is reproduced bit for bit"),
        "{stdout}"
    );
    assert!(stdout.contains("300 ticks re-run"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording whose bytes were altered anywhere — in a chunk, in the embedded scenario,
/// in the summary section — or that was cut short is refused with the reason, exit 2.
#[test]
fn replay_refuses_an_altered_recording_with_the_reason() {
    let dir = temp_dir("mcap-altered");
    record(
        &dir,
        &[
            "--scenario",
            "paper-circle",
            "--until-s",
            "2",
            "--in-process",
        ],
    );
    let good = std::fs::read(dir.join("run.mcap")).expect("read run.mcap");
    let find = |needle: &[u8]| {
        good.windows(needle.len())
            .position(|w| w == needle)
            .expect("needle in the file")
    };
    let scenario_at = find(b"[[robots]]");
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("a byte in the middle", {
            let mut b = good.clone();
            b[good.len() / 2] ^= 0x10;
            b
        }),
        ("a byte of the embedded scenario", {
            let mut b = good.clone();
            b[scenario_at] ^= 0x01;
            b
        }),
        ("a byte of the summary section", {
            let mut b = good.clone();
            b[good.len() - 100] ^= 0x01;
            b
        }),
        ("the file cut short", good[..good.len() * 2 / 3].to_vec()),
    ];
    for (what, bytes) in cases {
        let bad = dir.join("bad.mcap");
        std::fs::write(&bad, bytes).expect("write");
        let out = replay(&bad);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{what}: {stderr}");
        assert!(stderr.contains("refused:"), "{what}: {stderr}");
        assert!(
            stderr.contains("CRC") || stderr.contains("truncated"),
            "{what}: {stderr}"
        );
        assert!(out.stdout.is_empty(), "{what}");
    }
    // and the original still replays
    assert_eq!(replay(&dir.join("run.mcap")).status.code(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording rewritten with one robot pose nudged by 1e-9 m — every CRC valid, so it
/// is not refused — is not reproduced: replay exits 1 and names that message.
#[test]
fn replay_names_the_first_recorded_state_it_does_not_reproduce() {
    let dir = temp_dir("mcap-changed");
    record(
        &dir,
        &[
            "--scenario",
            "paper-circle",
            "--until-s",
            "1",
            "--in-process",
        ],
    );
    let original = dir.join("run.mcap");
    let bytes = std::fs::read(&original).expect("read run.mcap");
    let recording = group_proc::recording::replay::read(&original).expect("a good recording");
    let changed = dir.join("changed.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&changed).expect("create"));
    let mut w = mcap::Writer::new(file).expect("writer");
    for (name, metadata) in &recording.metadata {
        w.write_metadata(&mcap::records::Metadata {
            name: name.clone(),
            metadata: metadata.clone(),
        })
        .expect("metadata");
    }
    w.attach(&mcap::Attachment {
        log_time: 0,
        create_time: 0,
        name: "scenario.toml".to_owned(),
        media_type: "application/toml".to_owned(),
        data: recording.scenario_toml.as_bytes().into(),
    })
    .expect("attachment");
    let target = 50 * 10_000_000; // tick 50, t = 0.5 s
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let mut m = m.expect("message");
        if m.channel.topic == "/robot2/pose" && m.log_time == target {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON");
            let x = v["pose"]["position"]["x"].as_f64().expect("x");
            v["pose"]["position"]["x"] = serde_json::json!(x + 1e-9);
            m.data = serde_json::to_vec(&v).expect("JSON").into();
        }
        w.write(&m).expect("write");
    }
    w.finish().expect("finish");
    drop(w);
    let out = replay(&changed);
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}{}", text(&out.stderr));
    assert!(stdout.contains("NOT reproduced bit for bit"), "{stdout}");
    assert!(
        stdout.contains("first difference: /robot2/pose at t = 0.5 s differs"),
        "{stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
