//! A dataset's frames in memory, as the learning stack reads them: camera bytes, normalised
//! tactile readings, proprioception and actions, and per episode its span of frames.

use anyhow::{Context, Result};
use candle_core::{Device, Tensor};
use datasets::Dataset;
use policies::models::encoder::EncoderInput;
use policies::models::observation::TactileNorm;
use policies::training::FrameSource;

pub struct Frames {
    /// Per frame, the views' RGB bytes one after another (HWC each).
    pub images: Vec<Vec<u8>>,
    /// Per frame, both pads' taxels, standardised with `tactile_norm`.
    pub tactile: Vec<Vec<f32>>,
    pub state: Vec<Vec<f32>>,
    /// Per frame, the privileged scene state (`observation.environment_state`).
    pub environment: Vec<Vec<f32>>,
    /// Per frame, its demonstration phase (for probes and pictures; the methods never read it).
    pub phases: Vec<scenarios::Phase>,
    /// Per frame, the action taken (teleop datasets only).
    pub actions: Option<Vec<Vec<f32>>>,
    /// `(first frame, length)` per episode.
    pub episodes: Vec<(usize, usize)>,
    pub tactile_norm: TactileNorm,
    pub views: usize,
    pub width: usize,
    pub height: usize,
}

impl Frames {
    /// The first `episodes` episodes of `dataset`, tactile standardised by the dataset's statistics.
    pub fn load(dataset: &Dataset, episodes: usize) -> Result<Self> {
        Self::load_episodes(dataset, &(0..episodes).collect::<Vec<_>>())
    }

    /// The episodes of `dataset` at `indices`, in that order.
    pub fn load_episodes(dataset: &Dataset, indices: &[usize]) -> Result<Self> {
        let spec = dataset.spec();
        let stats = dataset.stats().get("observation.tactile").context("the dataset has no tactile statistics")?;
        let tactile_norm = TactileNorm {
            mean: stats.mean.iter().map(|&m| m as f32).collect(),
            std: stats.std.iter().map(|&s| s as f32).collect(),
        };
        let mut frames = Frames {
            images: Vec::new(),
            tactile: Vec::new(),
            state: Vec::new(),
            environment: Vec::new(),
            phases: Vec::new(),
            actions: spec.has_actions().then(Vec::new),
            episodes: Vec::new(),
            tactile_norm,
            views: spec.cameras.len(),
            width: spec.image_width,
            height: spec.image_height,
        };
        let bar = crate::progress::bar(indices.len() as u64, "load", "per_sec").with_message("episodes");
        for &episode in indices {
            let start = frames.images.len();
            for frame in dataset.read_episode(episode)? {
                frames.images.push(frame.images.iter().flat_map(|i| i.pixels.iter().copied()).collect());
                frames.tactile.push(frames.tactile_norm.apply(&frame.tactile));
                frames.state.push(frame.state.to_vec());
                frames.environment.push(frame.environment_state.to_vec());
                frames.phases.push(frame.phase);
                if let Some(actions) = &mut frames.actions {
                    let action =
                        frame.action.with_context(|| format!("episode {episode} has a frame without action"))?;
                    actions.push(action.to_vec());
                }
            }
            frames.episodes.push((start, frames.images.len() - start));
            bar.inc(1);
        }
        bar.finish_and_clear();
        Ok(frames)
    }

    /// A uniformly drawn episode of at least `min_len` frames, as (first frame, length); an error
    /// where none is that long, which would otherwise never end the draw.
    pub fn random_episode(&self, rng: &mut policies::rng::Rng, min_len: usize) -> policies::Result<(usize, usize)> {
        let longest = self.episodes.iter().map(|&(_, len)| len).max().unwrap_or(0);
        if longest < min_len {
            return Err(policies::PolicyError::Config(format!(
                "no episode has the {min_len} frames a sample needs (the longest has {longest})"
            )));
        }
        loop {
            let (start, len) = self.episodes[rng.below(self.episodes.len())];
            if len >= min_len {
                return Ok((start, len));
            }
        }
    }
}

/// The encoder input of frames given as (views' bytes, normalised taxels of both pads).
pub fn encoder_input(
    frames: &[(&[u8], &[f32])],
    views: usize,
    height: usize,
    width: usize,
) -> policies::Result<EncoderInput> {
    let (v, h, w) = (views, height, width);
    let mut images = Vec::with_capacity(frames.len() * v * 3 * h * w);
    let mut tactile = Vec::new();
    for (bytes, taxels) in frames {
        for view in 0..v {
            let pixels = &bytes[view * h * w * 3..(view + 1) * h * w * 3];
            for c in 0..3 {
                images.extend(pixels.chunks_exact(3).map(|p| f32::from(p[c]) / 255.0));
            }
        }
        tactile.extend_from_slice(taxels);
    }
    let b = frames.len();
    let per_pad = tactile.len() / (2 * b.max(1));
    Ok(EncoderInput {
        images: Tensor::from_vec(images, (b, v, 3, h, w), &Device::Cpu)?,
        tactile: Some(Tensor::from_vec(tactile, (b, 2, per_pad), &Device::Cpu)?),
    })
}

impl FrameSource for Frames {
    fn inputs(&self, indices: &[usize]) -> policies::Result<EncoderInput> {
        let frames: Vec<(&[u8], &[f32])> =
            indices.iter().map(|&i| (self.images[i].as_slice(), self.tactile[i].as_slice())).collect();
        encoder_input(&frames, self.views, self.height, self.width)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames_with_episode_lengths(lengths: &[usize]) -> Frames {
        let mut episodes = Vec::new();
        let mut start = 0;
        for &len in lengths {
            episodes.push((start, len));
            start += len;
        }
        Frames {
            images: vec![Vec::new(); start],
            tactile: vec![Vec::new(); start],
            state: vec![Vec::new(); start],
            environment: vec![Vec::new(); start],
            phases: vec![scenarios::Phase::PreGrasp; start],
            actions: None,
            episodes,
            tactile_norm: TactileNorm { mean: Vec::new(), std: Vec::new() },
            views: 3,
            width: 32,
            height: 32,
        }
    }

    #[test]
    fn random_episode_draws_only_long_enough_episodes_and_refuses_when_none_is() {
        let frames = frames_with_episode_lengths(&[2, 5, 1, 7]);
        let mut rng = policies::rng::Rng::new(0);
        for _ in 0..200 {
            let (start, len) = frames.random_episode(&mut rng, 5).expect("two episodes are long enough");
            assert!((start, len) == (2, 5) || (start, len) == (8, 7), "drew ({start}, {len})");
        }
        let err = frames.random_episode(&mut rng, 8).expect_err("no episode has 8 frames");
        assert!(err.to_string().contains("8 frames") && err.to_string().contains("longest has 7"), "{err}");
    }
}
