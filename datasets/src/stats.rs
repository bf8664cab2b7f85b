//! Per-feature statistics for `meta/stats.json`, as LeRobot computes them (min, max, mean, std,
//! count; images per channel, in [0, 1]).

use serde::{Deserialize, Serialize};

/// Statistics of one feature, one entry per dimension (or per colour channel for images).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: Vec<u64>,
}

impl FeatureStats {
    pub fn is_finite(&self) -> bool {
        self.min.iter().chain(&self.max).chain(&self.mean).chain(&self.std).all(|v| v.is_finite())
    }
}

/// Accumulates sums over rows of a fixed width, in f64. Serialisable, so that a resumed
/// generation continues the exact sums.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct RunningStats {
    count: u64,
    min: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl RunningStats {
    pub(crate) fn new(dim: usize) -> Self {
        Self {
            count: 0,
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
        }
    }

    pub(crate) fn add(&mut self, row: impl IntoIterator<Item = f64>) {
        self.count += 1;
        for (i, v) in row.into_iter().enumerate().take(self.sum.len()) {
            self.min[i] = self.min[i].min(v);
            self.max[i] = self.max[i].max(v);
            self.sum[i] += v;
            self.sum_sq[i] += v * v;
        }
    }

    /// Adds every pixel of an interleaved RGB image, per channel, scaled to [0, 1].
    pub(crate) fn add_pixels(&mut self, pixels: &[u8]) {
        let mut sums = [0f64; 3];
        let mut squares = [0f64; 3];
        for px in pixels.chunks_exact(3) {
            for c in 0..3 {
                let v = f64::from(px[c]) / 255.0;
                sums[c] += v;
                squares[c] += v * v;
                self.min[c] = self.min[c].min(v);
                self.max[c] = self.max[c].max(v);
            }
        }
        self.count += (pixels.len() / 3) as u64;
        for c in 0..3 {
            self.sum[c] += sums[c];
            self.sum_sq[c] += squares[c];
        }
    }

    pub(crate) fn finish(&self) -> FeatureStats {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std = self.sum_sq.iter().zip(&mean).map(|(sq, m)| (sq / n - m * m).max(0.0).sqrt()).collect();
        FeatureStats {
            min: self.min.clone(),
            max: self.max.clone(),
            mean,
            std,
            count: vec![self.count; self.sum.len()],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_stats_match_hand_values() {
        let mut stats = RunningStats::new(2);
        stats.add([1.0, -2.0]);
        stats.add([3.0, 2.0]);
        let s = stats.finish();
        assert_eq!(
            (s.min, s.max, s.mean, s.std, s.count),
            (vec![1.0, -2.0], vec![3.0, 2.0], vec![2.0, 0.0], vec![1.0, 2.0], vec![2, 2])
        );
        let mut image = RunningStats::new(3);
        image.add_pixels(&[0, 255, 51, 255, 255, 51]);
        let s = image.finish();
        assert_eq!(s.mean, vec![0.5, 1.0, 0.2]);
        assert_eq!(s.count, vec![2, 2, 2]);
    }
}
