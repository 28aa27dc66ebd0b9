//! The scenario format's tests: parsing, errors with line and column, validation.

use super::*;

const MINIMAL: &str = r#"
name = "t"
[trajectory]
kind = "line"
start_m = [0.0, 0.0]
heading_deg = 0.0
speed_mps = 0.1
length_m = 1.0
[[robots]]
id = 1
slot_m = [0.0, 0.0]
[[robots]]
id = 2
slot_m = [0.0, 0.5]
"#;

#[test]
fn a_minimal_scenario_takes_the_spec_defaults() {
    let s = Scenario::from_toml(MINIMAL, "t.toml").unwrap();
    assert_eq!(s.dt_s, 0.01);
    assert_eq!(s.ticks(), 1000);
    assert_eq!(s.gains, Gains::default());
    assert_eq!(s.links.delay_ticks, 1);
    assert_eq!(s.neighbours(1), vec![2]);
}

#[test]
fn a_syntax_error_names_line_and_column() {
    let bad = MINIMAL.replace("slot_m = [0.0, 0.5]", "slot_m = [0.0, \"left\"]");
    let e = Scenario::from_toml(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("bad.toml:14:"), "{e}");
    assert!(e.contains("expected f64"), "{e}");
    assert!(!e.contains('\n'), "{e}");
    // Inside a tagged table (trajectory, events) serde reports the table's position.
    let bad = MINIMAL.replace("speed_mps = 0.1", "speed_mps = \"fast\"");
    let e = Scenario::from_toml(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("bad.toml:3:1:"), "{e}");
}

#[test]
fn unknown_fields_are_refused() {
    let bad = MINIMAL.replace("name = \"t\"", "name = \"t\"\nspeeed = 3");
    let e = Scenario::from_toml(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("speeed"), "{e}");
    let bad = MINIMAL.replace("length_m = 1.0", "length_m = 1.0\nwidth = 2");
    let e = Scenario::from_toml(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("width"), "{e}");
}

#[test]
fn every_bad_value_is_reported() {
    let bad = MINIMAL
        .replace("id = 2", "id = 1")
        .replace("length_m = 1.0", "length_m = -1.0");
    let Err(ScenarioError::Invalid { problems, .. }) = Scenario::from_toml(&bad, "b") else {
        panic!("expected an invalid scenario");
    };
    assert_eq!(problems.len(), 3, "{problems:?}");
    assert!(problems.iter().any(|p| p.contains("duration_s")));
    assert!(problems.iter().any(|p| p.contains("length_m")));
    assert!(problems.iter().any(|p| p.contains("appears twice")));
}

#[test]
fn gains_are_bounded_by_the_tick_and_the_neighbours() {
    let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
    s.gains.gamma = 100.0;
    assert!(s.validate().is_empty(), "γ·dt = 1 is the bound itself");
    s.gains.gamma = 100.5;
    assert!(s.validate().iter().any(|p| p.contains("gains.gamma ≤ 100")));
    s.gains.gamma = 2.0;
    // a complete graph of 64 at the default κ_s: 2 × 0.01 × 63 > 1
    let text = MINIMAL.split("[[robots]]").next().unwrap().to_owned()
        + "[formation]\nkind = \"grid\"\ncount = 64\n";
    let big = Scenario::from_toml(&text, "big").unwrap_err().to_string();
    assert!(big.contains("sync.kappa_s ≤ 1.5873"), "{big}");
    assert!(big.contains("gains.k_ij ≤ 1.5857"), "{big}");
    // the bounds scale with the tick
    s.dt_s = 0.001;
    s.gains.gamma = 1000.0;
    assert!(s.validate().is_empty(), "{:?}", s.validate());
}

#[test]
fn adaptation_is_resolved_per_robot_over_the_scenarios_gains() {
    let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
    assert_eq!(s.adaptation_of(1), None, "off by default");
    s.gains.adaptation = true;
    s.gains.adaptation_leak = 0.5;
    s.robots[1].adaptation_gain = Some([1.0, 2.0, 3.0, 4.0]);
    assert_eq!(
        s.adaptation_of(1),
        Some(AdaptationGains {
            gain: ADAPTATION_GAIN,
            leak: 0.5
        })
    );
    assert_eq!(s.adaptation_of(2).unwrap().gain, [1.0, 2.0, 3.0, 4.0]);
    s.robots[0].adaptation = Some(false);
    assert_eq!(s.adaptation_of(1), None, "a robot may switch it off");
    let back = Scenario::from_toml(&s.to_toml().unwrap(), "back").unwrap();
    assert_eq!(back, s);
}

#[test]
fn bad_adaptation_gains_are_refused_per_robot_with_the_bound() {
    let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
    s.robots[1].adaptation_leak = Some(-1.0);
    s.gains.adaptation_gain = [f64::INFINITY, 0.0, 0.0, 0.0];
    let p = s.validate();
    assert!(
        p.iter()
            .any(|p| p.starts_with("gains.adaptation_gain = [inf, 0.0, 0.0, 0.0]")),
        "{p:?}"
    );
    assert!(
        p.iter()
            .any(|p| p.starts_with("robot 2: adaptation_leak = -1: λ must be within")),
        "{p:?}"
    );
    s.gains.adaptation_gain = [0.0, 0.0, 200.0, 30.0];
    s.robots[1].adaptation_leak = Some(1.0);
    assert!(s
        .validate()
        .iter()
        .any(|p| p.contains("robot 2: adaptation_gain × adaptation_leak × dt_s = 2: must be ≤ 1")));
    s.robots[1].adaptation_leak = Some(0.5);
    assert!(s.validate().is_empty(), "{:?}", s.validate());
}

#[test]
fn a_formation_count_beyond_the_limit_is_refused_not_cut() {
    let text = MINIMAL.split("[[robots]]").next().unwrap().to_owned()
        + "[formation]\nkind = \"ring\"\ncount = 65\n";
    let e = Scenario::from_toml(&text, "t").unwrap_err().to_string();
    assert!(
        e.contains("formation.count = 65: a group has 1..=64"),
        "{e}"
    );
}

#[test]
fn writing_and_reading_back_is_exact() {
    let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
    s.gains.gamma = 0.1 + 0.2;
    s.base.w_max_radps = std::f64::consts::PI;
    let text = s.to_toml().unwrap();
    let back = Scenario::from_toml(&text, "back").unwrap();
    assert_eq!(back, s);
    assert_eq!(back.gains.gamma.to_bits(), (0.1f64 + 0.2).to_bits());
}

#[test]
fn generated_formations_number_their_slots_as_spec_says() {
    let f = |kind| Formation {
        kind,
        spacing_m: 1.0,
        radius_m: 2.0,
        count: None,
    };
    let line: Vec<_> = (0..5).map(|k| f(FormationKind::Line).slot(k, 5)).collect();
    assert_eq!(
        line,
        [[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 2.0], [0.0, -2.0]]
    );
    let column: Vec<_> = (0..3)
        .map(|k| f(FormationKind::Column).slot(k, 3))
        .collect();
    assert_eq!(column, [[0.0, 0.0], [-1.0, 0.0], [-2.0, 0.0]]);
    let wedge: Vec<_> = (0..5).map(|k| f(FormationKind::Wedge).slot(k, 5)).collect();
    assert_eq!(
        wedge,
        [
            [0.0, 0.0],
            [-1.0, 1.0],
            [-1.0, -1.0],
            [-2.0, 2.0],
            [-2.0, -2.0]
        ]
    );
    let grid: Vec<_> = (0..5).map(|k| f(FormationKind::Grid).slot(k, 5)).collect();
    assert_eq!(
        grid,
        [
            [0.0, 1.0],
            [0.0, 0.0],
            [0.0, -1.0],
            [-1.0, 1.0],
            [-1.0, 0.0]
        ]
    );
    let ring = f(FormationKind::Ring);
    assert_eq!(ring.slot(0, 4), [2.0, 0.0]);
    let q = ring.slot(1, 4);
    assert!(
        q[0].abs() < 1e-12 && (q[1] - 2.0).abs() < 1e-12,
        "counter-clockwise: {q:?}"
    );
}

#[test]
fn a_formation_with_a_count_makes_the_robots() {
    let text = MINIMAL.split("[[robots]]").next().unwrap().to_owned()
        + "[formation]\nkind = \"ring\"\nradius_m = 1.5\ncount = 16\n";
    let s = Scenario::from_toml(&text, "ring").unwrap();
    assert_eq!(s.robot_ids(), (1..=16).collect::<Vec<_>>());
    assert_eq!(s.slot(1), [1.5, 0.0]);
    // written back, the slots are explicit and the robots are not made twice
    let back = Scenario::from_toml(&s.to_toml().unwrap(), "back").unwrap();
    assert_eq!(back, s);
}

#[test]
fn link_overrides_change_one_direction_only() {
    let text = MINIMAL.to_owned() + "[[link]]\nfrom = 1\nto = 2\ndelay_ticks = 7\nloss = 0.5\n";
    let s = Scenario::from_toml(&text, "links").unwrap();
    assert_eq!(s.link_model(1, 2).delay_ticks, 7);
    assert_eq!(s.link_model(1, 2).loss, 0.5);
    assert_eq!(s.link_model(2, 1).delay_ticks, 1);
    let bad = MINIMAL.to_owned() + "[[link]]\nfrom = 1\nto = 9\n";
    assert!(Scenario::from_toml(&bad, "bad")
        .unwrap_err()
        .to_string()
        .contains("link 1 → 9"));
}

#[test]
fn topologies_follow_robot_ids() {
    let mut s = Scenario::from_toml(MINIMAL, "t").unwrap();
    for id in 3..=5 {
        s.robots.push(RobotSpec {
            id,
            slot_m: Some([id as f64, 0.0]),
            initial: None,
            base: None,
            clock_offset_s: 0.0,
            clock_drift_ppm: 0.0,
            adaptation: None,
            adaptation_gain: None,
            adaptation_leak: None,
        });
    }
    s.topology = Topology::Ring;
    assert_eq!(s.neighbours(1), vec![2, 5]);
    assert_eq!(s.neighbours(3), vec![2, 4]);
    s.topology = Topology::Chain;
    assert_eq!(s.neighbours(5), vec![4]);
    s.topology = Topology::Star;
    assert_eq!(s.neighbours(1), vec![2, 3, 4, 5]);
    assert_eq!(s.neighbours(4), vec![1]);
    s.topology = Topology::Edges;
    s.edges = vec![[1, 3], [3, 2], [4, 5]];
    assert_eq!(s.neighbours(3), vec![1, 2]);
    assert!(!s.connected());
    assert!(s.validate().iter().any(|p| p.contains("not connected")));
    s.edges.push([2, 4]);
    assert!(s.connected());
    assert!(s.validate().is_empty(), "{:?}", s.validate());
}
