//! Table II and Figs. 5–6: the CLAMP-LF loop over many seeded trials, for the linear (22)
//! and range (23) models, OS-MDP (with the paper's and the exact link probabilities)
//! against the A-optimality baseline, each under two tie rules. Every variant of a trial
//! uses the same seed, so the world's noise draws are common to the policies compared.

use std::path::{Path, PathBuf};

use clamp_domain::link::link_seed;
use clamp_domain::planner::{Policy, TieBreak};

use super::plot::{BoxGroup, Frame, PALETTE, box_chart};
use super::stats::{mean, quantile, variance};
use super::{ReproduceError, write_csv, write_text};
use crate::{InProcess, MeasurementSpec, MethodSpec, Scenario};

/// The experiment's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Config {
    pub trials: usize,
    pub steps: usize,
}

impl Config {
    /// The paper's 200 trials; 20 steps (our choice).
    pub(super) fn paper() -> Self {
        Self {
            trials: 200,
            steps: 20,
        }
    }

    /// A few short trials, for tests and a quick look.
    pub(super) fn quick() -> Self {
        Self {
            trials: 3,
            steps: 5,
        }
    }
}

const TRIAL_SEED: u64 = 1000;
const TIE_SEED: u64 = 77;

/// How ties are broken in a variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum TieRule {
    First,
    /// Seeded per trial from [`TIE_SEED`].
    Random,
}

impl TieRule {
    pub(super) fn label(self) -> &'static str {
        match self {
            Self::First => "first",
            Self::Random => "random",
        }
    }
}

/// One policy set-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Variant {
    pub policy: Policy,
    pub method: MethodSpec,
    pub tie: TieRule,
    /// Predict links with the joint belief's cross-covariances (false: the paper's
    /// independence assumption).
    pub correlated: bool,
}

impl Variant {
    pub(super) fn label(&self) -> String {
        match self.policy {
            Policy::ExpectedCost => format!(
                "OS-MDP ({}{}, ties {})",
                method_name(self.method),
                if self.correlated {
                    ""
                } else {
                    ", independent links"
                },
                self.tie.label()
            ),
            Policy::MeanDistance => format!("A-optimality (ties {})", self.tie.label()),
        }
    }
}

fn method_name(m: MethodSpec) -> &'static str {
    match m {
        MethodSpec::Paper { .. } => "paper",
        MethodSpec::Exact => "exact",
        _ => "other",
    }
}

/// The variants, in table order.
pub(super) fn variants() -> Vec<Variant> {
    let mut v = Vec::new();
    for tie in [TieRule::First, TieRule::Random] {
        for method in [MethodSpec::Paper { degree: 150 }, MethodSpec::Exact] {
            v.push(Variant {
                policy: Policy::ExpectedCost,
                method,
                tie,
                correlated: true,
            });
        }
        v.push(Variant {
            policy: Policy::MeanDistance,
            method: MethodSpec::MeanDistance,
            tie,
            correlated: true,
        });
    }
    // The paper's own assumption: robots' positions predicted as independent.
    v.push(Variant {
        policy: Policy::ExpectedCost,
        method: MethodSpec::Paper { degree: 150 },
        tie: TieRule::First,
        correlated: false,
    });
    v
}

/// The two measurement models and their noise (our choice: 0.1 m standard deviation).
pub(super) fn models() -> [(&'static str, MeasurementSpec); 2] {
    [
        (
            "linear",
            MeasurementSpec::RelativePosition {
                noise: [[0.01, 0.0], [0.0, 0.01]],
            },
        ),
        (
            "range",
            MeasurementSpec::Range {
                noise_variance: 0.01,
            },
        ),
    ]
}

/// The scenario of one trial.
pub(super) fn trial_scenario(
    measurement: MeasurementSpec,
    variant: &Variant,
    trial: usize,
    steps: usize,
) -> Scenario {
    Scenario {
        name: format!("table2 trial {trial}"),
        steps,
        seed: TRIAL_SEED + trial as u64,
        policy: variant.policy,
        method: variant.method,
        correlated_links: variant.correlated,
        tie_break: match variant.tie {
            TieRule::First => TieBreak::First,
            TieRule::Random => TieBreak::Random {
                seed: link_seed(TIE_SEED, trial as u64),
            },
        },
        ..Scenario::table_one(measurement)
    }
}

/// One trial's outcome.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Trial {
    /// Leader trace(P) at steps 0..=steps.
    pub traces: Vec<f64>,
    /// Steps whose chosen joint action tied with another.
    pub tied_steps: usize,
}

fn trial(
    measurement: MeasurementSpec,
    variant: &Variant,
    index: usize,
    steps: usize,
) -> Result<Trial, ReproduceError> {
    let record = crate::run(
        &trial_scenario(measurement, variant, index, steps),
        &mut InProcess,
        |_| {},
    )?;
    Ok(Trial {
        traces: record.steps.iter().map(|s| s.leader_trace).collect(),
        tied_steps: record
            .steps
            .iter()
            .filter(|s| s.plan.as_ref().is_some_and(|p| p.tied_actions > 1))
            .count(),
    })
}

/// All trials of one variant, on up to two threads; results are placed by trial index, so
/// they do not depend on scheduling.
pub(super) fn trials(
    measurement: MeasurementSpec,
    variant: &Variant,
    config: &Config,
) -> Result<Vec<Trial>, ReproduceError> {
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(2);
    let mut slots: Vec<Option<Result<Trial, ReproduceError>>> =
        (0..config.trials).map(|_| None).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                scope.spawn(move || {
                    (w..config.trials)
                        .step_by(workers)
                        .map(|i| (i, trial(measurement, variant, i, config.steps)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for handle in handles {
            for (i, result) in handle.join().expect("a trial thread panicked") {
                slots[i] = Some(result);
            }
        }
    });
    slots
        .into_iter()
        .map(|s| s.expect("every trial ran"))
        .collect()
}

fn improvement(baseline: f64, ours: f64) -> f64 {
    100.0 * (baseline - ours) / baseline
}

fn sci(v: f64) -> String {
    if v.abs() >= 1e-3 {
        format!("{v:.4}")
    } else {
        format!("{v:.2e}")
    }
}

pub(super) fn run(out: &Path, config: &Config) -> Result<Vec<PathBuf>, ReproduceError> {
    let variants = variants();
    let mut written = Vec::new();
    let mut summary_rows = Vec::new();
    let mut md = format!(
        "{} trials × {} steps per variant; final step = step {}.\n\n",
        config.trials, config.steps, config.steps
    );
    for (figure, (model, measurement)) in ["fig5", "fig6"].into_iter().zip(models()) {
        let results: Vec<Vec<Trial>> = variants
            .iter()
            .map(|v| trials(measurement, v, config))
            .collect::<Result<_, _>>()?;
        let finals: Vec<Vec<f64>> = results
            .iter()
            .map(|t| {
                t.iter()
                    .map(|t| *t.traces.last().expect("step 0 exists"))
                    .collect()
            })
            .collect();
        // Final values per trial, one column per variant.
        let mut header = vec!["trial".to_owned()];
        header.extend(variants.iter().map(Variant::label));
        let header_refs: Vec<&str> = header.iter().map(String::as_str).collect();
        written.push(write_csv(
            &out.join(format!("table2_{model}_final.csv")),
            &header_refs,
            (0..config.trials).map(|i| {
                let mut row = vec![i.to_string()];
                row.extend(finals.iter().map(|f| f[i].to_string()));
                row
            }),
        )?);
        // Per-step distribution, for Figs. 5–6.
        written.push(write_csv(
            &out.join(format!("table2_{model}_steps.csv")),
            &["variant", "step", "mean", "q1", "median", "q3", "max"],
            variants.iter().zip(&results).flat_map(|(v, trials)| {
                (0..=config.steps).map(move |k| {
                    let at: Vec<f64> = trials.iter().map(|t| t.traces[k]).collect();
                    vec![
                        v.label(),
                        k.to_string(),
                        mean(&at).to_string(),
                        quantile(&at, 0.25).to_string(),
                        quantile(&at, 0.5).to_string(),
                        quantile(&at, 0.75).to_string(),
                        super::stats::max(&at).to_string(),
                    ]
                })
            }),
        )?);
        md.push_str(&format!(
            "### {model} model\n\n| variant | final mean trace(P) | variance | median | tied steps |\n| --- | --- | --- | --- | --- |\n"
        ));
        for ((v, f), t) in variants.iter().zip(&finals).zip(&results) {
            let tied: usize = t.iter().map(|t| t.tied_steps).sum();
            let share = tied as f64 / (config.trials * config.steps) as f64;
            md.push_str(&format!(
                "| {} | {} | {} | {} | {:.1} % |\n",
                v.label(),
                sci(mean(f)),
                sci(variance(f)),
                sci(quantile(f, 0.5)),
                100.0 * share
            ));
            summary_rows.push(vec![
                model.to_owned(),
                v.label(),
                config.trials.to_string(),
                mean(f).to_string(),
                variance(f).to_string(),
                share.to_string(),
            ]);
        }
        md.push_str("\n| OS-MDP vs A-optimality | improvement of the mean | improvement of the variance |\n| --- | --- | --- |\n");
        for tie in [TieRule::First, TieRule::Random] {
            let index = |policy, method| {
                variants
                    .iter()
                    .position(|v| {
                        v.policy == policy && v.method == method && v.tie == tie && v.correlated
                    })
                    .expect("variant exists")
            };
            let base = &finals[index(Policy::MeanDistance, MethodSpec::MeanDistance)];
            for method in [MethodSpec::Paper { degree: 150 }, MethodSpec::Exact] {
                let ours = &finals[index(Policy::ExpectedCost, method)];
                md.push_str(&format!(
                    "| {} probabilities, ties {} | {:.1} % | {:.1} % |\n",
                    method_name(method),
                    tie.label(),
                    improvement(mean(base), mean(ours)),
                    improvement(variance(base), variance(ours)),
                ));
            }
        }
        if let Some(i) = variants.iter().position(|v| !v.correlated) {
            let base = &finals[variants
                .iter()
                .position(|v| v.policy == Policy::MeanDistance && v.tie == TieRule::First)
                .expect("baseline exists")];
            let ours = &finals[i];
            md.push_str(&format!(
                "| paper probabilities, independent links, ties first | {:.1} % | {:.1} % |\n",
                improvement(mean(base), mean(ours)),
                improvement(variance(base), variance(ours)),
            ));
        }
        md.push('\n');
        // Figs. 5–6: OS-MDP (paper probabilities) and A-optimality, both tie rules.
        let shown: Vec<usize> = variants
            .iter()
            .enumerate()
            .filter(|(_, v)| {
                v.correlated
                    && (v.policy == Policy::MeanDistance
                        || matches!(v.method, MethodSpec::Paper { .. }))
            })
            .map(|(i, _)| i)
            .collect();
        let groups: Vec<BoxGroup> = shown
            .iter()
            .enumerate()
            .map(|(g, &i)| BoxGroup {
                name: variants[i].label(),
                color: PALETTE[g],
                samples: (0..=config.steps)
                    .map(|k| results[i].iter().map(|t| t.traces[k]).collect())
                    .collect(),
            })
            .collect();
        let top = groups
            .iter()
            .flat_map(|g| g.samples.iter().map(|s| quantile(s, 0.99)))
            .fold(0.0, f64::max);
        let path = out.join(format!("{figure}_{model}.svg"));
        let title = format!(
            "Fig. {}: leader trace(P) over time, {model} model ({} trials)",
            if model == "linear" { 5 } else { 6 },
            config.trials
        );
        box_chart(
            &path,
            &Frame {
                title: &title,
                x_label: "step",
                y_label: "trace(P) of the leader (m^2)",
                x: -0.6..config.steps as f64 + 0.6,
                y: 0.0..(top * 1.1).max(1e-3),
            },
            &groups,
        )?;
        written.push(path);
    }
    written.push(write_csv(
        &out.join("table2.csv"),
        &[
            "model",
            "variant",
            "trials",
            "final_mean",
            "final_variance",
            "tied_step_share",
        ],
        summary_rows,
    )?);
    written.push(write_text(&out.join("table2.md"), &md)?);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quick_table_is_rewritten_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("clamp-table2-{}", std::process::id()));
        let config = Config {
            trials: 2,
            steps: 3,
        };
        let (a, b) = (dir.join("a"), dir.join("b"));
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        let files = run(&a, &config).unwrap();
        run(&b, &config).unwrap();
        for file in files {
            let name = file.file_name().unwrap();
            let (x, y) = (
                std::fs::read(&file).unwrap(),
                std::fs::read(b.join(name)).unwrap(),
            );
            assert!(!x.is_empty());
            assert_eq!(x, y, "{name:?} differs between runs");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
