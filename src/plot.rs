//! The paper's figures as SVG files (plotters' SVG backend: no fonts or system libraries
//! needed). One generic line chart; the commands decide what goes on it.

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

/// Draws `chart` to an SVG file at `path`.
pub fn write_svg(path: &std::path::Path, chart: &Chart) -> Result<(), crate::Error> {
    let out = |e: String| crate::Error::Output {
        path: path.display().to_string(),
        message: e,
    };
    let ((x0, x1), (y0, y1)) = bounds(chart);
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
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
        ctx.draw_series(dashes)
            .map_err(|e| out(e.to_string()))?
            .label(h.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    for (i, c) in chart.curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let style = ShapeStyle::from(&colour).stroke_width(2);
        if c.markers_only {
            ctx.draw_series(
                c.markers
                    .iter()
                    .map(|&(x, y)| Circle::new((x, y), 5, style)),
            )
            .map_err(|e| out(e.to_string()))?
            .label(c.label.as_str())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, style));
            continue;
        }
        ctx.draw_series(LineSeries::new(c.points.iter().copied(), style))
            .map_err(|e| out(e.to_string()))?
            .label(c.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        ctx.draw_series(
            c.markers
                .iter()
                .map(|&(x, y)| Circle::new((x, y), 5, style.filled())),
        )
        .map_err(|e| out(e.to_string()))?;
    }
    ctx.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| out(e.to_string()))?;
    root.present().map_err(|e| out(e.to_string()))?;
    Ok(())
}
