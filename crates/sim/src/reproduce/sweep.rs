//! `reproduce sweep`: Table II over the choices the paper leaves unstated — the measurement
//! noise, the initial covariance, the tie rule, the step at which "final" is read — on three
//! independent seed sets, with percentile-bootstrap 95 % confidence intervals, so that the
//! paper's 0.0827 / 0.1794 (linear) and 0.3218 / 0.3415 (range) can be placed.
//!
//! Policies: OS-MDP with Algorithm 1 as published (independent nodes), A-optimality, and
//! A-optimality with ties broken by the expected trace. Within a cell every policy faces the
//! same seeds (common random numbers), so improvements are bootstrapped paired.

use std::path::{Path, PathBuf};

use clamp_domain::link::link_seed;
use clamp_domain::planner::TieBreak;

use super::stats::{BOOTSTRAP_RESAMPLES, Interval, bootstrap, mean, mean_at, variance};
use super::table2::{
    self, ALGORITHM_1, Kind, TieRule, Variant, beats_best, improvement, parallel, run_trial,
};
use super::{ReproduceError, write_csv, write_text};

/// The sweep's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct SweepConfig {
    /// Trials per seed set (the paper's 200).
    pub trials: usize,
    /// Steps run; the tables read steps [`REPORT_STEPS`] that are ≤ this.
    pub steps: usize,
    pub seed_sets: usize,
    pub resamples: usize,
}

impl SweepConfig {
    pub(super) fn full() -> Self {
        Self {
            trials: 200,
            steps: 25,
            seed_sets: 3,
            resamples: BOOTSTRAP_RESAMPLES,
        }
    }

    pub(super) fn quick() -> Self {
        Self {
            trials: 4,
            steps: 13,
            seed_sets: 2,
            resamples: 200,
        }
    }
}

/// Measurement noise variance: per axis (linear, m²) or of the range (m²).
pub(super) const NOISES: [f64; 2] = [0.001, 0.01];
/// Initial covariance P₀ = p·I per robot (m²).
pub(super) const INITIAL_COVARIANCES: [f64; 2] = [0.01, 0.1];
/// Step 13: the leader reaches its goal; 20: Table II's; 25: five steps later.
pub(super) const REPORT_STEPS: [usize; 3] = [table2::LEADER_ARRIVES, 20, 25];
const POLICIES: [Kind; 3] = [
    Kind::OsMdp {
        method: ALGORITHM_1,
        correlated: false,
    },
    Kind::AOptimality,
    Kind::AOptimalityExpectedTrace,
];
/// Seed sets 1, 2, …: trial seeds `link_seed(SEED_SET_BASE + set, trial)`; set 0 is Table
/// II's own seeds (1000 + trial, ties from `link_seed(77, trial)`).
const SEED_SET_BASE: u64 = 5000;
const BOOTSTRAP_SEED: u64 = 24;

/// The paper's Table II, final step: (OS-MDP, A-optimality) means per model.
pub(super) fn paper_means(model: &str) -> (f64, f64) {
    if model == "linear" {
        (0.0827, 0.1794)
    } else {
        (0.3218, 0.3415)
    }
}

/// One cell of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cell {
    model: &'static str,
    noise: f64,
    initial: f64,
    tie: TieRule,
}

/// The grid of `model`. The range model is run with ties first only: its planner ties in
/// ≤ 0.3 % of steps (Table II), where both tie rules give the same result.
fn cells(model: &'static str) -> Vec<Cell> {
    let ties: &[TieRule] = if model == "linear" {
        &[TieRule::First, TieRule::Random]
    } else {
        &[TieRule::First]
    };
    let mut out = Vec::new();
    for noise in NOISES {
        for initial in INITIAL_COVARIANCES {
            for &tie in ties {
                out.push(Cell {
                    model,
                    noise,
                    initial,
                    tie,
                });
            }
        }
    }
    out
}

fn scenario(cell: &Cell, kind: Kind, set: usize, trial: usize, steps: usize) -> crate::Scenario {
    let variant = Variant {
        kind,
        tie: cell.tie,
    };
    let mut s = table2::trial_scenario(
        table2::model(cell.model, cell.noise),
        &variant,
        trial,
        steps,
    );
    s.initial_covariance = [[cell.initial, 0.0], [0.0, cell.initial]];
    if set > 0 {
        s.seed = link_seed(SEED_SET_BASE + set as u64, trial as u64);
        if let TieBreak::Random { .. } = s.tie_break {
            s.tie_break = TieBreak::Random {
                seed: link_seed(SEED_SET_BASE + 100 + set as u64, trial as u64),
            };
        }
    }
    s
}

/// Leader traces per policy, trial-major over the seed sets: `traces[p][set·trials + i][k]`.
fn run_cell(cell: &Cell, config: &SweepConfig) -> Result<Vec<Vec<Vec<f64>>>, ReproduceError> {
    POLICIES
        .iter()
        .map(|&kind| {
            let variant = Variant {
                kind,
                tie: cell.tie,
            };
            parallel(config.seed_sets * config.trials, |n| {
                let (set, trial) = (n / config.trials, n % config.trials);
                let s = scenario(cell, kind, set, trial, config.steps);
                Ok(run_trial(&s, &variant)?.traces)
            })
        })
        .collect()
}

fn label(kind: Kind) -> &'static str {
    match kind {
        Kind::OsMdp { .. } => "OS-MDP (Algorithm 1)",
        Kind::AOptimality => "A-optimality",
        Kind::AOptimalityExpectedTrace => "A-optimality (ties by expected trace)",
    }
}

fn noise_label(model: &str) -> &'static str {
    if model == "linear" { "r" } else { "σ²" }
}

pub(super) fn run(out: &Path, config: &SweepConfig) -> Result<Vec<PathBuf>, ReproduceError> {
    let mut steps: Vec<usize> = REPORT_STEPS
        .into_iter()
        .filter(|&k| k <= config.steps)
        .collect();
    if steps.is_empty() {
        steps.push(config.steps);
    }
    let mut policy_rows = Vec::new();
    let mut comparison_rows = Vec::new();
    let mut md = format!(
        "{} seed sets × {} trials per cell (seed set 0 is Table II's), {} steps; mean leader \
         trace(P) with a percentile-bootstrap 95 % interval over the {} trials ({} resamples; \
         improvements paired, since the policies of a cell share their seeds). \"beats best\": \
         share of OS-MDP trials below A-optimality's best trial, per seed set of {} (min–max).\n\n",
        config.seed_sets,
        config.trials,
        config.steps,
        config.seed_sets * config.trials,
        config.resamples,
        config.trials,
    );
    let mut where_md = String::from(
        "### Where the paper's numbers fall (steps 13, 20, 25 over the grid)\n\n\
         Means and improvements are the cells' point estimates (min–max over the cells); \
         \"holds\": the number of cells whose 95 % interval contains the paper's value.\n\n\
         | model | step | OS-MDP | holds paper's | A-optimality | holds paper's | A-opt. (expected trace) | holds paper's A-opt. | improvement vs A-opt. | vs A-opt. (expected trace) | holds paper's improvement (vs A-opt. / vs expected trace) |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let mut cell_index = 0u64;
    for model in ["linear", "range"] {
        let (paper_ours, paper_base) = paper_means(model);
        md.push_str(&format!(
            "### {model} model\n\n| {} | P₀ | ties | step | {} | {} | {} | improvement vs A-opt. | vs A-opt. (expected trace) | beats best |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
            noise_label(model),
            label(POLICIES[0]),
            label(POLICIES[1]),
            label(POLICIES[2]),
        ));
        // Per step: the intervals of every cell, for the summary.
        let mut collected: Vec<Vec<[Interval; 5]>> = vec![Vec::new(); steps.len()];
        {
            for cell in cells(model) {
                {
                    let Cell {
                        noise,
                        initial,
                        tie,
                        ..
                    } = cell;
                    let traces = run_cell(&cell, config)?;
                    cell_index += 1;
                    for (si, &k) in steps.iter().enumerate() {
                        let at: Vec<Vec<f64>> = traces
                            .iter()
                            .map(|p| p.iter().map(|t| t[k]).collect())
                            .collect();
                        let n = at[0].len();
                        let seed = |stat: u64| {
                            link_seed(BOOTSTRAP_SEED, cell_index * 64 + si as u64 * 8 + stat)
                        };
                        let means: Vec<Interval> = at
                            .iter()
                            .enumerate()
                            .map(|(p, v)| {
                                bootstrap(n, config.resamples, seed(p as u64), |ix| mean_at(v, ix))
                            })
                            .collect();
                        let gains: Vec<Interval> = [1, 2]
                            .into_iter()
                            .map(|b| {
                                bootstrap(n, config.resamples, seed(3 + b as u64), |ix| {
                                    improvement(mean_at(&at[b], ix), mean_at(&at[0], ix))
                                })
                            })
                            .collect();
                        let per_set =
                            |v: &[f64]| -> Vec<f64> { v.chunks(config.trials).map(mean).collect() };
                        let beats: Vec<f64> = at[0]
                            .chunks(config.trials)
                            .zip(at[1].chunks(config.trials))
                            .map(|(o, b)| beats_best(o, b).below_best)
                            .collect();
                        let range_of = |v: &[f64]| {
                            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
                            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                            (lo, hi)
                        };
                        let (beat_lo, beat_hi) = range_of(&beats);
                        md.push_str(&format!(
                            "| {noise} | {initial} I | {} | {k} | {} | {} | {} | {} % | {} % | {:.0}–{:.0} % |\n",
                            tie.label(),
                            means[0].show(4),
                            means[1].show(4),
                            means[2].show(4),
                            gains[0].show(1),
                            gains[1].show(1),
                            100.0 * beat_lo,
                            100.0 * beat_hi,
                        ));
                        for (p, kind) in POLICIES.iter().enumerate() {
                            let mut row = vec![
                                model.to_owned(),
                                noise.to_string(),
                                initial.to_string(),
                                tie.label().to_owned(),
                                k.to_string(),
                                label(*kind).to_owned(),
                                n.to_string(),
                                means[p].estimate.to_string(),
                                means[p].lower.to_string(),
                                means[p].upper.to_string(),
                                variance(&at[p]).to_string(),
                            ];
                            row.push(
                                per_set(&at[p])
                                    .iter()
                                    .map(f64::to_string)
                                    .collect::<Vec<_>>()
                                    .join(" "),
                            );
                            policy_rows.push(row);
                        }
                        for (b, gain) in gains.iter().enumerate() {
                            comparison_rows.push(vec![
                                model.to_owned(),
                                noise.to_string(),
                                initial.to_string(),
                                tie.label().to_owned(),
                                k.to_string(),
                                label(POLICIES[b + 1]).to_owned(),
                                gain.estimate.to_string(),
                                gain.lower.to_string(),
                                gain.upper.to_string(),
                                beats
                                    .iter()
                                    .map(f64::to_string)
                                    .collect::<Vec<_>>()
                                    .join(" "),
                            ]);
                        }
                        collected[si].push([means[0], means[1], means[2], gains[0], gains[1]]);
                    }
                }
            }
        }
        md.push('\n');
        let paper_gain = improvement(paper_base, paper_ours);
        for (si, &k) in steps.iter().enumerate() {
            let cells = &collected[si];
            let span = |j: usize, digits: usize| {
                let lo = cells
                    .iter()
                    .map(|c| c[j].estimate)
                    .fold(f64::INFINITY, f64::min);
                let hi = cells
                    .iter()
                    .map(|c| c[j].estimate)
                    .fold(f64::NEG_INFINITY, f64::max);
                format!("{lo:.d$}–{hi:.d$}", d = digits)
            };
            let holding = |j: usize, v: f64| cells.iter().filter(|c| c[j].contains(v)).count();
            let n = cells.len();
            where_md.push_str(&format!(
                "| {model} | {k} | {} | {paper_ours}: {} of {n} | {} | {paper_base}: {} of {n} | {} | {} of {n} | {} % | {} % | {paper_gain:.1} %: {} / {} of {n} |\n",
                span(0, 4),
                holding(0, paper_ours),
                span(1, 4),
                holding(1, paper_base),
                span(2, 4),
                holding(2, paper_base),
                span(3, 1),
                span(4, 1),
                holding(3, paper_gain),
                holding(4, paper_gain),
            ));
        }
    }
    md.push_str(&where_md);
    let written = vec![
        write_csv(
            &out.join("sweep.csv"),
            &[
                "model",
                "noise",
                "initial_covariance",
                "ties",
                "step",
                "policy",
                "trials",
                "mean",
                "mean_ci_lower",
                "mean_ci_upper",
                "variance",
                "seed_set_means",
            ],
            policy_rows,
        )?,
        write_csv(
            &out.join("sweep_improvement.csv"),
            &[
                "model",
                "noise",
                "initial_covariance",
                "ties",
                "step",
                "against",
                "improvement_percent",
                "ci_lower",
                "ci_upper",
                "share_below_a_optimality_best_per_seed_set",
            ],
            comparison_rows,
        )?,
        write_text(&out.join("sweep.md"), &md)?,
    ];
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seed set 0 of the cell with Table II's choices is Table II's own runs.
    #[test]
    fn seed_set_zero_is_table_two() {
        let cell = Cell {
            model: "linear",
            noise: table2::MEASUREMENT_NOISE,
            initial: 0.01,
            tie: TieRule::Random,
        };
        let variant = Variant {
            kind: POLICIES[0],
            tie: TieRule::Random,
        };
        for trial in [0, 7] {
            let ours = scenario(&cell, POLICIES[0], 0, trial, 20);
            let table = table2::trial_scenario(table2::models()[0].1, &variant, trial, 20);
            assert_eq!(ours, table);
            assert_ne!(scenario(&cell, POLICIES[0], 1, trial, 20).seed, table.seed);
        }
    }

    #[test]
    fn quick_sweep_is_rewritten_bit_for_bit() {
        let config = SweepConfig {
            trials: 2,
            steps: 2,
            seed_sets: 2,
            resamples: 50,
        };
        crate::reproduce::assert_rewritten_bit_for_bit("sweep", |dir| run(dir, &config));
    }
}
