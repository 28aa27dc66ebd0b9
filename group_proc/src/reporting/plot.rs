//! SVG figures of a run in the paper's style (plotters): the robots' paths against their
//! reference slots (the paper's Figs. 6, 9, 12, 15), the distance errors over time
//! (Figs. 7, 10, 13, 16), the linear velocities (Figs. 8, 11, 14, 17), the clock
//! sync error over time, on a log scale (it spans a start offset of hundreds of ms and a
//! residual of µs), and — where a robot adapts its model — σ̂_i(t) against the plant's
//! σ (model.md §10). Every time plot marks t_start and every event of the run: the
//! scenario's actuator faults and what the run recorded (kills, deaths, restarts,
//! watchdog brakes, links lost and found, …), each a dashed line with its label.

use crate::reporting::metrics::RunEvent;
use crate::running::record::Trace;
use plotters::prelude::*;
use robot_proc::reference::Reference;
use robot_proc::structure::slot;
use shared_types::geometry::Vec2;
use shared_types::scenario::{Event, Scenario};
use std::path::{Path, PathBuf};

/// A figure could not be drawn or written.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {file}: {detail}")]
pub struct PlotError {
    /// The figure's file.
    pub file: String,
    /// What plotters said.
    pub detail: String,
}

/// At most this many points per series (the SVGs stay small).
const MAX_POINTS: usize = 1500;

fn decimate(n: usize) -> usize {
    n.div_ceil(MAX_POINTS).max(1)
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

fn color(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 6] = [
        RGBColor(0x1f, 0x77, 0xb4),
        RGBColor(0xd6, 0x27, 0x28),
        RGBColor(0x2c, 0xa0, 0x2c),
        RGBColor(0xff, 0x7f, 0x0e),
        RGBColor(0x94, 0x67, 0xbd),
        RGBColor(0x8c, 0x56, 0x4b),
    ];
    COLORS[i % COLORS.len()]
}

/// A moment marked on the time plots: t_start, or an event.
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    /// Simulated time, s.
    pub t_s: f64,
    /// What happened (`t_start`, `kill 2`, `link-down 1←3`, `efficiency 2 = 0.95`).
    pub label: String,
}

/// At most this many marks carry their label on a plot (a lossy run's link events can
/// be hundreds); every mark is drawn, and the rest are counted in the legend.
const MAX_LABELS: usize = 12;

/// The marks of a run: t_start, the scenario's actuator events (its kills and restarts
/// are among the recorded events), and every recorded event, in time order; marks at
/// one instant share one label.
pub fn marks(scenario: &Scenario, events: &[RunEvent]) -> Vec<Mark> {
    let mut all = vec![Mark {
        t_s: scenario.t_start_s,
        label: "t_start".to_owned(),
    }];
    for e in &scenario.events {
        let label = match e {
            Event::Efficiency { robot, value, .. } => format!("efficiency {robot} = {value}"),
            Event::VMax { robot, value, .. } => format!("v_max {robot} = {value} m/s"),
            Event::Kill { .. } | Event::Restart { .. } => continue,
        };
        all.push(Mark {
            t_s: e.t_s(),
            label,
        });
    }
    for e in events {
        let who = match (e.from, &e.host) {
            (Some(from), _) => format!("{}←{from}", e.robot),
            (None, Some(h)) => h.clone(),
            (None, None) if e.robot == 0 => "plant".to_owned(),
            (None, None) => e.robot.to_string(),
        };
        all.push(Mark {
            t_s: e.t_s,
            label: format!("{} {who}", e.kind.as_str()),
        });
    }
    all.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    let mut merged: Vec<Mark> = Vec::new();
    for m in all {
        match merged.last_mut() {
            Some(last) if last.t_s == m.t_s => {
                last.label.push_str(", ");
                last.label.push_str(&m.label);
            }
            _ => merged.push(m),
        }
    }
    merged
}

/// The y axis of a time plot.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scale {
    Linear,
    /// Logarithmic: values ≤ 0 cannot be drawn there.
    Log,
}

/// Draws the series, the marks and the legend on a chart of either scale.
///
/// Over 80 lines because plotters' chart types are generic over the axis scale: one
/// generic function draws both scales, and its pieces would each repeat the bounds.
fn draw_time_chart<'a, DB: DrawingBackend + 'a, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    t: &[f64],
    series: &[(String, Vec<f64>)],
    marks: &[Mark],
    (t_lo, t_hi, y_lo, y_hi): (f64, f64, f64, f64),
    log: bool,
) -> Result<(), String>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let step = decimate(t.len());
    for (i, (label, values)) in series.iter().enumerate() {
        let c = color(i);
        chart
            .draw_series(LineSeries::new(
                t.iter()
                    .zip(values.iter())
                    .step_by(step)
                    .map(|(a, b)| (*a, *b)),
                c.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    let shown: Vec<&Mark> = marks
        .iter()
        .filter(|m| m.t_s >= t_lo && m.t_s <= t_hi)
        .collect();
    let grey = RGBColor(0x55, 0x55, 0x55);
    for (k, m) in shown.iter().enumerate() {
        // a dashed vertical line, drawn as short segments
        let dashes = 40;
        for d in (0..dashes).step_by(2) {
            let at = |f: f64| {
                if log {
                    y_lo * (y_hi / y_lo).powf(f)
                } else {
                    y_lo + (y_hi - y_lo) * f
                }
            };
            let (a, b) = (d as f64 / dashes as f64, (d + 1) as f64 / dashes as f64);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(m.t_s, at(a)), (m.t_s, at(b))],
                    grey.stroke_width(1),
                )))
                .map_err(|e| e.to_string())?;
        }
        if k < MAX_LABELS {
            // staggered below the top, so that neighbouring labels do not overlap
            let f = 0.97 - 0.06 * (k % 4) as f64;
            let y = if log {
                y_lo * (y_hi / y_lo).powf(f)
            } else {
                y_lo + (y_hi - y_lo) * f
            };
            chart
                .draw_series(std::iter::once(Text::new(
                    m.label.clone(),
                    (m.t_s, y),
                    ("sans-serif", 12).into_font().color(&grey),
                )))
                .map_err(|e| e.to_string())?;
        }
    }
    if shown.len() > MAX_LABELS {
        let more = format!("{} more events, unlabelled", shown.len() - MAX_LABELS);
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(|e| e.to_string())?
            .label(more)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], grey.stroke_width(1))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

/// One time-series figure: `series` as (label, values over `t`), with `marks`; on a log
/// scale only positive values can be drawn: zeros are drawn at the axis' floor, a
/// decade under the smallest positive value, and the axis says so; a series that is
/// identically zero is drawn on a linear axis that says so.
///
/// Over 80 lines: choosing the axis (linear, log with a floor, or the honest zero)
/// and building the chart for it are one decision, made in one place.
fn time_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    t: &[f64],
    series: &[(String, &[f64])],
    marks: &[Mark],
    scale: Scale,
) -> Result<(), PlotError> {
    let err = |e: String| PlotError {
        file: path.display().to_string(),
        detail: e,
    };
    let values = || series.iter().flat_map(|(_, v)| v.iter().copied());
    let (t0, t1) = (
        t.first().copied().unwrap_or(0.0),
        t.last().copied().unwrap_or(1.0).max(1e-9),
    );
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70);
    let positive =
        values()
            .filter(|v| v.is_finite() && *v > 0.0)
            .fold(None, |lo: Option<(f64, f64)>, v| match lo {
                None => Some((v, v)),
                Some((a, b)) => Some((a.min(v), b.max(v))),
            });
    let zero = values().all(|v| !v.is_finite() || v == 0.0);
    let owned = |f: &dyn Fn(f64) -> f64| -> Vec<(String, Vec<f64>)> {
        series
            .iter()
            .map(|(l, v)| (l.clone(), v.iter().map(|x| f(*x)).collect()))
            .collect()
    };
    match (scale, positive) {
        (Scale::Log, Some((lo, hi))) if !zero => {
            let floor = lo / 10.0;
            let top = if hi > floor { hi * 2.0 } else { floor * 100.0 };
            let has_zeros = values().any(|v| v.is_finite() && v <= 0.0);
            let y_desc = if has_zeros {
                format!("{y_label}, log scale (0 drawn at {floor:.0e})")
            } else {
                format!("{y_label}, log scale")
            };
            let mut chart = builder
                .build_cartesian_2d(t0..t1, (floor..top).log_scale())
                .map_err(|e| err(e.to_string()))?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(y_desc)
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .draw()
                .map_err(|e| err(e.to_string()))?;
            let clamped = owned(&|x| if x.is_finite() && x <= 0.0 { floor } else { x });
            draw_time_chart(&mut chart, t, &clamped, marks, (t0, t1, floor, top), true)
                .map_err(err)?;
        }
        _ => {
            let (y0, y1, y_desc) = if zero {
                (-1.0, 1.0, format!("{y_label}: identically 0"))
            } else {
                let (y0, y1) = range(values());
                (y0, y1, y_label.to_owned())
            };
            let mut chart = builder
                .build_cartesian_2d(t0..t1, y0..y1)
                .map_err(|e| err(e.to_string()))?;
            let mut mesh = chart.configure_mesh();
            mesh.x_desc("t [s]").y_desc(y_desc);
            if zero {
                // no tick labels that would pretend a scale ("-0.0 … 0.0")
                mesh.y_labels(3).y_label_formatter(&|v| format!("{v:.0}"));
            }
            mesh.draw().map_err(|e| err(e.to_string()))?;
            let same = owned(&|x| x);
            draw_time_chart(&mut chart, t, &same, marks, (t0, t1, y0, y1), false).map_err(err)?;
        }
    }
    root.present().map_err(|e| err(e.to_string()))
}

/// The robots' paths and their reference slots in the plane.
///
/// Over 80 lines because plotters builds a figure as one chain of calls on the same
/// chart (axes, then each robot's path, slot trail, start and end markers, the legend);
/// pieces of it would each need the chart's full generic type in their signature.
fn path_plot(
    path: &Path,
    title: &str,
    scenario: &Scenario,
    trace: &Trace,
) -> Result<(), PlotError> {
    let err = |e: String| PlotError {
        file: path.display().to_string(),
        detail: e,
    };
    let step = decimate(trace.t.len());
    let reference = Reference::new(&scenario.trajectory);
    let slots: Vec<Vec<(f64, f64)>> = trace
        .ids
        .iter()
        .map(|&id| {
            let f = scenario.slot(id);
            let f = Vec2::new(f[0], f[1]);
            trace
                .t
                .iter()
                .step_by(step)
                .map(|t| {
                    let p = slot(&reference.sample(t - scenario.t_start_s).xi, &f);
                    (p.x, p.y)
                })
                .collect()
        })
        .collect();
    let xs = trace
        .x
        .iter()
        .flatten()
        .copied()
        .chain(slots.iter().flatten().map(|p| p.0));
    let ys = trace
        .y
        .iter()
        .flatten()
        .copied()
        .chain(slots.iter().flatten().map(|p| p.1));
    let (mut x0, mut x1) = range(xs);
    let (mut y0, mut y1) = range(ys);
    // equal scales on both axes
    let (w, h) = (x1 - x0, y1 - y0);
    if w > h {
        let c = (y0 + y1) / 2.0;
        (y0, y1) = (c - w / 2.0, c + w / 2.0);
    } else {
        let c = (x0 + x1) / 2.0;
        (x0, x1) = (c - h / 2.0, c + h / 2.0);
    }
    let root = SVGBackend::new(path, (760, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for (i, s) in slots.iter().enumerate() {
        let label = if i == 0 { "reference slots" } else { "" };
        let series = chart
            .draw_series(LineSeries::new(
                s.iter().copied(),
                BLACK.mix(0.35).stroke_width(5),
            ))
            .map_err(|e| err(e.to_string()))?;
        if i == 0 {
            series.label(label).legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.35).stroke_width(5))
            });
        }
    }
    for (i, id) in trace.ids.iter().enumerate() {
        let c = color(i);
        chart
            .draw_series(LineSeries::new(
                trace.x[i]
                    .iter()
                    .zip(&trace.y[i])
                    .step_by(step)
                    .map(|(a, b)| (*a, *b)),
                c.stroke_width(2),
            ))
            .map_err(|e| err(e.to_string()))?
            .label(format!("robot {id}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}

/// σ̂1…σ̂4 of every robot over time, one panel per parameter, each robot's plant value
/// σ_k as a thin dashed line of its colour (σ̂ need not reach it, model.md §10).
fn sigma_plot(
    path: &Path,
    title: &str,
    scenario: &Scenario,
    trace: &Trace,
) -> Result<(), PlotError> {
    let err = |e: String| PlotError {
        file: path.display().to_string(),
        detail: e,
    };
    const NAMES: [&str; 4] = ["model σ1 [s]", "model σ2 [s]", "model σ3", "model σ4"];
    let step = decimate(trace.t.len());
    let (t0, t1) = (
        trace.t.first().copied().unwrap_or(0.0),
        trace.t.last().copied().unwrap_or(1.0).max(1e-9),
    );
    let root = SVGBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let root = root
        .titled(title, ("sans-serif", 20))
        .map_err(|e| err(e.to_string()))?;
    for (k, panel) in root.split_evenly((2, 2)).iter().enumerate() {
        let plant = |id: u32| scenario.base_of(id).sigma[k];
        let (y0, y1) = range(
            trace
                .sigma_hat
                .iter()
                .flat_map(|s| s[k].iter().copied())
                .chain(trace.ids.iter().map(|&id| plant(id))),
        );
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(NAMES[k])
            .draw()
            .map_err(|e| err(e.to_string()))?;
        for (i, &id) in trace.ids.iter().enumerate() {
            let c = color(i);
            chart
                .draw_series(DashedLineSeries::new(
                    [(t0, plant(id)), (t1, plant(id))],
                    6,
                    4,
                    c.mix(0.6).stroke_width(1),
                ))
                .map_err(|e| err(e.to_string()))?;
            chart
                .draw_series(LineSeries::new(
                    trace
                        .t
                        .iter()
                        .zip(&trace.sigma_hat[i][k])
                        .step_by(step)
                        .filter(|(_, v)| v.is_finite())
                        .map(|(a, b)| (*a, *b)),
                    c.stroke_width(2),
                ))
                .map_err(|e| err(e.to_string()))?
                .label(format!("robot {id} (dashed: its plant's σ)"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        if k == 0 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(e.to_string()))?;
        }
    }
    root.present().map_err(|e| err(e.to_string()))
}

/// Writes the figures of a run into `dir` (`sigma_hat.svg` only where some robot adapts
/// its model); `label` names the run in the titles, `events` are the run's recorded
/// events (marked with t_start and the scenario's actuator events on every time plot).
pub fn write_all(
    dir: &Path,
    label: &str,
    scenario: &Scenario,
    trace: &Trace,
    events: &[RunEvent],
) -> Result<Vec<PathBuf>, PlotError> {
    let marks = marks(scenario, events);
    let files: Vec<PathBuf> = [
        "trajectories",
        "distance_errors",
        "velocities",
        "sync_error",
    ]
    .iter()
    .map(|n| dir.join(format!("{n}.svg")))
    .collect();
    path_plot(
        &files[0],
        &format!("{label}: paths against the reference"),
        scenario,
        trace,
    )?;
    let pairs: Vec<(String, &[f64])> = trace
        .pairs
        .iter()
        .zip(&trace.e_d_mm)
        .map(|((i, j), v)| (format!("e_d{i}{j}"), v.as_slice()))
        .collect();
    time_plot(
        &files[1],
        &format!("{label}: distance errors"),
        "e_d [mm]",
        &trace.t,
        &pairs,
        &marks,
        Scale::Linear,
    )?;
    let speeds: Vec<(String, &[f64])> = trace
        .ids
        .iter()
        .zip(&trace.v)
        .map(|(id, v)| (format!("v{id}"), v.as_slice()))
        .collect();
    time_plot(
        &files[2],
        &format!("{label}: linear velocities"),
        "v [m/s]",
        &trace.t,
        &speeds,
        &marks,
        Scale::Linear,
    )?;
    time_plot(
        &files[3],
        &format!("{label}: clock sync error"),
        "max |τ_i − τ_j| [ms]",
        &trace.t,
        &[("sync error".to_owned(), trace.sync_error_ms.as_slice())],
        &marks,
        Scale::Log,
    )?;
    let mut files = files;
    if trace
        .ids
        .iter()
        .any(|&id| scenario.adaptation_of(id).is_some())
    {
        let file = dir.join("sigma_hat.svg");
        sigma_plot(
            &file,
            &format!("{label}: the controllers' model σ̂ (adaptation)"),
            scenario,
            trace,
        )?;
        files.push(file);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::running::record::Recorder;

    /// Runs embedded scenario `name` in process and writes its figures into a fresh
    /// folder; returns the folder.
    fn figures_of(name: &str) -> PathBuf {
        let s = crate::running::scenarios::load(name).unwrap();
        let mut recorder = Recorder::new(&s, None).unwrap().with_trace();
        crate::running::engine::run(&s, None, &mut recorder).unwrap();
        let recorded = recorder.finish().unwrap();
        let dir =
            std::env::temp_dir().join(format!("formation-test-plot-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let trace = recorded.trace.as_ref().unwrap();
        write_all(&dir, name, &s, trace, &recorded.figures.events).unwrap();
        dir
    }

    fn svg(dir: &Path, name: &str) -> String {
        std::fs::read_to_string(dir.join(format!("{name}.svg"))).unwrap()
    }

    #[test]
    fn the_time_plots_mark_t_start_and_every_event() {
        let dir = figures_of("kill-restart");
        for name in ["distance_errors", "velocities", "sync_error"] {
            let text = svg(&dir, name);
            for label in ["t_start", "kill 2", "restart 2", "efficiency 2 = 0.95"] {
                assert!(text.contains(label), "{name}.svg lacks {label:?}");
            }
            assert!(text.contains("link-down 1←2"), "{name}.svg: the link event");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn sync_error_is_on_a_log_scale_and_says_when_it_is_identically_zero() {
        let lab = figures_of("paper-lab");
        let text = svg(&lab, "sync_error");
        assert!(text.contains("log scale"), "paper-lab's sync error");
        assert!(!text.contains("identically 0"));
        // decades, not a linear ruler
        assert!(
            text.contains("1e2") && text.contains("1e-1"),
            "decade labels"
        );
        let circle = figures_of("paper-circle");
        let text = svg(&circle, "sync_error");
        assert!(
            text.contains("identically 0"),
            "paper-circle's sync error is 0"
        );
        assert!(!text.contains("-0.0"), "no tick labels pretending a scale");
        for d in [lab, circle] {
            let _ = std::fs::remove_dir_all(&d);
        }
    }

    #[test]
    fn marks_at_one_instant_share_a_label_and_come_in_time_order() {
        let s = crate::running::scenarios::load("kill-restart").unwrap();
        let m = marks(&s, &[]);
        let t: Vec<f64> = m.iter().map(|m| m.t_s).collect();
        assert!(t.windows(2).all(|w| w[0] < w[1]), "{t:?}");
        assert_eq!(m[0].label, "t_start");
        assert!(m.iter().any(|m| m.label == "efficiency 2 = 0.95"));
    }
}
