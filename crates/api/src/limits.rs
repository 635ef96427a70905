//! The request limits that validation enforces ([`crate::convert`]); the server's flags and
//! environment variables set them (`--max-links`, `CLAMP_MAX_LINKS`, ...).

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
    /// Largest series degree (PAPER, SERIES).
    #[arg(long, env = "CLAMP_MAX_SERIES_DEGREE", default_value_t = Limits::DEFAULT.max_series_degree)]
    pub max_series_degree: u32,
    /// Most Monte Carlo samples per link (MONTE_CARLO).
    #[arg(long, env = "CLAMP_MAX_MONTE_CARLO_SAMPLES", default_value_t = Limits::DEFAULT.max_monte_carlo_samples)]
    pub max_monte_carlo_samples: u32,
    /// Largest `state_budget` a PlanFollowers request may ask for (link states or bound-tree
    /// nodes; the tree keeps its nodes, so this bounds a plan's memory).
    #[arg(long, env = "CLAMP_MAX_STATE_BUDGET", default_value_t = Limits::DEFAULT.max_state_budget)]
    pub max_state_budget: usize,
    /// Largest `action_budget` a PlanFollowers request may ask for (joint actions evaluated
    /// exhaustively; each is remembered by the search).
    #[arg(long, env = "CLAMP_MAX_ACTION_BUDGET", default_value_t = Limits::DEFAULT.max_action_budget)]
    pub max_action_budget: usize,
    /// Largest encoded request message (bytes).
    #[arg(long, env = "CLAMP_MAX_MESSAGE_BYTES", default_value_t = Limits::DEFAULT.max_message_bytes)]
    pub max_message_bytes: usize,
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
        max_message_bytes: 16 * 1024 * 1024,
    };
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}
