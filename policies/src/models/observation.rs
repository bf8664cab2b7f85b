//! How observations become the policy's per-step features: a pre-trained ViTacT (frozen, its
//! latents standardised, or fine-tuned), the DP baseline's CNN per view, or no encoder at all
//! (the privileged-state oracle); and the dataset statistics a policy is trained and run with.

use crate::models::encoder::{Cnn, CnnConfig, EncoderConfig, EncoderInput, ViTacT};
use crate::models::policy::Normalizer;
use crate::{PolicyError, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The DP baseline's image encoder: one CNN per view, its pooled features side by side, and the
/// normalised taxel readings appended when touch is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineConfig {
    pub views: usize,
    pub cnn: CnnConfig,
    /// Features per view.
    pub feature_dim: usize,
    /// Taxels of both pads appended to the features; 0 without touch.
    pub taxels: usize,
}

impl BaselineConfig {
    /// Sized for a 2-core CPU: the small CNN, 64 features a view.
    pub fn small(views: usize, taxels: usize) -> Self {
        Self { views, cnn: CnnConfig::small(), feature_dim: 64, taxels }
    }

    /// Diffusion Policy's baseline: a ResNet-18 per view, 512 features each.
    pub fn paper(views: usize, taxels: usize) -> Self {
        Self { views, cnn: CnnConfig::resnet18(), feature_dim: 512, taxels }
    }
}

/// How observations become the policy's per-step features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderSetup {
    /// A pre-trained ViTacT with frozen weights.
    Frozen(EncoderConfig),
    /// A pre-trained ViTacT trained further together with the policy.
    FineTuned(EncoderConfig),
    /// The DP baseline, trained end to end with the policy.
    Baseline(BaselineConfig),
    /// No images or touch: the policy sees only its per-frame state vector (robomimic's
    /// low-dimensional policies; with the object's pose in the state, a privileged upper bound).
    StateOnly,
}

impl EncoderSetup {
    /// Width of the features of one frame.
    pub fn feature_dim(&self) -> usize {
        match self {
            Self::Frozen(c) | Self::FineTuned(c) => c.latent_dim,
            Self::Baseline(c) => c.views * c.feature_dim + c.taxels,
            Self::StateOnly => 0,
        }
    }

    /// Whether the encoder reads the taxels.
    pub fn uses_tactile(&self) -> bool {
        match self {
            Self::Frozen(c) | Self::FineTuned(c) => c.tactile,
            Self::Baseline(c) => c.taxels > 0,
            Self::StateOnly => false,
        }
    }

    pub(crate) fn views(&self) -> usize {
        match self {
            Self::Frozen(c) | Self::FineTuned(c) => c.views,
            Self::Baseline(c) => c.views,
            Self::StateOnly => 0,
        }
    }
}

/// An encoder built from an [`EncoderSetup`].
#[derive(Debug, Clone)]
pub(crate) enum ObsEncoder {
    ViTacT(Box<ViTacT>),
    Baseline { cnns: Vec<Cnn>, taxels: usize },
    StateOnly,
}

impl ObsEncoder {
    pub(crate) fn new(setup: &EncoderSetup, vb: candle_nn::VarBuilder) -> Result<Self> {
        match setup {
            EncoderSetup::Frozen(c) | EncoderSetup::FineTuned(c) => Ok(Self::ViTacT(Box::new(ViTacT::new(c, vb)?))),
            EncoderSetup::Baseline(c) => Ok(Self::Baseline {
                cnns: (0..c.views)
                    .map(|v| Cnn::new(&c.cnn, c.feature_dim, vb.pp(format!("cnn{v}"))))
                    .collect::<Result<_>>()?,
                taxels: c.taxels,
            }),
            EncoderSetup::StateOnly => Ok(Self::StateOnly),
        }
    }

    /// Features [B, feature_dim] of a batch of frames; None for a state-only policy.
    pub(crate) fn forward(&self, input: Option<&EncoderInput>) -> Result<Option<Tensor>> {
        match (self, input) {
            (Self::StateOnly, _) => Ok(None),
            (_, None) => Err(PolicyError::Shape {
                name: "encoder input",
                got: vec![],
                expected: "camera images (the policy's encoder reads them)".into(),
            }),
            (Self::ViTacT(encoder), Some(input)) => encoder.forward(input).map(Some),
            (Self::Baseline { cnns, taxels }, Some(input)) => {
                let mut parts = (0..cnns.len())
                    .map(|v| cnns[v].forward(&input.images.narrow(1, v, 1)?.squeeze(1)?))
                    .collect::<Result<Vec<_>>>()?;
                if *taxels > 0 {
                    let tactile = input.tactile.as_ref().ok_or_else(|| PolicyError::Shape {
                        name: "tactile",
                        got: vec![],
                        expected: "a tactile tensor (the baseline uses touch)".into(),
                    })?;
                    parts.push(tactile.flatten_from(1)?);
                }
                Ok(Some(Tensor::cat(&parts, 1)?))
            }
        }
    }
}

/// Standardisation of a frozen encoder's latents (mean 0, std 1 per dimension over the training
/// frames), so that the policy's conditioning sees every dimension at one scale whatever the
/// pre-training left it at.
#[derive(Debug, Clone)]
pub struct LatentStandardiser {
    mean: Tensor,
    std: Tensor,
}

impl LatentStandardiser {
    /// The statistics of the rows `frames` of `latents` [N, d].
    pub(crate) fn fit(latents: &Tensor, frames: impl Iterator<Item = usize>) -> Result<Self> {
        let index: Vec<u32> = frames.map(|i| i as u32).collect();
        if index.len() < 2 {
            return Err(PolicyError::Config("standardising latents needs at least 2 training frames".into()));
        }
        let n = index.len();
        let rows = latents.index_select(&Tensor::from_vec(index, n, latents.device())?, 0)?;
        let mean = rows.mean_keepdim(0)?;
        let variance = rows.broadcast_sub(&mean)?.sqr()?.mean_keepdim(0)?;
        // A constant dimension stays at zero instead of blowing up.
        let std = variance.sqrt()?.maximum(1e-6)?;
        Ok(Self { mean, std })
    }

    pub(crate) fn apply(&self, latents: &Tensor) -> Result<Tensor> {
        Ok(latents.broadcast_sub(&self.mean)?.broadcast_div(&self.std)?)
    }

    pub(crate) fn tensors(&self) -> BTreeMap<String, Tensor> {
        BTreeMap::from([("mean".to_owned(), self.mean.clone()), ("std".to_owned(), self.std.clone())])
    }

    pub(crate) fn from_group(group: &BTreeMap<String, Tensor>) -> Option<Self> {
        Some(Self { mean: group.get("mean")?.clone(), std: group.get("std")?.clone() })
    }
}

/// Per-taxel standardisation from dataset statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TactileNorm {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl TactileNorm {
    /// `(raw - mean) / (std + 1e-3)`: the floor keeps taxels that never touch at zero.
    pub fn apply(&self, raw: &[f32]) -> Vec<f32> {
        raw.iter().zip(self.mean.iter().zip(&self.std)).map(|(v, (m, s))| (v - m) / (s + 1e-3)).collect()
    }
}

/// The dataset statistics a policy is trained and run with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyStats {
    pub action: Normalizer,
    pub proprio: Normalizer,
    pub tactile: TactileNorm,
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn latents_are_standardised_on_the_training_frames_and_constant_ones_stay_at_zero() -> Result<()> {
        // Three frames: two for training, one (far off) held out. Column 1 is constant.
        let latents = Tensor::new(&[[1.0f32, 5.0], [3.0, 5.0], [100.0, 5.0]], &Device::Cpu)?;
        let standardiser = LatentStandardiser::fit(&latents, [0, 1].into_iter())?;
        let out = standardiser.apply(&latents)?.to_vec2::<f32>()?;
        assert_eq!(out[0], vec![-1.0, 0.0]);
        assert_eq!(out[1], vec![1.0, 0.0]);
        assert_eq!(out[2], vec![98.0, 0.0], "held-out frames use the training statistics");
        let restored = LatentStandardiser::from_group(&standardiser.tensors()).expect("group");
        assert_eq!(restored.apply(&latents)?.to_vec2::<f32>()?, out);
        Ok(())
    }
}
