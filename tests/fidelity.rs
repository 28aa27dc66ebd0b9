//! The in-process runs against the golden traces of an independent implementation of
//! SPEC (`fixtures/golden/`, copied from the project's shared reference material).

use group_proc::engine;
use group_proc::record::TelemetrySink;
use group_proc::scenarios;
use shared_types::messages::{PlantTelemetry, RobotTelemetry};
use shared_types::scenario::ControlMode;
use std::collections::HashMap;
use std::io;

#[derive(Default)]
struct Capture {
    positions: HashMap<u64, Vec<(f64, f64, f64, f64)>>,
    demands: HashMap<(u64, u32), (f64, f64)>,
}

impl TelemetrySink for Capture {
    fn plant(&mut self, t: &PlantTelemetry) -> io::Result<()> {
        let rows = (0..t.robots as usize)
            .map(|i| {
                let r = &t.records[i];
                (r.x, r.y, r.v, r.omega)
            })
            .collect();
        self.positions.insert(t.tick, rows);
        Ok(())
    }
    fn robot(&mut self, t: &RobotTelemetry) -> io::Result<()> {
        self.demands.insert((t.tick, t.robot), (t.u_v, t.u_w));
        Ok(())
    }
}

/// Largest position difference to the golden trace, m, and the tick where it occurs.
fn compare(scenario: &str, control: ControlMode, golden: &str) -> (f64, u64) {
    let mut s = scenarios::load(scenario).unwrap();
    s.control = control;
    let mut cap = Capture::default();
    engine::run(&s, None, &mut cap).unwrap();
    let mut lines = golden.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let mut worst = (0.0f64, 0u64);
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let tick = v[0] as u64;
        let ours = &cap.positions[&tick];
        for (i, r) in ours.iter().enumerate() {
            let id = i + 1;
            let dx = r.0 - v[col(&format!("x{id}"))];
            let dy = r.1 - v[col(&format!("y{id}"))];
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
