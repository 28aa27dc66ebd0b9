//! The benchmark is not a test; this only checks that a minimal one runs and that its
//! JSON has every field and row, the floor rows included — the lockstep floor per group
//! size and the real-time floor (`group_proc bench --json`).

use integration::{group_proc, summary};

#[test]
fn a_minimal_bench_runs_and_reports_every_field() {
    let out = group_proc()
        .args([
            "bench",
            "--quick",
            "--json",
            "--robots",
            "3",
            "--samples",
            "200",
        ])
        .args(["--lockstep-s", "0.3", "--rounds", "2"])
        // real time with 3 robots, not 32: beside the other tests, 33 processes in real
        // time starve them
        .args(["--realtime-s", "3", "--realtime-robots", "3"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let b = summary(&out.stdout);
    assert!(b["machine"].as_str().is_some_and(|m| !m.is_empty()));
    assert!(b["wall_time_s"].as_f64().unwrap() > 0.0);
    assert!(b["cpu_time_s"].as_f64().unwrap() > 0.0);
    let results = b["results"].as_array().unwrap();
    // 4 transports (iceoryx2 woken by the run's words, and by its own events) × 3 wait
    // strategies + the in-process floor
    assert_eq!(results.len(), 13);
    for transport in ["iceoryx2", "iceoryx2-events", "udp", "uds", "in-process"] {
        assert!(
            results.iter().any(|r| r["transport"] == transport),
            "{transport}"
        );
    }
    for r in results {
        assert_eq!(r["robots"], 3);
        assert!(["block", "spin-then-block", "poll"].contains(&r["wait"].as_str().unwrap()));
        for series in ["one_way_us", "cycle_us"] {
            for p in ["p50", "p90", "p99", "p999", "max"] {
                let v = r[series][p]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{series}.{p} in {r}"));
                assert!(v >= 0.0 && v.is_finite());
            }
            assert!(r[series]["p50"].as_f64() <= r[series]["max"].as_f64());
        }
        let (lockstep, of_floor) = (&r["lockstep_ticks_per_s"], &r["lockstep_of_floor"]);
        match r["transport"].as_str().unwrap() {
            "iceoryx2" | "in-process" => {
                assert!(lockstep.as_f64().unwrap() > 0.0, "{r}");
                let of_floor = of_floor.as_f64().unwrap();
                assert!(of_floor > 0.0, "{r}");
                // the median of the two rounds' fractions lies within their spread
                let range = &r["lockstep_of_floor_range"];
                let (lo, hi) = (range[0].as_f64().unwrap(), range[1].as_f64().unwrap());
                assert!(lo <= of_floor && of_floor <= hi, "{r}");
            }
            _ => assert!(
                lockstep.is_null() && of_floor.is_null() && r["lockstep_of_floor_range"].is_null(),
                "{r}"
            ),
        }
    }
    // one floor row for N = 3 (paper-circle's N too), at least 100 barrier ticks
    let floor = b["floor"].as_array().unwrap();
    assert_eq!(floor.len(), 1, "{floor:?}");
    assert_eq!(floor[0]["robots"], 3);
    assert!(floor[0]["ticks"].as_u64().unwrap() >= 100);
    assert!(floor[0]["ticks_per_s"].as_f64().unwrap() > 0.0);
    assert!(floor[0]["tick_us"]["p50"].as_f64() <= floor[0]["tick_us"]["max"].as_f64());
    // a floor run per round, and the row is one of them (the median of two: the lower)
    let rounds: Vec<f64> = floor[0]["rounds_ticks_per_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_f64().unwrap())
        .collect();
    assert_eq!(rounds.len(), 2, "{floor:?}");
    let lower = rounds.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(floor[0]["ticks_per_s"].as_f64().unwrap(), lower);
    // the real-time rows (block and spin-then-block) and their floor, of 3 robots
    let rt = b["realtime_cost"].as_array().unwrap();
    assert_eq!(rt.len(), 2, "{rt:?}");
    let f = &b["realtime_floor"];
    assert_eq!(f["robots"], 3, "{f}");
    assert_eq!(f["rate_hz"].as_f64(), Some(100.0), "{f}");
    let floor_cpu = f["cpu_over_wall"].as_f64().unwrap();
    assert!(floor_cpu > 0.0 && floor_cpu <= 2.0, "{f}");
    for c in rt {
        assert_eq!(c["robots"], 3, "{c}");
        assert!(c["cpu_over_wall"].as_f64().unwrap() > 0.0, "{c}");
        // the fraction of the floor is the steady CPU over the floor's
        let (steady, of) = (
            c["steady_cpu_over_wall"].as_f64(),
            c["steady_of_floor"].as_f64(),
        );
        let (steady, of) = (steady.unwrap(), of.unwrap());
        assert!(
            (of - steady / floor_cpu).abs() <= 1e-9 * of.abs().max(1.0),
            "{c}"
        );
    }
    assert!(b["default_wait"].as_array().unwrap().len() == 2);
    assert!(b["default_wait_of_floor"].as_array().unwrap().len() == 2);
    assert!(b["default_wait_of_floor_range"].as_array().unwrap().len() == 2);
}
