//! What the trial examples share: a mean with its confidence interval, and a mean curve drawn
//! with its band.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// Mean and the half-width of its 95 % confidence interval (normal, 1.96 s/√n).
pub(crate) fn mean_ci(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, 1.96 * (var / n).sqrt())
}

/// Per step of `runs` (one trace per trial), the mean and its 95 % band: (mean, low, high).
pub(crate) fn mean_band(runs: &[Vec<f64>]) -> Vec<(f64, f64, f64)> {
    (0..runs[0].len())
        .map(|k| {
            let at: Vec<f64> = runs.iter().map(|t| t[k]).collect();
            let (m, c) = mean_ci(&at);
            (m, m - c, m + c)
        })
        .collect()
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// `points` (mean, low, high per step) as a line labelled `label` over its shaded band.
pub(crate) fn draw_band(
    chart: &mut Chart<'_, '_>,
    points: &[(f64, f64, f64)],
    color: RGBColor,
    shade: f64,
    label: String,
) -> Result<(), Box<dyn std::error::Error>> {
    let band: Vec<(f64, f64)> = points
        .iter()
        .enumerate()
        .map(|(k, p)| (k as f64, p.2))
        .chain(
            points
                .iter()
                .enumerate()
                .rev()
                .map(|(k, p)| (k as f64, p.1)),
        )
        .collect();
    chart.draw_series(std::iter::once(Polygon::new(
        band,
        color.mix(shade).filled(),
    )))?;
    chart
        .draw_series(LineSeries::new(
            points.iter().enumerate().map(|(k, p)| (k as f64, p.0)),
            color.stroke_width(2),
        ))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    Ok(())
}
