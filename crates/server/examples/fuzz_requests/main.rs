//! A fuzzer for both RPCs of `clamp.v1.PlannerService`, in process, through the real handlers
//! (`clamp_server::PlannerService` with `ServeConfig::default()`, called with
//! `tonic::Request::new(message)` from several tasks of a multi-thread tokio runtime): decoding
//! (a share of requests are mutated encoded bytes, decoded by prost first), validation and
//! computation. Stable Rust, no sanitizer or nightly needed:
//!
//! ```text
//! cargo run --release -p clamp-server --example fuzz_requests -- --requests 1000000 --seed 1
//! cargo run --release -p clamp-server --example fuzz_requests -- --seed 1 --replay plan:1234
//! ```
//!
//! Requests are seeded (request `i` of an RPC is a function of the seed, the RPC and `i`),
//! mostly near-valid (teams of 1–5 robots, 0–3 anchors, 0–8 links or columnar batches), with
//! a share of nasty values in every numeric field (NaN, ±inf, ±1e308, -0.0, 1e-300, negative
//! variances, asymmetric or indefinite matrices, huge and zero ranges), wrong lengths, unknown
//! enum numbers, duplicate ids, every method, policy, model and tie-break, options in and out of
//! range and budgets from 0 to past the limits. Every answer is checked (`check.rs`): no panic
//! (INTERNAL), OK answers inside their contracts, every error INVALID_ARGUMENT or
//! RESOURCE_EXHAUSTED with a message starting with a field path of the request; and a share
//! of requests is re-sent to check determinism, the nested and columnar forms against each
//! other, and EXACT / MEAN_DISTANCE against the same links scaled by a power of two.
//!
//! The report lists counts per RPC and code, the error messages by shape, latencies, and every
//! violation kind with its first examples and the first one shrunk; the exit code is 1 when
//! a violation of a kind not passed to `--tolerate` was found, unless `--allow-findings`.

mod check;
mod generate;
mod repro;
mod run;

use std::fmt::Write as _;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;

use generate::Rpc;
use run::{Config, Report};

/// Fuzzes PredictConnectivity and PlanFollowers through the real handlers.
#[derive(Debug, Parser)]
struct Args {
    /// Requests generated per RPC.
    #[arg(long, default_value_t = 100_000)]
    requests: u64,
    /// Seed of the whole campaign.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Concurrent tasks calling the handlers [default: the service's compute permits,
    /// 2 × cores, so that no call is shed].
    #[arg(long)]
    tasks: Option<usize>,
    /// Share of requests made by mutating encoded bytes.
    #[arg(long, default_value_t = 0.1)]
    raw_share: f64,
    /// Examples printed per violation kind.
    #[arg(long, default_value_t = 3)]
    examples: usize,
    /// Characters of each example request printed.
    #[arg(long, default_value_t = 1500)]
    example_chars: usize,
    /// Violations reported but not failing the run, comma-separated: `KIND` or
    /// `KIND:TEXT` (only violations whose detail contains TEXT), e.g.
    /// `mean_distance_beyond_f64,internal:min > max`.
    #[arg(long, value_delimiter = ',')]
    tolerate: Vec<String>,
    /// Report violations but exit 0.
    #[arg(long)]
    allow_findings: bool,
    /// Do not shrink the first example of each violation kind.
    #[arg(long)]
    no_shrink: bool,
    /// Print request INDEX of RPC (`predict:INDEX` or `plan:INDEX`), its answer and its
    /// violations, then exit.
    #[arg(long, value_name = "RPC:INDEX")]
    replay: Option<String>,
    /// Progress line on stderr every this many seconds (0: none).
    #[arg(long, default_value_t = 15)]
    progress_seconds: u64,
    /// The generator's cost profile (`smoke`: the cheap requests of the smoke test).
    #[arg(long, value_enum, default_value_t = ProfileArg::Full)]
    profile: ProfileArg,
    /// Send the minimal request of every defect found (`repro.rs`) and say which still
    /// reproduce, then exit (1 if any does, unless `--allow-findings`).
    #[arg(long)]
    repro: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ProfileArg {
    Full,
    Smoke,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let mut config = Config::new(args.requests, args.seed);
    if let Some(tasks) = args.tasks {
        config.tasks = tasks;
    }
    config.raw_share = args.raw_share;
    config.examples = args.examples;
    config.shrink = !args.no_shrink;
    config.progress = Duration::from_secs(args.progress_seconds);
    config.profile = match args.profile {
        ProfileArg::Full => generate::Profile::Full,
        ProfileArg::Smoke => generate::Profile::Smoke,
    };
    if args.repro {
        let (text, open) = repro::run(&config);
        print!("{text}");
        return if open > 0 && !args.allow_findings {
            ExitCode::FAILURE
        } else {
            ExitCode::SUCCESS
        };
    }
    config.tolerate = args
        .tolerate
        .iter()
        .map(|t| match t.split_once(':') {
            Some((kind, text)) => (kind.to_owned(), text.to_owned()),
            None => (t.clone(), String::new()),
        })
        .collect();
    if let Some(unknown) = config
        .tolerate
        .iter()
        .find(|(kind, _)| !check::KINDS.iter().any(|(k, _)| k == kind))
    {
        eprintln!("--tolerate: unknown violation kind {:?}", unknown.0);
        return ExitCode::from(2);
    }
    if let Some(replay) = &args.replay {
        let parsed = replay.split_once(':').and_then(|(rpc, index)| {
            let rpc = Rpc::ALL.into_iter().find(|r| r.tag() == rpc)?;
            Some((rpc, index.parse::<u64>().ok()?))
        });
        let Some((rpc, index)) = parsed else {
            eprintln!("--replay wants predict:INDEX or plan:INDEX, got {replay:?}");
            return ExitCode::from(2);
        };
        print!("{}", run::replay(&config, rpc, index));
        return ExitCode::SUCCESS;
    }
    let report = run::run(&config);
    print!("{}", format_report(&report, args.example_chars));
    let failing = report.failing();
    if failing > 0 && !args.allow_findings {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn describe_kind(kind: &str) -> &'static str {
    check::KINDS
        .iter()
        .find(|(k, _)| *k == kind)
        .map_or("", |(_, d)| *d)
}

/// The human-readable report.
fn format_report(report: &Report, example_chars: usize) -> String {
    let mut out = String::new();
    let c = &report.config;
    let total: u64 = report.stats.values().map(|s| s.generated).sum();
    let _ = writeln!(
        out,
        "fuzz_requests: seed {}, {} requests per RPC, {} tasks on {} worker threads, raw-bytes \
         share {}",
        c.seed, c.requests, c.tasks, c.threads, c.raw_share
    );
    let _ = writeln!(
        out,
        "wall time {:.1} s ({:.0} requests/s generated, differential re-sends not counted)",
        report.wall.as_secs_f64(),
        total as f64 / report.wall.as_secs_f64().max(1e-9)
    );
    for (rpc, s) in &report.stats {
        let _ = writeln!(out, "\n{}", rpc.name());
        let _ = writeln!(
            out,
            "  generated {:>9}  (structured {}, raw bytes {})",
            s.generated,
            s.generated - s.raw,
            s.raw
        );
        let _ = writeln!(
            out,
            "  decode failures {:>3}  (raw bytes prost refused: not sent; tonic answers INTERNAL)",
            s.decode_failures
        );
        let _ = writeln!(out, "  sent {:>14}", s.sent);
        for (code, n) in &s.codes {
            let _ = writeln!(out, "    {code:<20} {n:>9}");
        }
        let _ = writeln!(
            out,
            "  differential: {} re-sent (determinism), {} nested vs columnar, {} scaled by 2^k \
             compared, {} scaled refused",
            s.rechecked, s.forms_compared, s.scaled_compared, s.scaled_refused
        );
        for (index, k, answer) in &s.scaled_refused_examples {
            let _ = writeln!(out, "    scaled refused: #{index} x 2^{k}: {answer}");
        }
        let latency: Vec<String> = run::LATENCY_BUCKETS
            .iter()
            .zip(s.latency)
            .map(|((_, name), n)| format!("{name}: {n}"))
            .collect();
        let _ = writeln!(
            out,
            "  latency  {} (handler time {:.1} s in all)",
            latency.join(", "),
            s.busy.as_secs_f64()
        );
        let slowest: Vec<String> = s
            .slowest
            .iter()
            .map(|(d, i)| format!("#{i} {:.1} ms", d.as_secs_f64() * 1e3))
            .collect();
        let _ = writeln!(out, "  slowest  {}", slowest.join(", "));
        let mut shapes: Vec<_> = s.shapes.iter().collect();
        shapes.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
        let _ = writeln!(
            out,
            "  error messages ({} distinct shapes, numbers as #), the 30 most frequent:",
            shapes.len()
        );
        for (shape, n) in shapes.iter().take(30) {
            let _ = writeln!(out, "    {n:>8}  {shape}");
        }
    }
    let _ = writeln!(out, "\nPanics seen by the panic hook: {}", report.panics);
    for p in &report.panic_examples {
        let _ = writeln!(out, "  {}", check::truncate(p, 400));
    }
    let failing = report.failing();
    let _ = writeln!(
        out,
        "\nViolations: {} in {} kinds ({} failing the run)",
        report.findings.values().map(|f| f.count).sum::<u64>(),
        report.findings.len(),
        failing
    );
    for ((rpc, kind), finding) in &report.findings {
        let tolerated = match finding.count - finding.failing {
            0 => String::new(),
            n if n == finding.count => " [tolerated]".to_owned(),
            n => format!(" [{n} tolerated]"),
        };
        let _ = writeln!(
            out,
            "\n  {} {kind}: {} requests{tolerated} — {}",
            rpc.name(),
            finding.count,
            describe_kind(kind)
        );
        for e in &finding.examples {
            let _ = writeln!(
                out,
                "    #{} ({}{}): {}",
                e.index,
                if e.raw { "raw bytes" } else { "structured" },
                extras_note(e),
                e.detail
            );
            let _ = writeln!(
                out,
                "      request: {}",
                check::truncate(&format!("{:?}", e.request), example_chars)
            );
        }
        if let Some((request, detail, sends)) = &finding.shrunk {
            let _ = writeln!(out, "    shrunk ({sends} re-sends): {detail}");
            let _ = writeln!(
                out,
                "      request: {}",
                check::truncate(&format!("{request:?}"), 4 * example_chars)
            );
        }
    }
    out
}

fn extras_note(e: &run::Example) -> String {
    format!("{:?}", e.extras)
        .strip_prefix("Extras")
        .map_or_else(String::new, |s| format!(", checks {}", s.trim()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Open defects this fuzzer found, tolerated by the smoke test until they are fixed:
    /// (violation kind, text its detail contains, the defect). Everything else the full run
    /// asserts holds today and is asserted here. Remove an entry once its defect is fixed.
    /// `--repro` sends each one's minimal request (`repro.rs`).
    const OPEN_DEFECTS: &[(&str, &str, &str)] = &[];

    /// ~2,000 requests per RPC (the cheap profile: small teams, budgets and series, for the
    /// debug build) through the real handlers, with every assertion of the full run.
    #[test]
    fn two_thousand_requests_per_rpc_hold_the_contracts() {
        let mut config = Config::new(2000, 20_250_601);
        config.progress = Duration::ZERO;
        config.shrink = false;
        config.profile = generate::Profile::Smoke;
        config.tolerate = OPEN_DEFECTS
            .iter()
            .map(|(kind, text, _)| ((*kind).to_owned(), (*text).to_owned()))
            .collect();
        let report = run::run(&config);
        assert_eq!(report.failing(), 0, "{}", format_report(&report, 1500));
        for (rpc, s) in &report.stats {
            assert_eq!(s.generated, 2000, "{rpc:?}");
            // The generator reaches every outcome: answers, refusals, undecodable bytes.
            let code = |name| s.codes.get(name).copied().unwrap_or(0);
            assert!(code("OK") > 400, "{rpc:?}: {:?}", s.codes);
            assert!(code("INVALID_ARGUMENT") > 400, "{rpc:?}: {:?}", s.codes);
            assert!(code("RESOURCE_EXHAUSTED") > 5, "{rpc:?}: {:?}", s.codes);
            assert!(s.decode_failures > 50, "{rpc:?}: {}", s.decode_failures);
        }
    }

    /// Every defect the fuzzer found (`repro.rs`) stays fixed: its minimal request no longer
    /// breaks its contract.
    #[test]
    fn the_defects_found_stay_fixed() {
        let mut config = Config::new(0, 1);
        config.progress = Duration::ZERO;
        let (text, open) = repro::run(&config);
        assert_eq!(open, 0, "{text}");
    }

    #[test]
    fn open_defects_name_known_kinds() {
        for (kind, _, _) in OPEN_DEFECTS {
            assert!(check::KINDS.iter().any(|(k, _)| k == kind), "{kind}");
        }
    }

    #[test]
    fn a_request_is_a_function_of_seed_rpc_and_index() {
        for rpc in Rpc::ALL {
            for index in [0, 1, 77] {
                let request = || {
                    format!(
                        "{:?}",
                        generate::generate(5, rpc, index, 0.5, generate::Profile::Full)
                    )
                };
                assert_eq!(request(), request());
            }
        }
    }
}
