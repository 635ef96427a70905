//! The run's summary, in the shape of ghz's: count, total, slowest/fastest/average,
//! requests/s, latency percentiles, a latency histogram and the status-code distribution.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Duration;

use hdrhistogram::Histogram;
use serde::Serialize;

/// Number of linear buckets between fastest and slowest in the latency histogram (as ghz).
const HISTOGRAM_BUCKETS: usize = 10;
/// Width of the longest histogram bar, in characters.
const BAR_WIDTH: u64 = 40;

/// A new latency histogram in nanoseconds, 1 ns to 1 h at 3 significant digits (0.1 %).
pub(crate) fn latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("static bounds are valid")
}

/// What the workers recorded, merged.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Latency of every completed call in nanoseconds, per gRPC status code name (`OK`,
    /// `RESOURCE_EXHAUSTED`, …): the call counts per code are their lengths, and the run's
    /// latencies their sum. Under overload, how fast a refusal comes back is its own question.
    pub latencies_by_code: BTreeMap<String, Histogram<u64>>,
    /// Calls per distinct `CODE: message` of the failed ones.
    pub errors: BTreeMap<String, u64>,
    /// Wall time from the first request to the last response.
    pub elapsed: Duration,
}

impl Recording {
    pub fn new() -> Self {
        Self {
            latencies_by_code: BTreeMap::new(),
            errors: BTreeMap::new(),
            elapsed: Duration::ZERO,
        }
    }

    /// One completed call with the status code name `code`, `nanos` after it started;
    /// latencies beyond the histogram's hour saturate at its top rather than being lost.
    pub fn record(&mut self, code: &str, nanos: u64) {
        // Look up before inserting: a call should not allocate a key it already has.
        match self.latencies_by_code.get_mut(code) {
            Some(h) => h.saturating_record(nanos),
            None => {
                let mut h = latency_histogram();
                h.saturating_record(nanos);
                self.latencies_by_code.insert(code.to_owned(), h);
            }
        }
    }

    /// Adds the calls of another worker (elapsed is set once by the driver).
    pub fn merge(&mut self, other: &Recording) {
        for (code, h) in &other.latencies_by_code {
            // Same bounds on both sides, so adding cannot fail.
            self.latencies_by_code
                .entry(code.clone())
                .or_insert_with(latency_histogram)
                .add(h)
                .expect("histograms share bounds");
        }
        for (error, n) in &other.errors {
            *self.errors.entry(error.clone()).or_default() += n;
        }
    }

    /// Every call's latency, whatever its code.
    fn latencies(&self) -> Histogram<u64> {
        let mut all = latency_histogram();
        for h in self.latencies_by_code.values() {
            all.add(h).expect("histograms share bounds");
        }
        all
    }
}

impl Default for Recording {
    fn default() -> Self {
        Self::new()
    }
}

/// How the run was set up, echoed in the summary.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RunInfo {
    pub rpc: String,
    pub target: String,
    pub concurrency: usize,
    pub connections: usize,
    /// Open-loop rate limit (requests/s), if any.
    pub rate: Option<f64>,
    /// Work items per request, e.g. `("links", 1000)`; in the JSON as the summary's
    /// `items.item` and `items.per_request` (flattened, it would repeat the key `items`).
    #[serde(skip)]
    pub items: Option<(String, usize)>,
}

/// Latency percentiles in milliseconds.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
    pub p99_9: f64,
}

impl Percentiles {
    /// Of a latency histogram in nanoseconds; zeros when it is empty.
    fn of(h: &Histogram<u64>) -> Self {
        let quantile = |q: f64| {
            if h.is_empty() {
                0.0
            } else {
                ms(h.value_at_quantile(q) as f64)
            }
        };
        Self {
            p50: quantile(0.5),
            p90: quantile(0.9),
            p95: quantile(0.95),
            p99: quantile(0.99),
            p99_9: quantile(0.999),
        }
    }
}

/// One bar of the latency histogram: calls with latency in (previous mark, mark].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Bucket {
    pub mark_ms: f64,
    pub count: u64,
    pub frequency: f64,
}

/// Work items processed per second by successful calls.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Throughput {
    pub item: String,
    pub per_request: usize,
    pub per_second: f64,
}

/// The summary of one load run; `--format json` prints it as is.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    #[serde(flatten)]
    pub run: RunInfo,
    pub count: u64,
    pub total_ms: f64,
    pub slowest_ms: f64,
    pub fastest_ms: f64,
    pub average_ms: f64,
    pub requests_per_second: f64,
    pub latency_ms: Percentiles,
    /// The same percentiles per status code (e.g. how fast RESOURCE_EXHAUSTED comes back).
    pub latency_ms_by_code: BTreeMap<String, Percentiles>,
    pub histogram: Vec<Bucket>,
    pub status_codes: BTreeMap<String, u64>,
    pub errors: BTreeMap<String, u64>,
    /// Items of successful calls per second (e.g. links/s), when the RPC has items.
    pub items: Option<Throughput>,
}

fn ms(nanos: f64) -> f64 {
    nanos / 1e6
}

impl Summary {
    pub fn new(run: RunInfo, recording: &Recording) -> Self {
        let h = &recording.latencies();
        let count = h.len();
        let total_s = recording.elapsed.as_secs_f64();
        let rate = |n: f64| if total_s > 0.0 { n / total_s } else { 0.0 };
        let (fastest, slowest) = if count == 0 {
            (0, 0)
        } else {
            (h.min(), h.max())
        };
        let status_codes: BTreeMap<String, u64> = recording
            .latencies_by_code
            .iter()
            .map(|(code, h)| (code.clone(), h.len()))
            .collect();
        let ok = status_codes.get("OK").copied().unwrap_or(0);
        let items = run.items.as_ref().map(|(item, per_request)| Throughput {
            item: item.clone(),
            per_request: *per_request,
            per_second: rate((ok as f64) * (*per_request as f64)),
        });
        Summary {
            count,
            total_ms: total_s * 1e3,
            slowest_ms: ms(slowest as f64),
            fastest_ms: ms(fastest as f64),
            average_ms: if count == 0 { 0.0 } else { ms(h.mean()) },
            requests_per_second: rate(count as f64),
            latency_ms: Percentiles::of(h),
            latency_ms_by_code: recording
                .latencies_by_code
                .iter()
                .map(|(code, h)| (code.clone(), Percentiles::of(h)))
                .collect(),
            histogram: buckets(h),
            status_codes,
            errors: recording.errors.clone(),
            items,
            run,
        }
    }

    /// The JSON form (`--format json`).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a summary always serializes")
    }

    /// The human form (`--format text`), laid out like ghz's summary.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let w = &mut out;
        let _ = writeln!(w, "Summary:");
        let _ = writeln!(w, "  RPC:\t\t{} on {}", self.run.rpc, self.run.target);
        let _ = writeln!(
            w,
            "  Concurrency:\t{} over {} connection(s){}",
            self.run.concurrency,
            self.run.connections,
            self.run
                .rate
                .map(|r| format!(", rate limit {r} req/s"))
                .unwrap_or_default()
        );
        let _ = writeln!(w, "  Count:\t{}", self.count);
        let _ = writeln!(w, "  Total:\t{:.2} ms", self.total_ms);
        let _ = writeln!(w, "  Slowest:\t{:.3} ms", self.slowest_ms);
        let _ = writeln!(w, "  Fastest:\t{:.3} ms", self.fastest_ms);
        let _ = writeln!(w, "  Average:\t{:.3} ms", self.average_ms);
        let _ = writeln!(w, "  Requests/sec:\t{:.2}", self.requests_per_second);
        if let Some(items) = &self.items {
            let _ = writeln!(
                w,
                "  {}/sec:\t{:.0} ({} per request, successful calls only)",
                capitalize(&items.item),
                items.per_second,
                items.per_request
            );
        }
        let _ = writeln!(w);
        let _ = writeln!(w, "Response time histogram:");
        let peak = self.histogram.iter().map(|b| b.count).max().unwrap_or(0);
        for bucket in &self.histogram {
            let bar = if peak == 0 {
                0
            } else {
                (bucket.count * BAR_WIDTH).div_ceil(peak)
            };
            let _ = writeln!(
                w,
                "  {:>10.3} [{}]\t|{}",
                bucket.mark_ms,
                bucket.count,
                "∎".repeat(bar as usize)
            );
        }
        let _ = writeln!(w);
        let _ = writeln!(w, "Latency distribution:");
        let p = &self.latency_ms;
        for (label, value) in [
            ("50", p.p50),
            ("90", p.p90),
            ("95", p.p95),
            ("99", p.p99),
            ("99.9", p.p99_9),
        ] {
            let _ = writeln!(w, "  {label} % in {value:.3} ms");
        }
        let _ = writeln!(w);
        let _ = writeln!(w, "Status code distribution:");
        for (code, n) in &self.status_codes {
            let _ = writeln!(w, "  [{code}]\t{n} responses");
        }
        if self.latency_ms_by_code.len() > 1 {
            let _ = writeln!(w);
            let _ = writeln!(w, "Latency by status code:");
            for (code, p) in &self.latency_ms_by_code {
                let _ = writeln!(
                    w,
                    "  [{code}]\tp50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms",
                    p.p50, p.p90, p.p99
                );
            }
        }
        if !self.errors.is_empty() {
            let _ = writeln!(w);
            let _ = writeln!(w, "Error distribution:");
            for (error, n) in &self.errors {
                let _ = writeln!(w, "  [{n}]\t{error}");
            }
        }
        out
    }
}

fn capitalize(s: &str) -> String {
    let mut chars = s.chars();
    chars
        .next()
        .map(|c| c.to_uppercase().chain(chars).collect())
        .unwrap_or_default()
}

/// `HISTOGRAM_BUCKETS` equal-width buckets from fastest to slowest; the first also holds the
/// fastest call itself.
fn buckets(h: &Histogram<u64>) -> Vec<Bucket> {
    let count = h.len();
    if count == 0 {
        return Vec::new();
    }
    let (lo, hi) = (h.min() as f64, h.max() as f64);
    let width = (hi - lo) / HISTOGRAM_BUCKETS as f64;
    let mut counts = [0u64; HISTOGRAM_BUCKETS];
    for value in h.iter_recorded() {
        // hdrhistogram reports the equivalent-range value; clamp it into [lo, hi].
        let v = (h.highest_equivalent(value.value_iterated_to()) as f64).clamp(lo, hi);
        let index = if width > 0.0 {
            (((v - lo) / width).ceil() as usize).saturating_sub(1)
        } else {
            0
        };
        counts[index.min(HISTOGRAM_BUCKETS - 1)] += value.count_at_value();
    }
    counts
        .iter()
        .enumerate()
        .map(|(i, &n)| Bucket {
            mark_ms: ms(lo + width * (i + 1) as f64),
            count: n,
            frequency: n as f64 / count as f64,
        })
        .collect()
}
