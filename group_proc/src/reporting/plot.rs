//! SVG figures of a run in the paper's style (plotters): the robots' paths against their
//! reference slots (the paper's Figs. 6, 9, 12, 15), the distance errors over time
//! (Figs. 7, 10, 13, 16), the linear velocities (Figs. 8, 11, 14, 17), the clock
//! sync error over time, and — where a robot adapts its model — σ̂_i(t) against the
//! plant's σ (model.md §10).

use crate::running::record::Trace;
use plotters::prelude::*;
use robot_proc::reference::Reference;
use robot_proc::structure::slot;
use shared_types::geometry::Vec2;
use shared_types::scenario::Scenario;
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

/// One time-series figure: `series` as (label, values over `t`).
fn time_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    t: &[f64],
    series: &[(String, &[f64])],
) -> Result<(), PlotError> {
    let err = |e: String| PlotError {
        file: path.display().to_string(),
        detail: e,
    };
    let step = decimate(t.len());
    let (y0, y1) = range(series.iter().flat_map(|(_, v)| v.iter().copied()));
    let (t0, t1) = (
        t.first().copied().unwrap_or(0.0),
        t.last().copied().unwrap_or(1.0).max(1e-9),
    );
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_label)
        .draw()
        .map_err(|e| err(e.to_string()))?;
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
            .map_err(|e| err(e.to_string()))?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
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
/// its model); `label` names the run in the titles.
pub fn write_all(
    dir: &Path,
    label: &str,
    scenario: &Scenario,
    trace: &Trace,
) -> Result<Vec<PathBuf>, PlotError> {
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
    )?;
    time_plot(
        &files[3],
        &format!("{label}: clock sync error"),
        "max |τ_i − τ_j| [ms]",
        &trace.t,
        &[("sync error".to_owned(), trace.sync_error_ms.as_slice())],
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
