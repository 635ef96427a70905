//! The building map (`scenarios/building.toml`): the leader's trace(P) when the planner
//! assumes DISK links against LINE_OF_SIGHT, the world always needing line of sight. Seeded
//! trials (seeds 1..=N, the same for both), in process; prints the table of
//! `docs/planner.md` and writes the plot.
//!
//! cargo run --release -p clamp-sim --example map_comparison -- [TRIALS] [PLOT.svg]

use std::path::PathBuf;

use clamp_sim::{InProcess, LinkModelSpec, Scenario, run};
use plotters::prelude::*;

mod support;
use support::{draw_band, mean_band, mean_ci};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let trials: u64 = args.next().map_or(Ok(50), |a| a.parse())?;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let plot = args
        .next()
        .map_or_else(|| root.join("docs/figures/building-map.svg"), PathBuf::from);
    let base = Scenario::from_path(&root.join("scenarios/building.toml"))?;
    let models = [
        ("DISK", LinkModelSpec::Disk),
        ("LINE_OF_SIGHT", LinkModelSpec::LineOfSight),
    ];
    // Per model: per trial, the leader's trace at steps 0..=steps.
    let mut traces: Vec<Vec<Vec<f64>>> = vec![Vec::new(); models.len()];
    let mut links: Vec<Vec<f64>> = vec![Vec::new(); models.len()];
    for trial in 1..=trials {
        for (m, (_, model)) in models.iter().enumerate() {
            let mut scenario = base.clone();
            scenario.seed = trial;
            if let Some(map) = &mut scenario.map {
                map.planner_link_model = *model;
            }
            let record = run(&scenario, &mut InProcess, |_| {})?;
            traces[m].push(record.steps.iter().map(|s| s.leader_trace).collect());
            let present: usize = record.steps.iter().skip(1).map(|s| s.links.len()).sum();
            links[m].push(present as f64 / (record.steps.len() - 1) as f64);
        }
        eprint!("\rtrial {trial}/{trials}");
    }
    eprintln!();
    println!(
        "| planner's link model | final trace(P) (m²) | mean trace(P) over the steps (m²) | true links per step |"
    );
    println!("|---|---|---|---|");
    let mut finals = Vec::new();
    for (m, (name, _)) in models.iter().enumerate() {
        let last: Vec<f64> = traces[m].iter().map(|t| *t.last().unwrap()).collect();
        let mean: Vec<f64> = traces[m]
            .iter()
            .map(|t| t[1..].iter().sum::<f64>() / (t.len() - 1) as f64)
            .collect();
        let (f, fc) = mean_ci(&last);
        let (a, ac) = mean_ci(&mean);
        let (l, lc) = mean_ci(&links[m]);
        println!("| {name} | {f:.4} ± {fc:.4} | {a:.4} ± {ac:.4} | {l:.2} ± {lc:.2} |");
        finals.push((last, mean));
    }
    // Paired by seed: DISK − LINE_OF_SIGHT.
    let paired = |disk: &[f64], sight: &[f64]| {
        let d: Vec<f64> = disk.iter().zip(sight).map(|(a, b)| a - b).collect();
        mean_ci(&d)
    };
    let (df, dfc) = paired(&finals[0].0, &finals[1].0);
    let (dm, dmc) = paired(&finals[0].1, &finals[1].1);
    println!(
        "| DISK − LINE_OF_SIGHT (paired by seed) | {df:+.4} ± {dfc:.4} | {dm:+.4} ± {dmc:.4} | |"
    );
    println!("\n{trials} trials, seeds 1..={trials}, ± the 95 % confidence half-width.");

    // Mean trace per step with its 95 % band, both models.
    if let Some(dir) = plot.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let steps = traces[0][0].len();
    let series: Vec<Vec<(f64, f64, f64)>> = traces.iter().map(|runs| mean_band(runs)).collect();
    let top = series.iter().flatten().map(|p| p.2).fold(0.0f64, f64::max) * 1.1;
    let area = SVGBackend::new(&plot, (900, 560)).into_drawing_area();
    area.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&area)
        .caption(
            format!("building map, {trials} trials: leader trace(P), mean and 95 % band"),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..(steps - 1) as f64, 0f64..top)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("trace(P) of the leader (m²)")
        .draw()?;
    for ((name, _), (points, color)) in models.iter().zip(
        series
            .iter()
            .zip([RGBColor(31, 119, 180), RGBColor(214, 39, 40)]),
    ) {
        draw_band(
            &mut chart,
            points,
            color,
            0.2,
            format!("planner assumes {name}"),
        )?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    area.present()?;
    eprintln!("wrote {}", plot.display());
    Ok(())
}
