//! Summary statistics for the reproduction tables, and a seeded percentile bootstrap.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Mean of a non-empty sample (NaN when empty).
pub(super) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Unbiased sample variance (n − 1); NaN for fewer than two values.
pub(super) fn variance(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return f64::NAN;
    }
    let m = mean(v);
    v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
}

/// Quantile `q` (type 7) of an unsorted sample.
pub(super) fn quantile(v: &[f64], q: f64) -> f64 {
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    super::plot::quantile(&sorted, q)
}

/// Largest value (NaN when empty).
pub(super) fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NAN, f64::max)
}

/// Resamples drawn by [`bootstrap`].
pub(super) const BOOTSTRAP_RESAMPLES: usize = 2000;

/// A statistic and its percentile-bootstrap 95 % confidence interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Interval {
    /// The statistic on the sample itself.
    pub estimate: f64,
    pub lower: f64,
    pub upper: f64,
}

impl Interval {
    /// `estimate [lower, upper]` with `digits` decimals.
    pub(super) fn show(&self, digits: usize) -> String {
        format!(
            "{:.d$} [{:.d$}, {:.d$}]",
            self.estimate,
            self.lower,
            self.upper,
            d = digits
        )
    }

    pub(super) fn contains(&self, v: f64) -> bool {
        (self.lower..=self.upper).contains(&v)
    }
}

/// Percentile bootstrap (Efron) of `statistic` over `n` units: each of `resamples` draws `n`
/// unit indices uniformly with replacement from a ChaCha8 stream seeded by `seed`, and
/// `statistic` is given them; the interval is the 2.5 % and 97.5 % quantiles of the
/// resampled statistics. Paired statistics (two policies on the same trials) take the same
/// indices for both, so the pairing is kept.
pub(super) fn bootstrap(
    n: usize,
    resamples: usize,
    seed: u64,
    statistic: impl Fn(&[usize]) -> f64,
) -> Interval {
    let all: Vec<usize> = (0..n).collect();
    let estimate = statistic(&all);
    if n == 0 || resamples == 0 {
        return Interval {
            estimate,
            lower: f64::NAN,
            upper: f64::NAN,
        };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut indices = vec![0; n];
    let mut values: Vec<f64> = (0..resamples)
        .map(|_| {
            for i in &mut indices {
                *i = rng.random_range(0..n);
            }
            statistic(&indices)
        })
        .collect();
    values.sort_by(f64::total_cmp);
    Interval {
        estimate,
        lower: super::plot::quantile(&values, 0.025),
        upper: super::plot::quantile(&values, 0.975),
    }
}

/// Mean of `v` over `indices`.
pub(super) fn mean_at(v: &[f64], indices: &[usize]) -> f64 {
    indices.iter().map(|&i| v[i]).sum::<f64>() / indices.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Exp, Normal};

    /// The bootstrap interval of a mean of n draws from a known distribution has the width
    /// of the normal-theory interval, ±1.96 σ/√n, and over many independent samples it covers
    /// the true mean about 95 % of the time.
    #[test]
    fn bootstrap_interval_of_a_mean_matches_theory_and_covers() {
        let n = 400;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let normal = Normal::new(2.0, 3.0).unwrap();
        let sample: Vec<f64> = (0..n).map(|_| normal.sample(&mut rng)).collect();
        let ci = bootstrap(n, BOOTSTRAP_RESAMPLES, 5, |ix| mean_at(&sample, ix));
        let half = 1.96 * 3.0 / (n as f64).sqrt();
        let width = ci.upper - ci.lower;
        assert!(
            (width / (2.0 * half) - 1.0).abs() < 0.1,
            "width {width} against {}",
            2.0 * half
        );
        assert!(ci.lower < ci.estimate && ci.estimate < ci.upper);
        // Coverage of the true mean 1/λ = 2 for a skewed distribution (exponential).
        let exp = Exp::new(0.5).unwrap();
        let repeats = 400;
        let covered = (0..repeats)
            .filter(|&r| {
                let s: Vec<f64> = (0..100).map(|_| exp.sample(&mut rng)).collect();
                bootstrap(100, 500, r as u64, |ix| mean_at(&s, ix)).contains(2.0)
            })
            .count();
        // Binomial(400, ≈0.94): σ ≈ 4.8 draws; the percentile interval undercovers slightly
        // for skewed data at n = 100, so the band is centred a little below 95 %.
        let share = covered as f64 / repeats as f64;
        assert!((0.90..=0.98).contains(&share), "coverage {share}");
    }

    #[test]
    fn bootstrap_is_a_pure_function_of_its_seed() {
        let v: Vec<f64> = (0..50).map(|i| (i * i % 17) as f64).collect();
        let a = bootstrap(v.len(), 300, 9, |ix| mean_at(&v, ix));
        let b = bootstrap(v.len(), 300, 9, |ix| mean_at(&v, ix));
        assert_eq!(a, b);
        assert_ne!(a, bootstrap(v.len(), 300, 10, |ix| mean_at(&v, ix)));
    }

    #[test]
    fn statistics_of_a_known_sample() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(mean(&v), 2.5);
        assert!((variance(&v) - 5.0 / 3.0).abs() < 1e-15);
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert_eq!(quantile(&v, 0.25), 1.75);
        assert_eq!(max(&v), 4.0);
    }
}
