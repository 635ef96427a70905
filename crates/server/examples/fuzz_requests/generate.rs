//! Seeded requests over `clamp.v1`: mostly near-valid, with a share of nasty values in every
//! numeric field, wrong lengths, unknown enum numbers, duplicate ids and out-of-range options;
//! and raw bytes made by mutating encoded messages.
//!
//! Every request is a pure function of (seed, RPC, index), so a finding is replayed with
//! `--replay predict:INDEX` or `--replay plan:INDEX`.

use clamp_api::pb;
use prost::Message;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The two RPCs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(crate) enum Rpc {
    Predict,
    Plan,
}

impl Rpc {
    pub(crate) const ALL: [Rpc; 2] = [Rpc::Predict, Rpc::Plan];

    pub(crate) fn name(self) -> &'static str {
        match self {
            Rpc::Predict => "PredictConnectivity",
            Rpc::Plan => "PlanFollowers",
        }
    }

    /// The `--replay` prefix.
    pub(crate) fn tag(self) -> &'static str {
        match self {
            Rpc::Predict => "predict",
            Rpc::Plan => "plan",
        }
    }
}

/// One request to send.
// One per request, short-lived: boxing the larger variant would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum AnyRequest {
    Predict(pb::PredictConnectivityRequest),
    Plan(pb::PlanFollowersRequest),
}

/// What request `index` of an RPC is.
#[derive(Debug, Clone)]
pub(crate) enum Generated {
    /// Built field by field.
    Structured(AnyRequest),
    /// Mutated bytes that prost decoded.
    Raw(AnyRequest),
    /// Mutated bytes that prost refused (not sent: tonic answers such a message itself).
    Undecodable { bytes: usize, error: String },
}

/// The stream of request `index` of `rpc` under `seed` (SplitMix64 mixing).
pub(crate) fn request_rng(seed: u64, rpc: Rpc, index: u64) -> ChaCha8Rng {
    let tag = match rpc {
        Rpc::Predict => 0x5052_4544_4943_5400,
        Rpc::Plan => 0x504c_414e_0000_0000,
    };
    let mut z = seed ^ tag ^ index.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ChaCha8Rng::seed_from_u64(z ^ (z >> 31))
}

/// How costly the valid requests may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Profile {
    /// Teams of up to 12 robots, batches of up to 600 links, budgets up to the limits.
    Full,
    /// For the debug-build smoke test: teams of 2–4 robots, at most 16 links, small budgets,
    /// series and sample counts (invalid values are as in `Full`).
    Smoke,
}

/// Request `index` of `rpc`: raw bytes with probability `raw_share`, else structured.
pub(crate) fn generate(
    seed: u64,
    rpc: Rpc,
    index: u64,
    raw_share: f64,
    profile: Profile,
) -> Generated {
    let mut rng = request_rng(seed, rpc, index);
    let raw = rng.random_bool(raw_share.clamp(0.0, 1.0));
    let message = structured(&mut rng, rpc, profile);
    if !raw {
        return Generated::Structured(message);
    }
    let mut bytes = encode(&message);
    if rng.random_bool(0.1) {
        // Concatenated messages merge (repeated fields append, the last scalar wins).
        bytes.extend(encode(&structured(&mut rng, rpc, profile)));
    }
    mutate(&mut rng, &mut bytes);
    match decode(rpc, &bytes) {
        Ok(message) => Generated::Raw(message),
        Err(error) => Generated::Undecodable {
            bytes: bytes.len(),
            error: error.to_string(),
        },
    }
}

fn structured(rng: &mut ChaCha8Rng, rpc: Rpc, profile: Profile) -> AnyRequest {
    let mut g = Gen::new(rng, profile == Profile::Smoke);
    match rpc {
        Rpc::Predict => AnyRequest::Predict(g.predict()),
        Rpc::Plan => AnyRequest::Plan(g.plan()),
    }
}

fn encode(message: &AnyRequest) -> Vec<u8> {
    match message {
        AnyRequest::Predict(m) => m.encode_to_vec(),
        AnyRequest::Plan(m) => m.encode_to_vec(),
    }
}

fn decode(rpc: Rpc, bytes: &[u8]) -> Result<AnyRequest, prost::DecodeError> {
    Ok(match rpc {
        Rpc::Predict => AnyRequest::Predict(pb::PredictConnectivityRequest::decode(bytes)?),
        Rpc::Plan => AnyRequest::Plan(pb::PlanFollowersRequest::decode(bytes)?),
    })
}

// ---------------------------------------------------------------- raw bytes

/// Bytes that mean something to a protobuf decoder: varint continuation, all-ones, zero,
/// the wire types of a field 1..15 key.
const INTERESTING_BYTES: [u8; 8] = [0x00, 0x01, 0x7f, 0x80, 0xff, 0x0a, 0x12, 0x09];

/// One to four mutations: bit flips, byte sets, truncation, insertion, deletion, duplication
/// of a chunk, or (rarely) bytes replaced by random ones.
fn mutate(rng: &mut ChaCha8Rng, bytes: &mut Vec<u8>) {
    if rng.random_bool(0.05) {
        let len = rng.random_range(0..64);
        bytes.clear();
        bytes.extend((0..len).map(|_| rng.random::<u8>()));
        return;
    }
    for _ in 0..rng.random_range(1..=4) {
        if bytes.is_empty() {
            bytes.push(rng.random());
            continue;
        }
        let at = rng.random_range(0..bytes.len());
        match rng.random_range(0..8) {
            0 | 1 => bytes[at] ^= 1 << rng.random_range(0..8),
            2 => bytes[at] = rng.random(),
            3 => bytes[at] = INTERESTING_BYTES[rng.random_range(0..INTERESTING_BYTES.len())],
            4 => bytes.truncate(at),
            5 => {
                let extra: Vec<u8> = (0..rng.random_range(1..=8)).map(|_| rng.random()).collect();
                bytes.splice(at..at, extra);
            }
            6 => {
                let end = rng.random_range(at..=bytes.len().min(at + 16));
                bytes.drain(at..end);
            }
            _ => {
                let end = rng.random_range(at..=bytes.len().min(at + 32));
                let chunk = bytes[at..end].to_vec();
                let to = rng.random_range(0..=bytes.len());
                bytes.splice(to..to, chunk);
            }
        }
    }
}

// ---------------------------------------------------------------- values

/// Finite values that pass "must be finite" and stress the numerics: overflow of squares
/// (|x| ≥ 1.34e154), the largest doubles, subnormals, negative zero, 2^52 + 1.
const EXTREME: [f64; 26] = [
    1e308,
    -1e308,
    f64::MAX,
    f64::MIN,
    -0.0,
    0.0,
    1e-300,
    -1e-300,
    5e-324,
    -5e-324,
    f64::MIN_POSITIVE,
    1e154,
    -1e154,
    1.5e154,
    1e200,
    -1e200,
    1e-154,
    1e15,
    -1e15,
    1e30,
    4_503_599_627_370_497.0,
    -1.0,
    1e-12,
    1.0 + f64::EPSILON,
    -1e-9,
    1e100,
];

/// Values validation must refuse wherever a number is read.
fn non_finite(rng: &mut impl Rng) -> f64 {
    match rng.random_range(0..4) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        // A negative NaN with a payload.
        _ => f64::from_bits(0xfff8_0000_0000_0001),
    }
}

/// `weights[i]` is the weight of `i`.
fn pick(rng: &mut impl Rng, weights: &[u32]) -> usize {
    let total: u32 = weights.iter().sum();
    let mut x = rng.random_range(0..total);
    for (i, &w) in weights.iter().enumerate() {
        if x < w {
            return i;
        }
        x -= w;
    }
    weights.len() - 1
}

/// Unknown numbers of any enum (prost keeps them as `i32`).
const UNKNOWN_ENUMS: [i32; 6] = [6, 7, -1, 100, i32::MAX, i32::MIN];

/// A generator of one request. Two rates, drawn per request, decide how far it is from valid:
/// `nasty`, the probability that a numeric field is replaced by a nasty value (finite
/// extremes only when `finite_only`, else also NaN and ±inf), and `broken`, the probability
/// that a structural choice is an invalid one (an indefinite matrix, a missing field, a wrong
/// length, an unknown enum number, an option out of range, a count over a limit). Most
/// requests get neither, so that they reach the computation; `scale` multiplies every length
/// (variances by its square).
struct Gen<'a> {
    rng: &'a mut ChaCha8Rng,
    nasty: f64,
    finite_only: bool,
    broken: f64,
    scale: f64,
    /// [`Profile::Smoke`].
    smoke: bool,
}

impl<'a> Gen<'a> {
    fn new(rng: &'a mut ChaCha8Rng, smoke: bool) -> Self {
        let nasty = [0.0, 0.02, 0.08, 0.3, 1.0][pick(rng, &[45, 20, 15, 12, 8])];
        let finite_only = rng.random_bool(0.6);
        let broken = [0.0, 0.03, 0.15, 0.5][pick(rng, &[65, 20, 10, 5])];
        let scale = if rng.random_bool(0.92) {
            1.0
        } else {
            [1e-150, 1e-10, 1e10, 1e100, 1e150, 1e154, 1e200][rng.random_range(0..7)]
        };
        Self {
            rng,
            nasty,
            finite_only,
            broken,
            scale,
            smoke,
        }
    }

    /// A structural choice goes wrong.
    fn bad(&mut self) -> bool {
        self.broken > 0.0 && self.rng.random_bool(self.broken)
    }

    fn nasty_value(&mut self) -> f64 {
        if self.finite_only || self.rng.random_bool(0.6) {
            EXTREME[self.rng.random_range(0..EXTREME.len())]
        } else {
            non_finite(self.rng)
        }
    }

    /// `normal`, or a nasty value with probability `nasty`.
    fn f(&mut self, normal: f64) -> f64 {
        if self.nasty > 0.0 && self.rng.random_bool(self.nasty) {
            self.nasty_value()
        } else {
            normal
        }
    }

    fn uniform(&mut self, low: f64, high: f64) -> f64 {
        self.rng.random_range(low..high)
    }

    /// A length (m) around `[-half, half]`, scaled.
    fn length(&mut self, half: f64) -> f64 {
        let v = self.uniform(-half, half) * self.scale;
        self.f(v)
    }

    fn vec2(&mut self, half: f64) -> pb::Vec2 {
        pb::Vec2 {
            x: self.length(half),
            y: self.length(half),
        }
    }

    /// A 2×2 covariance (m²): PSD (often correlated, sometimes zero, singular or absent), or
    /// when broken indefinite or with a negative variance.
    fn cov2(&mut self, variance: f64) -> Option<pb::Cov2> {
        let s2 = self.scale * self.scale;
        let a = self.uniform(0.0, variance);
        let c = self.uniform(0.0, variance);
        let (xx, xy, yy) = if self.bad() {
            if self.rng.random_bool(0.5) {
                // Indefinite: |xy| > sqrt(xx yy).
                (a, 1.5 * (a * c).sqrt() + 1e-3 * variance, c)
            } else {
                (-self.uniform(1e-6, variance), 0.0, c)
            }
        } else {
            match pick(self.rng, &[12, 8, 72, 8]) {
                0 => return None,
                1 => (0.0, 0.0, 0.0),
                2 => {
                    let rho = self.uniform(-1.0, 1.0);
                    (a, rho * (a * c).sqrt(), c)
                }
                // Singular: perfectly correlated.
                _ => (a, (a * c).sqrt(), c),
            }
        };
        Some(pb::Cov2 {
            xx: self.f(xx * s2),
            xy: self.f(xy * s2),
            yy: self.f(yy * s2),
        })
    }

    /// A range (m) > 0, sometimes huge or tiny; when broken zero or negative.
    fn range(&mut self) -> f64 {
        let v = if self.bad() {
            [0.0, -0.0, -self.uniform(0.0, 5.0)][self.rng.random_range(0..3)]
        } else {
            match pick(self.rng, &[94, 3, 3]) {
                0 => self.uniform(0.5, 10.0) * self.scale,
                1 => 1e300,
                _ => 1e-300,
            }
        };
        self.f(v)
    }

    /// Every method (UNSPECIFIED included); when broken an unknown number.
    fn method(&mut self) -> i32 {
        if self.bad() {
            UNKNOWN_ENUMS[self.rng.random_range(0..UNKNOWN_ENUMS.len())]
        } else {
            pick(self.rng, &[10, 25, 20, 15, 15, 15]) as i32
        }
    }

    /// An enum field with `known` values; when broken an unknown number.
    fn enumeration(&mut self, known: i32) -> i32 {
        if self.bad() {
            UNKNOWN_ENUMS[self.rng.random_range(0..UNKNOWN_ENUMS.len())]
        } else {
            self.rng.random_range(0..known)
        }
    }

    /// 0 (150), small, up to the limit (1000); when broken above it.
    fn series_degree(&mut self, small: u32) -> u32 {
        if self.bad() {
            return [1001, self.rng.random_range(1001..u32::MAX), u32::MAX]
                [self.rng.random_range(0..3)];
        }
        if self.smoke {
            return self.rng.random_range(1..=small.min(30));
        }
        match pick(self.rng, &[60, 32, 6, 2]) {
            0 => 0,
            1 => self.rng.random_range(1..=small),
            2 => self.rng.random_range(small..=1000),
            _ => 1000,
        }
    }

    /// Samples per link: few, so that a run takes minutes; the default (0 = 1000) and the
    /// limit (10⁶) only when `links` is small; when broken above the limit.
    fn samples(&mut self, links: usize, small: u32) -> u32 {
        if self.bad() {
            return [
                1_000_001,
                self.rng.random_range(1_000_001..=u32::MAX),
                u32::MAX,
            ][self.rng.random_range(0..3)];
        }
        if self.smoke {
            return self.rng.random_range(1..=8);
        }
        match pick(self.rng, &[65, 27, 6, 2]) {
            0 => self.rng.random_range(1..=small),
            1 => self.rng.random_range(small..=8 * small),
            2 if links <= 8 => 0,
            3 if links <= 2 && self.rng.random_bool(0.1) => 1_000_000,
            _ => self.rng.random_range(1..=small),
        }
    }

    // ------------------------------------------------------------ PredictConnectivity

    fn node(&mut self) -> Option<pb::NodeState> {
        if self.bad() && self.rng.random_bool(0.2) {
            return None;
        }
        let missing_mean = self.bad() && self.rng.random_bool(0.2);
        Some(pb::NodeState {
            mean: (!missing_mean).then(|| self.vec2(10.0)),
            covariance: self.cov2(0.5),
            control: self.rng.random_bool(0.8).then(|| self.vec2(1.5)),
            motion_noise: self.cov2(0.1),
        })
    }

    fn link(&mut self) -> pb::LinkQuery {
        let a = self.node();
        let b = self.node();
        let cross_covariance = if self.bad() {
            // Arbitrary, often inconsistent or asymmetric.
            let s2 = self.scale * self.scale;
            let mut entry = || {
                let v = self.uniform(-0.5, 0.5) * s2;
                self.f(v)
            };
            Some(pb::Mat2 {
                xx: entry(),
                xy: entry(),
                yx: entry(),
                yy: entry(),
            })
        } else if self.rng.random_bool(0.15) {
            // Consistent: C = beta Σa keeps Cov(a - b) = (1 - 2 beta) Σa + Σb PSD.
            let beta = self.uniform(-0.5, 0.5);
            let c = a.as_ref().and_then(|a| a.covariance).unwrap_or_default();
            Some(pb::Mat2 {
                xx: self.f(beta * c.xx),
                xy: self.f(beta * c.xy),
                yx: self.f(beta * c.xy),
                yy: self.f(beta * c.yy),
            })
        } else {
            None
        };
        pb::LinkQuery {
            a,
            b,
            range: self.range(),
            cross_covariance,
        }
    }

    fn predict(&mut self) -> pb::PredictConnectivityRequest {
        let method = self.method();
        let links = match pick(self.rng, &[5, 85, 8, 2]) {
            0 => 0,
            1 => self.rng.random_range(1..=8),
            _ if self.smoke => self.rng.random_range(9..=16),
            2 => self.rng.random_range(9..=40),
            // Past 256 links per thread a batch is split over the cores.
            _ => self.rng.random_range(257..=600),
        };
        let links: Vec<pb::LinkQuery> = (0..links).map(|_| self.link()).collect();
        let series_degree = self.series_degree(200);
        let monte_carlo_samples = self.samples(links.len(), 64);
        let seed = self.rng.next_u64();
        let mut request = pb::PredictConnectivityRequest {
            links,
            method,
            series_degree,
            monte_carlo_samples,
            seed,
            ..Default::default()
        };
        if self.bad() && self.rng.random_bool(0.2) {
            // Both forms: refused.
            request.link_columns = Some(clamp_api::convert::client::columnar_links(&request.links));
        } else if self.rng.random_bool(0.3) {
            let mut columns = clamp_api::convert::client::columnar_links(&request.links);
            self.mangle_columns(&mut columns);
            request.link_columns = Some(columns);
            request.links.clear();
        }
        request
    }

    /// Drops optional columns (zero for every link); when broken makes one column the wrong
    /// length or sends only some of the cross-covariance columns.
    fn mangle_columns(&mut self, c: &mut pb::LinkColumns) {
        let n = c.range.len();
        if self.rng.random_bool(0.3) {
            // Covariance, control and motion-noise columns may be absent (zeros).
            let optional = clamp_api::convert::client::columns_mut(c)
                .into_iter()
                .filter(|(name, _)| {
                    ["covariance", "control", "motion_noise"]
                        .iter()
                        .any(|part| name.contains(part))
                        && !name.starts_with("cross")
                })
                .map(|(_, column)| column);
            for column in optional {
                if self.rng.random_bool(0.3) {
                    column.clear();
                }
            }
        }
        if self.bad() {
            let mut all = clamp_api::convert::client::columns_mut(c).map(|(_, column)| column);
            let column = &mut all[self.rng.random_range(0..25)];
            if column.is_empty() || self.rng.random_bool(0.5) {
                column.push(self.uniform(0.0, 1.0));
            } else {
                column.pop();
            }
        }
        if n > 0 && self.bad() {
            let cross = [
                &mut c.cross_covariance_xx,
                &mut c.cross_covariance_xy,
                &mut c.cross_covariance_yx,
                &mut c.cross_covariance_yy,
            ];
            let drop = self.rng.random_range(0..4);
            for (i, column) in cross.into_iter().enumerate() {
                if i == drop {
                    column.clear();
                } else if column.is_empty() {
                    column.resize(n, 0.0);
                }
            }
        }
    }

    // ------------------------------------------------------------ PlanFollowers

    fn plan(&mut self) -> pb::PlanFollowersRequest {
        let n = if self.bad() {
            [0, 1, 33][self.rng.random_range(0..3)]
        } else if self.smoke {
            self.rng.random_range(2..=4)
        } else {
            match pick(self.rng, &[92, 6, 2]) {
                0 => self.rng.random_range(2..=5),
                1 => self.rng.random_range(6..=8),
                _ => self.rng.random_range(9..=12),
            }
        };
        let chaotic_roles = self.bad();
        let mut robots: Vec<pb::Robot> = (0..n)
            .map(|i| {
                let role = if chaotic_roles {
                    self.enumeration(3)
                } else if i == 0 {
                    pb::Role::Leader as i32
                } else if i == 1 {
                    pb::Role::Follower as i32
                } else {
                    self.rng.random_range(1..=2)
                };
                let missing_mean = self.bad() && self.rng.random_bool(0.2);
                pb::Robot {
                    id: format!("r{i}"),
                    role,
                    mean: (!missing_mean).then(|| self.vec2(6.0)),
                    motion_noise: self.cov2(0.08),
                    control: self.rng.random_bool(0.7).then(|| self.vec2(1.0)),
                    ..Default::default()
                }
            })
            .collect();
        let anchors = if self.bad() && self.rng.random_bool(0.3) {
            33
        } else {
            match pick(self.rng, &[97, 3]) {
                _ if self.smoke => self.rng.random_range(0..=2),
                0 => self.rng.random_range(0..=3),
                _ => self.rng.random_range(4..=8),
            }
        };
        let mut anchors: Vec<pb::Anchor> = (0..anchors)
            .map(|i| {
                let missing = self.bad() && self.rng.random_bool(0.2);
                pb::Anchor {
                    id: format!("a{i}"),
                    position: (!missing).then(|| self.vec2(8.0)),
                }
            })
            .collect();
        self.mangle_ids(&mut robots, &mut anchors);
        let covariance = self.joint_covariance(n);
        let range = self.range();
        let measurement_model = self.enumeration(3);
        let relative_position_noise = if self.bad() {
            match self.rng.random_range(0..3) {
                0 => Some(pb::Cov2::default()),
                1 => Some(pb::Cov2 {
                    xx: 0.01,
                    xy: 0.02,
                    yy: 0.01,
                }),
                _ => Some(pb::Cov2 {
                    xx: -0.01,
                    xy: 0.0,
                    yy: 0.01,
                }),
            }
        } else if self.rng.random_bool(0.4) {
            let v = self.uniform(1e-4, 0.1) * self.scale * self.scale;
            let c = self.uniform(-0.5, 0.5) * v;
            Some(pb::Cov2 {
                xx: self.f(v),
                xy: self.f(c),
                yy: self.f(v),
            })
        } else {
            None
        };
        let range_noise_variance = if self.bad() {
            -self.uniform(0.0, 1.0)
        } else if self.rng.random_bool(0.5) {
            0.0
        } else {
            self.uniform(1e-3, 0.5) * self.scale * self.scale
        };
        let range_noise_variance = self.f(range_noise_variance);
        let follower_actions = if self.bad() && self.rng.random_bool(0.3) {
            self.actions(26)
        } else {
            match pick(self.rng, &[50, 45, 5]) {
                _ if self.smoke && self.rng.random_bool(0.5) => Vec::new(),
                _ if self.smoke => {
                    let k = self.rng.random_range(1..=4);
                    self.actions(k)
                }
                0 => Vec::new(),
                1 => {
                    let k = self.rng.random_range(1..=6);
                    self.actions(k)
                }
                _ => {
                    let k = self.rng.random_range(7..=25);
                    self.actions(k)
                }
            }
        };
        let prediction_method = self.method();
        let followers = robots
            .iter()
            .filter(|r| r.role == pb::Role::Follower as i32)
            .count();
        // Monte Carlo plans predict every link of every joint action: few samples.
        let samples_links = if n <= 3 && followers <= 1 { 1 } else { 100 };
        let monte_carlo_samples = self.samples(samples_links, 16);
        // Teams past five robots have tens of links and thousands of joint actions: small
        // state budgets and series, so that a run takes minutes (a 12-robot SERIES plan with
        // a budget of 65536 takes seconds).
        let big = n > 5;
        let series_degree = if big && !self.bad() {
            self.rng.random_range(0..=40)
        } else {
            self.series_degree(60)
        };
        let policy = self.enumeration(3);
        let seed = self.rng.next_u64();
        let epsilon = self.unit_option(
            &[
                0.0,
                1e-12,
                1e-9,
                1e-6,
                0.01,
                0.1,
                0.3,
                0.499_999_9,
                -0.0,
                5e-324,
            ],
            &[0.5, 1.0, -1e-9, 1e300, -1.0],
        );
        let delta = self.unit_option(
            &[0.0, 1e-12, 1e-6, 1e-4, 0.01, 0.5, 0.999_999, 5e-324],
            &[1.0, -0.1, 2.0, 1e300],
        );
        let state_budget = if big && !self.bad() {
            self.rng.random_range(1..=512)
        } else if self.smoke && !self.bad() {
            self.rng.random_range(1..=64)
        } else {
            self.budget(64, 4096, 65_536)
        };
        let action_budget = if self.smoke && !self.bad() {
            self.rng.random_range(1..=64)
        } else {
            self.budget(30, 625, 15_625)
        };
        let assume_independent = self.rng.random_bool(0.5);
        let tie_break = self.enumeration(3);
        let planning_time = self.planning_time();
        pb::PlanFollowersRequest {
            robots,
            anchors,
            covariance,
            range,
            measurement_model,
            relative_position_noise,
            range_noise_variance,
            follower_actions,
            prediction_method,
            policy,
            series_degree,
            monte_carlo_samples,
            seed,
            epsilon,
            delta,
            state_budget,
            action_budget,
            assume_independent,
            tie_break,
            planning_time,
            ..Default::default()
        }
    }

    /// Mostly absent, else a few milliseconds (zero included); when broken negative,
    /// unnormalised, above the server's maximum (10 s) or absurd.
    fn planning_time(&mut self) -> Option<prost_types::Duration> {
        let (seconds, nanos) = if self.bad() {
            [
                (-1, 0),
                (0, -1),
                (0, 1_000_000_000),
                (10, 1),
                (11, 0),
                (i64::MAX, 999_999_999),
                (i64::MIN, -999_999_999),
            ][self.rng.random_range(0..7)]
        } else if self.rng.random_bool(0.12) {
            (0, self.rng.random_range(0..5_000_000))
        } else {
            return None;
        };
        Some(prost_types::Duration { seconds, nanos })
    }

    /// When broken: duplicate, empty and shared (robot = anchor) ids; sometimes odd but valid
    /// ones.
    fn mangle_ids(&mut self, robots: &mut [pb::Robot], anchors: &mut [pb::Anchor]) {
        let n = robots.len();
        if n == 0 {
            return;
        }
        if self.bad() {
            match self.rng.random_range(0..3) {
                0 if n >= 2 => {
                    let i = self.rng.random_range(1..n);
                    robots[i].id = robots[self.rng.random_range(0..i)].id.clone();
                }
                1 if !anchors.is_empty() => {
                    let i = self.rng.random_range(0..anchors.len());
                    anchors[i].id = robots[self.rng.random_range(0..n)].id.clone();
                }
                _ => robots[self.rng.random_range(0..n)].id.clear(),
            }
        } else if self.rng.random_bool(0.02) {
            let odd = ["ρ-robot ü", " ", "r0\0", "A0", &"x".repeat(300)];
            robots[self.rng.random_range(0..n)].id =
                odd[self.rng.random_range(0..odd.len())].to_owned();
        }
    }

    /// A 2n × 2n joint covariance: PSD (A Aᵀ + d I, diagonal, zero, rank one, asymmetric
    /// within the tolerance); when broken the wrong length, asymmetric or indefinite; then
    /// nasty entries (mirrored half of the time).
    fn joint_covariance(&mut self, n: usize) -> Vec<f64> {
        let dim = 2 * n;
        let s2 = self.scale * self.scale;
        let mut m = vec![0.0; dim * dim];
        // 0-4 valid, 5-7 broken.
        let kind = if self.bad() {
            5 + self.rng.random_range(0..3)
        } else {
            pick(self.rng, &[70, 15, 5, 5, 5])
        };
        match kind {
            1 => {
                for i in 0..dim {
                    m[i * dim + i] = self.uniform(0.0, 0.3) * s2;
                }
            }
            2 => {}
            // Rank one: v vᵀ.
            3 => {
                let v: Vec<f64> = (0..dim).map(|_| self.uniform(-0.5, 0.5)).collect();
                for r in 0..dim {
                    for c in 0..dim {
                        m[r * dim + c] = v[r] * v[c] * s2;
                    }
                }
            }
            // A Aᵀ + d I.
            _ => {
                let a: Vec<f64> = (0..dim * dim).map(|_| self.uniform(-0.3, 0.3)).collect();
                let d = self.uniform(0.0, 0.2);
                for r in 0..dim {
                    for c in 0..dim {
                        let dot: f64 = (0..dim).map(|k| a[r * dim + k] * a[c * dim + k]).sum();
                        m[r * dim + c] = (dot + if r == c { d } else { 0.0 }) * s2;
                    }
                }
            }
        }
        if dim >= 2 && (kind == 4 || kind == 6) {
            // Asymmetric: just inside the tolerance (valid), or far outside it (broken).
            let (r, c) = (0, self.rng.random_range(1..dim));
            let bump = if kind == 4 {
                [1e-12, 1e-300][self.rng.random_range(0..2)]
            } else {
                [0.1, 1e-8][self.rng.random_range(0..2)]
            };
            m[r * dim + c] += bump * s2.max(1.0);
        }
        if dim > 0 && kind == 7 {
            // Indefinite: one variance pushed below zero.
            let i = self.rng.random_range(0..dim);
            m[i * dim + i] -= [1.0, 1e-6][self.rng.random_range(0..2)] * s2.max(1.0);
        }
        if self.nasty > 0.0 {
            for r in 0..dim {
                for c in r..dim {
                    if self.rng.random_bool(self.nasty / (dim as f64).max(1.0)) {
                        let v = self.nasty_value();
                        m[r * dim + c] = v;
                        if self.rng.random_bool(0.5) {
                            m[c * dim + r] = v;
                        }
                    }
                }
            }
        }
        if kind == 5 {
            // Wrong length.
            match self.rng.random_range(0..4) {
                0 => {
                    m.pop();
                }
                1 => m.push(0.0),
                2 => m.clear(),
                _ => m.resize((dim + 2) * (dim + 2), 0.0),
            }
        }
        m
    }

    fn actions(&mut self, k: usize) -> Vec<pb::Vec2> {
        let mut actions: Vec<pb::Vec2> = (0..k).map(|_| self.vec2(2.0)).collect();
        if self.rng.random_bool(0.4) {
            let i = self.rng.random_range(0..k);
            actions[i] = pb::Vec2 { x: 0.0, y: 0.0 };
        }
        if k >= 2 && self.rng.random_bool(0.1) {
            actions[1] = actions[0];
        }
        actions
    }

    /// Absent half of the time, else a valid value; when broken an invalid one.
    fn unit_option(&mut self, valid: &[f64], invalid: &[f64]) -> Option<f64> {
        if self.bad() {
            return Some(if self.rng.random_bool(0.7) {
                invalid[self.rng.random_range(0..invalid.len())]
            } else {
                non_finite(self.rng)
            });
        }
        self.rng
            .random_bool(0.5)
            .then(|| valid[self.rng.random_range(0..valid.len())])
    }

    /// 0 (the default), small, medium, up to the limit, the limit itself; when broken just
    /// above it or `u64::MAX`.
    fn budget(&mut self, small: u64, medium: u64, max: u64) -> u64 {
        if self.bad() {
            return if self.rng.random_bool(0.5) {
                max + 1
            } else {
                u64::MAX
            };
        }
        match pick(self.rng, &[40, 30, 22, 5, 3]) {
            0 => 0,
            1 => self.rng.random_range(1..=small),
            2 => self.rng.random_range(small..=medium),
            3 => self.rng.random_range(medium..=max),
            _ => max,
        }
    }
}
