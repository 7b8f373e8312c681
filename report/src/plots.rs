//! PNG plots with plotters' bitmap backend. Text is drawn with ab_glyph from a font compiled into
//! the binary (DejaVu Sans, shipped as bytes by the `dejavu` crate), so the plots look the same
//! on every machine, with or without system fonts.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::Once;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn pe<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plotting: {e:?}")
}

/// The legend of every chart: the series labels in a framed, lightly opaque box.
fn draw_legend<'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(pe)
}

/// Registers the embedded font under every family name plotters asks for.
pub fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for family in ["sans-serif", "serif", "monospace"] {
            for style in [FontStyle::Normal, FontStyle::Bold] {
                if plotters::style::register_font(family, style, dejavu::sans::regular()).is_err() {
                    panic!("the embedded DejaVu Sans font does not parse");
                }
            }
        }
    });
}

/// Colors in a fixed order, so a method keeps its color across plots.
pub const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

pub fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

/// A grouped bar chart: one group per x label, one bar per series in each group.
#[derive(Debug, Clone)]
pub struct Bars {
    pub title: String,
    pub y_desc: String,
    pub groups: Vec<String>,
    /// (name, color index, one value per group; NaN leaves the bar out).
    pub series: Vec<(String, usize, Vec<f64>)>,
    /// Upper end of the y axis; `None` fits the data.
    pub y_max: Option<f64>,
}

/// How a line series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    Line,
    Dashed,
    Points,
    LinePoints,
}

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub color: usize,
    pub style: Style,
    pub points: Vec<(f64, f64)>,
}

/// A line / scatter chart.
#[derive(Debug, Clone)]
pub struct Lines {
    pub title: String,
    pub x_desc: String,
    pub y_desc: String,
    pub series: Vec<Series>,
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    /// Draw the y = x diagonal (reliability diagrams, score scatter).
    pub diagonal: bool,
    /// Label the x axis with whole numbers (steps).
    pub integer_x: bool,
}

fn finite_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    if hi - lo < 1e-9 {
        return Some((lo - 0.5, hi + 0.5));
    }
    let pad = (hi - lo) * 0.05;
    Some((lo - pad, hi + pad))
}

pub fn draw_bars(area: &Area, spec: &Bars) -> anyhow::Result<()> {
    let n = spec.groups.len().max(1);
    let m = spec.series.len().max(1);
    let data_max = spec
        .series
        .iter()
        .flat_map(|s| s.2.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let y_max = spec
        .y_max
        .unwrap_or(if data_max > 0.0 { data_max * 1.35 } else { 1.0 });
    let groups = spec.groups.clone();
    let label = move |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < groups.len() {
            groups[i as usize].clone()
        } else {
            String::new()
        }
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&spec.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0f64..y_max)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&label)
        .y_desc(spec.y_desc.as_str())
        .label_style(("sans-serif", 15))
        .light_line_style(WHITE)
        .draw()
        .map_err(pe)?;
    let width = 0.8 / m as f64;
    for (si, (name, c, values)) in spec.series.iter().enumerate() {
        let col = color(*c);
        let bars: Vec<Rectangle<(f64, f64)>> = values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(g, v)| {
                let x0 = g as f64 - 0.4 + si as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width * 0.92, *v)], col.filled())
            })
            .collect();
        chart
            .draw_series(bars)
            .map_err(pe)?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], col.filled()));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)
}

pub fn draw_lines(area: &Area, spec: &Lines) -> anyhow::Result<()> {
    let xs = spec
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = spec
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1));
    let (x0, x1) = spec
        .x_range
        .or_else(|| finite_range(xs))
        .unwrap_or((0.0, 1.0));
    let (y0, y1) = spec
        .y_range
        .or_else(|| finite_range(ys))
        .unwrap_or((0.0, 1.0));
    let mut chart = ChartBuilder::on(area)
        .caption(&spec.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(pe)?;
    let int_fmt = |x: &f64| format!("{x:.0}");
    let mut mesh = chart.configure_mesh();
    if spec.integer_x {
        mesh.x_label_formatter(&int_fmt);
    }
    mesh.x_desc(spec.x_desc.as_str())
        .y_desc(spec.y_desc.as_str())
        .label_style(("sans-serif", 15))
        .light_line_style(WHITE)
        .draw()
        .map_err(pe)?;
    if spec.diagonal {
        let (lo, hi) = (x0.max(y0), x1.min(y1));
        chart
            .draw_series(DashedLineSeries::new(
                vec![(lo, lo), (hi, hi)],
                6,
                4,
                BLACK.mix(0.5).stroke_width(1),
            ))
            .map_err(pe)?;
    }
    let mut any_label = false;
    for s in &spec.series {
        let col = color(s.color);
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        let anno = match s.style {
            Style::Line => chart
                .draw_series(LineSeries::new(pts, col.stroke_width(2)))
                .map_err(pe)?,
            Style::Dashed => chart
                .draw_series(DashedLineSeries::new(pts, 6, 4, col.stroke_width(2)))
                .map_err(pe)?,
            Style::Points => chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new(*p, 2, col.mix(0.6).filled())),
                )
                .map_err(pe)?,
            Style::LinePoints => {
                chart
                    .draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
                    .map_err(pe)?;
                chart
                    .draw_series(pts.iter().map(|p| Circle::new(*p, 4, col.filled())))
                    .map_err(pe)?
            }
        };
        if !s.name.is_empty() {
            any_label = true;
            if s.style == Style::Points {
                anno.label(s.name.as_str())
                    .legend(move |(x, y)| Circle::new((x + 8, y), 4, col.filled()));
            } else if s.style == Style::Dashed {
                anno.label(s.name.as_str()).legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (6, 0)], col.stroke_width(2))
                        + PathElement::new(vec![(10, 0), (16, 0)], col.stroke_width(2))
                });
            } else {
                anno.label(s.name.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], col.stroke_width(2))
                });
            }
        }
    }
    if any_label {
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    Ok(())
}

/// One chart on the page.
#[derive(Debug, Clone)]
pub enum Panel {
    Bars(Bars),
    Lines(Lines),
}

/// Renders `panels` on a grid of `cols` columns into a PNG of `panel_size` pixels per panel.
pub fn render(
    path: &Path,
    panels: &[Panel],
    cols: usize,
    panel_size: (u32, u32),
) -> anyhow::Result<()> {
    register_fonts();
    anyhow::ensure!(
        !panels.is_empty(),
        "no panels to plot into {}",
        path.display()
    );
    let cols = cols.clamp(1, panels.len());
    let rows = panels.len().div_ceil(cols);
    let size = (panel_size.0 * cols as u32, panel_size.1 * rows as u32);
    {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        root.fill(&WHITE).map_err(pe)?;
        for (area, panel) in root.split_evenly((rows, cols)).iter().zip(panels) {
            match panel {
                Panel::Bars(b) => draw_bars(area, b)?,
                Panel::Lines(l) => draw_lines(area, l)?,
            }
        }
        root.present()
            .map_err(|e| anyhow::anyhow!("writing {}: {e:?}", path.display()))?;
    }
    Ok(())
}
