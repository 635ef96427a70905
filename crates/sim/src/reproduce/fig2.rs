//! Fig. 2: P(connected) against ρ for one pair of nodes, Case 1 and Case 2 (covariances ten
//! times smaller): the raw truncated series, eq. (10), at several degrees — summed in
//! float64 (the domain's) and in arbitrary precision ([`super::hiprec`]) — the paper's
//! Algorithm 1, the exact method and Monte Carlo; below, each one's error against the exact
//! value on a log scale.
//!
//! The paper does not print its means and covariances; ours put the mean distance at 5 m
//! so that Case 2's "increasing surface" lies at 4 < ρ < 6 as in Fig. 2H. This is the one
//! Fig. 2 set-up of the documentation (`docs/reproduction.md`).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix2, Vector2};

use clamp_domain::link::{Method, RelativeGaussian, link_seed, predict_relative};

use super::hiprec::{HighPrecisionSeries, PRECISION};
use super::plot::{Cloud, Frame, Line, PALETTE, Panel, line_and_error_chart, scatter_panels};
use super::stats::max;
use super::{ReproduceError, write_csv, write_text};

/// Raw series degrees shown (the paper's Fig. 2E–H show several; 150 is its choice).
pub(super) const DEGREES: [u32; 4] = [5, 20, 50, 150];
/// Monte Carlo samples per ρ (reference; standard error ≤ 0.0016).
pub(super) const MONTE_CARLO_SAMPLES: u32 = 100_000;
const SEED: u64 = 2;
/// Points per cloud of Fig. 2A–D.
const CLOUD_SAMPLES: usize = 1000;
/// ρ from 0.05 m to 10 m.
const RHO_STEPS: usize = 200;

/// Node beliefs of Case 1 (Fig. 2A): μ₁, Σ₁, μ₂, Σ₂.
pub(super) fn case_one() -> (Vector2<f64>, Matrix2<f64>, Vector2<f64>, Matrix2<f64>) {
    (
        Vector2::new(1.0, 1.0),
        Matrix2::new(0.6, 0.2, 0.2, 0.4),
        Vector2::new(4.0, 5.0),
        Matrix2::new(0.5, -0.1, -0.1, 0.7),
    )
}

/// Δ = p₁ − p₂ of a case, covariances scaled by `scale` (1 or 0.1).
pub(super) fn relative(scale: f64) -> RelativeGaussian {
    let (m1, s1, m2, s2) = case_one();
    RelativeGaussian {
        mean: m1 - m2,
        covariance: (s1 + s2) * scale,
    }
}

struct Curve {
    rho: Vec<f64>,
    raw: Vec<Vec<f64>>,
    /// The same truncated sums in [`PRECISION`]-bit arithmetic.
    high: Vec<Vec<f64>>,
    paper: Vec<f64>,
    exact: Vec<f64>,
    monte_carlo: Vec<f64>,
}

fn curve(case: usize, scale: f64) -> Curve {
    let rel = relative(scale);
    let rho: Vec<f64> = (1..=RHO_STEPS)
        .map(|i| i as f64 * 10.0 / RHO_STEPS as f64)
        .collect();
    let at = |method| {
        rho.iter()
            .map(|&r| predict_relative(&rel, r, method))
            .collect::<Vec<_>>()
    };
    let top = *DEGREES.iter().max().expect("degrees") as usize;
    let series = HighPrecisionSeries::new(&rel, top, PRECISION);
    Curve {
        high: DEGREES
            .iter()
            .map(|&degree| {
                rho.iter()
                    .map(|&r| series.sum(r, degree as usize))
                    .collect()
            })
            .collect(),
        raw: DEGREES
            .iter()
            .map(|&degree| {
                at(Method::Series { degree })
                    .iter()
                    .map(|p| p.raw_series.unwrap_or(f64::NAN))
                    .collect()
            })
            .collect(),
        paper: at(Method::Paper { degree: 150 })
            .iter()
            .map(|p| p.probability)
            .collect(),
        exact: at(Method::Exact).iter().map(|p| p.probability).collect(),
        monte_carlo: rho
            .iter()
            .enumerate()
            .map(|(i, &r)| {
                let seed = link_seed(SEED + case as u64, i as u64);
                let method = Method::MonteCarlo {
                    samples: MONTE_CARLO_SAMPLES,
                    seed,
                };
                predict_relative(&rel, r, method).probability
            })
            .collect(),
        rho,
    }
}

fn errors(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).collect()
}

/// First ρ from which the raw series is more than 0.01 off the exact value and stays off
/// (an inflection point, InP, of Fig. 2E), if any.
fn inflection(rho: &[f64], raw: &[f64], exact: &[f64]) -> Option<f64> {
    let bad: Vec<bool> = raw
        .iter()
        .zip(exact)
        .map(|(r, e)| !r.is_finite() || (r - e).abs() > 0.01)
        .collect();
    let last_good = bad.iter().rposition(|b| !b)?;
    (last_good + 1 < rho.len()).then(|| rho[last_good + 1])
}

pub(super) fn run(out: &Path) -> Result<Vec<PathBuf>, ReproduceError> {
    let mut written = Vec::new();
    let mut table = String::from(
        "| case | method | max abs error vs exact | max abs error vs exact, 4 ≤ ρ ≤ 6 | raw series leaves exact (±0.01) from ρ = | max abs error of the raw (unclamped) sum |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for (case, scale) in [(1, 1.0), (2, 0.1)] {
        let c = curve(case, scale);
        let mut header = vec!["rho".to_owned()];
        header.extend(DEGREES.iter().map(|d| format!("series_raw_deg{d}")));
        header.extend(
            DEGREES
                .iter()
                .map(|d| format!("series_high_precision_deg{d}")),
        );
        header.extend(["paper_deg150".into(), "exact".into(), "monte_carlo".into()]);
        let header_refs: Vec<&str> = header.iter().map(String::as_str).collect();
        written.push(write_csv(
            &out.join(format!("fig2_case{case}.csv")),
            &header_refs,
            (0..c.rho.len()).map(|i| {
                let mut row = vec![c.rho[i].to_string()];
                row.extend(c.raw.iter().map(|r| r[i].to_string()));
                row.extend(c.high.iter().map(|r| r[i].to_string()));
                row.extend([
                    c.paper[i].to_string(),
                    c.exact[i].to_string(),
                    c.monte_carlo[i].to_string(),
                ]);
                row
            }),
        )?);
        let window: Vec<usize> = (0..c.rho.len())
            .filter(|&i| (4.0..=6.0).contains(&c.rho[i]))
            .collect();
        let windowed = |v: &[f64]| -> Vec<f64> { window.iter().map(|&i| v[i]).collect() };
        for (arithmetic, sums) in [("float64", &c.raw), ("high precision", &c.high)] {
            for (d, raw) in DEGREES.iter().zip(sums) {
                let clamped: Vec<f64> = raw
                    .iter()
                    .map(|&r| clamp_domain::link::clamp_probability(r))
                    .collect();
                table.push_str(&format!(
                    "| {case} | series deg {d}, {arithmetic} (clamped) | {:.4} | {:.4} | {} | {:.1e} |\n",
                    max(&errors(&clamped, &c.exact)),
                    max(&errors(&windowed(&clamped), &windowed(&c.exact))),
                    inflection(&c.rho, raw, &c.exact)
                        .map_or("never".into(), |r| format!("{r:.2} m")),
                    max(&errors(raw, &c.exact)),
                ));
            }
        }
        for (name, v) in [
            ("Algorithm 1, deg 150", &c.paper),
            ("Monte Carlo 10⁵", &c.monte_carlo),
        ] {
            table.push_str(&format!(
                "| {case} | {name} | {:.4} | {:.4} | | |\n",
                max(&errors(v, &c.exact)),
                max(&errors(&windowed(v), &windowed(&c.exact))),
            ));
        }
        let mut lines: Vec<Line> = DEGREES
            .iter()
            .zip(&c.raw)
            .enumerate()
            .map(|(k, (d, raw))| Line {
                name: format!("raw series deg {d}, float64 (dashed; clipped to the frame)"),
                points: c.rho.iter().copied().zip(raw.iter().copied()).collect(),
                color: PALETTE[4 + k],
                dashed: true,
            })
            .collect();
        lines.push(Line {
            name: "raw series deg 150, high precision (solid black)".into(),
            points: c
                .rho
                .iter()
                .copied()
                .zip(c.high[3].iter().copied())
                .collect(),
            color: PALETTE[3],
            dashed: false,
        });
        let solid = [
            ("exact", &c.exact, PALETTE[0]),
            ("Monte Carlo 10⁵", &c.monte_carlo, PALETTE[2]),
            ("Algorithm 1, deg 150 (on top)", &c.paper, PALETTE[1]),
        ];
        for (name, v, color) in solid {
            lines.push(Line {
                name: name.into(),
                points: c.rho.iter().copied().zip(v.iter().copied()).collect(),
                color,
                dashed: false,
            });
        }
        // Error panel: |method − exact|, floored at 1e-16 for the log scale.
        let floor = 1e-16;
        let error_line = |name: &str, v: &[f64], color, dashed| Line {
            name: name.into(),
            points: c
                .rho
                .iter()
                .zip(v.iter().zip(&c.exact))
                .map(|(&r, (x, e))| (r, ((x - e).abs()).max(floor)))
                .collect(),
            color,
            dashed,
        };
        let error_lines = vec![
            error_line("raw deg 150, float64", &c.raw[3], PALETTE[7], true),
            error_line("raw deg 150, high precision", &c.high[3], PALETTE[3], false),
            error_line("raw deg 50, high precision", &c.high[2], PALETTE[6], false),
            error_line("Monte Carlo 10⁵", &c.monte_carlo, PALETTE[2], false),
            error_line("Algorithm 1, deg 150", &c.paper, PALETTE[1], false),
        ];
        let title = format!(
            "Fig. 2, case {case}: |mu| = 5 m, Sigma = {} (Sigma1 + Sigma2)",
            if case == 1 { "1 x" } else { "0.1 x" }
        );
        let path = out.join(format!("fig2_case{case}.svg"));
        written.extend(line_and_error_chart(
            &path,
            &Frame {
                title: &title,
                x_label: "range rho (m)",
                y_label: "P(connected)",
                x: 0.0..10.0,
                y: -0.5..1.5,
            },
            &lines,
            "|error| against exact (floor 1e-16)",
            floor..1e3,
            &error_lines,
        )?);
    }
    written.push(write_text(&out.join("fig2.md"), &table)?);
    written.extend(distributions(out)?);
    Ok(written)
}

/// The ellipse {x : (x − μ)ᵀ Σ⁻¹ (x − μ) = radius²}, as a closed line.
fn ellipse(mean: Vector2<f64>, covariance: &Matrix2<f64>, radius: f64) -> Vec<(f64, f64)> {
    let (l, v) = clamp_domain::link::eigen_sorted(covariance);
    (0..=120)
        .map(|i| {
            let t = i as f64 * std::f64::consts::TAU / 120.0;
            let p = mean
                + v * Vector2::new(
                    radius * l[0].max(0.0).sqrt() * t.cos(),
                    radius * l[1].max(0.0).sqrt() * t.sin(),
                );
            (p.x, p.y)
        })
        .collect()
}

fn cloud(mean: Vector2<f64>, covariance: &Matrix2<f64>, seed: u64) -> Vec<(f64, f64)> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..CLOUD_SAMPLES)
        .map(|_| {
            let p = mean + crate::world::sample_gaussian(covariance, &mut rng);
            (p.x, p.y)
        })
        .collect()
}

/// Fig. 2A–D: the two nodes' distributions and that of Δ = p₁ − p₂ with the range circle
/// ρ = 5 m about the origin, for Case 1 (A, B) and Case 2 (C, D): samples and 3σ ellipses.
fn distributions(out: &Path) -> Result<Vec<PathBuf>, ReproduceError> {
    let (m1, s1, m2, s2) = case_one();
    let mut panels = Vec::new();
    for (case, scale, letters) in [(1, 1.0, ["A", "B"]), (2, 0.1, ["C", "D"])] {
        let (s1, s2) = (s1 * scale, s2 * scale);
        let seed = |k: u64| link_seed(SEED + 10 * case, k);
        let curve = |name: &str, points, color| Line {
            name: name.into(),
            points,
            color,
            dashed: false,
        };
        panels.push(Panel {
            title: format!("{}: case {case}, nodes 1 and 2", letters[0]),
            x: -2.0..7.0,
            y: -1.5..7.5,
            clouds: vec![
                Cloud {
                    name: "node 1".into(),
                    color: PALETTE[0],
                    points: cloud(m1, &s1, seed(1)),
                },
                Cloud {
                    name: "node 2".into(),
                    color: PALETTE[1],
                    points: cloud(m2, &s2, seed(2)),
                },
            ],
            curves: vec![
                curve("3 sigma, node 1", ellipse(m1, &s1, 3.0), PALETTE[0]),
                curve("3 sigma, node 2", ellipse(m2, &s2, 3.0), PALETTE[1]),
            ],
        });
        let rel = relative(scale);
        let circle: Vec<(f64, f64)> = (0..=120)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / 120.0;
                (5.0 * t.cos(), 5.0 * t.sin())
            })
            .collect();
        panels.push(Panel {
            title: format!(
                "{}: case {case}, Delta = p1 - p2 ~ N(mu, Sigma1 + Sigma2)",
                letters[1]
            ),
            x: -8.0..2.0,
            y: -8.0..2.0,
            clouds: vec![Cloud {
                name: "Delta".into(),
                color: PALETTE[2],
                points: cloud(rel.mean, &rel.covariance, seed(3)),
            }],
            curves: vec![
                curve(
                    "3 sigma (the 3-delta area)",
                    ellipse(rel.mean, &rel.covariance, 3.0),
                    PALETTE[2],
                ),
                curve("range rho = 5 m", circle, PALETTE[3]),
            ],
        });
    }
    scatter_panels(&out.join("fig2_distributions.svg"), &panels)
}
