//! Fig. 4: the distribution of |error| of the link probabilities over 200 random controls
//! × the 6 links of the Table I team (Q = diag(0.04, 0.04), ρ = 5 m, each move < 1 m),
//! against a 1000-sample Monte Carlo as in the paper, and against the exact method (the
//! Monte Carlo's own noise, √(p(1−p)/1000) ≤ 1.6 %, is then out of the comparison).

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use clamp_domain::link::{LinkQuery, Method, NodeBelief, link_seed, predict};

use super::plot::{Frame, Line, PALETTE, line_chart};
use super::stats::{max, mean, quantile};
use super::{ReproduceError, write_csv, write_text};

pub(super) const CONTROLS: usize = 200;
pub(super) const MONTE_CARLO_SAMPLES: u32 = 1000;
const SEED: u64 = 4;
const RANGE: f64 = 5.0;

/// Table I: anchor A, robots r1–r3.
pub(super) const NODES: [(&str, [f64; 2]); 4] = [
    ("A", [0.0, 0.0]),
    ("r1", [0.0, 3.0]),
    ("r2", [3.0, 5.0]),
    ("r3", [4.0, 2.0]),
];
/// Table I's link order.
pub(super) const LINKS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];

/// One link under one control.
pub(super) struct Sample {
    pub control: usize,
    pub link: usize,
    pub mean_distance: f64,
    pub paper: f64,
    pub exact: f64,
    pub monte_carlo: f64,
}

/// The 1200 link predictions. Positions are known before the move (Σ = 0): as in the
/// paper's set-up, the only randomness is the motion noise of the move itself.
pub(super) fn samples() -> Vec<Sample> {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let q = Matrix2::identity() * 0.04;
    let mut out = Vec::with_capacity(CONTROLS * LINKS.len());
    for control in 0..CONTROLS {
        let moves: Vec<Vector2<f64>> = NODES
            .iter()
            .enumerate()
            .map(|(i, _)| {
                if i == 0 {
                    return Vector2::zeros();
                }
                let length: f64 = rng.random_range(0.0..1.0);
                let angle: f64 = rng.random_range(0.0..2.0 * PI);
                Vector2::new(length * angle.cos(), length * angle.sin())
            })
            .collect();
        let node = |i: usize| {
            let p = Vector2::new(NODES[i].1[0], NODES[i].1[1]);
            if i == 0 {
                NodeBelief::fixed(p)
            } else {
                NodeBelief {
                    mean: p,
                    covariance: Matrix2::zeros(),
                    control: moves[i],
                    motion_noise: q,
                }
            }
        };
        for (link, &(a, b)) in LINKS.iter().enumerate() {
            let query = LinkQuery {
                a: node(a),
                b: node(b),
                cross_covariance: None,
                range: RANGE,
            };
            let mc = Method::MonteCarlo {
                samples: MONTE_CARLO_SAMPLES,
                seed: link_seed(SEED, (control * LINKS.len() + link) as u64),
            };
            let exact = predict(&query, Method::Exact);
            out.push(Sample {
                control,
                link,
                mean_distance: exact.mean_distance,
                paper: predict(&query, Method::Paper { degree: 150 }).probability,
                exact: exact.probability,
                monte_carlo: predict(&query, mc).probability,
            });
        }
    }
    out
}

fn ecdf(errors: &[f64]) -> Vec<(f64, f64)> {
    let mut sorted = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    let mut points = vec![(0.0, 0.0)];
    for (i, e) in sorted.iter().enumerate() {
        points.push((*e, i as f64 / n));
        points.push((*e, (i + 1) as f64 / n));
    }
    points
}

pub(super) fn run(out: &Path) -> Result<Vec<PathBuf>, ReproduceError> {
    let samples = samples();
    let mut written = vec![write_csv(
        &out.join("fig4.csv"),
        &[
            "control",
            "link",
            "nodes",
            "mean_distance",
            "paper_deg150",
            "exact",
            "monte_carlo_1000",
        ],
        samples.iter().map(|s| {
            let (a, b) = LINKS[s.link];
            vec![
                s.control.to_string(),
                (s.link + 1).to_string(),
                format!("{}-{}", NODES[a].0, NODES[b].0),
                s.mean_distance.to_string(),
                s.paper.to_string(),
                s.exact.to_string(),
                s.monte_carlo.to_string(),
            ]
        }),
    )?];
    type Error = fn(&Sample) -> f64;
    let comparisons: [(&str, Error); 3] = [
        ("Algorithm 1 − Monte Carlo (1000 samples)", |s| {
            (s.paper - s.monte_carlo).abs()
        }),
        ("exact − Monte Carlo (1000 samples)", |s| {
            (s.exact - s.monte_carlo).abs()
        }),
        ("Algorithm 1 − exact", |s| (s.paper - s.exact).abs()),
    ];
    let uncertain: Vec<&Sample> = samples
        .iter()
        .filter(|s| (0.01..=0.99).contains(&s.exact))
        .collect();
    let mut table = format!(
        "{} link predictions ({} controls × {} links); {} of them uncertain (0.01 ≤ exact ≤ 0.99).\n\n\
         | abs error | mean | median | 95th pct | max | max over uncertain links |\n| --- | --- | --- | --- | --- | --- |\n",
        samples.len(),
        CONTROLS,
        LINKS.len(),
        uncertain.len()
    );
    let mut lines = Vec::new();
    for (k, (name, error)) in comparisons.iter().enumerate() {
        let all: Vec<f64> = samples.iter().map(error).collect();
        let some: Vec<f64> = uncertain.iter().map(|s| error(s)).collect();
        table.push_str(&format!(
            "| {name} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
            mean(&all),
            quantile(&all, 0.5),
            quantile(&all, 0.95),
            max(&all),
            max(&some),
        ));
        lines.push(Line {
            name: (*name).into(),
            points: ecdf(&some),
            color: PALETTE[k],
            dashed: false,
        });
    }
    lines.push(Line {
        name: "the paper's bound, 7 %".into(),
        points: vec![(0.07, 0.0), (0.07, 1.0)],
        color: PALETTE[3],
        dashed: true,
    });
    written.push(write_text(&out.join("fig4.md"), &table)?);
    let path = out.join("fig4_errors.svg");
    written.extend(line_chart(
        &path,
        &Frame {
            title: "Fig. 4: cumulative distribution of |error| over the uncertain links",
            x_label: "|error| of P(connected)",
            y_label: "fraction of links",
            x: 0.0..0.08,
            y: 0.0..1.0,
        },
        &lines,
    )?);
    Ok(written)
}
