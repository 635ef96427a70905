//! Looking ahead (issue 26): the leader's trace(P) when the followers plan H = 1, 2, 3 steps
//! ahead (minimising the final trace or the sum of the traces), on Table II's set-up (both measurement models) and on the building map with two
//! followers (the planner assuming DISK links). Seeded trials (seeds 1..=N, the same for every H), in process, exact link
//! probabilities; prints the table of `docs/planner.md` and writes the plot.
//!
//! cargo run --release -p clamp-sim --example horizon_comparison -- [TRIALS] [PRUNE3] [PLOT.svg]
//!
//! PRUNE3 is H = 3's `horizon_prune_probability` (default 1e-2); H = 2 is exact.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use clamp_sim::{
    HorizonObjectiveSpec, InProcess, LinkModelSpec, MethodSpec, NodeRole, Scenario, run,
};
use plotters::prelude::*;

mod support;
use support::{draw_band, mean_band, mean_ci};

/// A planner compared: its horizon, H = 3's pruning, its objective.
type Planner = (usize, Option<f64>, HorizonObjectiveSpec);

/// One trial: the leader's trace at steps 0..=steps and the wall time per plan (ms).
struct Trial {
    traces: Vec<f64>,
    ms_per_plan: f64,
}

/// Every trial of `scenario` at `horizon`, seeds 1..=trials, over both cores (each trial is
/// deterministic given its seed: the order they run in changes only the timings).
fn trials(scenario: &Scenario, planner: Planner, trials: usize) -> Vec<Trial> {
    let (horizon, prune, objective) = planner;
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<Trial>>> = Mutex::new((0..trials).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                loop {
                    let t = next.fetch_add(1, Ordering::Relaxed);
                    if t >= trials {
                        break;
                    }
                    let mut s = scenario.clone();
                    s.seed = t as u64 + 1;
                    s.horizon = horizon;
                    s.horizon_prune_probability = prune;
                    s.horizon_objective = objective;
                    let start = Instant::now();
                    let record = run(&s, &mut InProcess, |_| {}).expect("the trial runs");
                    let ms = start.elapsed().as_secs_f64() * 1e3 / s.steps as f64;
                    out.lock().unwrap()[t] = Some(Trial {
                        traces: record.steps.iter().map(|r| r.leader_trace).collect(),
                        ms_per_plan: ms,
                    });
                }
            });
        }
    });
    out.into_inner()
        .unwrap()
        .into_iter()
        .map(|t| t.expect("every trial ran"))
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(Ok(50), |a| a.parse())?;
    let prune3: f64 = args.next().map_or(Ok(1e-2), |a| a.parse())?;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let plot = args
        .next()
        .map_or_else(|| root.join("docs/figures/horizon.svg"), PathBuf::from);
    let load = |name: &str| Scenario::from_path(&root.join("scenarios").join(name));
    let exact = |mut s: Scenario| {
        s.method = MethodSpec::Exact;
        s
    };
    // The building's five followers make 3125 joint actions per step, past what an
    // exhaustive look-ahead can take: its first two followers are kept.
    let mut building = exact(load("building.toml")?);
    let mut followers = 0;
    building.nodes.retain(|node| {
        if node.role != NodeRole::Follower {
            return true;
        }
        followers += 1;
        followers <= 2
    });
    // Line of sight is predicted from 4096 seeded draws per link near a wall, and every belief
    // of the look-ahead needs its own: the planner assumes DISK links here (moves stay confined
    // to the map and the world still needs line of sight for a link).
    if let Some(map) = &mut building.map {
        map.planner_link_model = LinkModelSpec::Disk;
    }
    let setups = [
        ("Table II, linear (22)", exact(load("table1-linear.toml")?)),
        ("Table II, range (23)", exact(load("table1-range.toml")?)),
        ("building, 2 followers", building),
    ];
    use HorizonObjectiveSpec::{FinalTrace, SumOfTraces};
    let horizons: [Planner; 5] = [
        (1, None, FinalTrace),
        (2, None, FinalTrace),
        (3, Some(prune3), FinalTrace),
        (2, None, SumOfTraces),
        (3, Some(prune3), SumOfTraces),
    ];
    println!(
        "| set-up | H | final trace(P) (m²) | mean trace(P) over the steps (m²) | final − H=1 (paired) | ms per plan (mean, max trial) |"
    );
    println!("|---|---|---|---|---|---|");
    let mut curves: Vec<Vec<Vec<(f64, f64, f64)>>> = Vec::new();
    for (name, scenario) in &setups {
        let mut per_h: Vec<Vec<Trial>> = Vec::new();
        for &planner in &horizons {
            eprintln!("{name}: {planner:?}");
            per_h.push(trials(scenario, planner, n));
        }
        let finals: Vec<Vec<f64>> = per_h
            .iter()
            .map(|ts| ts.iter().map(|t| *t.traces.last().unwrap()).collect())
            .collect();
        for (k, ts) in per_h.iter().enumerate() {
            let means: Vec<f64> = ts
                .iter()
                .map(|t| t.traces[1..].iter().sum::<f64>() / (t.traces.len() - 1) as f64)
                .collect();
            let (f, fc) = mean_ci(&finals[k]);
            let (m, mc) = mean_ci(&means);
            let diff: Vec<f64> = finals[k]
                .iter()
                .zip(&finals[0])
                .map(|(a, b)| a - b)
                .collect();
            let (d, dc) = mean_ci(&diff);
            let times: Vec<f64> = ts.iter().map(|t| t.ms_per_plan).collect();
            let (tm, _) = mean_ci(&times);
            let tmax = times.iter().copied().fold(0.0, f64::max);
            let h = horizons[k].0;
            let objective = match horizons[k].2 {
                FinalTrace => "final trace",
                SumOfTraces => "sum of traces",
            };
            let label = match horizons[k].1 {
                Some(p) => format!("{h}, {objective}, pruned below {p:e}"),
                None if h == 1 => "1 (OS-MDP)".to_string(),
                None => format!("{h}, {objective}"),
            };
            let paired = if k == 0 {
                "".to_string()
            } else {
                format!("{d:+.4} ± {dc:.4}")
            };
            println!(
                "| {name} | {label} | {f:.4} ± {fc:.4} | {m:.4} ± {mc:.4} | {paired} | {tm:.1}, {tmax:.1} |"
            );
        }
        let runs: Vec<Vec<Vec<f64>>> = per_h
            .iter()
            .map(|ts| ts.iter().map(|t| t.traces.clone()).collect())
            .collect();
        curves.push(runs.iter().map(|r| mean_band(r)).collect());
    }
    println!("\n{n} trials per set-up and H, seeds 1..={n}, ± the 95 % confidence half-width.");

    if let Some(dir) = plot.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let area = SVGBackend::new(&plot, (1200, 420)).into_drawing_area();
    area.fill(&WHITE)?;
    let panels = area.split_evenly((1, setups.len()));
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
    ];
    for ((panel, (name, _)), series) in panels.iter().zip(&setups).zip(&curves) {
        let steps = series[0].len();
        let top = series.iter().flatten().map(|p| p.2).fold(0.0f64, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .caption(*name, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..(steps - 1) as f64, 0f64..top)?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("leader trace(P) (m²)")
            .draw()?;
        for ((points, color), (h, _, objective)) in series.iter().zip(colors).zip(horizons) {
            let label = match (h, objective) {
                (1, _) => "H = 1".to_string(),
                (_, FinalTrace) => format!("H = {h}, final"),
                (_, SumOfTraces) => format!("H = {h}, sum"),
            };
            draw_band(&mut chart, points, color, 0.15, label)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
    }
    area.present()?;
    eprintln!("wrote {}", plot.display());
    Ok(())
}
