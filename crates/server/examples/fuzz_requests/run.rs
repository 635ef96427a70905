//! The driver: generates requests, calls the real handlers from several tasks of a
//! multi-thread runtime, checks every answer, adds the differential checks (determinism,
//! nested vs columnar, scale invariance), counts, keeps and shrinks examples.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clamp_api::pb;
use clamp_api::pb::planner_service_server::PlannerService as _;
use clamp_server::{PlannerService, ServeConfig};
use prost::Message;
use rand::Rng;
use tonic::Code;

use crate::check::{self, Answer, Violation};
use crate::generate::{self, AnyRequest, Generated, Profile, Rpc};

/// What to run.
#[derive(Debug, Clone)]
pub(crate) struct Config {
    /// Requests generated per RPC (raw-bytes ones that do not decode included).
    pub(crate) requests: u64,
    pub(crate) seed: u64,
    /// Concurrent tasks calling the handlers (at most the service's compute permits).
    pub(crate) tasks: usize,
    /// Worker threads of the runtime.
    pub(crate) threads: usize,
    /// Share of requests made by mutating encoded bytes.
    pub(crate) raw_share: f64,
    /// Share of answered requests sent a second time (same answer expected).
    pub(crate) recheck_share: f64,
    /// Share of OK nested PredictConnectivity requests also sent as columns.
    pub(crate) forms_share: f64,
    /// Share of OK EXACT / MEAN_DISTANCE PredictConnectivity requests also sent scaled.
    pub(crate) scale_share: f64,
    /// Examples kept per (RPC, violation kind).
    pub(crate) examples: usize,
    /// Shrink the first example of each kind (re-sending simplified requests).
    pub(crate) shrink: bool,
    /// Progress lines on stderr every this often (none when zero).
    pub(crate) progress: Duration,
    pub(crate) profile: Profile,
    /// Violations reported but not failing the run: (kind, substring of the detail; empty
    /// matches any).
    pub(crate) tolerate: Vec<(String, String)>,
}

impl Config {
    /// Whether `violation` is tolerated (`tolerate`).
    pub(crate) fn tolerates(&self, violation: &Violation) -> bool {
        self.tolerate
            .iter()
            .any(|(kind, text)| kind == violation.kind && violation.detail.contains(text.as_str()))
    }

    pub(crate) fn new(requests: u64, seed: u64) -> Self {
        let permits = ServeConfig::default().max_concurrent_requests;
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        Self {
            requests,
            seed,
            tasks: permits,
            threads: cores,
            raw_share: 0.1,
            recheck_share: 0.01,
            forms_share: 0.05,
            scale_share: 0.05,
            examples: 3,
            shrink: true,
            progress: Duration::from_secs(15),
            profile: Profile::Full,
            tolerate: Vec::new(),
        }
    }
}

/// The differential checks applied to one request (chosen per request, kept with an example
/// so that shrinking repeats them).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Extras {
    pub(crate) recheck: bool,
    pub(crate) forms: bool,
    /// Scale every length by 2^k (variances by 2^2k).
    pub(crate) scale: Option<i32>,
}

/// One request that broke an assertion.
#[derive(Debug, Clone)]
pub(crate) struct Example {
    pub(crate) index: u64,
    pub(crate) raw: bool,
    pub(crate) detail: String,
    pub(crate) request: AnyRequest,
    pub(crate) extras: Extras,
}

/// Count and examples of one violation kind of one RPC.
#[derive(Debug, Clone, Default)]
pub(crate) struct Finding {
    pub(crate) count: u64,
    /// Of `count`, the violations not tolerated.
    pub(crate) failing: u64,
    pub(crate) examples: Vec<Example>,
    /// The first example, shrunk: (request, its violation detail, re-sends it took).
    pub(crate) shrunk: Option<(AnyRequest, String, usize)>,
}

/// Latency buckets' upper bounds.
pub(crate) const LATENCY_BUCKETS: [(Duration, &str); 6] = [
    (Duration::from_micros(100), "< 100 µs"),
    (Duration::from_millis(1), "< 1 ms"),
    (Duration::from_millis(10), "< 10 ms"),
    (Duration::from_millis(100), "< 100 ms"),
    (Duration::from_secs(1), "< 1 s"),
    (Duration::MAX, "≥ 1 s"),
];

/// Most distinct error-message shapes counted per RPC (the rest are lumped together).
const MAX_SHAPES: usize = 5000;

/// Counts of one RPC.
#[derive(Debug, Clone, Default)]
pub(crate) struct RpcStats {
    pub(crate) generated: u64,
    pub(crate) raw: u64,
    pub(crate) decode_failures: u64,
    pub(crate) sent: u64,
    /// Answers by code name (`OK` included); differential re-sends not counted.
    pub(crate) codes: BTreeMap<&'static str, u64>,
    /// Error messages with numbers masked.
    pub(crate) shapes: HashMap<String, u64>,
    pub(crate) latency: [u64; LATENCY_BUCKETS.len()],
    /// Time spent in the handler, summed over the requests.
    pub(crate) busy: Duration,
    /// (duration, index) of the slowest requests.
    pub(crate) slowest: Vec<(Duration, u64)>,
    pub(crate) rechecked: u64,
    pub(crate) forms_compared: u64,
    pub(crate) scaled_compared: u64,
    /// Scaled requests refused although the original was answered (validation tolerances
    /// are partly absolute, so this is information, not a violation); with examples.
    pub(crate) scaled_refused: u64,
    pub(crate) scaled_refused_examples: Vec<(u64, i32, String)>,
}

impl RpcStats {
    fn merge(&mut self, other: RpcStats) {
        self.generated += other.generated;
        self.raw += other.raw;
        self.decode_failures += other.decode_failures;
        self.sent += other.sent;
        for (code, n) in other.codes {
            *self.codes.entry(code).or_default() += n;
        }
        for (shape, n) in other.shapes {
            self.count_shape(shape, n);
        }
        self.busy += other.busy;
        for (a, b) in self.latency.iter_mut().zip(other.latency) {
            *a += b;
        }
        self.slowest.extend(other.slowest);
        self.trim_slowest();
        self.rechecked += other.rechecked;
        self.forms_compared += other.forms_compared;
        self.scaled_compared += other.scaled_compared;
        self.scaled_refused += other.scaled_refused;
        self.scaled_refused_examples
            .extend(other.scaled_refused_examples);
        self.scaled_refused_examples.sort_by_key(|e| e.0);
        self.scaled_refused_examples.truncate(3);
    }

    fn count_shape(&mut self, shape: String, n: u64) {
        let len = self.shapes.len();
        match self.shapes.get_mut(&shape) {
            Some(count) => *count += n,
            None if len < MAX_SHAPES => {
                self.shapes.insert(shape, n);
            }
            None => *self.shapes.entry("(other messages)".into()).or_default() += n,
        }
    }

    fn trim_slowest(&mut self) {
        self.slowest.sort_by(|a, b| b.cmp(a));
        self.slowest.truncate(5);
    }
}

/// Everything a run found.
#[derive(Debug, Clone)]
pub(crate) struct Report {
    pub(crate) config: Config,
    pub(crate) wall: Duration,
    pub(crate) stats: BTreeMap<Rpc, RpcStats>,
    pub(crate) findings: BTreeMap<(Rpc, &'static str), Finding>,
    /// Panics seen by the panic hook (caught by the handlers or not): count, first few.
    pub(crate) panics: u64,
    pub(crate) panic_examples: Vec<String>,
}

impl Report {
    /// Violations not tolerated.
    pub(crate) fn failing(&self) -> u64 {
        self.findings.values().map(|f| f.failing).sum()
    }
}

// ---------------------------------------------------------------- panic hook

static PANICS: AtomicU64 = AtomicU64::new(0);
static PANIC_EXAMPLES: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// Counts panics and keeps the first few messages with their locations (the handlers turn
/// the panics into INTERNAL; the default hook would print each one).
fn install_panic_hook() -> Box<dyn Fn(&std::panic::PanicHookInfo<'_>) + Sync + Send> {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        let n = PANICS.fetch_add(1, Ordering::Relaxed);
        if n < 10 {
            // The project's own frames (release builds keep line tables, `debug = 1`).
            let trace = std::backtrace::Backtrace::force_capture().to_string();
            let mut frames = Vec::new();
            let mut lines = trace.lines().peekable();
            while let Some(line) = lines.next() {
                let line = line.trim();
                if line.contains("clamp_") && !line.contains("fuzz_requests") {
                    let at = lines.peek().map_or("", |l| l.trim());
                    frames.push(format!("{line} {at}"));
                }
            }
            frames.truncate(4);
            let text = format!("{info}\n    frames: {}", frames.join("\n            "));
            if let Ok(mut examples) = PANIC_EXAMPLES.lock() {
                examples.push(text);
            }
        }
    }));
    previous
}

// ---------------------------------------------------------------- calls

pub(crate) async fn call(service: &PlannerService, request: &AnyRequest) -> Answer {
    match request {
        AnyRequest::Predict(q) => Answer::Predict(
            service
                .predict_connectivity(tonic::Request::new(q.clone()))
                .await
                .map(tonic::Response::into_inner),
        ),
        AnyRequest::Plan(q) => Answer::Plan(
            service
                .plan_followers(tonic::Request::new(q.clone()))
                .await
                .map(tonic::Response::into_inner),
        ),
    }
}

/// Two answers are the same: the same encoded message, or the same code and message.
fn same_answer(a: &Answer, b: &Answer) -> bool {
    match (a, b) {
        (Answer::Predict(Ok(x)), Answer::Predict(Ok(y))) => x.encode_to_vec() == y.encode_to_vec(),
        (Answer::Plan(Ok(x)), Answer::Plan(Ok(y))) => x.encode_to_vec() == y.encode_to_vec(),
        _ => match (a.status(), b.status()) {
            (Some(x), Some(y)) => x.code() == y.code() && x.message() == y.message(),
            _ => false,
        },
    }
}

/// `describe`d answer: `OK` or `CODE: message`.
pub(crate) fn answer_summary(answer: &Answer) -> String {
    match answer.status() {
        None => "OK".into(),
        Some(status) => format!(
            "{}: {}",
            clamp_api::status_code::canonical_name(status.code()),
            check::truncate(status.message(), 200)
        ),
    }
}

// ---------------------------------------------------------------- differential checks

/// `request` with every length scaled by `2^k` and every variance by `2^2k`, if every scaled
/// value is exact (finite and normal, or zero).
fn scaled(
    request: &pb::PredictConnectivityRequest,
    k: i32,
) -> Option<pb::PredictConnectivityRequest> {
    let s = 2f64.powi(k);
    let s2 = 2f64.powi(2 * k);
    let exact = std::cell::Cell::new(true);
    let mul = |v: f64, by: f64| {
        let r = v * by;
        if !r.is_finite() || (v != 0.0 && r.abs() < f64::MIN_POSITIVE) {
            exact.set(false);
        }
        r
    };
    let lin = |v: &mut f64| *v = mul(*v, s);
    let quad = |v: &mut f64| *v = mul(*v, s2);
    let mut q = request.clone();
    for link in &mut q.links {
        lin(&mut link.range);
        for node in [&mut link.a, &mut link.b].into_iter().flatten() {
            for v in [&mut node.mean, &mut node.control].into_iter().flatten() {
                lin(&mut v.x);
                lin(&mut v.y);
            }
            for c in [&mut node.covariance, &mut node.motion_noise]
                .into_iter()
                .flatten()
            {
                quad(&mut c.xx);
                quad(&mut c.xy);
                quad(&mut c.yy);
            }
        }
        if let Some(m) = &mut link.cross_covariance {
            quad(&mut m.xx);
            quad(&mut m.xy);
            quad(&mut m.yx);
            quad(&mut m.yy);
        }
    }
    if let Some(c) = &mut q.link_columns {
        for column in [
            &mut c.range,
            &mut c.a_mean_x,
            &mut c.a_mean_y,
            &mut c.a_control_x,
            &mut c.a_control_y,
            &mut c.b_mean_x,
            &mut c.b_mean_y,
            &mut c.b_control_x,
            &mut c.b_control_y,
        ] {
            column.iter_mut().for_each(lin);
        }
        for column in [
            &mut c.a_covariance_xx,
            &mut c.a_covariance_xy,
            &mut c.a_covariance_yy,
            &mut c.a_motion_noise_xx,
            &mut c.a_motion_noise_xy,
            &mut c.a_motion_noise_yy,
            &mut c.b_covariance_xx,
            &mut c.b_covariance_xy,
            &mut c.b_covariance_yy,
            &mut c.b_motion_noise_xx,
            &mut c.b_motion_noise_xy,
            &mut c.b_motion_noise_yy,
            &mut c.cross_covariance_xx,
            &mut c.cross_covariance_xy,
            &mut c.cross_covariance_yx,
            &mut c.cross_covariance_yy,
        ] {
            column.iter_mut().for_each(quad);
        }
    }
    exact.get().then_some(q)
}

/// (probability, mean distance, regulation) per link, in either form.
fn predictions(answer: &pb::PredictConnectivityResponse) -> Vec<(f64, f64, i32)> {
    match &answer.prediction_columns {
        Some(c) => (0..c.probability.len())
            .map(|i| {
                (
                    c.probability[i],
                    c.mean_distance.get(i).copied().unwrap_or(f64::NAN),
                    c.regulation.get(i).copied().unwrap_or(0),
                )
            })
            .collect(),
        None => answer
            .links
            .iter()
            .map(|l| (l.probability, l.mean_distance, l.regulation))
            .collect(),
    }
}

/// Absolute tolerance of the scale-invariance check of EXACT: twice its documented 1e-10
/// error, with room for rounding.
const SCALE_PROBABILITY_TOLERANCE: f64 = 1e-9;

/// Differential checks of one request (already answered `answer`).
async fn differential(
    service: &PlannerService,
    request: &AnyRequest,
    answer: &Answer,
    extras: Extras,
    stats: Option<(&mut RpcStats, u64)>,
) -> Vec<Violation> {
    let mut out = Vec::new();
    let mut stats = stats;
    if extras.recheck {
        let again = call(service, request).await;
        if let Some((s, _)) = stats.as_mut() {
            s.rechecked += 1;
        }
        if !same_answer(answer, &again) {
            out.push(Violation {
                kind: "nondeterministic",
                detail: format!(
                    "first {}, then {}",
                    answer_summary(answer),
                    answer_summary(&again)
                ),
            });
        }
    }
    let (AnyRequest::Predict(q), Answer::Predict(Ok(a))) = (request, answer) else {
        return out;
    };
    if extras.forms && q.link_columns.is_none() && !q.links.is_empty() {
        let columnar = pb::PredictConnectivityRequest {
            link_columns: Some(clamp_api::convert::client::columnar_links(&q.links)),
            links: Vec::new(),
            ..q.clone()
        };
        if let Some((s, _)) = stats.as_mut() {
            s.forms_compared += 1;
        }
        let other = call(service, &AnyRequest::Predict(columnar)).await;
        match &other {
            Answer::Predict(Ok(b)) => {
                let (x, y) = (predictions(a), predictions(b));
                let paper = q.method == pb::PredictionMethod::Paper as i32;
                let differ = x.iter().zip(&y).position(|(l, r)| {
                    l.0.to_bits() != r.0.to_bits()
                        || l.1.to_bits() != r.1.to_bits()
                        || (paper && l.2 != r.2)
                });
                if x.len() != y.len() || differ.is_some() {
                    let i = differ.unwrap_or(0);
                    out.push(Violation {
                        kind: "forms_disagree",
                        detail: format!("link {i}: nested {:?}, columnar {:?}", x.get(i), y.get(i)),
                    });
                }
            }
            _ => out.push(Violation {
                kind: "forms_disagree",
                detail: format!("nested OK, columnar {}", answer_summary(&other)),
            }),
        }
    }
    let method = pb::PredictionMethod::try_from(q.method).ok();
    let checked_method = matches!(
        method,
        Some(
            pb::PredictionMethod::Unspecified
                | pb::PredictionMethod::Exact
                | pb::PredictionMethod::MeanDistance
        )
    );
    if let Some(k) = extras.scale
        && checked_method
        && let Some(scaled) = scaled(q, k)
    {
        let other = call(service, &AnyRequest::Predict(scaled)).await;
        match &other {
            Answer::Predict(Ok(b)) => {
                if let Some((s, _)) = stats.as_mut() {
                    s.scaled_compared += 1;
                }
                let (x, y) = (predictions(a), predictions(b));
                let s = 2f64.powi(k);
                let exact = method != Some(pb::PredictionMethod::MeanDistance);
                let bad = x.iter().zip(&y).position(|(l, r)| {
                    let probability_differs = if exact {
                        let diff = (l.0 - r.0).abs();
                        diff.is_nan() || diff > SCALE_PROBABILITY_TOLERANCE
                    } else {
                        l.0 != r.0
                    };
                    let d = l.1 * s;
                    let distance_differs = d.is_finite()
                        && r.1.is_finite()
                        && (d - r.1).abs() > 1e-12 * d.abs().max(r.1.abs());
                    probability_differs || distance_differs
                });
                if x.len() != y.len() || bad.is_some() {
                    let i = bad.unwrap_or(0);
                    out.push(Violation {
                        kind: "scale_invariance",
                        detail: format!(
                            "lengths x 2^{k}: link {i} (probability, mean distance, regulation) \
                             {:?} became {:?}",
                            x.get(i),
                            y.get(i)
                        ),
                    });
                }
            }
            _ => {
                if let Some((s, index)) = stats.as_mut() {
                    s.scaled_refused += 1;
                    if s.scaled_refused_examples.len() < 3 {
                        s.scaled_refused_examples
                            .push((*index, k, answer_summary(&other)));
                    }
                }
            }
        }
    }
    out
}

/// The base assertions and the differential checks of `extras`.
pub(crate) async fn evaluate(
    service: &PlannerService,
    request: &AnyRequest,
    extras: Extras,
) -> (Answer, Vec<Violation>) {
    let answer = call(service, request).await;
    let mut violations = check::check(request, &answer);
    violations.extend(differential(service, request, &answer, extras, None).await);
    (answer, violations)
}

// ---------------------------------------------------------------- the run

type Findings = BTreeMap<(Rpc, &'static str), Finding>;

struct Shared {
    service: PlannerService,
    config: Config,
    next: AtomicU64,
    done: [AtomicU64; 2],
    findings: Mutex<Findings>,
}

/// Runs `work` on a new multi-thread runtime of `config.threads` workers, with the counting
/// panic hook installed (the previous hook is restored after).
pub(crate) fn with_runtime<T>(config: &Config, work: impl std::future::Future<Output = T>) -> T {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(config.threads.max(1))
        .enable_all()
        .build()
        .expect("a tokio runtime");
    PANICS.store(0, Ordering::Relaxed);
    PANIC_EXAMPLES.lock().map(|mut e| e.clear()).ok();
    let previous_hook = install_panic_hook();
    let out = runtime.block_on(work);
    std::panic::set_hook(previous_hook);
    out
}

/// The first panics the hook saw, one per line.
pub(crate) fn panics_seen() -> String {
    PANIC_EXAMPLES
        .lock()
        .map(|e| e.iter().map(|p| format!("panic: {p}\n")).collect())
        .unwrap_or_default()
}

/// Runs the whole fuzzing campaign on a new multi-thread runtime.
pub(crate) fn run(config: &Config) -> Report {
    with_runtime(config, drive(config.clone()))
}

async fn drive(config: Config) -> Report {
    let start = Instant::now();
    let shared = Arc::new(Shared {
        service: PlannerService::new(&ServeConfig::default()),
        config: config.clone(),
        next: AtomicU64::new(0),
        done: [AtomicU64::new(0), AtomicU64::new(0)],
        findings: Mutex::new(BTreeMap::new()),
    });
    let progress = (!config.progress.is_zero()).then(|| {
        let shared = shared.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(shared.config.progress);
            tick.tick().await;
            loop {
                tick.tick().await;
                let done: Vec<u64> = shared
                    .done
                    .iter()
                    .map(|d| d.load(Ordering::Relaxed))
                    .collect();
                let findings: u64 = shared
                    .findings
                    .lock()
                    .map(|f| f.values().map(|f| f.count).sum())
                    .unwrap_or(0);
                let elapsed = start.elapsed().as_secs_f64();
                eprintln!(
                    "[{elapsed:6.0} s] PredictConnectivity {}/{n}, PlanFollowers {}/{n}, \
                     {:.0} requests/s, {findings} violations",
                    done[0],
                    done[1],
                    (done[0] + done[1]) as f64 / elapsed,
                    n = shared.config.requests,
                );
            }
        })
    });
    let workers: Vec<_> = (0..config.tasks.max(1))
        .map(|_| tokio::spawn(worker(shared.clone())))
        .collect();
    let mut stats: BTreeMap<Rpc, RpcStats> =
        Rpc::ALL.iter().map(|&r| (r, RpcStats::default())).collect();
    let mut harness_panics = Vec::new();
    for worker in workers {
        match worker.await {
            Ok(part) => {
                for (rpc, s) in part {
                    stats.entry(rpc).or_default().merge(s);
                }
            }
            Err(join) => harness_panics.push(join.to_string()),
        }
    }
    if let Some(progress) = progress {
        progress.abort();
    }
    let wall = start.elapsed();
    let mut findings = std::mem::take(&mut *shared.findings.lock().expect("findings"));
    for panic in harness_panics {
        let finding: &mut Finding = findings.entry((Rpc::Predict, "harness_panic")).or_default();
        finding.count += 1;
        finding.failing += 1;
        finding.examples.push(Example {
            index: 0,
            raw: false,
            detail: panic,
            request: AnyRequest::Predict(Default::default()),
            extras: Extras::default(),
        });
    }
    if config.shrink {
        for ((_, kind), finding) in findings.iter_mut() {
            if let Some(first) = finding.examples.first() {
                finding.shrunk = Some(shrink(&shared.service, first, kind).await);
            }
        }
    }
    Report {
        config,
        wall,
        stats,
        findings,
        panics: PANICS.load(Ordering::Relaxed),
        panic_examples: PANIC_EXAMPLES.lock().map(|e| e.clone()).unwrap_or_default(),
    }
}

async fn worker(shared: Arc<Shared>) -> BTreeMap<Rpc, RpcStats> {
    let mut stats: BTreeMap<Rpc, RpcStats> =
        Rpc::ALL.iter().map(|&r| (r, RpcStats::default())).collect();
    let total = 2 * shared.config.requests;
    loop {
        let job = shared.next.fetch_add(1, Ordering::Relaxed);
        if job >= total {
            break;
        }
        let rpc = Rpc::ALL[(job % 2) as usize];
        let index = job / 2;
        let s = stats.get_mut(&rpc).expect("both RPCs");
        one(&shared, rpc, index, s).await;
        shared.done[(job % 2) as usize].fetch_add(1, Ordering::Relaxed);
    }
    stats
}

/// The differential checks chosen for request `index` (a stream of its own, so that they do
/// not change the request).
fn choose_extras(config: &Config, rpc: Rpc, index: u64) -> Extras {
    let mut rng = generate::request_rng(config.seed ^ 0xD1FF_E4E7_1A15_0000, rpc, index);
    Extras {
        recheck: rng.random_bool(config.recheck_share),
        forms: rng.random_bool(config.forms_share),
        scale: rng
            .random_bool(config.scale_share)
            .then(|| [-500, -200, -60, 60, 200, 500][rng.random_range(0..6)]),
    }
}

async fn one(shared: &Shared, rpc: Rpc, index: u64, stats: &mut RpcStats) {
    let config = &shared.config;
    stats.generated += 1;
    let (request, raw) =
        match generate::generate(config.seed, rpc, index, config.raw_share, config.profile) {
            Generated::Structured(request) => (request, false),
            Generated::Raw(request) => {
                stats.raw += 1;
                (request, true)
            }
            Generated::Undecodable { .. } => {
                stats.raw += 1;
                stats.decode_failures += 1;
                return;
            }
        };
    stats.sent += 1;
    let started = Instant::now();
    let answer = call(&shared.service, &request).await;
    let elapsed = started.elapsed();
    let bucket = LATENCY_BUCKETS
        .iter()
        .position(|(bound, _)| elapsed < *bound)
        .unwrap_or(LATENCY_BUCKETS.len() - 1);
    stats.latency[bucket] += 1;
    stats.busy += elapsed;
    if stats.slowest.len() < 5 || stats.slowest.last().is_some_and(|s| s.0 < elapsed) {
        stats.slowest.push((elapsed, index));
        stats.trim_slowest();
    }
    let code = answer.code();
    *stats
        .codes
        .entry(clamp_api::status_code::canonical_name(code))
        .or_default() += 1;
    if let Some(status) = answer.status() {
        stats.count_shape(check::message_shape(status.message()), 1);
    }
    let mut violations = check::check(&request, &answer);
    let mut extras = choose_extras(config, rpc, index);
    if let AnyRequest::Plan(q) = &request
        && q.planning_time.is_some()
    {
        // A planning-time budget makes the answer depend on the machine's speed.
        extras.recheck = false;
    }
    if code == Code::Ok || extras.recheck {
        violations.extend(
            differential(
                &shared.service,
                &request,
                &answer,
                extras,
                Some((stats, index)),
            )
            .await,
        );
    }
    if violations.is_empty() {
        return;
    }
    let mut findings = shared.findings.lock().expect("findings");
    for v in violations {
        let failing = !config.tolerates(&v);
        let finding = findings.entry((rpc, v.kind)).or_default();
        finding.count += 1;
        finding.failing += u64::from(failing);
        let keep = finding.examples.len() < config.examples;
        if keep {
            finding.examples.push(Example {
                index,
                raw,
                detail: v.detail,
                request: request.clone(),
                extras,
            });
            finding.examples.sort_by_key(|e| e.index);
        } else if finding.examples.last().is_some_and(|e| e.index > index) {
            // Keep the lowest indices whatever the tasks' order, so reports are reproducible.
            finding.examples.pop();
            finding.examples.push(Example {
                index,
                raw,
                detail: v.detail,
                request: request.clone(),
                extras,
            });
            finding.examples.sort_by_key(|e| e.index);
        }
    }
}

/// Replays request `index` of `rpc`: the request, the answer and the violations.
pub(crate) fn replay(config: &Config, rpc: Rpc, index: u64) -> String {
    let out = with_runtime(config, async {
        let service = PlannerService::new(&ServeConfig::default());
        let (request, raw) =
            match generate::generate(config.seed, rpc, index, config.raw_share, config.profile) {
                Generated::Structured(r) => (r, false),
                Generated::Raw(r) => (r, true),
                Generated::Undecodable { bytes, error } => {
                    return format!(
                        "{} #{index}: {bytes} mutated bytes, undecodable: {error}\n",
                        rpc.name()
                    );
                }
            };
        let extras = choose_extras(config, rpc, index);
        let (answer, violations) = evaluate(&service, &request, extras).await;
        let mut out = format!(
            "{} #{index} ({}, extras {extras:?})\nrequest: {request:#?}\nanswer: {answer:#?}\n",
            rpc.name(),
            if raw { "raw bytes" } else { "structured" }
        );
        for v in &violations {
            out.push_str(&format!("violation {}: {}\n", v.kind, v.detail));
        }
        if let Some(first) = violations.first().filter(|_| config.shrink) {
            let example = Example {
                index,
                raw,
                detail: first.detail.clone(),
                request,
                extras,
            };
            let (shrunk, detail, sends) = shrink(&service, &example, first.kind).await;
            let answer = call(&service, &shrunk).await;
            out.push_str(&format!(
                "shrunk ({sends} re-sends) for {}: {detail}\nrequest: {shrunk:?}\nanswer: {}\n",
                first.kind,
                answer_summary(&answer)
            ));
        }
        out
    });
    out + &panics_seen()
}

// ---------------------------------------------------------------- shrinking

/// Most re-sends, and most time, spent shrinking one example.
const SHRINK_BUDGET: usize = 3000;
const SHRINK_TIME: Duration = Duration::from_secs(30);

/// Greedily simplifies `example`'s request while it still breaks `kind`: drops links, robots,
/// anchors, actions and optional fields, resets options to their defaults, zeroes numbers.
async fn shrink(
    service: &PlannerService,
    example: &Example,
    kind: &str,
) -> (AnyRequest, String, usize) {
    let mut current = example.request.clone();
    let mut detail = example.detail.clone();
    let mut sends = 0;
    let started = Instant::now();
    'outer: while sends < SHRINK_BUDGET && started.elapsed() < SHRINK_TIME {
        for candidate in simplifications(&current) {
            if candidate == current {
                continue;
            }
            sends += 1;
            let (_, violations) = evaluate(service, &candidate, example.extras).await;
            if let Some(v) = violations.into_iter().find(|v| v.kind == kind) {
                current = candidate;
                detail = v.detail;
                continue 'outer;
            }
            if sends >= SHRINK_BUDGET || started.elapsed() >= SHRINK_TIME {
                break 'outer;
            }
        }
        break;
    }
    (current, detail, sends)
}

/// One-step simplifications of a request, the biggest first.
fn simplifications(request: &AnyRequest) -> Vec<AnyRequest> {
    match request {
        AnyRequest::Predict(q) => predict_simplifications(q)
            .into_iter()
            .map(AnyRequest::Predict)
            .collect(),
        AnyRequest::Plan(q) => plan_simplifications(q)
            .into_iter()
            .map(AnyRequest::Plan)
            .collect(),
    }
}

/// Every `f64` of a message, mutably, for zeroing.
fn zero_each<T: Clone>(value: &T, fields: impl Fn(&mut T) -> Vec<&mut f64>) -> Vec<T> {
    let mut probe = value.clone();
    let n = fields(&mut probe).len();
    (0..n)
        .filter_map(|i| {
            let mut v = value.clone();
            let mut f = fields(&mut v);
            if *f[i] == 0.0 {
                return None;
            }
            *f[i] = 0.0;
            drop(f);
            Some(v)
        })
        .collect()
}

fn link_numbers(link: &mut pb::LinkQuery) -> Vec<&mut f64> {
    let mut out = vec![&mut link.range];
    for node in [&mut link.a, &mut link.b].into_iter().flatten() {
        for v in [&mut node.mean, &mut node.control].into_iter().flatten() {
            out.extend([&mut v.x, &mut v.y]);
        }
        for c in [&mut node.covariance, &mut node.motion_noise]
            .into_iter()
            .flatten()
        {
            out.extend([&mut c.xx, &mut c.xy, &mut c.yy]);
        }
    }
    if let Some(m) = &mut link.cross_covariance {
        out.extend([&mut m.xx, &mut m.xy, &mut m.yx, &mut m.yy]);
    }
    out
}

/// The 25 columns, in proto order (`clamp_api::convert::client::columns_mut`).
fn columns_mut(c: &mut pb::LinkColumns) -> [&mut Vec<f64>; 25] {
    clamp_api::convert::client::columns_mut(c).map(|(_, column)| column)
}

fn predict_simplifications(
    q: &pb::PredictConnectivityRequest,
) -> Vec<pb::PredictConnectivityRequest> {
    let mut out = Vec::new();
    // One link alone, then half of the links, then without one link (the candidates of the
    // next steps only once the request is small: each is a whole copy).
    let links = q.links.len();
    if links > 1 {
        for link in &q.links {
            let mut r = q.clone();
            r.links = vec![*link];
            out.push(r);
        }
        for half in [&q.links[..links / 2], &q.links[links / 2..]] {
            out.push(pb::PredictConnectivityRequest {
                links: half.to_vec(),
                ..q.clone()
            });
        }
    }
    if (2..=16).contains(&links) {
        for i in 0..links {
            let mut r = q.clone();
            r.links.remove(i);
            out.push(r);
        }
    }
    let small = links <= 4 && q.link_columns.as_ref().is_none_or(|c| c.range.len() <= 4);
    if let Some(c) = &q.link_columns {
        let n = c.range.len();
        let mut keep_one = |keep: &dyn Fn(usize) -> bool| {
            let mut r = q.clone();
            let columns = r.link_columns.as_mut().expect("columns");
            for column in columns_mut(columns) {
                if column.len() == n {
                    let kept: Vec<f64> = column
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| keep(*i))
                        .map(|(_, v)| *v)
                        .collect();
                    *column = kept;
                }
            }
            out.push(r);
        };
        if n > 1 {
            for i in 0..n {
                keep_one(&|j| j == i);
            }
        }
        // Drop each column (optional ones mean zero).
        for i in 0..25 {
            let mut r = q.clone();
            let columns = r.link_columns.as_mut().expect("columns");
            let column = &mut columns_mut(columns)[i];
            if !column.is_empty() {
                column.clear();
                out.push(r);
            }
        }
        // Zero each value.
        for i in (0..25).filter(|_| small) {
            let len = columns_mut(&mut q.link_columns.clone().expect("columns"))[i].len();
            for j in 0..len {
                let mut r = q.clone();
                let columns = r.link_columns.as_mut().expect("columns");
                let v = &mut columns_mut(columns)[i][j];
                if *v != 0.0 {
                    *v = 0.0;
                    out.push(r);
                }
            }
        }
    }
    for (i, link) in q.links.iter().enumerate().filter(|_| small) {
        let mut with = |edit: &dyn Fn(&mut pb::LinkQuery)| {
            let mut r = q.clone();
            edit(&mut r.links[i]);
            out.push(r);
        };
        with(&|l| l.cross_covariance = None);
        for side in 0..2 {
            with(&|l| node_mut(l, side).into_iter().for_each(|n| n.control = None));
            with(&|l| {
                node_mut(l, side)
                    .into_iter()
                    .for_each(|n| n.covariance = None)
            });
            with(&|l| {
                node_mut(l, side)
                    .into_iter()
                    .for_each(|n| n.motion_noise = None)
            });
        }
        for z in zero_each(link, link_numbers) {
            let mut r = q.clone();
            r.links[i] = z;
            out.push(r);
        }
    }
    let mut option = |edit: &dyn Fn(&mut pb::PredictConnectivityRequest)| {
        let mut r = q.clone();
        edit(&mut r);
        out.push(r);
    };
    option(&|r| r.series_degree = 0);
    option(&|r| r.monte_carlo_samples = 0);
    option(&|r| r.seed = 0);
    option(&|r| r.method = pb::PredictionMethod::Exact as i32);
    out
}

fn plan_simplifications(q: &pb::PlanFollowersRequest) -> Vec<pb::PlanFollowersRequest> {
    let mut out = Vec::new();
    let n = q.robots.len();
    let dim = 2 * n;
    // Drop a robot (and its rows and columns of the joint covariance).
    for i in 0..n {
        let mut r = q.clone();
        r.robots.remove(i);
        if q.covariance.len() == dim * dim {
            r.covariance = (0..dim)
                .filter(|row| row / 2 != i)
                .flat_map(|row| {
                    (0..dim)
                        .filter(|col| col / 2 != i)
                        .map(move |col| q.covariance[row * dim + col])
                })
                .collect();
        }
        out.push(r);
    }
    for i in 0..q.anchors.len() {
        let mut r = q.clone();
        r.anchors.remove(i);
        out.push(r);
    }
    if !q.follower_actions.is_empty() {
        for i in 0..q.follower_actions.len() {
            let mut r = q.clone();
            r.follower_actions.remove(i);
            out.push(r);
        }
    }
    let mut option = |edit: &dyn Fn(&mut pb::PlanFollowersRequest)| {
        let mut r = q.clone();
        edit(&mut r);
        out.push(r);
    };
    option(&|r| r.planning_time = None);
    option(&|r| r.epsilon = None);
    option(&|r| r.delta = None);
    option(&|r| r.state_budget = 0);
    option(&|r| r.action_budget = 0);
    option(&|r| r.tie_break = 0);
    option(&|r| r.policy = 0);
    option(&|r| r.assume_independent = false);
    option(&|r| r.seed = 0);
    option(&|r| r.relative_position_noise = None);
    option(&|r| r.range_noise_variance = 0.0);
    option(&|r| r.series_degree = 0);
    option(&|r| r.monte_carlo_samples = 0);
    option(&|r| r.measurement_model = 0);
    option(&|r| r.prediction_method = 0);
    option(&|r| {
        // The joint covariance's cross terms zeroed.
        let m = r.covariance.len();
        if m == dim * dim {
            for row in 0..dim {
                for col in 0..dim {
                    if row / 2 != col / 2 {
                        r.covariance[row * dim + col] = 0.0;
                    }
                }
            }
        }
    });
    for i in 0..n {
        option(&|r| r.robots[i].control = None);
        option(&|r| r.robots[i].motion_noise = None);
    }
    if plan_numbers(&mut q.clone()).len() <= 400 {
        out.extend(zero_each(q, plan_numbers));
    }
    out
}

fn node_mut(link: &mut pb::LinkQuery, side: usize) -> Option<&mut pb::NodeState> {
    if side == 0 {
        link.a.as_mut()
    } else {
        link.b.as_mut()
    }
}

/// Every number of a PlanFollowers request, for zeroing.
fn plan_numbers(r: &mut pb::PlanFollowersRequest) -> Vec<&mut f64> {
    let mut out = vec![&mut r.range, &mut r.range_noise_variance];
    for robot in &mut r.robots {
        for v in [&mut robot.mean, &mut robot.control].into_iter().flatten() {
            out.extend([&mut v.x, &mut v.y]);
        }
        if let Some(c) = &mut robot.motion_noise {
            out.extend([&mut c.xx, &mut c.xy, &mut c.yy]);
        }
    }
    for anchor in &mut r.anchors {
        if let Some(p) = &mut anchor.position {
            out.extend([&mut p.x, &mut p.y]);
        }
    }
    for a in &mut r.follower_actions {
        out.extend([&mut a.x, &mut a.y]);
    }
    if let Some(c) = &mut r.relative_position_noise {
        out.extend([&mut c.xx, &mut c.xy, &mut c.yy]);
    }
    out.extend(r.covariance.iter_mut());
    out
}
