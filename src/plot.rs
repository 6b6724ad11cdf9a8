//! SVG plots of the measurements: projected-area curve, velocity depth profiles, tracer
//! trajectories and the calibration objective.
//!
//! Each plot is rendered into a string with plotters' SVG backend and written atomically.
//! Axis labels carry SI units.

use crate::error::{Error, Result};
use crate::io;
use crate::measure::profiles::{MeasuredPoint, ProfileRow};
use crate::measure::trajectories::{Tracer, TracerTrack};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

const FONT: &str = "sans-serif";

/// Distinct line colours (the tab10 palette).
const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// Renders an SVG of `size` pixels with `draw` and writes it atomically to `path`.
fn render(path: &Path, size: (u32, u32), draw: impl FnOnce(&Area) -> DrawResult) -> Result<()> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        let drawn = root
            .fill(&WHITE)
            .map_err(|e| e.into())
            .and_then(|_| draw(&root))
            .and_then(|_| root.present().map_err(|e| e.into()));
        drawn.map_err(|e| {
            Error::io(
                path,
                std::io::Error::other(format!("drawing the plot: {e}")),
            )
        })?;
    }
    io::write_atomic(path, svg.as_bytes())
}

/// Range of the finite values, widened by 5 % each side (or to +-0.5 around a single value);
/// `fallback` when there is none.
fn span(values: impl IntoIterator<Item = f64>, fallback: (f64, f64)) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo > hi {
        return fallback;
    }
    if hi - lo <= 1e-12 * hi.abs().max(1.0) {
        return (lo - 0.5 * lo.abs().max(1e-3), hi + 0.5 * hi.abs().max(1e-3));
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Area curve A/A0 against t (s): `simulated` and optional `measured` (t, A/A0) points and
/// an optional shaded `band` (t, low, high), e.g. the experimental scatter.
pub fn plot_area(
    path: &Path,
    simulated: &[(f64, f64)],
    measured: Option<&[(f64, f64)]>,
    band: Option<&[(f64, f64, f64)]>,
    title: &str,
) -> Result<()> {
    let measured = measured.unwrap_or(&[]);
    let band = band.unwrap_or(&[]);
    let ts = simulated
        .iter()
        .map(|p| p.0)
        .chain(measured.iter().map(|p| p.0))
        .chain(band.iter().map(|b| b.0));
    let (_, t1) = span(ts, (0.0, 1.0));
    let vs = simulated
        .iter()
        .map(|p| p.1)
        .chain(measured.iter().map(|p| p.1))
        .chain(band.iter().map(|b| b.2));
    let (_, a1) = span(vs.chain([1.0]), (0.0, 1.0));
    render(path, (800, 500), |root| {
        let series = (simulated, measured, band);
        draw_area(root, series, ("spread over packing seeds", title), (t1, a1))
    })
}

/// A prediction of A/A0 against t (s): the `median` line, the `band` (t, low, high) labelled
/// `band_label`, and the `measured` points where given.
pub fn plot_area_band(
    path: &Path,
    median: &[(f64, f64)],
    measured: Option<&[(f64, f64)]>,
    band: &[(f64, f64, f64)],
    band_label: &str,
    title: &str,
) -> Result<()> {
    let measured = measured.unwrap_or(&[]);
    let (_, t1) = span(median.iter().map(|p| p.0), (0.0, 1.0));
    let (_, a1) = span(band.iter().map(|b| b.2).chain([1.0]), (0.0, 1.0));
    render(path, (800, 500), |root| {
        draw_area(
            root,
            (median, measured, band),
            (band_label, title),
            (t1, a1),
        )
    })
}

/// Values point by point (x: the point's rank in its file): the `median` line, the `band`
/// (x, low, high) and the `measured` points, `y_desc` naming the value and its unit.
pub fn plot_band(
    path: &Path,
    median: &[(f64, f64)],
    measured: Option<&[(f64, f64)]>,
    band: &[(f64, f64, f64)],
    y_desc: &str,
    title: &str,
) -> Result<()> {
    let measured = measured.unwrap_or(&[]);
    let (x0, x1) = span(median.iter().map(|p| p.0), (0.0, 1.0));
    let (y0, y1) = span(
        band.iter()
            .flat_map(|b| [b.1, b.2])
            .chain(measured.iter().map(|p| p.1)),
        (0.0, 1.0),
    );
    render(path, (900, 500), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1.max(x0 + 1e-3), y0..y1.max(y0 + 1e-9))?;
        chart
            .configure_mesh()
            .x_desc("point (order of the measured file)")
            .y_desc(y_desc)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()?;
        draw_band(&mut chart, band, "5-95 % band of the predictions")?;
        let c = colour(0);
        chart
            .draw_series(LineSeries::new(median.to_vec(), c.stroke_width(2)))?
            .label("median")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        if !measured.is_empty() {
            let c = colour(1);
            chart
                .draw_series(measured.iter().map(|&p| Circle::new(p, 3, c.filled())))?
                .label("measured")
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

/// The series of an A(t) plot: simulated (t, A/A0), measured points, band (t, low, high).
type AreaSeries<'s> = (&'s [(f64, f64)], &'s [(f64, f64)], &'s [(f64, f64, f64)]);

/// The body of [`plot_area`] on a drawing area: the series, the band's label and the
/// title, `(t1, a1)` the axes' upper ends.
fn draw_area(
    root: &Area,
    (simulated, measured, band): AreaSeries<'_>,
    (band_label, title): (&str, &str),
    (t1, a1): (f64, f64),
) -> DrawResult {
    {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(0.0..t1.max(1e-3), 0.0..a1)?;
        chart
            .configure_mesh()
            .x_desc("time t [s]")
            .y_desc("projected area A/A0 [-]")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()?;
        draw_band(&mut chart, band, band_label)?;
        let sim: Vec<(f64, f64)> = simulated
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        if !sim.is_empty() {
            let c = colour(0);
            chart
                .draw_series(LineSeries::new(sim, c.stroke_width(2)))?
                .label("simulated")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        let meas: Vec<(f64, f64)> = measured
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        if !meas.is_empty() {
            let c = colour(1);
            chart
                .draw_series(meas.into_iter().map(|p| Circle::new(p, 3, c.filled())))?
                .label("measured")
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}

/// A shaded band (t, low, high) with a legend entry; non-finite rows are left out.
fn draw_band<'a, 'b>(
    chart: &mut ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    band: &[(f64, f64, f64)],
    label: &str,
) -> DrawResult {
    let band: Vec<&(f64, f64, f64)> = band
        .iter()
        .filter(|b| b.0.is_finite() && b.1.is_finite() && b.2.is_finite())
        .collect();
    if band.is_empty() {
        return Ok(());
    }
    let shade = colour(7).mix(0.3);
    let outline: Vec<(f64, f64)> = band
        .iter()
        .map(|b| (b.0, b.1))
        .chain(band.iter().rev().map(|b| (b.0, b.2)))
        .collect();
    chart
        .draw_series(std::iter::once(Polygon::new(outline, shade.filled())))?
        .label(label)
        .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], shade.filled()));
    Ok(())
}

/// A calibration's fit: [`plot_area`] above, and below it the residual (simulated minus
/// measured A/A0 at the measured times, interpolated in the simulated curve) with the spread
/// of the packing seeds about the measured curve as a shaded band, on a scale where both show.
pub fn plot_fit(
    path: &Path,
    simulated: &[(f64, f64)],
    measured: &[(f64, f64)],
    band: &[(f64, f64, f64)],
    title: &str,
) -> Result<()> {
    let ts = simulated
        .iter()
        .map(|p| p.0)
        .chain(measured.iter().map(|p| p.0));
    let (_, t1) = span(ts, (0.0, 1.0));
    let vs = simulated
        .iter()
        .map(|p| p.1)
        .chain(measured.iter().map(|p| p.1));
    let (_, a1) = span(vs.chain([1.0]), (0.0, 1.0));
    let residual: Vec<(f64, f64)> = measured
        .iter()
        .filter_map(|&(t, m)| {
            crate::measure::curve::interpolate(simulated, t, crate::measure::curve::Outside::Clamp)
                .map(|s| (t, s - m))
        })
        .filter(|p| p.1.is_finite())
        .collect();
    let spread: Vec<(f64, f64, f64)> = band
        .iter()
        .filter_map(|&(t, lo, hi)| {
            crate::measure::curve::interpolate(measured, t, crate::measure::curve::Outside::Clamp)
                .map(|m| (t, lo - m, hi - m))
        })
        .filter(|b| b.1.is_finite() && b.2.is_finite())
        .collect();
    let extent = residual
        .iter()
        .map(|p| p.1.abs())
        .chain(spread.iter().flat_map(|b| [b.1.abs(), b.2.abs()]))
        .fold(1e-3, f64::max)
        * 1.15;
    render(path, (800, 720), |root| {
        let (top, bottom) = root.split_vertically(500);
        let series = (simulated, measured, band);
        draw_area(&top, series, ("spread over packing seeds", title), (t1, a1))?;
        let mut chart = ChartBuilder::on(&bottom)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(0.0..t1.max(1e-3), -extent..extent)?;
        chart
            .configure_mesh()
            .x_desc("time t [s]")
            .y_desc("simulated - measured [-]")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 15))
            .draw()?;
        draw_band(
            &mut chart,
            &spread,
            "packing seeds about the measured curve",
        )?;
        chart.draw_series(LineSeries::new(
            vec![(0.0, 0.0), (t1, 0.0)],
            BLACK.stroke_width(1),
        ))?;
        let c = colour(0);
        chart
            .draw_series(LineSeries::new(residual.clone(), c.stroke_width(2)))?
            .label("residual of the best fit")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(residual.iter().map(|&p| Circle::new(p, 2, c.filled())))?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

/// Sorted distinct values (relative tolerance 1e-9).
fn distinct(values: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v.dedup_by(|a, b| (*a - *b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs())));
    v
}

fn near(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

/// Velocity depth profiles, one panel per station x (left to right), depth y (m) up and
/// u (m/s) across, one colour per time; `simulated` as lines, `measured` as points.
pub fn plot_profiles(
    path: &Path,
    simulated: &[ProfileRow],
    measured: Option<&[MeasuredPoint]>,
    title: &str,
) -> Result<()> {
    let measured = measured.unwrap_or(&[]);
    let xs = distinct(
        simulated
            .iter()
            .map(|r| r.x)
            .chain(measured.iter().map(|p| p.x)),
    );
    let ts = distinct(
        simulated
            .iter()
            .map(|r| r.t)
            .chain(measured.iter().map(|p| p.t)),
    );
    let us = simulated
        .iter()
        .map(|r| r.u_x)
        .chain(measured.iter().map(|p| p.u));
    let (u0, u1) = span(us.chain([0.0]), (0.0, 1.0));
    let (_, y1) = span(
        simulated
            .iter()
            .map(|r| r.y)
            .chain(measured.iter().map(|p| p.y)),
        (0.0, 0.1),
    );
    let panels = xs.len().max(1);
    render(path, (330 * panels as u32 + 40, 520), |root| {
        let root = root.titled(title, (FONT, 22))?;
        let areas = root.split_evenly((1, panels));
        for (k, area) in areas.iter().enumerate() {
            let caption = xs
                .get(k)
                .map(|x| format!("x = {} m", round(*x)))
                .unwrap_or_default();
            let mut chart = ChartBuilder::on(area)
                .caption(caption, (FONT, 17))
                .margin(10)
                .x_label_area_size(45)
                .y_label_area_size(if k == 0 { 65 } else { 45 })
                .build_cartesian_2d(u0..u1, 0.0..y1)?;
            let mut mesh = chart.configure_mesh();
            mesh.x_desc("u [m/s]")
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 16))
                .x_labels(5);
            if k == 0 {
                mesh.y_desc("y above the base [m]");
            }
            mesh.draw()?;
            let Some(&x) = xs.get(k) else { continue };
            for (i, &t) in ts.iter().enumerate() {
                let c = colour(i);
                let mut line: Vec<(f64, f64)> = simulated
                    .iter()
                    .filter(|r| near(r.x, x) && near(r.t, t) && r.u_x.is_finite())
                    .map(|r| (r.u_x, r.y))
                    .collect();
                line.sort_by(|a, b| a.1.total_cmp(&b.1));
                if !line.is_empty() {
                    let s = chart.draw_series(LineSeries::new(line, c.stroke_width(2)))?;
                    if k == 0 {
                        s.label(format!("t = {} s", round(t)))
                            .legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                            });
                    }
                }
                let points: Vec<(f64, f64)> = measured
                    .iter()
                    .filter(|p| near(p.x, x) && near(p.t, t))
                    .map(|p| (p.u, p.y))
                    .collect();
                if !points.is_empty() {
                    chart.draw_series(points.into_iter().map(|p| Circle::new(p, 3, c.filled())))?;
                }
            }
            if k == 0 && !measured.is_empty() {
                // One legend entry for the measured points (coloured like their time's line).
                chart
                    .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                    .label("measured")
                    .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
            }
            if k == 0 && !ts.is_empty() {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::LowerRight)
                    .label_font((FONT, 13))
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()?;
            }
        }
        Ok(())
    })
}

/// A value rounded to 6 significant decimals for labels (0.30000000000000004 -> 0.3).
fn round(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// Tracer trajectories in the sidewall plane (x, y in m): `simulated` paths as lines and
/// the `measured` tracer paths (start and later points) as points of the same colour.
pub fn plot_trajectories(
    path: &Path,
    simulated: &[TracerTrack],
    measured: Option<&[Tracer]>,
    title: &str,
) -> Result<()> {
    let measured = measured.unwrap_or(&[]);
    let all_x = simulated
        .iter()
        .flat_map(|t| t.path.iter().map(|p| p.1[0]))
        .chain(
            measured
                .iter()
                .flat_map(|t| std::iter::once(t.start[0]).chain(t.path.iter().map(|p| p.1[0]))),
        );
    let all_y = simulated
        .iter()
        .flat_map(|t| t.path.iter().map(|p| p.1[1]))
        .chain(
            measured
                .iter()
                .flat_map(|t| std::iter::once(t.start[1]).chain(t.path.iter().map(|p| p.1[1]))),
        );
    let (x0, x1) = span(all_x, (0.0, 1.0));
    let (_, y1) = span(all_y.chain([0.0]), (0.0, 0.2));
    render(path, (900, 500), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1, 0.0..y1)?;
        chart
            .configure_mesh()
            .x_desc("downstream x [m]")
            .y_desc("y above the base [m]")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .draw()?;
        for (i, tr) in simulated.iter().enumerate() {
            let c = colour(i);
            let line: Vec<(f64, f64)> = tr.path.iter().map(|p| (p.1[0], p.1[1])).collect();
            chart
                .draw_series(LineSeries::new(line, c.stroke_width(2)))?
                .label(format!("tracer {} (sphere {})", tr.tracer, tr.sphere_id))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        for (i, tr) in measured.iter().enumerate() {
            let c = simulated
                .iter()
                .position(|s| s.tracer == tr.id)
                .map(colour)
                .unwrap_or(colour(i));
            let points: Vec<(f64, f64)> = std::iter::once((tr.start[0], tr.start[1]))
                .chain(tr.path.iter().map(|p| (p.1[0], p.1[1])))
                .collect();
            let s = chart.draw_series(points.into_iter().map(|p| Circle::new(p, 3, c.filled())))?;
            if i == 0 {
                s.label("measured")
                    .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
            }
        }
        if !simulated.is_empty() || !measured.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FONT, 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
        }
        Ok(())
    })
}

/// One evaluation as the objective plot shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectivePoint {
    /// Objective (a lower bound when stopped early).
    pub value: f64,
    /// A search candidate (false: a repeat of the best on another packing).
    pub candidate: bool,
    /// Best complete candidate objective so far (the report's `history`).
    pub best_so_far: f64,
}

/// Calibration objective against evaluation index (1-based), log scale (labelled by decade)
/// when all are positive: candidates as blue points, repeats on other packings as orange
/// diamonds, and the best-so-far line over candidates only (as the report's history).
pub fn plot_objective(path: &Path, evaluations: &[ObjectivePoint]) -> Result<()> {
    let point = |i: usize, v: f64| (i as f64 + 1.0, v);
    let candidates: Vec<(f64, f64)> = evaluations
        .iter()
        .enumerate()
        .filter(|(_, e)| e.candidate && e.value.is_finite())
        .map(|(i, e)| point(i, e.value))
        .collect();
    let repeats: Vec<(f64, f64)> = evaluations
        .iter()
        .enumerate()
        .filter(|(_, e)| !e.candidate && e.value.is_finite())
        .map(|(i, e)| point(i, e.value))
        .collect();
    let running: Vec<(f64, f64)> = evaluations
        .iter()
        .enumerate()
        .filter(|(_, e)| e.best_so_far.is_finite())
        .map(|(i, e)| point(i, e.best_so_far))
        .collect();
    let all: Vec<f64> = candidates.iter().chain(&repeats).map(|p| p.1).collect();
    let n = evaluations.len().max(1) as f64;
    let log = !all.is_empty() && all.iter().all(|&v| v > 0.0);
    render(path, (800, 500), |root| {
        macro_rules! finish {
            ($x:expr, $y:expr, $fmt:expr) => {{
                let mut chart = ChartBuilder::on(root)
                    .caption("Calibration objective", (FONT, 22))
                    .margin(15)
                    .x_label_area_size(45)
                    .y_label_area_size(75)
                    .build_cartesian_2d($x, $y)?;
                chart
                    .configure_mesh()
                    .x_desc("evaluation")
                    .x_label_formatter(&|v| format!("{v:.0}"))
                    .y_label_formatter($fmt)
                    .y_desc(if log {
                        "objective (log scale) [-]"
                    } else {
                        "objective [-]"
                    })
                    .label_style((FONT, 15))
                    .axis_desc_style((FONT, 17))
                    .draw()?;
                let c = colour(0);
                chart
                    .draw_series(candidates.iter().map(|&p| Circle::new(p, 3, c.filled())))?
                    .label("candidate")
                    .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
                let r = colour(3);
                if !repeats.is_empty() {
                    chart
                        .draw_series(repeats.iter().map(|&p| {
                            EmptyElement::at(p)
                                + Polygon::new(vec![(0, -6), (6, 0), (0, 6), (-6, 0)], r.filled())
                        }))?
                        .label("repeat of the best on another packing")
                        .legend(move |(x, y)| Circle::new((x + 10, y), 4, r.filled()));
                }
                let b = colour(1);
                chart
                    .draw_series(LineSeries::new(running.clone(), b.stroke_width(2)))?
                    .label("best candidate so far")
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], b.stroke_width(2))
                    });
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .label_font((FONT, 15))
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()?;
            }};
        }
        let xr = 0.5..n + 0.5;
        if log {
            // whole decades, so that the labels fall on them
            let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = all.iter().copied().fold(0.0, f64::max);
            let lo = 10f64.powf(lo.log10().floor());
            let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
            finish!(xr, (lo..hi).log_scale(), &|v: &f64| format!("{v:.0e}"));
        } else {
            let (lo, hi) = span(all.iter().copied(), (0.0, 1.0));
            finish!(xr, lo..hi, &|v: &f64| format!("{v:.3}"));
        }
        Ok(())
    })
}

/// Corner plot of a posterior sample: the marginal of each free coefficient (histogram of
/// `points`, the credible interval as red lines) on the diagonal, pairs as scatter below it,
/// with the best evaluated point (black cross) and the MAP (red circle).
pub fn plot_corner(
    path: &Path,
    points: &[[f64; 3]],
    bounds: [[f64; 2]; 3],
    posterior: &crate::calibrate::posterior::Posterior,
    best: [f64; 3],
) -> Result<()> {
    use crate::calibrate::posterior::{free_axes, NAMES};
    let free = free_axes(bounds);
    let d = free.len().max(1);
    let size = 280 * d as u32 + 40;
    render(path, (size, size), |root| {
        let root = root.titled(
            &format!(
                "posterior ({:.0} % intervals in red, best evaluated x, MAP o)",
                100.0 * posterior.level
            ),
            (FONT, 18),
        )?;
        let panels = root.split_evenly((d, d));
        for (i, &a) in free.iter().enumerate() {
            for (j, &b) in free.iter().enumerate() {
                let area = &panels[i * d + j];
                let xr = bounds[b][0]..bounds[b][1];
                if i == j {
                    let bins = 30;
                    let width = (bounds[a][1] - bounds[a][0]) / bins as f64;
                    let mut counts = vec![0usize; bins];
                    for p in points {
                        let k = (((p[a] - bounds[a][0]) / width) as usize).min(bins - 1);
                        counts[k] += 1;
                    }
                    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
                    let mut chart = ChartBuilder::on(area)
                        .margin(8)
                        .x_label_area_size(35)
                        .y_label_area_size(40)
                        .build_cartesian_2d(xr.clone(), 0.0..top)?;
                    chart
                        .configure_mesh()
                        .x_desc(NAMES[a])
                        .y_desc("samples")
                        .y_label_formatter(&|v| format!("{v:.0}"))
                        .x_labels(5)
                        .y_labels(3)
                        .label_style((FONT, 12))
                        .draw()?;
                    let c = colour(0);
                    chart.draw_series(counts.iter().enumerate().map(|(k, &n)| {
                        let x0 = bounds[a][0] + k as f64 * width;
                        Rectangle::new([(x0, 0.0), (x0 + width, n as f64)], c.mix(0.6).filled())
                    }))?;
                    let r = colour(1);
                    for x in posterior.intervals[a] {
                        chart.draw_series(LineSeries::new(
                            vec![(x, 0.0), (x, top)],
                            r.stroke_width(2),
                        ))?;
                    }
                    chart.draw_series(LineSeries::new(
                        vec![(best[a], 0.0), (best[a], top)],
                        BLACK.stroke_width(1),
                    ))?;
                } else if i > j {
                    let yr = bounds[a][0]..bounds[a][1];
                    let mut chart = ChartBuilder::on(area)
                        .margin(8)
                        .x_label_area_size(35)
                        .y_label_area_size(40)
                        .build_cartesian_2d(xr.clone(), yr)?;
                    chart
                        .configure_mesh()
                        .x_desc(NAMES[b])
                        .y_desc(NAMES[a])
                        .x_labels(5)
                        .y_labels(5)
                        .label_style((FONT, 12))
                        .draw()?;
                    let c = colour(0);
                    chart.draw_series(
                        points
                            .iter()
                            .map(|p| Circle::new((p[b], p[a]), 1, c.mix(0.3).filled())),
                    )?;
                    chart.draw_series(std::iter::once(Cross::new(
                        (best[b], best[a]),
                        6,
                        BLACK.stroke_width(2),
                    )))?;
                    chart.draw_series(std::iter::once(Circle::new(
                        (posterior.map[b], posterior.map[a]),
                        5,
                        colour(1).stroke_width(2),
                    )))?;
                } else {
                    let r = posterior.correlation[a][b];
                    area.draw(&Text::new(
                        format!("corr({}, {}) = {r:+.2}", NAMES[b], NAMES[a]),
                        (20, 120),
                        (FONT, 15),
                    ))?;
                }
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(path: &Path, labels: &[&str]) {
        let svg = std::fs::read_to_string(path).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.len() > 1000,
            "{}",
            path.display()
        );
        for l in labels {
            assert!(svg.contains(l), "{}: no `{l}`", path.display());
        }
    }

    /// Candidates with a running best, the last one a repeat.
    fn objective_points(values: &[f64]) -> Vec<ObjectivePoint> {
        let mut best = f64::INFINITY;
        let n = values.len();
        values
            .iter()
            .enumerate()
            .map(|(i, &value)| {
                let candidate = i + 1 < n || n == 1;
                if candidate && value.is_finite() {
                    best = best.min(value);
                }
                ObjectivePoint {
                    value,
                    candidate,
                    best_so_far: best,
                }
            })
            .collect()
    }

    fn profile_rows() -> Vec<ProfileRow> {
        let mut rows = Vec::new();
        for (i, t) in [0.1, 0.2, 0.30000000000000004].into_iter().enumerate() {
            for x in [0.08, 0.16, 0.24] {
                for k in 1..8 {
                    let y = k as f64 * 0.016;
                    let u = (1.0 + i as f64) * (0.3 + 8.0 * y) * (1.0 - x);
                    rows.push(ProfileRow {
                        t,
                        x,
                        y,
                        u_x: u,
                        u_y: 0.0,
                        area: 1e-4,
                    });
                }
            }
        }
        rows
    }

    /// Example data for every plot, written into `dir`; returns the paths.
    pub(crate) fn render_examples(dir: &Path) -> Vec<std::path::PathBuf> {
        let sim: Vec<(f64, f64)> = (0..=100)
            .map(|k| {
                let t = k as f64 * 0.005;
                (t, 1.0 / (1.0 + 8.0 * t * t))
            })
            .collect();
        let meas: Vec<(f64, f64)> = (0..=10)
            .map(|k| {
                let t = k as f64 * 0.05;
                (t, 1.0 / (1.0 + 7.0 * t * t))
            })
            .collect();
        let band: Vec<(f64, f64, f64)> =
            meas.iter().map(|&(t, a)| (t, a - 0.04, a + 0.04)).collect();
        let p_area = dir.join("area.svg");
        plot_area(
            &p_area,
            &sim,
            Some(&meas),
            Some(&band),
            "Projected area in the reservoir",
        )
        .unwrap();

        let rows = profile_rows();
        let measured: Vec<MeasuredPoint> = rows
            .iter()
            .step_by(2)
            .map(|r| MeasuredPoint {
                t: r.t,
                x: r.x,
                y: r.y + 0.004,
                u: r.u_x * 1.1,
                sigma: None,
                line: 0,
            })
            .collect();
        let p_prof = dir.join("profiles.svg");
        plot_profiles(&p_prof, &rows, Some(&measured), "Velocity depth profiles").unwrap();

        let tracks: Vec<TracerTrack> = (0..3)
            .map(|i| {
                let x0 = 0.05 + 0.1 * i as f64;
                TracerTrack {
                    tracer: i,
                    sphere_id: 100 + i,
                    path: (0..=90)
                        .map(|k| {
                            let t = k as f64 * 0.005;
                            (
                                t,
                                [
                                    x0 + 1.2 * t * t,
                                    (0.15 - 0.02 * i as f64 - 0.25 * t * t).max(0.008),
                                ],
                            )
                        })
                        .collect(),
                    errors: vec![],
                    skipped: 0,
                }
            })
            .collect();
        let tracers: Vec<Tracer> = tracks
            .iter()
            .map(|t| Tracer {
                id: t.tracer,
                start: [t.path[0].1[0] + 0.003, t.path[0].1[1]],
                path: t
                    .path
                    .iter()
                    .step_by(15)
                    .skip(1)
                    .map(|p| (p.0, [p.1[0] * 1.03, p.1[1]]))
                    .collect(),
                sigma: None,
                lines: Vec::new(),
            })
            .collect();
        let p_traj = dir.join("trajectories.svg");
        plot_trajectories(&p_traj, &tracks, Some(&tracers), "Tracer trajectories").unwrap();

        let values: Vec<f64> = (0..40)
            .map(|k| 0.5 * (-0.1 * k as f64).exp() * (1.3 + (k as f64).sin()))
            .collect();
        let p_obj = dir.join("objective.svg");
        plot_objective(&p_obj, &objective_points(&values)).unwrap();
        vec![p_area, p_prof, p_traj, p_obj]
    }

    #[test]
    fn every_plot_renders_with_axis_labels() {
        let dir = tempfile::tempdir().unwrap();
        let paths = render_examples(dir.path());
        check(
            &paths[0],
            &["time t [s]", "A/A0 [-]", "simulated", "measured"],
        );
        check(
            &paths[1],
            &[
                "u [m/s]",
                "y above the base [m]",
                "x = 0.08 m",
                "t = 0.3 s",
                "measured",
            ],
        );
        check(
            &paths[2],
            &["downstream x [m]", "y above the base [m]", "tracer 0"],
        );
        check(
            &paths[3],
            &[
                "evaluation",
                "objective (log scale)",
                "repeat of the best",
                "best candidate so far",
            ],
        );
        if let Ok(out) = std::env::var("FLUMECAL_PLOT_EXAMPLES") {
            for p in &paths {
                std::fs::copy(p, Path::new(&out).join(p.file_name().unwrap())).unwrap();
            }
        }
    }

    #[test]
    fn empty_and_odd_data_still_render() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.svg");
        plot_area(&p, &[], None, None, "empty").unwrap();
        plot_area(&p, &[(0.0, f64::NAN), (0.1, 0.5)], None, None, "nan").unwrap();
        plot_profiles(&p, &[], None, "empty").unwrap();
        plot_trajectories(&p, &[], None, "empty").unwrap();
        plot_objective(&p, &[]).unwrap();
        plot_objective(&p, &objective_points(&[1.0, -1.0, f64::NAN])).unwrap();
        plot_objective(&p, &objective_points(&[2.0])).unwrap();
        check(&p, &["objective"]);
    }
}
