//! Interval estimates for the rates wayguard reports.
//!
//! * Proportions (success rate, collision-episode rate): Wilson score interval, which stays
//!   inside [0, 1] and behaves at 0 and n successes (Wilson 1927; Brown, Cai and DasGupta 2001).
//! * Event counts per distance (conflicts per km): the exact one-sided Poisson upper bound
//!   (Garwood 1936), as FHWA SSAM-style "violations per km with the upper 95 % bound" asks:
//!   upper = chi2_{conf}(2k + 2) / 2 events, divided by the distance.
//! * Means (collisions per episode): normal-approximation interval from the sample standard
//!   error.
//! * Means over few heterogeneous units (class-macro metrics: AP, PQ over classes): the
//!   percentile bootstrap, which assumes no distribution (Efron and Tibshirani 1993).

use rand::Rng;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// z for a two-sided 95 % interval.
pub const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval for `successes` out of `n` trials.
pub fn wilson_interval(successes: usize, n: usize, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let z2 = z * z;
    let denom = 1.0 + z2 / n_f;
    let centre = (p + z2 / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Exact one-sided upper confidence bound on a Poisson mean after observing `k` events.
pub fn poisson_upper(k: u64, confidence: f64) -> f64 {
    let dof = 2.0 * (k as f64 + 1.0);
    let chi2 = ChiSquared::new(dof).expect("positive degrees of freedom");
    chi2.inverse_cdf(confidence) / 2.0
}

/// A rate per kilometre with its one-sided upper 95 % bound.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RatePerKm {
    pub events: u64,
    pub km: f64,
    pub per_km: f64,
    pub upper95: f64,
}

pub fn rate_per_km(events: u64, km: f64) -> RatePerKm {
    if km <= 0.0 {
        return RatePerKm {
            events,
            km,
            per_km: f64::NAN,
            upper95: f64::NAN,
        };
    }
    RatePerKm {
        events,
        km,
        per_km: events as f64 / km,
        upper95: poisson_upper(events, 0.95) / km,
    }
}

/// Mean with a two-sided 95 % normal-approximation interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanCi {
    pub mean: f64,
    pub lo95: f64,
    pub hi95: f64,
}

pub fn mean_ci(xs: &[f64]) -> MeanCi {
    let n = xs.len();
    if n == 0 {
        return MeanCi {
            mean: f64::NAN,
            lo95: f64::NAN,
            hi95: f64::NAN,
        };
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return MeanCi {
            mean,
            lo95: mean,
            hi95: mean,
        };
    }
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n as f64 - 1.0);
    let half = Z95 * (var / n as f64).sqrt();
    MeanCi {
        mean,
        lo95: mean - half,
        hi95: mean + half,
    }
}

/// Minimum, median and maximum of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub min: f64,
    pub median: f64,
    pub max: f64,
}

pub fn spread(xs: &[f64]) -> Spread {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return Spread {
            min: f64::NAN,
            median: f64::NAN,
            max: f64::NAN,
        };
    }
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    };
    Spread {
        min: v[0],
        median,
        max: v[n - 1],
    }
}

/// A mean with a two-sided 95 % percentile-bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BootstrapCi {
    pub mean: f64,
    pub lo95: f64,
    pub hi95: f64,
}

/// Percentile bootstrap of the mean of `xs`: `replicates` resamples of `xs.len()` values
/// drawn with replacement, and the 2.5th and 97.5th percentiles of their means (linear
/// interpolation between order statistics, numpy's default, which the reference's numbers
/// used). `None` for an empty sample or no replicates.
pub fn bootstrap_mean_ci(xs: &[f64], replicates: usize, rng: &mut impl Rng) -> Option<BootstrapCi> {
    let n = xs.len();
    if n == 0 || replicates == 0 {
        return None;
    }
    let mut means: Vec<f64> = (0..replicates)
        .map(|_| (0..n).map(|_| xs[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    Some(BootstrapCi {
        mean: xs.iter().sum::<f64>() / n as f64,
        lo95: percentile_sorted(&means, 2.5),
        hi95: percentile_sorted(&means, 97.5),
    })
}

/// The `q`-th percentile (0-100) of sorted, non-empty `v`, interpolating linearly.
pub(crate) fn percentile_sorted(v: &[f64], q: f64) -> f64 {
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn wilson_matches_published_values() {
        // Brown, Cai and DasGupta's example-style check: 0 of 10 gives [0, 0.2775].
        let (lo, hi) = wilson_interval(0, 10, Z95);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.2775).abs() < 1e-3, "{hi}");
        let (lo, hi) = wilson_interval(5, 10, Z95);
        assert!(
            (lo - 0.2366).abs() < 1e-3 && (hi - 0.7634).abs() < 1e-3,
            "{lo} {hi}"
        );
    }

    #[test]
    fn poisson_upper_bounds_match_tables() {
        // Garwood one-sided 95 % upper limits: k = 0 -> 2.996, k = 1 -> 4.744, k = 10 -> 17.0.
        assert!((poisson_upper(0, 0.95) - 2.9957).abs() < 1e-3);
        assert!((poisson_upper(1, 0.95) - 4.7439).abs() < 1e-3);
        assert!((poisson_upper(10, 0.95) - 16.962).abs() < 1e-2);
    }

    #[test]
    fn rate_per_km_divides_by_distance() {
        let r = rate_per_km(3, 2.0);
        assert_eq!(r.per_km, 1.5);
        assert!(r.upper95 > r.per_km);
        assert!((r.upper95 - poisson_upper(3, 0.95) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn mean_ci_and_spread() {
        let m = mean_ci(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        assert!(m.lo95 < 2.5 && m.hi95 > 2.5);
        let s = spread(&[5.0, 1.0, 3.0, 2.0]);
        assert_eq!((s.min, s.median, s.max), (1.0, 2.5, 5.0));
    }

    #[test]
    fn percentiles_interpolate_like_numpy() {
        // np.percentile([1, 2, 3, 4], [2.5, 50, 97.5]) = [1.075, 2.5, 3.925]
        let v = [1.0, 2.0, 3.0, 4.0];
        assert!((percentile_sorted(&v, 2.5) - 1.075).abs() < 1e-12);
        assert!((percentile_sorted(&v, 50.0) - 2.5).abs() < 1e-12);
        assert!((percentile_sorted(&v, 97.5) - 3.925).abs() < 1e-12);
        assert_eq!(percentile_sorted(&[7.0], 97.5), 7.0);
    }

    #[test]
    fn bootstrap_is_seeded_and_brackets_the_mean() {
        let xs = [0.1, 0.9, 0.4, 0.3, 0.7];
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let ci = bootstrap_mean_ci(&xs, 10_000, &mut a).unwrap();
        assert_eq!(Some(ci), bootstrap_mean_ci(&xs, 10_000, &mut b));
        assert!((ci.mean - 0.48).abs() < 1e-12);
        assert!(ci.lo95 < ci.mean && ci.mean < ci.hi95, "{ci:?}");
        // The bootstrap standard error is the population sd / sqrt(n), 0.128 here, so the
        // interval is about 0.48 +- 0.25.
        assert!(
            ci.lo95 > 0.15 && ci.lo95 < 0.33 && ci.hi95 > 0.63 && ci.hi95 < 0.8,
            "{ci:?}"
        );
        let one = bootstrap_mean_ci(&[0.3], 100, &mut a).unwrap();
        assert_eq!((one.lo95, one.hi95), (0.3, 0.3));
        assert_eq!(bootstrap_mean_ci(&[], 100, &mut a), None);
    }
}
