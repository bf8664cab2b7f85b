//! What a representation keeps: per-dimension spread, effective rank, and ridge linear probes
//! fitted on training episodes and scored on held-out ones (R^2 per target, accuracy of a class).
//! Plain f64 linear algebra: the feature widths probed here are at most a few hundred.

use crate::{PolicyError, Result};
use serde::{Deserialize, Serialize};

/// Ridge penalties tried, relative to the number of training rows; one is chosen on an inner
/// split of the training episodes, never on the held-out ones.
const ALPHAS: [f64; 7] = [1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0];

/// Spread of a feature set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub dims: usize,
    /// Standard deviation of each dimension, averaged over dimensions, and its extremes.
    pub mean_std: f64,
    pub min_std: f64,
    pub max_std: f64,
    /// Mean over dimensions of |mean| / std: large when every frame sits near one point.
    pub mean_to_std: f64,
    /// Participation ratio of the covariance's eigenvalues, (sum l)^2 / sum l^2: from 1 (one
    /// direction carries all the variance) to `dims` (isotropic).
    pub effective_rank: f64,
}

/// The spread of `rows` (frames by dimensions).
pub fn spread(rows: &[Vec<f64>]) -> Result<Spread> {
    let (n, d) = shape(rows)?;
    let mean = column_means(rows, d);
    let mut cov = vec![0.0; d * d];
    for row in rows {
        for i in 0..d {
            let a = row[i] - mean[i];
            for j in i..d {
                cov[i * d + j] += a * (row[j] - mean[j]);
            }
        }
    }
    let denominator = (n.max(2) - 1) as f64;
    for i in 0..d {
        for j in i..d {
            cov[i * d + j] /= denominator;
            cov[j * d + i] = cov[i * d + j];
        }
    }
    let stds: Vec<f64> = (0..d).map(|i| cov[i * d + i].max(0.0).sqrt()).collect();
    // tr(C)^2 / tr(C^2): C is symmetric, so tr(C^2) is the sum of its squared entries.
    let trace: f64 = (0..d).map(|i| cov[i * d + i]).sum();
    let squares: f64 = cov.iter().map(|c| c * c).sum();
    let effective_rank = if squares > 0.0 { trace * trace / squares } else { 0.0 };
    let mean_to_std = (0..d).map(|i| mean[i].abs() / stds[i].max(1e-12)).sum::<f64>() / d as f64;
    Ok(Spread {
        dims: d,
        mean_std: stds.iter().sum::<f64>() / d as f64,
        min_std: stds.iter().copied().fold(f64::INFINITY, f64::min),
        max_std: stds.iter().copied().fold(0.0, f64::max),
        mean_to_std,
        effective_rank,
    })
}

/// A labelled frame set for probing: continuous targets, a class, and the episode of each frame.
#[derive(Debug, Clone)]
pub struct ProbeData {
    pub target_names: Vec<String>,
    /// Per frame, one value per target name.
    pub targets: Vec<Vec<f64>>,
    /// Per frame, its class index (below `class_names.len()`).
    pub classes: Vec<usize>,
    pub class_names: Vec<String>,
    /// Per frame, its episode; the split keeps episodes whole.
    pub episodes: Vec<usize>,
}

/// Which episodes fit the probe and which score it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeSplit {
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

impl EpisodeSplit {
    /// The last `test` of `episodes` held out (a robot dataset's validation episodes, which no
    /// policy trained on), the rest fitted on.
    pub fn last(episodes: &[usize], test: usize) -> Result<Self> {
        let mut unique = Self::unique(episodes, test)?;
        let test = unique.split_off(unique.len() - test);
        Ok(Self { train: unique, test })
    }

    fn unique(episodes: &[usize], test: usize) -> Result<Vec<usize>> {
        let mut unique: Vec<usize> = episodes.to_vec();
        unique.dedup();
        if test == 0 || test + 2 > unique.len() {
            return Err(PolicyError::Probe(format!(
                "a probe needs at least 2 training episodes and 1 held out; {} episodes, {test} held out",
                unique.len()
            )));
        }
        Ok(unique)
    }

    /// `test` of `episodes` held out, evenly spread over their order (a dataset that lists its
    /// objects one after another is held out on every object), the rest fitted on.
    pub fn spread(episodes: &[usize], test: usize) -> Result<Self> {
        let unique = Self::unique(episodes, test)?;
        let held: Vec<usize> = (0..test).map(|k| unique[(2 * k + 1) * unique.len() / (2 * test)]).collect();
        let (test, train) = unique.into_iter().partition(|e| held.contains(e));
        Ok(Self { train, test })
    }
}

/// The probe of one feature set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    pub name: String,
    pub spread: Spread,
    /// Held-out R^2 per target, in the data's target order.
    pub r2: Vec<(String, f64)>,
    /// Held-out accuracy of the class read out by a linear map (one-hot ridge, arg max).
    pub class_accuracy: f64,
    /// Held-out accuracy of always answering the training episodes' most common class.
    pub majority_accuracy: f64,
}

impl ProbeResult {
    /// The held-out R^2 of `target`.
    pub fn r2_of(&self, target: &str) -> Option<f64> {
        self.r2.iter().find(|(name, _)| name == target).map(|&(_, r2)| r2)
    }
}

/// Fits ridge probes of `data`'s targets and class on the features of `split.train`'s frames and
/// scores them on `split.test`'s. Features are standardised with the training frames' statistics;
/// each target's penalty (and the class's) is chosen on a fifth of the training episodes.
pub fn probe(name: &str, features: &[Vec<f64>], data: &ProbeData, split: &EpisodeSplit) -> Result<ProbeResult> {
    let (n, _) = shape(features)?;
    if data.targets.len() != n || data.classes.len() != n || data.episodes.len() != n {
        return Err(PolicyError::Probe(format!(
            "{n} feature rows but {} targets, {} classes and {} episode labels",
            data.targets.len(),
            data.classes.len(),
            data.episodes.len()
        )));
    }
    let rows_of =
        |episodes: &[usize]| -> Vec<usize> { (0..n).filter(|&i| episodes.contains(&data.episodes[i])).collect() };
    let (train, test) = (rows_of(&split.train), rows_of(&split.test));
    if split.train.len() < 3 {
        return Err(PolicyError::Probe(format!(
            "a probe needs at least 3 training episodes (one to choose the ridge penalties on); got {}",
            split.train.len()
        )));
    }
    let inner = EpisodeSplit::spread(&split.train, (split.train.len() / 5).max(1))?;
    let (inner_train, inner_test) = (rows_of(&inner.train), rows_of(&inner.test));
    if train.is_empty() || test.is_empty() || inner_train.is_empty() || inner_test.is_empty() {
        return Err(PolicyError::Probe("a probe split with no frames on one side".into()));
    }
    let classes = data.class_names.len().max(1);
    // Targets, then the one-hot class: one ridge fit answers all of them.
    let outputs: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let mut row = data.targets[i].clone();
            row.extend((0..classes).map(|c| f64::from(u8::from(data.classes[i] == c))));
            row
        })
        .collect();
    let targets = data.target_names.len();
    // Per penalty, the predictions of every output on `score_rows` from a fit on `fit_rows`.
    let predict = |fit_rows: &[usize], score_rows: &[usize]| -> Result<Vec<Vec<Vec<f64>>>> {
        ALPHAS
            .iter()
            .map(|&alpha| {
                let model = Ridge::fit(features, &outputs, fit_rows, alpha)?;
                Ok(score_rows.iter().map(|&i| model.predict(&features[i])).collect())
            })
            .collect()
    };
    let r2_at = |predicted: &[Vec<f64>], rows: &[usize], t: usize| {
        let truth: Vec<f64> = rows.iter().map(|&i| outputs[i][t]).collect();
        r_squared(&truth, &predicted.iter().map(|p| p[t]).collect::<Vec<_>>())
    };
    let accuracy_of = |predicted: &[Vec<f64>], rows: &[usize]| {
        let correct = rows.iter().zip(predicted).filter(|&(&i, p)| arg_max(&p[targets..]) == data.classes[i]).count();
        correct as f64 / rows.len() as f64
    };
    // Each target's penalty, and the class's, chosen on the inner split.
    let inner = predict(&inner_train, &inner_test)?;
    let best = |quality: &dyn Fn(&[Vec<f64>]) -> f64| {
        (0..ALPHAS.len())
            .fold((0, f64::NEG_INFINITY), |best, a| {
                let q = quality(&inner[a]);
                if q > best.1 { (a, q) } else { best }
            })
            .0
    };
    let target_alphas: Vec<usize> = (0..targets).map(|t| best(&|p| r2_at(p, &inner_test, t))).collect();
    let class_alpha = best(&|p| accuracy_of(p, &inner_test));
    let held_out = predict(&train, &test)?;
    let r2: Vec<f64> = (0..targets).map(|t| r2_at(&held_out[target_alphas[t]], &test, t)).collect();
    let class_accuracy = accuracy_of(&held_out[class_alpha], &test);
    let mut counts = vec![0usize; classes];
    for &i in &train {
        counts[data.classes[i].min(classes - 1)] += 1;
    }
    let majority = arg_max(&counts.iter().map(|&c| c as f64).collect::<Vec<_>>());
    let majority_accuracy = test.iter().filter(|&&i| data.classes[i] == majority).count() as f64 / test.len() as f64;
    let train_rows: Vec<Vec<f64>> = train.iter().map(|&i| features[i].clone()).collect();
    Ok(ProbeResult {
        name: name.to_owned(),
        spread: spread(&train_rows)?,
        r2: data.target_names.iter().cloned().zip(r2).collect(),
        class_accuracy,
        majority_accuracy,
    })
}

/// A multi-output ridge regression on standardised features, with an unpenalised intercept.
struct Ridge {
    mean: Vec<f64>,
    scale: Vec<f64>,
    /// [dims + 1][outputs]: the weights, then the intercept.
    weights: Vec<Vec<f64>>,
}

impl Ridge {
    fn fit(features: &[Vec<f64>], outputs: &[Vec<f64>], rows: &[usize], alpha: f64) -> Result<Self> {
        let d = features[rows[0]].len();
        let m = outputs[rows[0]].len();
        let n = rows.len() as f64;
        let subset: Vec<Vec<f64>> = rows.iter().map(|&i| features[i].clone()).collect();
        let mean = column_means(&subset, d);
        let scale: Vec<f64> = (0..d)
            .map(|j| {
                let var = subset.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n;
                // A constant dimension carries nothing; scaling it by 1 keeps it at zero.
                if var > 1e-24 { var.sqrt() } else { 1.0 }
            })
            .collect();
        let output_mean = column_means(&rows.iter().map(|&i| outputs[i].clone()).collect::<Vec<_>>(), m);
        let mut gram = vec![0.0; d * d];
        let mut cross = vec![vec![0.0; m]; d];
        for &i in rows {
            let z: Vec<f64> = (0..d).map(|j| (features[i][j] - mean[j]) / scale[j]).collect();
            for a in 0..d {
                for b in a..d {
                    gram[a * d + b] += z[a] * z[b];
                }
                for (o, c) in cross[a].iter_mut().enumerate() {
                    *c += z[a] * (outputs[i][o] - output_mean[o]);
                }
            }
        }
        for a in 0..d {
            for b in a..d {
                gram[b * d + a] = gram[a * d + b];
            }
            gram[a * d + a] += alpha * n;
        }
        let solved = solve_cholesky(&mut gram, d, &cross)?;
        let mut weights = solved;
        weights.push(output_mean);
        Ok(Self { mean, scale, weights })
    }

    fn predict(&self, row: &[f64]) -> Vec<f64> {
        let d = self.mean.len();
        let mut out = self.weights[d].clone();
        for (((value, mean), scale), weights) in row.iter().zip(&self.mean).zip(&self.scale).zip(&self.weights) {
            let z = (value - mean) / scale;
            for (o, w) in out.iter_mut().zip(weights) {
                *o += z * w;
            }
        }
        out
    }
}

/// Solves A W = B for a symmetric positive definite A ([d, d], overwritten by its Cholesky factor).
#[allow(clippy::needless_range_loop)] // the triangular solves read as the textbook's indices
fn solve_cholesky(a: &mut [f64], d: usize, b: &[Vec<f64>]) -> Result<Vec<Vec<f64>>> {
    for j in 0..d {
        let mut diagonal = a[j * d + j];
        for k in 0..j {
            diagonal -= a[j * d + k] * a[j * d + k];
        }
        if diagonal <= 0.0 || !diagonal.is_finite() {
            return Err(PolicyError::Probe("the probe's normal equations are not positive definite".into()));
        }
        let pivot = diagonal.sqrt();
        a[j * d + j] = pivot;
        for i in j + 1..d {
            let mut value = a[i * d + j];
            for k in 0..j {
                value -= a[i * d + k] * a[j * d + k];
            }
            a[i * d + j] = value / pivot;
        }
    }
    let m = b.first().map_or(0, Vec::len);
    let mut x = b.to_vec();
    for o in 0..m {
        for i in 0..d {
            let mut value = x[i][o];
            for k in 0..i {
                value -= a[i * d + k] * x[k][o];
            }
            x[i][o] = value / a[i * d + i];
        }
        for i in (0..d).rev() {
            let mut value = x[i][o];
            for k in i + 1..d {
                value -= a[k * d + i] * x[k][o];
            }
            x[i][o] = value / a[i * d + i];
        }
    }
    Ok(x)
}

/// 1 - SSE / SST, with SST about the scored values' own mean (scikit-learn's `r2_score`); 0 when
/// the truth is constant and matched, negative when a prediction is worse than the mean.
pub fn r_squared(truth: &[f64], predicted: &[f64]) -> f64 {
    let n = truth.len().max(1) as f64;
    let mean = truth.iter().sum::<f64>() / n;
    let total: f64 = truth.iter().map(|t| (t - mean).powi(2)).sum();
    let residual: f64 = truth.iter().zip(predicted).map(|(t, p)| (t - p).powi(2)).sum();
    if total <= 0.0 { if residual <= 0.0 { 1.0 } else { 0.0 } } else { 1.0 - residual / total }
}

/// Principal components of a set of rows, fitted on some and applied to any.
#[derive(Debug, Clone)]
pub struct Pca {
    mean: Vec<f32>,
    /// [k][dims], orthonormal.
    components: Vec<Vec<f32>>,
}

impl Pca {
    /// The top `k` components of `rows`, by subspace iteration on the centred rows (in f32 with
    /// candle's matrix products: pixel rows have thousands of columns).
    pub fn fit(rows: &[Vec<f32>], k: usize, iterations: usize) -> Result<Self> {
        use candle_core::{Device, Tensor};
        let n = rows.len();
        let d = rows.first().map_or(0, Vec::len);
        if n < 2 || d == 0 || rows.iter().any(|r| r.len() != d) {
            return Err(PolicyError::Probe(format!("PCA needs at least 2 rows of one width; got {n}")));
        }
        let k = k.min(d).min(n);
        let mut mean = vec![0f32; d];
        for row in rows {
            mean.iter_mut().zip(row).for_each(|(m, v)| *m += v / n as f32);
        }
        let centred: Vec<f32> = rows.iter().flat_map(|r| r.iter().zip(&mean).map(|(v, m)| v - m)).collect();
        let x = Tensor::from_vec(centred, (n, d), &Device::Cpu)?;
        let xt = x.t()?.contiguous()?;
        // A fixed start keeps the components deterministic.
        let mut rng = crate::rng::Rng::new(0x9ca);
        let mut basis = orthonormal_columns(rng.normal_tensor((d, k), 0.0, 1.0, &Device::Cpu)?.to_vec2::<f32>()?);
        for _ in 0..iterations.max(1) {
            let q = Tensor::new(basis, &Device::Cpu)?;
            let next = xt.matmul(&x.matmul(&q)?)?.to_vec2::<f32>()?;
            basis = orthonormal_columns(next);
        }
        let components = (0..k).map(|c| basis.iter().map(|row| row[c]).collect()).collect();
        Ok(Self { mean, components })
    }

    /// The coordinates of `row` on the components.
    pub fn project(&self, row: &[f32]) -> Vec<f64> {
        self.components
            .iter()
            .map(|c| c.iter().zip(row.iter().zip(&self.mean)).map(|(w, (v, m))| f64::from(w * (v - m))).sum())
            .collect()
    }
}

/// Gram-Schmidt on the columns of a [d][k] matrix (twice, for f32 round-off).
fn orthonormal_columns(mut m: Vec<Vec<f32>>) -> Vec<Vec<f32>> {
    let k = m.first().map_or(0, Vec::len);
    for c in 0..k {
        for _ in 0..2 {
            for p in 0..c {
                let dot: f64 = m.iter().map(|r| f64::from(r[c]) * f64::from(r[p])).sum();
                m.iter_mut().for_each(|r| r[c] -= (dot as f32) * r[p]);
            }
        }
        let norm = m.iter().map(|r| f64::from(r[c]).powi(2)).sum::<f64>().sqrt().max(1e-30) as f32;
        m.iter_mut().for_each(|r| r[c] /= norm);
    }
    m
}

fn shape(rows: &[Vec<f64>]) -> Result<(usize, usize)> {
    let d = rows.first().map_or(0, Vec::len);
    if rows.len() < 2 || d == 0 || rows.iter().any(|r| r.len() != d || r.iter().any(|v| !v.is_finite())) {
        return Err(PolicyError::Probe(format!(
            "probing needs at least 2 finite rows of one width; got {} rows",
            rows.len()
        )));
    }
    Ok((rows.len(), d))
}

fn column_means(rows: &[Vec<f64>], d: usize) -> Vec<f64> {
    let mut mean = vec![0.0; d];
    for row in rows {
        mean.iter_mut().zip(row).for_each(|(m, v)| *m += v);
    }
    mean.iter_mut().for_each(|m| *m /= rows.len().max(1) as f64);
    mean
}

fn arg_max(values: &[f64]) -> usize {
    values.iter().enumerate().fold((0, f64::NEG_INFINITY), |best, (i, &v)| if v > best.1 { (i, v) } else { best }).0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn gaussian(rng: &mut Rng, n: usize, d: usize) -> Vec<Vec<f64>> {
        (0..n).map(|_| (0..d).map(|_| rng.normal()).collect()).collect()
    }

    /// Ten episodes of 40 frames, features from `features`, target 0 planted as w . x, target 1
    /// pure noise, the class the sign of feature 0.
    fn planted(features: Vec<Vec<f64>>, rng: &mut Rng) -> ProbeData {
        let targets =
            features.iter().map(|x| vec![0.5 * x[0] - 2.0 * x[1] + 0.25 * x[2] + 3.0, rng.normal()]).collect();
        ProbeData {
            target_names: vec!["planted".into(), "noise".into()],
            targets,
            classes: features.iter().map(|x| usize::from(x[0] > 0.0)).collect(),
            class_names: vec!["negative".into(), "positive".into()],
            episodes: (0..features.len()).map(|i| i / 40).collect(),
        }
    }

    #[test]
    fn a_planted_linear_signal_is_recovered_and_noise_is_not() -> Result<()> {
        let mut rng = Rng::new(3);
        let features = gaussian(&mut rng, 400, 16);
        let data = planted(features.clone(), &mut rng);
        let split = EpisodeSplit::spread(&data.episodes, 2)?;
        let result = probe("planted", &features, &data, &split)?;
        let (planted, noise) = (result.r2_of("planted"), result.r2_of("noise"));
        assert!(planted.is_some_and(|r| r > 0.99), "planted R^2 {planted:?}");
        assert!(noise.is_some_and(|r| r.abs() < 0.1), "noise R^2 {noise:?}");
        assert!(result.class_accuracy > 0.85, "class accuracy {}", result.class_accuracy);
        Ok(())
    }

    #[test]
    fn effective_rank_is_the_dimension_for_isotropic_data_and_one_for_a_line() -> Result<()> {
        let mut rng = Rng::new(5);
        let isotropic = spread(&gaussian(&mut rng, 4000, 16))?;
        assert!((isotropic.effective_rank - 16.0).abs() < 1.0, "isotropic rank {}", isotropic.effective_rank);
        let line: Vec<Vec<f64>> = (0..500)
            .map(|_| {
                let t = rng.normal();
                (0..16).map(|j| t * (j as f64 + 1.0) + 1e-3 * rng.normal()).collect()
            })
            .collect();
        let rank_one = spread(&line)?;
        assert!((rank_one.effective_rank - 1.0).abs() < 0.01, "rank-1 cloud {}", rank_one.effective_rank);
        // A collapsed set: every row one point plus a whisper.
        let collapsed: Vec<Vec<f64>> = (0..200).map(|_| (0..8).map(|_| 1.7 + 1e-3 * rng.normal()).collect()).collect();
        let collapsed = spread(&collapsed)?;
        assert!(collapsed.mean_std < 2e-3 && collapsed.mean_to_std > 500.0, "{collapsed:?}");
        Ok(())
    }

    #[test]
    fn pca_keeps_the_planted_subspace() -> Result<()> {
        // Rows in a 3-dimensional subspace of 50 dimensions, with a whisper of noise elsewhere.
        let mut rng = Rng::new(9);
        let basis = gaussian(&mut rng, 3, 50);
        let rows: Vec<Vec<f32>> = (0..300)
            .map(|_| {
                let c: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
                (0..50)
                    .map(|j| {
                        (c[0] * basis[0][j] + c[1] * basis[1][j] + c[2] * basis[2][j]) as f32
                            + (1e-3 * rng.normal()) as f32
                    })
                    .collect()
            })
            .collect();
        let pca = Pca::fit(&rows, 3, 6)?;
        let projected: Vec<Vec<f64>> = rows.iter().map(|r| pca.project(r)).collect();
        let kept: f64 = projected.iter().map(|p| p.iter().map(|v| v * v).sum::<f64>()).sum();
        let mean: Vec<f64> = (0..50).map(|j| rows.iter().map(|r| f64::from(r[j])).sum::<f64>() / 300.0).collect();
        let total: f64 =
            rows.iter().map(|r| r.iter().zip(&mean).map(|(v, m)| (f64::from(*v) - m).powi(2)).sum::<f64>()).sum();
        assert!(kept / total > 0.999, "PCA kept {} of the variance", kept / total);
        Ok(())
    }

    #[test]
    fn bad_probe_input_is_refused_with_the_counts() {
        let rows = vec![vec![1.0, 2.0]; 4];
        let data = ProbeData {
            target_names: vec!["x".into()],
            targets: vec![vec![0.0]; 3],
            classes: vec![0; 4],
            class_names: vec!["a".into()],
            episodes: vec![0, 0, 1, 2],
        };
        let split = EpisodeSplit { train: vec![0, 1], test: vec![2] };
        let err = probe("bad", &rows, &data, &split).expect_err("mismatched rows");
        assert!(err.to_string().contains("4 feature rows but 3 targets"), "{err}");
        let split = EpisodeSplit::spread(&[0, 1, 2, 3, 4, 5, 6, 7, 8, 9], 2).expect("a split");
        assert_eq!(split, EpisodeSplit { train: vec![0, 1, 3, 4, 5, 6, 8, 9], test: vec![2, 7] });
        let split = EpisodeSplit::last(&[0, 0, 1, 2, 3], 1).expect("a split");
        assert_eq!(split, EpisodeSplit { train: vec![0, 1, 2], test: vec![3] });
        let (few, data_few) = (
            vec![vec![1.0, 2.0]; 3],
            ProbeData { targets: vec![vec![0.0]; 3], classes: vec![0; 3], episodes: vec![0, 1, 2], ..data.clone() },
        );
        let err =
            probe("few", &few, &data_few, &EpisodeSplit { train: vec![0, 1], test: vec![2] }).expect_err("2 to fit on");
        assert!(err.to_string().contains("at least 3 training episodes"), "{err}");
        let err = EpisodeSplit::spread(&[0, 0, 1], 1).expect_err("too few episodes");
        assert!(err.to_string().contains("2 episodes, 1 held out"), "{err}");
    }
}
