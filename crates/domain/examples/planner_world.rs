//! Planning in a map against planning in the empty plane, on the 20-node bench teams:
//! `cargo run --release -p clamp-domain --features fixtures --example planner_world`.
//! The map has 20 walls (1.6 m × 0.2 m, alternately horizontal and vertical) at the first
//! half-spacing grid points whose wall stays 0.3 m clear of every node, so that some 1 m
//! moves and many links cross one.

use std::time::Instant;

use clamp_domain::cancel::Cancel;
use clamp_domain::fixtures::{bench_options, scaled_team, scaled_team_with};
use clamp_domain::planner::{PlanWorld, PlanningProblem, plan_in};
use clamp_domain::world::{LinkModel, Polygon, Workspace};
use nalgebra::Vector2;

fn walls(problem: &PlanningProblem, spacing: f64, count: usize) -> Workspace {
    let team = &problem.team;
    let nodes: Vec<Vector2<f64>> = (0..team.robot_count())
        .map(|i| team.position(i))
        .chain(team.anchors.iter().map(|a| a.position))
        .collect();
    let mut obstacles = Vec::new();
    'search: for j in 0..12 {
        for i in 0..12 {
            let centre = Vector2::new(i as f64, j as f64) * (spacing / 2.0);
            let half = if (i + j) % 2 == 0 {
                Vector2::new(0.8, 0.1)
            } else {
                Vector2::new(0.1, 0.8)
            };
            let wall = Polygon::rectangle(centre - half, centre + half).expect("a wall");
            if nodes.iter().any(|&n| wall.segment_distance(n, n) < 0.3) {
                continue;
            }
            obstacles.push(wall);
            if obstacles.len() == count {
                break 'search;
            }
        }
    }
    assert_eq!(obstacles.len(), count, "room for every wall");
    Workspace {
        boundary: None,
        obstacles,
    }
}

fn main() {
    println!(
        "| team | map | link model | feasible moves | actions evaluated | states evaluated | expected cost | ms/plan |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let options = bench_options();
    let teams = [
        ("4/8/8", scaled_team(4, 8, 8), 3.5),
        ("4/8/8, 3.0 m grid", scaled_team_with(4, 8, 8, 3.0, 7), 3.0),
    ];
    for (label, problem, spacing) in teams {
        let map = walls(&problem, spacing, 20);
        let worlds = [
            ("none", "disk", PlanWorld::default()),
            (
                "20 walls",
                "disk",
                PlanWorld {
                    workspace: map.clone(),
                    ..PlanWorld::default()
                },
            ),
            (
                "20 walls",
                "line of sight",
                PlanWorld {
                    workspace: map.clone(),
                    link_model: LinkModel::LineOfSight,
                    ..PlanWorld::default()
                },
            ),
        ];
        for (map_label, model, world) in worlds {
            let start = Instant::now();
            let p = plan_in(&problem, &world, &options, &Cancel::never()).expect("plans");
            let first = start.elapsed().as_secs_f64();
            let runs = if first > 1.0 { 1 } else { 5 };
            let start = Instant::now();
            for _ in 0..runs {
                plan_in(&problem, &world, &options, &Cancel::never()).expect("plans");
            }
            let ms = start.elapsed().as_secs_f64() * 1e3 / runs as f64;
            println!(
                "| {label} | {map_label} | {model} | {} | {} | {} | {:.5} | {ms:.1} |",
                p.feasible_actions.iter().sum::<usize>(),
                p.actions_evaluated,
                p.states_evaluated,
                p.expected_cost,
            );
        }
    }
}
