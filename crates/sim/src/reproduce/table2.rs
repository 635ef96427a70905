//! Table II and Figs. 5–6: the CLAMP-LF loop over many seeded trials, for the linear (22)
//! and range (23) models, OS-MDP (with the paper's and the exact link probabilities)
//! against the A-optimality baseline, each under two tie rules. Every variant of a trial
//! uses the same seed, so the world's noise draws are common to the policies compared.

use std::path::{Path, PathBuf};

use clamp_domain::link::link_seed;
use clamp_domain::planner::{Policy, TieBreak};

use super::backends::{CountingRegulations, RegulationCounts, TieBrokenBaseline};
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

/// Which policy, and how it sees the links.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    /// OS-MDP (eq. 20) with links by `method`; `correlated`: Algorithm 1 fed the joint
    /// belief's cross-covariances, Var(Δ) = Σ₁ + Σ₂ − Σ₁₂ − Σ₁₂ᵀ (our extension); otherwise
    /// line 5 as published, Σ = Σ₁ + Σ₂ (independent nodes).
    OsMdp {
        method: MethodSpec,
        correlated: bool,
    },
    /// A-optimality [30]: links by predicted mean distance, ties by the tie rule.
    AOptimality,
    /// A-optimality with its ties broken by the expected trace ([`TieBrokenBaseline`]).
    AOptimalityExpectedTrace,
}

/// One policy set-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Variant {
    pub kind: Kind,
    pub tie: TieRule,
}

impl Variant {
    pub(super) fn label(&self) -> String {
        let tie = self.tie.label();
        match self.kind {
            Kind::OsMdp { method, correlated } => format!(
                "OS-MDP ({}{}, ties {tie})",
                method_name(method),
                if correlated {
                    ", cross-covariances [extension]"
                } else {
                    ""
                },
            ),
            Kind::AOptimality => format!("A-optimality (ties {tie})"),
            Kind::AOptimalityExpectedTrace => {
                format!("A-optimality (ties by expected trace, then {tie})")
            }
        }
    }

    pub(super) fn policy(&self) -> Policy {
        match self.kind {
            Kind::OsMdp { .. } => Policy::ExpectedCost,
            Kind::AOptimality | Kind::AOptimalityExpectedTrace => Policy::MeanDistance,
        }
    }

    fn method(&self) -> MethodSpec {
        match self.kind {
            Kind::OsMdp { method, .. } => method,
            Kind::AOptimality | Kind::AOptimalityExpectedTrace => MethodSpec::MeanDistance,
        }
    }

    fn correlated(&self) -> bool {
        matches!(
            self.kind,
            Kind::OsMdp {
                correlated: true,
                ..
            }
        )
    }

    /// The paper's own set-up (Algorithm 1 as published, independent nodes) or a baseline.
    pub(super) fn is_headline(&self) -> bool {
        !self.correlated()
    }
}

fn method_name(m: MethodSpec) -> &'static str {
    match m {
        MethodSpec::Paper { .. } => "Algorithm 1",
        MethodSpec::Exact => "exact",
        _ => "other",
    }
}

/// Algorithm 1 at the paper's degree.
pub(super) const ALGORITHM_1: MethodSpec = MethodSpec::Paper { degree: 150 };

/// The variants, in table order: the paper's set-up (independent nodes, line 5) and the
/// baselines first, under each tie rule, then our cross-covariance extension.
pub(super) fn variants() -> Vec<Variant> {
    let mut v = Vec::new();
    for correlated in [false, true] {
        for tie in [TieRule::First, TieRule::Random] {
            for method in [ALGORITHM_1, MethodSpec::Exact] {
                v.push(Variant {
                    kind: Kind::OsMdp { method, correlated },
                    tie,
                });
            }
            if !correlated {
                for kind in [Kind::AOptimality, Kind::AOptimalityExpectedTrace] {
                    v.push(Variant { kind, tie });
                }
            }
        }
    }
    v
}

/// Measurement noise of Table II (our choice: 0.1 m standard deviation).
pub(super) const MEASUREMENT_NOISE: f64 = 0.01;

/// The linear (22) or range (23) model with noise variance `r` (per axis for the linear).
pub(super) fn model(name: &str, r: f64) -> MeasurementSpec {
    if name == "linear" {
        MeasurementSpec::RelativePosition {
            noise: [[r, 0.0], [0.0, r]],
        }
    } else {
        MeasurementSpec::Range { noise_variance: r }
    }
}

/// The two measurement models of Table II.
pub(super) fn models() -> [(&'static str, MeasurementSpec); 2] {
    ["linear", "range"].map(|m| (m, model(m, MEASUREMENT_NOISE)))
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
        policy: variant.policy(),
        method: variant.method(),
        correlated_links: variant.correlated(),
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
    /// How Algorithm 1 decided the links the planner could ask for (Algorithm 1 variants).
    pub regulations: Option<RegulationCounts>,
}

/// Runs `scenario` for `variant` (its back end: the planner, the tie-broken baseline, or
/// the planner under a regulation count).
pub(super) fn run_trial(scenario: &Scenario, variant: &Variant) -> Result<Trial, ReproduceError> {
    let mut counting = None;
    let record = match variant.kind {
        Kind::AOptimalityExpectedTrace => crate::run(scenario, &mut TieBrokenBaseline, |_| {})?,
        Kind::OsMdp {
            method: MethodSpec::Paper { degree },
            ..
        } => {
            let mut backend = CountingRegulations {
                degree,
                ..CountingRegulations::default()
            };
            let record = crate::run(scenario, &mut backend, |_| {})?;
            counting = Some(backend.counts);
            record
        }
        _ => crate::run(scenario, &mut InProcess, |_| {})?,
    };
    Ok(Trial {
        traces: record.steps.iter().map(|s| s.leader_trace).collect(),
        tied_steps: record
            .steps
            .iter()
            .filter(|s| s.plan.as_ref().is_some_and(|p| p.tied_actions > 1))
            .count(),
        regulations: counting,
    })
}

fn trial(
    measurement: MeasurementSpec,
    variant: &Variant,
    index: usize,
    steps: usize,
) -> Result<Trial, ReproduceError> {
    run_trial(&trial_scenario(measurement, variant, index, steps), variant)
}

/// All trials of one variant, on up to two threads; results are placed by trial index, so
/// they do not depend on scheduling.
pub(super) fn trials(
    measurement: MeasurementSpec,
    variant: &Variant,
    config: &Config,
) -> Result<Vec<Trial>, ReproduceError> {
    parallel(config.trials, |i| {
        trial(measurement, variant, i, config.steps)
    })
}

/// `job(0..count)` on up to two threads, results in index order (independent of scheduling).
pub(super) fn parallel<T: Send>(
    count: usize,
    job: impl Fn(usize) -> Result<T, ReproduceError> + Sync,
) -> Result<Vec<T>, ReproduceError> {
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(2);
    let mut slots: Vec<Option<Result<T, ReproduceError>>> = (0..count).map(|_| None).collect();
    let job = &job;
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                scope.spawn(move || {
                    (w..count)
                        .step_by(workers)
                        .map(|i| (i, job(i)))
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
        .map(|s| s.expect("every job ran"))
        .collect()
}

pub(super) fn improvement(baseline: f64, ours: f64) -> f64 {
    100.0 * (baseline - ours) / baseline
}

fn sci(v: f64) -> String {
    if v.abs() >= 1e-3 {
        format!("{v:.4}")
    } else {
        format!("{v:.2e}")
    }
}

/// The step at which the leader reaches its goal (1 m per step from (0, 3) to (10, 10):
/// ⌈√149⌉ = 13), where the paper's 5.8 % range-model gain is compared too.
pub(super) const LEADER_ARRIVES: usize = 13;

/// The paper's claim "OS-MDP surpasses the best performance of A-optimality in over 75 % of
/// the trials at the final step", under three readings: the share of OS-MDP trials below
/// A-optimality's best (least) trial; below the lower whisker of its box (the least trial
/// within 1.5 IQR of the first quartile, what Fig. 5 shows as the box's bottom end); and the
/// share of trials in which OS-MDP beats A-optimality on the same noise (paired).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct BeatsBest {
    pub below_best: f64,
    pub below_whisker: f64,
    pub paired: f64,
}

pub(super) fn beats_best(ours: &[f64], baseline: &[f64]) -> BeatsBest {
    let mut sorted = baseline.to_vec();
    sorted.sort_by(f64::total_cmp);
    let best = sorted.first().copied().unwrap_or(f64::NAN);
    let (q1, q3) = (
        super::plot::quantile(&sorted, 0.25),
        super::plot::quantile(&sorted, 0.75),
    );
    let whisker = sorted
        .iter()
        .copied()
        .find(|&v| v >= q1 - 1.5 * (q3 - q1))
        .unwrap_or(q1);
    let share = |f: &dyn Fn(usize) -> bool| {
        (0..ours.len()).filter(|&i| f(i)).count() as f64 / ours.len() as f64
    };
    BeatsBest {
        below_best: share(&|i| ours[i] < best),
        below_whisker: share(&|i| ours[i] < whisker),
        paired: share(&|i| ours[i] < baseline[i]),
    }
}

fn position(variants: &[Variant], kind: Kind, tie: TieRule) -> usize {
    variants
        .iter()
        .position(|v| v.kind == kind && v.tie == tie)
        .expect("variant exists")
}

pub(super) fn run(out: &Path, config: &Config) -> Result<Vec<PathBuf>, ReproduceError> {
    let variants = variants();
    let mut written = Vec::new();
    let mut summary_rows = Vec::new();
    let mut regulation_rows = Vec::new();
    let arrival = LEADER_ARRIVES.min(config.steps);
    let mut md = format!(
        "{} trials × {} steps per variant; final step = step {}. Headline rows: Algorithm 1 as \
         published (line 5: Σ = Σ₁ + Σ₂, independent nodes) and the baselines; rows marked \
         [extension] feed Algorithm 1 the joint belief's cross-covariances instead.\n\n",
        config.trials, config.steps, config.steps
    );
    let mut arrival_md = format!(
        "### At step {arrival} (the leader reaches its goal)\n\n| variant | linear: mean trace(P) | variance | range: mean trace(P) | variance |\n| --- | --- | --- | --- | --- |\n"
    );
    let mut arrival_cells: Vec<Vec<String>> = vec![Vec::new(); variants.len()];
    let mut claim_md = String::from(
        "### \"OS-MDP beats A-optimality's best trial in over 75 % of trials\" (final step)\n\n\
         | model | OS-MDP | against | below its best trial | below its lower whisker | beats it on the same trial |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    let mut regulation_md = String::from(
        "### How Algorithm 1 decided the links the planner could ask for\n\n\
         Every possible link under every difference of its ends' moves, at every step of every trial \
         (what the planner's link cache is keyed by).\n\n\
         | model | variant | predictions | 3δ low | 3δ high | series in [0, 1] | series clamped | saltation | singular Σ |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for (figure, (model, measurement)) in ["fig5", "fig6"].into_iter().zip(models()) {
        let results: Vec<Vec<Trial>> = variants
            .iter()
            .map(|v| trials(measurement, v, config))
            .collect::<Result<_, _>>()?;
        let at_step =
            |i: usize, k: usize| -> Vec<f64> { results[i].iter().map(|t| t.traces[k]).collect() };
        let finals: Vec<Vec<f64>> = (0..variants.len())
            .map(|i| at_step(i, config.steps))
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
        md.push_str(&format!("### {model} model\n\n"));
        for (headline, title) in [
            (true, "the paper's set-up and the baselines"),
            (false, "extension"),
        ] {
            md.push_str(&format!(
                "{title}:\n\n| variant | final mean trace(P) | variance | median | best trial | tied steps |\n| --- | --- | --- | --- | --- | --- |\n"
            ));
            for (i, v) in variants.iter().enumerate() {
                if v.is_headline() != headline {
                    continue;
                }
                let f = &finals[i];
                let tied: usize = results[i].iter().map(|t| t.tied_steps).sum();
                let share = tied as f64 / (config.trials * config.steps) as f64;
                md.push_str(&format!(
                    "| {} | {} | {} | {} | {} | {:.1} % |\n",
                    v.label(),
                    sci(mean(f)),
                    sci(variance(f)),
                    sci(quantile(f, 0.5)),
                    sci(quantile(f, 0.0)),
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
            md.push('\n');
        }
        md.push_str("| OS-MDP vs | improvement of the mean | improvement of the variance |\n| --- | --- | --- |\n");
        for tie in [TieRule::First, TieRule::Random] {
            for base_kind in [Kind::AOptimality, Kind::AOptimalityExpectedTrace] {
                let base = &finals[position(&variants, base_kind, tie)];
                for (correlated, method) in [
                    (false, ALGORITHM_1),
                    (false, MethodSpec::Exact),
                    (true, ALGORITHM_1),
                ] {
                    let kind = Kind::OsMdp { method, correlated };
                    let ours = &finals[position(&variants, kind, tie)];
                    md.push_str(&format!(
                        "| {} vs {} | {:.1} % | {:.1} % |\n",
                        Variant { kind, tie }.label(),
                        Variant {
                            kind: base_kind,
                            tie
                        }
                        .label(),
                        improvement(mean(base), mean(ours)),
                        improvement(variance(base), variance(ours)),
                    ));
                }
            }
        }
        md.push('\n');
        for (i, cells) in arrival_cells.iter_mut().enumerate() {
            let at = at_step(i, arrival);
            cells.extend([sci(mean(&at)), sci(variance(&at))]);
        }
        for tie in [TieRule::First, TieRule::Random] {
            let ours_kind = Kind::OsMdp {
                method: ALGORITHM_1,
                correlated: false,
            };
            let ours = &finals[position(&variants, ours_kind, tie)];
            for base_kind in [Kind::AOptimality, Kind::AOptimalityExpectedTrace] {
                let base = &finals[position(&variants, base_kind, tie)];
                let b = beats_best(ours, base);
                claim_md.push_str(&format!(
                    "| {model} | {} | {} | {:.1} % | {:.1} % | {:.1} % |\n",
                    Variant {
                        kind: ours_kind,
                        tie
                    }
                    .label(),
                    Variant {
                        kind: base_kind,
                        tie
                    }
                    .label(),
                    100.0 * b.below_best,
                    100.0 * b.below_whisker,
                    100.0 * b.paired,
                ));
            }
        }
        for (v, trials) in variants.iter().zip(&results) {
            let mut total = RegulationCounts::default();
            let mut any = false;
            for t in trials {
                if let Some(c) = &t.regulations {
                    total.add(c);
                    any = true;
                }
            }
            if !any {
                continue;
            }
            let share = |n: u64| {
                format!(
                    "{n} ({:.2} %)",
                    100.0 * n as f64 / total.predictions.max(1) as f64
                )
            };
            regulation_md.push_str(&format!(
                "| {model} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                v.label(),
                total.predictions,
                share(total.three_delta_low),
                share(total.three_delta_high),
                share(total.series),
                share(total.clamped),
                share(total.saltation),
                share(total.singular),
            ));
            regulation_rows.push(vec![
                model.to_owned(),
                v.label(),
                total.predictions.to_string(),
                total.three_delta_low.to_string(),
                total.three_delta_high.to_string(),
                total.series.to_string(),
                total.clamped.to_string(),
                total.saltation.to_string(),
                total.singular.to_string(),
                total.series_error.to_string(),
            ]);
        }
        // Figs. 5–6: the headline OS-MDP (Algorithm 1 and exact), the extension, and the
        // baselines.
        let shown: Vec<usize> = [
            (
                Kind::OsMdp {
                    method: ALGORITHM_1,
                    correlated: false,
                },
                TieRule::First,
            ),
            (
                Kind::OsMdp {
                    method: MethodSpec::Exact,
                    correlated: false,
                },
                TieRule::First,
            ),
            (
                Kind::OsMdp {
                    method: ALGORITHM_1,
                    correlated: true,
                },
                TieRule::First,
            ),
            (Kind::AOptimality, TieRule::First),
            (Kind::AOptimality, TieRule::Random),
            (Kind::AOptimalityExpectedTrace, TieRule::First),
        ]
        .into_iter()
        .map(|(kind, tie)| position(&variants, kind, tie))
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
        written.extend(box_chart(
            &path,
            &Frame {
                title: &title,
                x_label: "step",
                y_label: "trace(P) of the leader (m^2)",
                x: -0.6..config.steps as f64 + 0.6,
                y: 0.0..(top * 1.1).max(1e-3),
            },
            &groups,
        )?);
    }
    for (v, cells) in variants.iter().zip(&arrival_cells) {
        arrival_md.push_str(&format!("| {} | {} |\n", v.label(), cells.join(" | ")));
    }
    md.push_str(&arrival_md);
    md.push('\n');
    md.push_str(&claim_md);
    md.push('\n');
    md.push_str(&regulation_md);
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
    written.push(write_csv(
        &out.join("table2_regulations.csv"),
        &[
            "model",
            "variant",
            "predictions",
            "three_delta_low",
            "three_delta_high",
            "series",
            "clamped",
            "saltation",
            "singular",
            "series_error",
        ],
        regulation_rows,
    )?);
    written.push(write_text(&out.join("table2.md"), &md)?);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clamp_domain::cancel::Cancel;
    use clamp_domain::link::{LinkQuery, Method, NodeBelief, predict};
    use clamp_domain::planner::plan;

    /// The headline OS-MDP is Algorithm 1 as published: line 5's Σ = Σ₁ + Σ₂ for every link,
    /// although the filter's joint belief correlates the robots; the extension uses the
    /// cross-covariance.
    #[test]
    fn headline_os_mdp_predicts_links_from_sigma1_plus_sigma2() {
        let headline = variants()[0];
        assert!(headline.is_headline());
        assert_eq!(
            headline.kind,
            Kind::OsMdp {
                method: ALGORITHM_1,
                correlated: false
            }
        );
        let scenario = trial_scenario(models()[0].1, &headline, 0, 8);
        assert!(!scenario.correlated_links);
        let mut sim = crate::Simulation::new(&scenario);
        assert!(sim.options().assume_independent);
        // Links whose probability the cross-covariance would have changed: the check below
        // must not pass only because every link was certain either way.
        let mut correlated_differs = 0;
        for _ in 0..scenario.steps {
            let problem = sim.planning_problem();
            let team = &problem.team;
            let n = team.robot_count();
            let chosen = plan(&problem, sim.options(), &Cancel::never()).unwrap();
            let control = |i: usize| {
                chosen
                    .follower_controls
                    .iter()
                    .find(|(f, _)| *f == i)
                    .map_or(team.robots[i].control, |(_, u)| *u)
            };
            let node = |i: usize| NodeBelief {
                mean: team.position(i),
                covariance: team.block(i, i),
                control: control(i),
                motion_noise: team.robots[i].motion_noise,
            };
            for link in chosen.links.iter().filter(|l| l.b < n) {
                let cross = team.block(link.a, link.b);
                let query = |cross_covariance| LinkQuery {
                    a: node(link.a),
                    b: node(link.b),
                    cross_covariance,
                    range: problem.range,
                };
                let method = Method::Paper { degree: 150 };
                let independent = predict(&query(None), method);
                assert_eq!(link.probability, independent.probability);
                if predict(&query(Some(cross)), method).probability != independent.probability {
                    correlated_differs += 1;
                }
            }
            sim.step(&mut InProcess).unwrap();
        }
        assert!(
            correlated_differs > 0,
            "some link would differ with the cross-covariance"
        );
    }

    #[test]
    fn quick_table_is_rewritten_bit_for_bit() {
        let config = Config {
            trials: 2,
            steps: 3,
        };
        crate::reproduce::assert_rewritten_bit_for_bit("table2", |dir| run(dir, &config));
    }
}
