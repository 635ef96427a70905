//! The request limits that validation enforces ([`crate::convert`]); the server's flags and
//! environment variables set them (`--max-links`, `CLAMP_MAX_LINKS`, ...).

use std::time::Duration;

use clamp_domain::link::{DEFAULT_MONTE_CARLO_SAMPLES, DEFAULT_SERIES_DEGREE};

/// Per-request size limits; a request over any of them is answered `RESOURCE_EXHAUSTED`
/// naming the limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::Args)]
pub struct Limits {
    /// Most links in one PredictConnectivity request.
    #[arg(long, env = "CLAMP_MAX_LINKS", default_value_t = Limits::DEFAULT.max_links)]
    pub max_links: usize,
    /// Most robots in one PlanFollowers request.
    #[arg(long, env = "CLAMP_MAX_ROBOTS", default_value_t = Limits::DEFAULT.max_robots)]
    pub max_robots: usize,
    /// Most anchors in one PlanFollowers request.
    #[arg(long, env = "CLAMP_MAX_ANCHORS", default_value_t = Limits::DEFAULT.max_anchors)]
    pub max_anchors: usize,
    /// Most candidate actions per follower in one PlanFollowers request.
    #[arg(long, env = "CLAMP_MAX_ACTIONS", default_value_t = Limits::DEFAULT.max_actions)]
    pub max_actions: usize,
    /// Largest series degree (PAPER, SERIES); at least 150, the degree a request sending 0
    /// gets.
    #[arg(long, env = "CLAMP_MAX_SERIES_DEGREE", default_value_t = Limits::DEFAULT.max_series_degree, value_parser = parse_max_series_degree)]
    pub max_series_degree: u32,
    /// Most Monte Carlo samples per link (MONTE_CARLO); at least 1000, the count a request
    /// sending 0 gets.
    #[arg(long, env = "CLAMP_MAX_MONTE_CARLO_SAMPLES", default_value_t = Limits::DEFAULT.max_monte_carlo_samples, value_parser = parse_max_monte_carlo_samples)]
    pub max_monte_carlo_samples: u32,
    /// Largest `state_budget` a PlanFollowers request may ask for (link states or bound-tree
    /// nodes; the tree keeps its nodes, so this bounds a plan's memory).
    #[arg(long, env = "CLAMP_MAX_STATE_BUDGET", default_value_t = Limits::DEFAULT.max_state_budget)]
    pub max_state_budget: usize,
    /// Largest `action_budget` a PlanFollowers request may ask for (joint actions evaluated
    /// exhaustively; each is remembered by the search).
    #[arg(long, env = "CLAMP_MAX_ACTION_BUDGET", default_value_t = Limits::DEFAULT.max_action_budget)]
    pub max_action_budget: usize,
    /// Most vertices of one polygon (a workspace's boundary or an obstacle); the simplicity
    /// check is quadratic in it.
    #[arg(long, env = "CLAMP_MAX_POLYGON_VERTICES", default_value_t = Limits::DEFAULT.max_polygon_vertices)]
    pub max_polygon_vertices: usize,
    /// Most obstacles in one workspace.
    #[arg(long, env = "CLAMP_MAX_OBSTACLES", default_value_t = Limits::DEFAULT.max_obstacles)]
    pub max_obstacles: usize,
    /// Largest encoded request message (bytes).
    #[arg(long, env = "CLAMP_MAX_MESSAGE_BYTES", default_value_t = Limits::DEFAULT.max_message_bytes)]
    pub max_message_bytes: usize,
    /// Largest `planning_time` a PlanFollowers request may ask for (a longer one is
    /// INVALID_ARGUMENT naming the field).
    #[arg(long, env = "CLAMP_MAX_PLANNING_TIME", default_value = "10s", value_parser = humantime::parse_duration)]
    pub max_planning_time: Duration,
    /// Largest `horizon` a PlanFollowers request may ask for (steps looked ahead; the work
    /// grows as (joint actions × link states)^H).
    #[arg(long, env = "CLAMP_MAX_HORIZON", default_value_t = Limits::DEFAULT.max_horizon)]
    pub max_horizon: u32,
}

impl Limits {
    /// The embedded defaults.
    pub const DEFAULT: Limits = Limits {
        max_links: 100_000,
        max_robots: 32,
        max_anchors: 32,
        max_actions: 25,
        max_series_degree: 1000,
        max_monte_carlo_samples: 1_000_000,
        // 16 × the planner's default of 4096: an unbounded budget with a tiny δ grew a
        // plan's memory by ~30 MB/s until its deadline (645 MB after 20 s).
        max_state_budget: 65_536,
        // 5^6: exhaustive search over six followers with the paper's five actions.
        max_action_budget: 15_625,
        // 256² edge pairs per polygon: ~0.5 ms for the simplicity check.
        max_polygon_vertices: 256,
        max_obstacles: 256,
        max_message_bytes: 16 * 1024 * 1024,
        max_planning_time: Duration::from_secs(10),
        // The paper team at H = 4, states below 1e-2 bounded, takes ~19 s; each step more
        // multiplies the tree by ~100 (docs/planner.md).
        max_horizon: 4,
    };
}

// A limit below a method's default is refused when the flags (or `CLAMP_*` variables) are
// parsed, so `serve` does not start: the default is what a request sending 0 gets, and under
// such a limit every such request would be refused (RESOURCE_EXHAUSTED naming the default),
// or, were the default lowered to the limit, computed less accurately than documented without
// saying so. Refusing the configuration keeps every answer computed as asked.

/// `--max-series-degree`: a count of at least [`DEFAULT_SERIES_DEGREE`].
pub fn parse_max_series_degree(text: &str) -> Result<u32, String> {
    at_least(text, DEFAULT_SERIES_DEGREE, "series degree (PAPER, SERIES)")
}

/// `--max-monte-carlo-samples`: a count of at least [`DEFAULT_MONTE_CARLO_SAMPLES`].
pub fn parse_max_monte_carlo_samples(text: &str) -> Result<u32, String> {
    at_least(
        text,
        DEFAULT_MONTE_CARLO_SAMPLES,
        "Monte Carlo sample count",
    )
}

fn at_least(text: &str, default: u32, what: &str) -> Result<u32, String> {
    let value: u32 = text
        .trim()
        .parse()
        .map_err(|error| format!("invalid count {text:?}: {error}"))?;
    if value < default {
        return Err(format!(
            "must be at least {default}, the default {what} a request sending 0 gets \
             (got {value})"
        ));
    }
    Ok(value)
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_below_a_methods_default_are_refused() {
        assert_eq!(parse_max_series_degree("150"), Ok(150));
        assert_eq!(parse_max_series_degree(" 1000 "), Ok(1000));
        let low = parse_max_series_degree("149").unwrap_err();
        assert!(low.starts_with("must be at least 150"), "{low}");
        assert_eq!(parse_max_monte_carlo_samples("1000"), Ok(1000));
        let low = parse_max_monte_carlo_samples("0").unwrap_err();
        assert!(low.starts_with("must be at least 1000"), "{low}");
        assert!(parse_max_series_degree("many").is_err());
        // The embedded defaults pass their own parsers.
        let defaults = Limits::DEFAULT;
        assert!(parse_max_series_degree(&defaults.max_series_degree.to_string()).is_ok());
        assert!(
            parse_max_monte_carlo_samples(&defaults.max_monte_carlo_samples.to_string()).is_ok()
        );
    }
}
