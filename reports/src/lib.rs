//! Statistics for success rates: the 95% Wilson score interval of a cell, the two-proportion
//! z-test that decides whether a cell regressed between two runs, and the exact McNemar test of
//! two policies evaluated at the same starting states.
//!
//! No candle, no MuJoCo: reports are built from result rows alone.

use serde::{Deserialize, Serialize};

/// Successes out of trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Tally {
    pub successes: u32,
    pub trials: u32,
}

impl Tally {
    pub fn new(successes: u32, trials: u32) -> Self {
        Self { successes: successes.min(trials), trials }
    }

    /// The success rate; 0 for no trials.
    pub fn rate(&self) -> f64 {
        if self.trials == 0 { 0.0 } else { f64::from(self.successes) / f64::from(self.trials) }
    }

    /// The Wilson score interval at the given two-sided normal quantile (1.96 for 95%).
    /// Unlike the normal approximation it stays inside [0, 1] and is sensible at 0/n and n/n.
    pub fn wilson(&self, z: f64) -> (f64, f64) {
        if self.trials == 0 {
            return (0.0, 1.0);
        }
        let n = f64::from(self.trials);
        let p = self.rate();
        let denominator = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / denominator;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denominator;
        ((centre - half).max(0.0), (centre + half).min(1.0))
    }

    /// The 95% Wilson interval.
    pub fn wilson95(&self) -> (f64, f64) {
        self.wilson(Z_95)
    }
}

/// Two-sided 95% normal quantile.
pub const Z_95: f64 = 1.959_963_984_540_054;

/// One-sided p-value of the two-proportion z-test (pooled) that `new` has a lower success rate
/// than `base`. Small values mean a significant drop. Cells with no trials give 1.
pub fn drop_p_value(base: Tally, new: Tally) -> f64 {
    if base.trials == 0 || new.trials == 0 {
        return 1.0;
    }
    let (n1, n2) = (f64::from(base.trials), f64::from(new.trials));
    let pooled = (f64::from(base.successes) + f64::from(new.successes)) / (n1 + n2);
    let se = (pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2)).sqrt();
    if se == 0.0 {
        // Both all-success or both all-failure: no evidence of a drop.
        return if new.rate() < base.rate() { 0.0 } else { 1.0 };
    }
    let z = (base.rate() - new.rate()) / se;
    1.0 - standard_normal_cdf(z)
}

/// Two policies' outcomes at the same starting states, counted where they differ: all that
/// McNemar's test reads, since the pairs where both succeed or both fail say nothing about which
/// is better.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Discordant {
    /// Pairs where only the first policy succeeded.
    pub first_only: u32,
    /// Pairs where only the second succeeded.
    pub second_only: u32,
}

impl Discordant {
    /// Counts the discordant pairs among (first succeeded, second succeeded) outcomes.
    pub fn count(pairs: impl IntoIterator<Item = (bool, bool)>) -> Self {
        pairs.into_iter().fold(Self::default(), |d, pair| match pair {
            (true, false) => Self { first_only: d.first_only + 1, ..d },
            (false, true) => Self { second_only: d.second_only + 1, ..d },
            _ => d,
        })
    }

    /// The two-sided exact McNemar p-value: twice the smaller binomial tail of the discordant
    /// pairs at one half, at most 1. 1 when no pair differs.
    pub fn p_value(&self) -> f64 {
        let n = self.first_only + self.second_only;
        let smaller = self.first_only.min(self.second_only);
        // P(X <= smaller) for X ~ Binomial(n, 1/2), summed in logs so that large n cannot underflow.
        let mut log_pmf = -f64::from(n) * std::f64::consts::LN_2;
        let mut tail = log_pmf.exp();
        for k in 1..=smaller {
            log_pmf += (f64::from(n - k + 1) / f64::from(k)).ln();
            tail += log_pmf.exp();
        }
        (2.0 * tail).min(1.0)
    }
}

/// Φ(x), through the complementary error function (Numerical Recipes' erfc, |error| < 1.2e-7).
pub fn standard_normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // 8 of 15 at 95%: (0.3012, 0.7519); 0 of 15: (0, 0.2039); 15 of 15: (0.7961, 1).
        let close = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-4 && (a.1 - b.1).abs() < 1e-4;
        assert!(close(Tally::new(8, 15).wilson95(), (0.3012, 0.7519)), "{:?}", Tally::new(8, 15).wilson95());
        assert!(close(Tally::new(0, 15).wilson95(), (0.0, 0.2039)), "{:?}", Tally::new(0, 15).wilson95());
        assert!(close(Tally::new(15, 15).wilson95(), (0.7961, 1.0)), "{:?}", Tally::new(15, 15).wilson95());
        assert_eq!(Tally::new(0, 0).wilson95(), (0.0, 1.0));
    }

    #[test]
    fn mcnemar_counts_discordant_pairs_and_matches_the_binomial() {
        let pairs = [(true, true), (true, false), (false, false), (true, false), (false, true)];
        assert_eq!(Discordant::count(pairs), Discordant { first_only: 2, second_only: 1 });
        // 5 against 0: 2 / 2^5. 42 against 23: 2 P(X <= 23), X ~ Bin(65, 1/2) = 0.02482.
        let p = |first_only, second_only| Discordant { first_only, second_only }.p_value();
        assert!((p(5, 0) - 0.0625).abs() < 1e-12, "{}", p(5, 0));
        assert!((p(0, 5) - 0.0625).abs() < 1e-12, "symmetric");
        assert!((p(42, 23) - 0.024_82).abs() < 1e-5, "{}", p(42, 23));
        assert_eq!(p(10, 10), 1.0, "equal counts");
        assert_eq!(p(0, 0), 1.0, "no pair differs");
        // Thousands of pairs neither underflow nor exceed 1.
        assert!(p(1200, 1000) > 0.0 && p(1200, 1000) < 1e-4, "{}", p(1200, 1000));
        assert!(p(3000, 3000) == 1.0);
    }

    #[test]
    fn normal_cdf_matches_tables() {
        assert!((standard_normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((standard_normal_cdf(1.959_964) - 0.975).abs() < 1e-6);
        assert!((standard_normal_cdf(-1.0) - 0.158_655_3).abs() < 1e-6);
    }

    #[test]
    fn a_large_drop_is_significant_and_equal_rates_are_not() {
        // 12/15 -> 3/15: pooled 0.5, se 0.18257, z 3.2863, p 0.000508.
        let p = drop_p_value(Tally::new(12, 15), Tally::new(3, 15));
        assert!((p - 0.000_508).abs() < 1e-5, "{p}");
        assert!((drop_p_value(Tally::new(9, 15), Tally::new(9, 15)) - 0.5).abs() < 1e-6);
        assert!(drop_p_value(Tally::new(3, 15), Tally::new(12, 15)) > 0.99, "an improvement is no drop");
        assert_eq!(drop_p_value(Tally::new(15, 15), Tally::new(15, 15)), 1.0);
    }
}
