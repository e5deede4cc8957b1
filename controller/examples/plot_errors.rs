//! Draws the tracking error of one or more recordings against time, as the paper's
//! Fig. 8 and 10 do, into an SVG file.
//!
//! ```text
//! cargo run --release -p controller --example plot_errors -- \
//!     OUT.svg --unit deg|mm [--joint NAME] [--title TEXT] [--from S] LABEL=RECORDING.csv...
//! ```
//!
//! Recordings are the CSV files `controller --record` writes; the error column is
//! `<joint>_err` (SI), shown in the display unit given.

use std::error::Error;

use plotters::prelude::*;

/// A joint's name and its (t, error) points.
type Trace = (String, Vec<(f64, f64)>);

struct Series {
    label: String,
    points: Vec<(f64, f64)>,
}

fn read(path: &str, joint: Option<&str>, scale: f64) -> Result<Trace, Box<dyn Error>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or(format!("{path}: empty"))?
        .split(',')
        .collect();
    let t = header
        .iter()
        .position(|h| *h == "t_s")
        .ok_or(format!("{path}: no t_s column"))?;
    let (col, name) = match joint {
        Some(j) => {
            // `<joint>_err` with its unit (`_rad`, `_m`), or bare.
            let want = format!("{j}_err");
            let c = header
                .iter()
                .position(|h| {
                    *h == want || h.strip_prefix(&want).is_some_and(|u| u.starts_with('_'))
                })
                .ok_or(format!("{path}: no {want} column"))?;
            (c, j.to_owned())
        }
        None => {
            let c = header
                .iter()
                .position(|h| {
                    h.ends_with("_err") || h.ends_with("_err_rad") || h.ends_with("_err_m")
                })
                .ok_or(format!("{path}: no error column"))?;
            let name = header[c].rsplit_once("_err").map_or(header[c], |(n, _)| n);
            (c, name.to_owned())
        }
    };
    let mut points = Vec::new();
    for (n, line) in lines.enumerate() {
        // The supervisor's transitions and parameter sets are comment lines.
        if line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let parse = |i: usize| -> Result<f64, Box<dyn Error>> {
            Ok(f.get(i)
                .ok_or(format!("{path}:{}: short row", n + 2))?
                .parse::<f64>()?)
        };
        points.push((parse(t)?, parse(col)? * scale));
    }
    Ok((name, points))
}

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: plot_errors OUT.svg --unit deg|mm [--joint NAME] [--title TEXT] [--from S] LABEL=RECORDING.csv...";
    let out = args.first().ok_or(usage)?.clone();
    let (mut unit, mut joint, mut title, mut inputs) = (None, None, None, Vec::new());
    let mut from = 0.0;
    let mut it = args[1..].iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--unit" => unit = Some(it.next().ok_or(usage)?.clone()),
            "--joint" => joint = Some(it.next().ok_or(usage)?.clone()),
            "--title" => title = Some(it.next().ok_or(usage)?.clone()),
            "--from" => from = it.next().ok_or(usage)?.parse::<f64>()?,
            other => inputs.push(
                other
                    .rsplit_once('=')
                    .ok_or(format!("{other}: expected LABEL=PATH; {usage}"))?,
            ),
        }
    }
    let unit = unit.ok_or(usage)?;
    let scale = match unit.as_str() {
        "deg" => 180.0 / std::f64::consts::PI,
        "mm" => 1000.0,
        other => return Err(format!("--unit {other}: one of deg, mm").into()),
    };
    if inputs.is_empty() {
        return Err(usage.into());
    }
    let mut series = Vec::new();
    let mut joint_name = String::new();
    for (label, path) in inputs {
        let (name, mut points) = read(path, joint.as_deref(), scale)?;
        points.retain(|p| p.0 >= from);
        joint_name = name;
        series.push(Series {
            label: label.to_owned(),
            points,
        });
    }
    let t_max = series
        .iter()
        .flat_map(|s| s.points.last())
        .map(|p| p.0)
        .fold(0.0, f64::max);
    let e_max = series
        .iter()
        .flat_map(|s| s.points.iter())
        .map(|p| p.1.abs())
        .fold(0.0, f64::max)
        * 1.05;

    let root = SVGBackend::new(&out, (900, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let caption = title.unwrap_or_else(|| format!("tracking error, {joint_name}"));
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(from..t_max, -e_max..e_max)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(format!("e = θd − θ ({unit})"))
        .draw()?;
    let colours = [RED, BLUE, RGBColor(0, 140, 0), MAGENTA, BLACK];
    for (i, s) in series.iter().enumerate() {
        let colour = colours[i % colours.len()];
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                colour.stroke_width(1),
            ))?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .border_style(BLACK)
        .background_style(WHITE.mix(0.9))
        .draw()?;
    root.present()?;
    Ok(())
}
