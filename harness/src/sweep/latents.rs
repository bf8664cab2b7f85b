//! The latent-space figure: JIF latents of two human demos per object projected to 2D by PCA,
//! coloured by object and by phase (the paper shows UMAP; PCA needs no extra crate and keeps
//! distances linear).

use crate::frames::encoder_input;
use crate::train::encoder_file;
use anyhow::{Result, bail};
use candle_core::Device;
use datasets::Dataset;
use policies::models::observation::TactileNorm;
use policies::training::pretrain::load_encoder;
use scenarios::{Object, Phase};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The top two principal directions of `rows` (centred), by power iteration with deflation.
pub fn pca2(rows: &[Vec<f32>]) -> Vec<(f64, f64)> {
    let n = rows.len();
    let Some(d) = rows.first().map(Vec::len) else { return Vec::new() };
    let mean: Vec<f64> = (0..d).map(|j| rows.iter().map(|r| f64::from(r[j])).sum::<f64>() / n as f64).collect();
    let centred: Vec<Vec<f64>> =
        rows.iter().map(|r| r.iter().zip(&mean).map(|(v, m)| f64::from(*v) - m).collect()).collect();
    let mut cov = vec![vec![0.0; d]; d];
    for r in &centred {
        for i in 0..d {
            for j in 0..d {
                cov[i][j] += r[i] * r[j];
            }
        }
    }
    let mut directions: Vec<Vec<f64>> = Vec::new();
    for k in 0..2 {
        // A fixed, non-degenerate start keeps the projection deterministic.
        let mut v: Vec<f64> = (0..d).map(|i| 1.0 + (i + k) as f64 * 0.01).collect();
        for _ in 0..200 {
            let mut w: Vec<f64> = (0..d).map(|i| (0..d).map(|j| cov[i][j] * v[j]).sum()).collect();
            for u in &directions {
                let dot: f64 = w.iter().zip(u).map(|(a, b)| a * b).sum();
                w.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
            }
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-12 {
                break;
            }
            v = w.into_iter().map(|x| x / norm).collect();
        }
        directions.push(v);
    }
    centred
        .iter()
        .map(|r| {
            let p = |u: &Vec<f64>| r.iter().zip(u).map(|(a, b)| a * b).sum::<f64>();
            (p(&directions[0]), p(&directions[1]))
        })
        .collect()
}

/// A row of `latents.csv`: one frame's latent on the first two principal components.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentPoint {
    pub object: Object,
    pub episode: usize,
    pub frame: usize,
    pub phase: Phase,
    pub pc1: f64,
    pub pc2: f64,
}

/// Writes `latents.png` and `latents.csv` into `out` from the encoder in `encoder_dir` and the
/// first two demos of each object in the human dataset `data`.
pub fn figure(encoder_dir: &Path, data: &Path, objects: &[Object], out: &Path) -> Result<()> {
    let (_, encoder, _params) = load_encoder(&encoder_file(encoder_dir), &Device::Cpu)?;
    let dataset = Dataset::open(data)?;
    let spec = dataset.spec().clone();
    let stats = dataset.stats().get("observation.tactile");
    let norm = TactileNorm {
        mean: stats.map_or(vec![0.0; spec.tactile_len()], |s| s.mean.iter().map(|&v| v as f32).collect()),
        std: stats.map_or(vec![1.0; spec.tactile_len()], |s| s.std.iter().map(|&v| v as f32).collect()),
    };
    let mut rows = Vec::new();
    let mut labels = Vec::new();
    for &object in objects {
        let episodes: Vec<usize> =
            dataset.episodes().iter().filter(|e| e.object == object).map(|e| e.index).take(2).collect();
        for episode in episodes {
            for (t, frame) in dataset.read_episode(episode)?.into_iter().enumerate() {
                let bytes: Vec<u8> = frame.images.iter().flat_map(|i| i.pixels.iter().copied()).collect();
                let taxels = norm.apply(&frame.tactile);
                let input =
                    encoder_input(&[(&bytes, &taxels)], spec.cameras.len(), spec.image_height, spec.image_width)?;
                rows.push(encoder.forward(&input)?.flatten_all()?.to_vec1::<f32>()?);
                labels.push((object, episode, t, frame.phase));
            }
        }
    }
    if rows.len() < 3 {
        bail!("too few frames ({}) for the latent figure", rows.len());
    }
    let points = pca2(&rows);
    let mut csv = Vec::with_capacity(points.len());
    let mut by_object: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut by_phase: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (&(object, episode, t, phase), &(x, y)) in labels.iter().zip(&points) {
        csv.push(LatentPoint { object, episode, frame: t, phase, pc1: x, pc2: y });
        by_object.entry(object.to_string()).or_default().push((x, y));
        by_phase.entry(phase.to_string()).or_default().push((x, y));
    }
    scenarios::write_csv(&out.join("latents.csv"), &csv)?;
    super::plots::write_scatter(
        &out.join("latents.png"),
        &[
            ("JIF latents by object".to_owned(), by_object.into_iter().collect()),
            ("JIF latents by phase".to_owned(), by_phase.into_iter().collect()),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_finds_the_direction_of_largest_spread() {
        // Points along (1, 1, 0) with small noise in z: PC 1 carries the spread, PC 2 little.
        let rows: Vec<Vec<f32>> =
            (0..20).map(|i| vec![i as f32, i as f32, if i % 2 == 0 { 0.1 } else { -0.1 }]).collect();
        let points = pca2(&rows);
        let spread = |f: fn(&(f64, f64)) -> f64| {
            let m = points.iter().map(f).sum::<f64>() / 20.0;
            points.iter().map(|p| (f(p) - m).powi(2)).sum::<f64>() / 20.0
        };
        let (v1, v2) = (spread(|p| p.0), spread(|p| p.1));
        assert!((v1 - 2.0 * 33.25).abs() < 1e-3, "{v1}");
        assert!((v2 - 0.01).abs() < 1e-3, "{v2}");
    }
}
