//! The paper's figures as SVG files (plotters' SVG backend: no fonts or system libraries
//! needed). One generic line chart, its legend below the plotted area so it never hides a
//! point; the commands decide what goes on it.

use plotters::prelude::*;

/// One curve, optionally with marked points (e.g. threshold crossings).
#[derive(Debug, Clone)]
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub markers: Vec<(f64, f64)>,
    /// Draw only the markers (simulation symbols) and no line.
    pub markers_only: bool,
}

impl Curve {
    /// A line through `points`, no markers.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Curve {
        Curve {
            label: label.into(),
            points,
            markers: Vec::new(),
            markers_only: false,
        }
    }
}

/// A horizontal reference line (e.g. the Mohr–Coulomb threshold).
#[derive(Debug, Clone)]
pub struct HLine {
    pub label: String,
    pub y: f64,
}

/// A chart to draw.
#[derive(Debug, Clone)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub curves: Vec<Curve>,
    pub hlines: Vec<HLine>,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
];

fn bounds(chart: &Chart) -> ((f64, f64), (f64, f64)) {
    let pts = chart
        .curves
        .iter()
        .flat_map(|c| c.points.iter().chain(c.markers.iter()))
        .copied();
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    for h in &chart.hlines {
        y0 = y0.min(h.y);
        y1 = y1.max(h.y);
    }
    if !(x0.is_finite() && x1.is_finite()) {
        (x0, x1) = (0.0, 1.0);
    }
    if !(y0.is_finite() && y1.is_finite()) {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = |a: f64, b: f64| {
        let d = if b > a {
            0.05 * (b - a)
        } else {
            0.05 * a.abs().max(1.0)
        };
        (a - d, b + d)
    };
    (pad(x0, x1), pad(y0, y1))
}

/// Width and height (px) of the plotted part of every figure; the legend goes below it.
const CHART_PX: (u32, u32) = (900, 600);
/// Height (px) of one legend row, and the legend's font size.
const LEGEND_ROW_PX: u32 = 20;
const LEGEND_FONT_PX: u32 = 14;
/// Left edge of the legend box (px), aligned with the plotting area's left edge.
const LEGEND_X_PX: i32 = 85;

/// The SVG markup of one plotters drawing without its own `<svg>` wrapper, to nest in a group.
fn inner_svg(svg: &str) -> &str {
    let body = svg
        .find("<svg")
        .and_then(|i| svg[i..].find('>').map(|j| &svg[i + j + 1..]))
        .unwrap_or(svg);
    body.rfind("</svg>").map_or(body, |k| &body[..k])
}

/// One legend entry: its label and how its sample is drawn.
enum Sample {
    Line(RGBColor),
    Dashed,
    Marker(RGBColor),
}

fn legend_entries(chart: &Chart) -> Vec<(String, Sample)> {
    let hlines = chart
        .hlines
        .iter()
        .map(|h| (h.label.clone(), Sample::Dashed));
    let curves = chart.curves.iter().enumerate().map(|(i, c)| {
        let colour = COLOURS[i % COLOURS.len()];
        let sample = if c.markers_only {
            Sample::Marker(colour)
        } else {
            Sample::Line(colour)
        };
        (c.label.clone(), sample)
    });
    hlines.chain(curves).collect()
}

/// Draws the legend into its own drawing, one entry per row, framed by a box.
fn draw_legend(
    entries: &[(String, Sample)],
    size: (u32, u32),
    out: &dyn Fn(String) -> crate::Error,
) -> Result<String, crate::Error> {
    let mut buf = String::new();
    {
        let area = SVGBackend::with_string(&mut buf, size).into_drawing_area();
        let widest = entries
            .iter()
            .map(|(l, _)| l.chars().count())
            .max()
            .unwrap_or(0) as i32;
        // Sans-serif glyphs average well under 0.6 em: the box holds the longest label.
        let box_w = 50 + widest * (LEGEND_FONT_PX as i32 * 6 / 10);
        let box_h = (entries.len() as u32 * LEGEND_ROW_PX + 8) as i32;
        let (x0, y0) = (LEGEND_X_PX, 4);
        area.draw(&Rectangle::new(
            [(x0, y0), (x0 + box_w, y0 + box_h)],
            ShapeStyle::from(&BLACK).stroke_width(1),
        ))
        .map_err(|e| out(e.to_string()))?;
        for (k, (label, sample)) in entries.iter().enumerate() {
            let y = y0 + 4 + (k as u32 * LEGEND_ROW_PX + LEGEND_ROW_PX / 2) as i32;
            let x = x0 + 8;
            match sample {
                Sample::Line(c) => area.draw(&PathElement::new(
                    vec![(x, y), (x + 24, y)],
                    ShapeStyle::from(c).stroke_width(2),
                )),
                Sample::Dashed => area.draw(&PathElement::new(
                    vec![(x, y), (x + 10, y)],
                    ShapeStyle::from(&BLACK).stroke_width(1),
                )),
                Sample::Marker(c) => area.draw(&Circle::new(
                    (x + 12, y),
                    5,
                    ShapeStyle::from(c).stroke_width(2),
                )),
            }
            .map_err(|e| out(e.to_string()))?;
            area.draw(&Text::new(
                label.as_str(),
                (x + 34, y - LEGEND_FONT_PX as i32 / 2),
                ("sans-serif", LEGEND_FONT_PX),
            ))
            .map_err(|e| out(e.to_string()))?;
        }
        area.present().map_err(|e| out(e.to_string()))?;
    }
    Ok(buf)
}

/// Draws the plotted part of `chart` (axes, curves, reference lines; no legend).
fn draw_chart(chart: &Chart, out: &dyn Fn(String) -> crate::Error) -> Result<String, crate::Error> {
    let ((x0, x1), (y0, y1)) = bounds(chart);
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, CHART_PX).into_drawing_area();
        root.fill(&WHITE).map_err(|e| out(e.to_string()))?;
        let mut ctx = ChartBuilder::on(&root)
            .caption(&chart.title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| out(e.to_string()))?;
        ctx.configure_mesh()
            .x_desc(chart.x_label.as_str())
            .y_desc(chart.y_label.as_str())
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| out(e.to_string()))?;
        for h in &chart.hlines {
            let style = ShapeStyle::from(&BLACK).stroke_width(1);
            let dashes = (0..60).map(|i| {
                let a = x0 + (x1 - x0) * (2 * i) as f64 / 120.0;
                let b = x0 + (x1 - x0) * (2 * i + 1) as f64 / 120.0;
                PathElement::new(vec![(a, h.y), (b, h.y)], style)
            });
            ctx.draw_series(dashes).map_err(|e| out(e.to_string()))?;
        }
        for (i, c) in chart.curves.iter().enumerate() {
            let style = ShapeStyle::from(&COLOURS[i % COLOURS.len()]).stroke_width(2);
            if !c.markers_only {
                ctx.draw_series(LineSeries::new(c.points.iter().copied(), style))
                    .map_err(|e| out(e.to_string()))?;
            }
            let marker_style = if c.markers_only {
                style
            } else {
                style.filled()
            };
            ctx.draw_series(
                c.markers
                    .iter()
                    .map(|&(x, y)| Circle::new((x, y), 5, marker_style)),
            )
            .map_err(|e| out(e.to_string()))?;
        }
        root.present().map_err(|e| out(e.to_string()))?;
    }
    Ok(buf)
}

/// The whole figure as SVG text: the plotted part on top and, below it, the legend, so the
/// legend never covers a curve, a marker or a reference line. The two parts are the groups
/// `class="chart"` and `class="legend"`.
pub fn render_svg(chart: &Chart) -> Result<String, crate::Error> {
    render(chart, &|e| crate::Error::Output {
        path: "SVG".into(),
        message: e,
    })
}

fn render(chart: &Chart, out: &dyn Fn(String) -> crate::Error) -> Result<String, crate::Error> {
    let entries = legend_entries(chart);
    let legend_h = entries.len() as u32 * LEGEND_ROW_PX + 20;
    let (w, h) = (CHART_PX.0, CHART_PX.1 + legend_h);
    let plotted = draw_chart(chart, out)?;
    let legend = draw_legend(&entries, (w, legend_h), out)?;
    Ok(format!(
        "<svg width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
         xmlns=\"http://www.w3.org/2000/svg\">\n<rect x=\"0\" y=\"0\" width=\"{w}\" \
         height=\"{h}\" fill=\"#FFFFFF\"/>\n<g class=\"chart\">{}</g>\n<g class=\"legend\" \
         transform=\"translate(0,{})\">{}</g>\n</svg>\n",
        inner_svg(&plotted),
        CHART_PX.1,
        inner_svg(&legend)
    ))
}

/// Draws `chart` to an SVG file at `path` (see [`render_svg`]).
pub fn write_svg(path: &std::path::Path, chart: &Chart) -> Result<(), crate::Error> {
    let out = |e: String| crate::Error::Output {
        path: path.display().to_string(),
        message: e,
    };
    let svg = render(chart, &out)?;
    std::fs::write(path, svg).map_err(|e| out(e.to_string()))
}
