//! SVG charts (plotters, SVG back end, no font libraries: text is laid out by plotters'
//! built-in estimate and rendered by the viewer), each with a PNG rendering beside it
//! (resvg, with the system's fonts: DejaVu Sans where installed). The SVG depends only on
//! the data; the PNG also on the fonts installed.

use std::ops::Range;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::ReproduceError;

/// One line of a line chart.
pub(super) struct Line {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub dashed: bool,
}

/// Series colours, distinguishable in print.
pub(super) const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(0, 0, 0),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(127, 127, 127),
];

fn plot_error(e: impl std::fmt::Display) -> ReproduceError {
    ReproduceError::Plot(e.to_string())
}

/// A chart's frame.
pub(super) struct Frame<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub x: Range<f64>,
    pub y: Range<f64>,
}

/// A white canvas with the frame's caption, axes, mesh and axis labels: the part every chart
/// here shares.
fn framed_chart<'r, 'b>(
    root: &'r DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    frame: &Frame,
) -> Result<
    ChartContext<
        'r,
        SVGBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    ReproduceError,
> {
    root.fill(&WHITE).map_err(plot_error)?;
    let mut chart = ChartBuilder::on(root)
        .caption(frame.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(frame.x.clone(), frame.y.clone())
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc(frame.x_label)
        .y_desc(frame.y_label)
        .x_label_formatter(&|v| tidy(*v))
        .y_label_formatter(&|v| tidy(*v))
        .draw()
        .map_err(plot_error)?;
    Ok(chart)
}

/// Renders the SVG at `svg` to a PNG of the same name beside it.
fn png_beside(svg: &Path) -> Result<PathBuf, ReproduceError> {
    use resvg::{tiny_skia, usvg};
    let data = std::fs::read(svg).map_err(|source| ReproduceError::Io {
        path: svg.into(),
        source,
    })?;
    let mut options = usvg::Options::default();
    options.fontdb_mut().load_system_fonts();
    options.fontdb_mut().set_sans_serif_family("DejaVu Sans");
    let tree = usvg::Tree::from_data(&data, &options).map_err(plot_error)?;
    let size = tree.size().to_int_size();
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| ReproduceError::Plot(format!("{}: empty picture", svg.display())))?;
    resvg::render(&tree, tiny_skia::Transform::default(), &mut pixmap.as_mut());
    let png = svg.with_extension("png");
    pixmap.save_png(&png).map_err(plot_error)?;
    Ok(png)
}

/// A tick label without trailing zeros or a negative zero: 2.0 → "2", −0.0 → "0", 0.25 → "0.25".
pub(super) fn tidy(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" || s.is_empty() {
        "0".into()
    } else {
        s.into()
    }
}

/// Lines on one chart; points outside the y range are clipped to it, non-finite ones split
/// the line (a raw series that diverges is drawn up to where it leaves the frame).
pub(super) fn line_chart(
    path: &Path,
    frame: &Frame,
    lines: &[Line],
) -> Result<Vec<PathBuf>, ReproduceError> {
    let root = SVGBackend::new(path, (900, 560)).into_drawing_area();
    let mut chart = framed_chart(&root, frame)?;
    // Only Fig. 4 draws here: its cumulative curves rise on the left, so the legend goes
    // where they have ended.
    draw_lines(
        &mut chart,
        lines,
        frame.y.clone(),
        SeriesLabelPosition::LowerRight,
    )?;
    root.present().map_err(plot_error)?;
    Ok(vec![path.into(), png_beside(path)?])
}

/// [`line_chart`] above a second panel of `errors` on a logarithmic y axis over `error_y`.
pub(super) fn line_and_error_chart(
    path: &Path,
    frame: &Frame,
    lines: &[Line],
    error_label: &str,
    error_y: Range<f64>,
    errors: &[Line],
) -> Result<Vec<PathBuf>, ReproduceError> {
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    let (upper, lower) = root.split_vertically(560);
    let mut chart = framed_chart(&upper, frame)?;
    draw_lines(
        &mut chart,
        lines,
        frame.y.clone(),
        SeriesLabelPosition::UpperLeft,
    )?;
    let mut bottom = ChartBuilder::on(&lower)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(frame.x.clone(), error_y.clone().log_scale())
        .map_err(plot_error)?;
    bottom
        .configure_mesh()
        .x_desc(frame.x_label)
        .y_desc(error_label)
        .x_label_formatter(&|v| tidy(*v))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(plot_error)?;
    draw_lines(&mut bottom, errors, error_y, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(plot_error)?;
    Ok(vec![path.into(), png_beside(path)?])
}

fn draw_lines<'a, DB, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, Y>>,
    lines: &[Line],
    y: Range<f64>,
    legend: SeriesLabelPosition,
) -> Result<(), ReproduceError>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64>,
{
    for line in lines {
        let style = line.color.stroke_width(2);
        let (lo, hi) = (y.start, y.end);
        let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for &(x, v) in &line.points {
            if v.is_finite() {
                segments
                    .last_mut()
                    .expect("non-empty")
                    .push((x, v.clamp(lo, hi)));
            } else if !segments.last().expect("non-empty").is_empty() {
                segments.push(Vec::new());
            }
        }
        let mut first = true;
        for segment in segments.into_iter().filter(|s| !s.is_empty()) {
            let series = if line.dashed {
                chart
                    .draw_series(DashedLineSeries::new(segment, 6, 4, style))
                    .map_err(plot_error)?
            } else {
                chart
                    .draw_series(LineSeries::new(segment, style))
                    .map_err(plot_error)?
            };
            if first {
                let color = line.color;
                series.label(line.name.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
                first = false;
            }
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(legend)
        .draw()
        .map_err(plot_error)?;
    Ok(())
}

/// Points drawn as small dots.
pub(super) struct Cloud {
    pub name: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
}

/// One panel of [`scatter_panels`]: point clouds and curves in equal-aspect axes.
pub(super) struct Panel {
    pub title: String,
    pub x: Range<f64>,
    pub y: Range<f64>,
    pub clouds: Vec<Cloud>,
    pub curves: Vec<Line>,
}

/// Panels side by side in a 2 × ⌈n/2⌉ grid, one figure (Fig. 2A–D).
pub(super) fn scatter_panels(
    path: &Path,
    panels: &[Panel],
) -> Result<Vec<PathBuf>, ReproduceError> {
    let rows = panels.len().div_ceil(2);
    let root = SVGBackend::new(path, (1000, 480 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let areas = root.split_evenly((rows, 2));
    for (area, panel) in areas.iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(panel.title.as_str(), ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(panel.x.clone(), panel.y.clone())
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .x_label_formatter(&|v| tidy(*v))
            .y_label_formatter(&|v| tidy(*v))
            .draw()
            .map_err(plot_error)?;
        for Cloud {
            name,
            color,
            points,
        } in &panel.clouds
        {
            let color = *color;
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| Circle::new(p, 1, color.mix(0.5).filled())),
                )
                .map_err(plot_error)?
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 8, y), 3, color.filled()));
        }
        draw_lines(
            &mut chart,
            &panel.curves,
            panel.y.clone(),
            SeriesLabelPosition::UpperLeft,
        )?;
    }
    root.present().map_err(plot_error)?;
    Ok(vec![path.into(), png_beside(path)?])
}

/// One group of box plots: a value sample per x position.
pub(super) struct BoxGroup {
    pub name: String,
    pub color: RGBColor,
    /// `samples[k]` is drawn at x = k.
    pub samples: Vec<Vec<f64>>,
}

/// Quartiles by linear interpolation between order statistics (type 7).
pub(super) fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = (sorted.len() - 1) as f64 * q;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Box plots over x = 0, 1, …: box from the first to the third quartile, median line,
/// whiskers to the most extreme sample within 1.5 IQR, outliers as dots. Groups are placed
/// side by side at each x.
pub(super) fn box_chart(
    path: &Path,
    frame: &Frame,
    groups: &[BoxGroup],
) -> Result<Vec<PathBuf>, ReproduceError> {
    let root = SVGBackend::new(path, (1000, 560)).into_drawing_area();
    let mut chart = framed_chart(&root, frame)?;
    let slot = 0.8 / groups.len().max(1) as f64;
    let half = slot * 0.4;
    for (g, group) in groups.iter().enumerate() {
        let offset = -0.4 + slot * (g as f64 + 0.5);
        let color = group.color;
        let mut elements: Vec<DynElement<'static, SVGBackend, (f64, f64)>> = Vec::new();
        for (k, sample) in group.samples.iter().enumerate() {
            let mut sorted: Vec<f64> = sample.iter().copied().filter(|v| v.is_finite()).collect();
            if sorted.is_empty() {
                continue;
            }
            sorted.sort_by(f64::total_cmp);
            let (q1, q2, q3) = (
                quantile(&sorted, 0.25),
                quantile(&sorted, 0.5),
                quantile(&sorted, 0.75),
            );
            let iqr = q3 - q1;
            let low = sorted
                .iter()
                .copied()
                .find(|&v| v >= q1 - 1.5 * iqr)
                .unwrap_or(q1);
            let high = sorted
                .iter()
                .rev()
                .copied()
                .find(|&v| v <= q3 + 1.5 * iqr)
                .unwrap_or(q3);
            let x = k as f64 + offset;
            elements.push(
                Rectangle::new([(x - half, q1), (x + half, q3)], color.stroke_width(1)).into_dyn(),
            );
            elements.push(
                PathElement::new(vec![(x - half, q2), (x + half, q2)], color.stroke_width(2))
                    .into_dyn(),
            );
            elements
                .push(PathElement::new(vec![(x, q3), (x, high)], color.stroke_width(1)).into_dyn());
            elements
                .push(PathElement::new(vec![(x, q1), (x, low)], color.stroke_width(1)).into_dyn());
            for &v in sorted.iter().filter(|&&v| v < low || v > high) {
                elements.push(Circle::new((x, v.min(frame.y.end)), 2, color.filled()).into_dyn());
            }
        }
        chart
            .draw_series(elements)
            .map_err(plot_error)?
            .label(group.name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], color.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(plot_error)?;
    root.present().map_err(plot_error)?;
    Ok(vec![path.into(), png_beside(path)?])
}
