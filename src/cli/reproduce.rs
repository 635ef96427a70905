//! `clamp-planner reproduce`: rerun the paper's Section V (see `docs/reproduction.md`).

use std::path::PathBuf;
use std::time::Instant;

use clamp_sim::reproduce::{Target, reproduce};

/// Which result to regenerate (the command-line mirror of [`Target`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetArg {
    Fig2,
    Fig4,
    Table2,
    /// Table II over the unstated choices (3 seed sets, bootstrap intervals; minutes).
    Sweep,
    All,
}

impl From<TargetArg> for Target {
    fn from(t: TargetArg) -> Self {
        match t {
            TargetArg::Fig2 => Target::Fig2,
            TargetArg::Fig4 => Target::Fig4,
            TargetArg::Table2 => Target::Table2,
            TargetArg::Sweep => Target::Sweep,
            TargetArg::All => Target::All,
        }
    }
}

#[derive(Debug, clap::Args)]
pub(crate) struct ReproduceArgs {
    /// Which result to regenerate.
    #[arg(value_enum, default_value = "all")]
    pub target: TargetArg,
    /// Output directory (CSV, SVG, markdown).
    #[arg(long, default_value = "docs/results")]
    pub out: PathBuf,
    /// Table II with 3 trials of 5 steps instead of 200 × 20, the sweep with 2 seed sets of 4
    /// trials of 13 steps (a quick look, not the result).
    #[arg(long)]
    pub quick: bool,
}

pub(super) fn run(args: ReproduceArgs) -> Result<(), Box<dyn std::error::Error>> {
    let start = Instant::now();
    let written = reproduce(args.target.into(), &args.out, args.quick)?;
    for path in &written {
        println!("wrote {}", path.display());
    }
    // Timing goes to stderr only: outputs must not depend on it.
    eprintln!("done in {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}
