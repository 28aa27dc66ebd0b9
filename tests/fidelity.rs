//! The in-process runs against the golden traces of an independent implementation of
//! the same model (`docs/model.md`; the traces are in `fixtures/golden/`).

use group_proc::running::scenarios;
use integration::capture;
use shared_types::scenario::ControlMode;

/// Largest position difference to the golden trace, m, and the tick where it occurs.
fn compare(scenario: &str, control: ControlMode, golden: &str) -> (f64, u64) {
    let mut s = scenarios::load(scenario).unwrap();
    s.control = control;
    let cap = capture(&s);
    let mut lines = golden.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let mut worst = (0.0f64, 0u64);
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let tick = v[0] as u64;
        let ours = &cap.plant[&tick];
        for id in 1..=ours.head.robots as usize {
            let r = &ours.records[id - 1];
            let dx = r.x - v[col(&format!("x{id}"))];
            let dy = r.y - v[col(&format!("y{id}"))];
            let d = dx.hypot(dy);
            if d > worst.0 {
                worst = (d, tick);
            }
        }
    }
    worst
}

macro_rules! golden {
    ($name:ident, $scenario:literal, $control:expr, $file:literal, $tol:expr) => {
        #[test]
        fn $name() {
            let (worst, tick) = compare(
                $scenario,
                $control,
                include_str!(concat!("fixtures/golden/", $file)),
            );
            eprintln!(
                "{}: largest position difference {worst:.3e} m at tick {tick}",
                $file
            );
            assert!(worst <= $tol, "{}: {worst:e} m at tick {tick}", $file);
        }
    };
}

golden!(
    paper_circle_full_matches_the_golden_trace,
    "paper-circle",
    ControlMode::Full,
    "paper-circle--full.csv",
    1e-6
);
golden!(
    paper_circle_tracking_only_matches_the_golden_trace,
    "paper-circle",
    ControlMode::TrackingOnly,
    "paper-circle--tracking-only.csv",
    1e-6
);
golden!(
    paper_circle_feedforward_matches_the_golden_trace,
    "paper-circle",
    ControlMode::Feedforward,
    "paper-circle--feedforward.csv",
    1e-6
);
golden!(
    saturation_full_matches_the_golden_trace,
    "saturation",
    ControlMode::Full,
    "saturation--full.csv",
    1e-6
);
golden!(
    saturation_tracking_only_matches_the_golden_trace,
    "saturation",
    ControlMode::TrackingOnly,
    "saturation--tracking-only.csv",
    1e-6
);
