//! SVG figures for the offline reports, on plotters: stacked panels on a shared time
//! axis, and log-log plots for spectra and frequency responses.

use std::path::Path;

use plotters::prelude::*;

pub const COLOURS: [RGBColor; 6] = [
    RGBColor(200, 30, 30),
    RGBColor(30, 60, 200),
    RGBColor(0, 140, 0),
    RGBColor(170, 0, 170),
    RGBColor(0, 0, 0),
    RGBColor(230, 130, 0),
];

/// One line: its legend, its points, its colour (an index into [`COLOURS`]).
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub colour: usize,
    /// Drawn as markers instead of a line.
    pub markers: bool,
}

impl Series {
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>, colour: usize) -> Self {
        Self {
            label: label.into(),
            points,
            colour,
            markers: false,
        }
    }
}

/// One panel of a stacked figure.
#[derive(Debug, Clone)]
pub struct Panel {
    pub y_label: String,
    pub series: Vec<Series>,
}

/// Keeps a long trace drawable: per bucket of the x range, its smallest and largest
/// point in order, so that every spike stays visible.
pub fn decimate(points: &[(f64, f64)], buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * buckets {
        return points.to_vec();
    }
    let per = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 2);
    for chunk in points.chunks(per) {
        let (mut lo, mut hi) = (chunk[0], chunk[0]);
        for p in chunk {
            if p.1 < lo.1 {
                lo = *p;
            }
            if p.1 > hi.1 {
                hi = *p;
            }
        }
        if lo.0 <= hi.0 {
            out.extend([lo, hi]);
        } else {
            out.extend([hi, lo]);
        }
    }
    out
}

fn range(series: &[Series], f: impl Fn(&(f64, f64)) -> f64) -> (f64, f64) {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.points.iter())
        .map(&f)
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-300 {
        (lo - 1.0, hi + 1.0)
    } else {
        (lo, hi)
    }
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

type Chart<'a, 'b, X, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>;

/// One series as a line of `width`, with its legend entry.
fn line<X, Y>(
    chart: &mut Chart<'_, '_, X, Y>,
    s: &Series,
    points: Vec<(f64, f64)>,
    width: u32,
) -> Result<(), String>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let colour = COLOURS[s.colour % COLOURS.len()];
    chart
        .draw_series(LineSeries::new(points, colour.stroke_width(width)))
        .map_err(err)?
        .label(s.label.clone())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    Ok(())
}

/// The legend box.
fn legend<'b, X, Y>(
    chart: &mut Chart<'b, 'b, X, Y>,
    position: SeriesLabelPosition,
) -> Result<(), String>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .position(position)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.85))
        .draw()
        .map_err(err)
}

/// Panels stacked on one x axis (time), each with its own y range and legend.
pub fn stacked(path: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<(), String> {
    let height = 60 + 190 * panels.len() as u32;
    let root = SVGBackend::new(path, (900, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(err)?;
    let all: Vec<Series> = panels.iter().flat_map(|p| p.series.clone()).collect();
    let (x0, x1) = range(&all, |p| p.0);
    let areas = root.split_evenly((panels.len(), 1));
    for (n, (panel, area)) in panels.iter().zip(areas).enumerate() {
        let (y0, y1) = range(&panel.series, |p| p.1);
        let pad = 0.05 * (y1 - y0);
        let last = n + 1 == panels.len();
        let mut chart = ChartBuilder::on(&area)
            .margin(8)
            .x_label_area_size(if last { 36 } else { 18 })
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(err)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(panel.y_label.as_str())
            .light_line_style(WHITE.mix(0.0));
        if last {
            mesh.x_desc(x_label);
        }
        mesh.draw().map_err(err)?;
        for s in &panel.series {
            line(&mut chart, s, decimate(&s.points, 1200), 1)?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    root.present().map_err(err)
}

/// A log-log plot (positive values only; others are left out).
pub fn loglog(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), String> {
    let positive: Vec<Series> = series
        .iter()
        .map(|s| Series {
            points: s
                .points
                .iter()
                .copied()
                .filter(|p| p.0 > 0.0 && p.1 > 0.0 && p.1.is_finite())
                .collect(),
            ..s.clone()
        })
        .collect();
    let (x0, x1) = range(&positive, |p| p.0);
    let (y0, y1) = range(&positive, |p| p.1);
    let root = SVGBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d((x0..x1).log_scale(), (y0 * 0.8..y1 * 1.25).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|v| format!("{v}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(err)?;
    for s in &positive {
        let colour = COLOURS[s.colour % COLOURS.len()];
        if s.markers {
            chart
                .draw_series(s.points.iter().map(|p| Circle::new(*p, 3, colour.filled())))
                .map_err(err)?
                .label(s.label.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, colour.filled()));
        } else {
            line(&mut chart, s, s.points.clone(), 2)?;
        }
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(err)
}

/// An x-y plot with linear axes (points with markers joined by lines): error against
/// chattering, a sweep's curves.
pub fn xy(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), String> {
    let (x0, x1) = range(series, |p| p.0);
    let (y0, y1) = range(series, |p| p.1);
    let root = SVGBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(
            (x0 - 0.05 * (x1 - x0)).max(0.0)..x1 + 0.05 * (x1 - x0),
            (y0 - 0.05 * (y1 - y0)).max(0.0)..y1 + 0.05 * (y1 - y0),
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(err)?;
    for s in series {
        let colour = COLOURS[s.colour % COLOURS.len()];
        line(&mut chart, s, s.points.clone(), 2)?;
        chart
            .draw_series(s.points.iter().map(|p| Circle::new(*p, 3, colour.filled())))
            .map_err(err)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_every_spike_and_the_order() {
        let mut p: Vec<(f64, f64)> = (0..10_000).map(|k| (k as f64, 0.0)).collect();
        p[4321].1 = 7.0;
        p[8765].1 = -3.0;
        let d = decimate(&p, 100);
        assert!(d.len() <= 202);
        assert!(d.contains(&(4321.0, 7.0)) && d.contains(&(8765.0, -3.0)));
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
    }
}
