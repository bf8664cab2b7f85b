//! The 1D conditional U-Net of Diffusion Policy (Chi et al.): residual Conv1d blocks over the
//! action horizon, FiLM-conditioned on the diffusion step and the observation features.

use crate::nn::{Conv1d, GroupNorm, Linear, groups_for, linear, mish};
use crate::{PolicyError, Result};
use candle_core::{D, Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnetConfig {
    /// Action dimension (input and output channels).
    pub action_dim: usize,
    /// Width of the conditioning vector (observation features and task label).
    pub cond_dim: usize,
    /// Channels of each level; the horizon is halved between levels.
    pub down_dims: Vec<usize>,
    pub kernel_size: usize,
    /// Width of the sinusoidal diffusion-step embedding.
    pub step_embed_dim: usize,
}

impl UnetConfig {
    /// Sized for a 2-core CPU.
    pub fn small(action_dim: usize, cond_dim: usize) -> Self {
        Self { action_dim, cond_dim, down_dims: vec![64, 128, 256], kernel_size: 5, step_embed_dim: 64 }
    }

    /// Diffusion Policy's default widths.
    pub fn paper(action_dim: usize, cond_dim: usize) -> Self {
        Self { action_dim, cond_dim, down_dims: vec![256, 512, 1024], kernel_size: 5, step_embed_dim: 128 }
    }

    /// The horizon must halve cleanly at every level.
    pub fn check_horizon(&self, horizon: usize) -> Result<()> {
        let factor = 1 << (self.down_dims.len().saturating_sub(1));
        if horizon == 0 || !horizon.is_multiple_of(factor) {
            return Err(PolicyError::Config(format!(
                "the action horizon {horizon} must be a positive multiple of {factor}"
            )));
        }
        Ok(())
    }
}

/// Conv1d - GroupNorm - Mish.
#[derive(Debug, Clone)]
struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl ConvBlock {
    fn new(input: usize, output: usize, kernel: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv: Conv1d::new(input, output, kernel, kernel / 2, 1, vb.pp("conv"))?,
            norm: GroupNorm::new(groups_for(output), output, 1e-5, vb.pp("norm"))?,
        })
    }

    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        Ok(mish(&self.norm.forward(&self.conv.forward(xs)?)?)?)
    }
}

/// Two conv blocks with FiLM (per-channel scale and bias from the condition) between them.
#[derive(Debug, Clone)]
struct ResidualBlock {
    block1: ConvBlock,
    block2: ConvBlock,
    film: Linear,
    skip: Option<Conv1d>,
    channels: usize,
}

impl ResidualBlock {
    fn new(input: usize, output: usize, cond: usize, kernel: usize, vb: VarBuilder) -> Result<Self> {
        let skip = (input != output).then(|| Conv1d::new(input, output, 1, 0, 1, vb.pp("skip"))).transpose()?;
        Ok(Self {
            block1: ConvBlock::new(input, output, kernel, vb.pp("block1"))?,
            block2: ConvBlock::new(output, output, kernel, vb.pp("block2"))?,
            film: linear(cond, 2 * output, vb.pp("film"))?,
            skip,
            channels: output,
        })
    }

    /// `cond` is the condition after Mish.
    fn forward(&self, xs: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let h = self.block1.forward(xs)?;
        let film = self.film.forward(cond)?.unsqueeze(D::Minus1)?;
        let scale = film.narrow(1, 0, self.channels)?;
        let bias = film.narrow(1, self.channels, self.channels)?;
        let h = self.block2.forward(&h.broadcast_mul(&scale)?.broadcast_add(&bias)?)?;
        let skip = match &self.skip {
            Some(conv) => conv.forward(xs)?,
            None => xs.clone(),
        };
        Ok((h + skip)?)
    }
}

#[derive(Debug, Clone)]
struct Level {
    res1: ResidualBlock,
    res2: ResidualBlock,
    /// Down: a stride-2 convolution. Up: nearest-neighbour upsampling then a convolution (candle
    /// has no CPU backward for conv_transpose1d).
    resample: Option<Conv1d>,
}

#[derive(Debug, Clone)]
pub struct ConditionalUnet1d {
    config: UnetConfig,
    step_mlp1: Linear,
    step_mlp2: Linear,
    down: Vec<Level>,
    mid: [ResidualBlock; 2],
    up: Vec<Level>,
    final_block: ConvBlock,
    final_conv: Conv1d,
}

/// Sinusoidal embedding of diffusion timesteps, [B] -> [B, dim].
pub fn timestep_embedding(timesteps: &[usize], dim: usize, device: &candle_core::Device) -> Result<Tensor> {
    let half = dim / 2;
    let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
    let mut values = Vec::with_capacity(timesteps.len() * dim);
    for &t in timesteps {
        let freqs = (0..half).map(|i| t as f64 * (-(i as f64) * scale).exp());
        values.extend(freqs.clone().map(|x| x.sin() as f32));
        values.extend(freqs.map(|x| x.cos() as f32));
        values.extend(std::iter::repeat_n(0.0, dim - 2 * half));
    }
    Ok(Tensor::from_vec(values, (timesteps.len(), dim), device)?)
}

impl ConditionalUnet1d {
    pub fn new(config: &UnetConfig, vb: VarBuilder) -> Result<Self> {
        if config.down_dims.is_empty() || config.kernel_size.is_multiple_of(2) {
            return Err(PolicyError::Config("the U-Net needs levels and an odd kernel".into()));
        }
        let k = config.kernel_size;
        let s = config.step_embed_dim;
        let cond = s + config.cond_dim;
        let dims: Vec<usize> = std::iter::once(config.action_dim).chain(config.down_dims.iter().copied()).collect();
        let pairs: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let levels = pairs.len();
        let resample_conv = |c: usize, stride: usize, vb: VarBuilder| Conv1d::new(c, c, 3, 1, stride, vb);
        let mut down = Vec::new();
        for (i, &(input, output)) in pairs.iter().enumerate() {
            let vb = vb.pp(format!("down{i}"));
            down.push(Level {
                res1: ResidualBlock::new(input, output, cond, k, vb.pp("res1"))?,
                res2: ResidualBlock::new(output, output, cond, k, vb.pp("res2"))?,
                resample: (i + 1 < levels).then(|| resample_conv(output, 2, vb.pp("downsample"))).transpose()?,
            });
        }
        let last = dims[levels];
        let mid = [
            ResidualBlock::new(last, last, cond, k, vb.pp("mid0"))?,
            ResidualBlock::new(last, last, cond, k, vb.pp("mid1"))?,
        ];
        let mut up = Vec::new();
        for (i, &(input, output)) in pairs.iter().skip(1).rev().enumerate() {
            let vb = vb.pp(format!("up{i}"));
            up.push(Level {
                res1: ResidualBlock::new(output * 2, input, cond, k, vb.pp("res1"))?,
                res2: ResidualBlock::new(input, input, cond, k, vb.pp("res2"))?,
                resample: Some(resample_conv(input, 1, vb.pp("upsample"))?),
            });
        }
        let first = dims[1];
        Ok(Self {
            config: config.clone(),
            step_mlp1: linear(s, 4 * s, vb.pp("step_mlp1"))?,
            step_mlp2: linear(4 * s, s, vb.pp("step_mlp2"))?,
            down,
            mid,
            up,
            final_block: ConvBlock::new(first, first, k, vb.pp("final_block"))?,
            final_conv: Conv1d::new(first, config.action_dim, 1, 0, 1, vb.pp("final_conv"))?,
        })
    }

    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// Predicted noise for `sample` [B, horizon, action_dim] at diffusion `timesteps` (one per
    /// row), conditioned on `cond` [B, cond_dim].
    pub fn forward(&self, sample: &Tensor, timesteps: &[usize], cond: &Tensor) -> Result<Tensor> {
        let (b, horizon, action_dim) = sample.dims3()?;
        if action_dim != self.config.action_dim || cond.dims() != [b, self.config.cond_dim] || timesteps.len() != b {
            return Err(PolicyError::Shape {
                name: "diffusion input",
                got: sample.dims().to_vec(),
                expected: format!(
                    "[B, H, {}] with cond [B, {}] and B timesteps",
                    self.config.action_dim, self.config.cond_dim
                ),
            });
        }
        self.config.check_horizon(horizon)?;
        let step = timestep_embedding(timesteps, self.config.step_embed_dim, sample.device())?;
        let step = self.step_mlp2.forward(&mish(&self.step_mlp1.forward(&step)?)?)?;
        // Every FiLM layer reads Mish(condition) (Diffusion Policy's cond_encoder); computed once.
        let cond = mish(&Tensor::cat(&[step, cond.clone()], 1)?)?;

        let mut x = sample.transpose(1, 2)?.contiguous()?;
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.res2.forward(&level.res1.forward(&x, &cond)?, &cond)?;
            skips.push(x.clone());
            if let Some(conv) = &level.resample {
                x = conv.forward(&x)?;
            }
        }
        for block in &self.mid {
            x = block.forward(&x, &cond)?;
        }
        for level in &self.up {
            let skip = skips.pop().ok_or_else(|| PolicyError::Config("U-Net skip connections out of step".into()))?;
            x = Tensor::cat(&[x, skip], 1)?;
            x = level.res2.forward(&level.res1.forward(&x, &cond)?, &cond)?;
            if let Some(conv) = &level.resample {
                let (b, c, l) = x.dims3()?;
                let doubled = x.unsqueeze(D::Minus1)?.broadcast_as((b, c, l, 2))?.reshape((b, c, 2 * l))?;
                x = conv.forward(&doubled)?;
            }
        }
        let x = self.final_conv.forward(&self.final_block.forward(&x)?)?;
        Ok(x.transpose(1, 2)?.contiguous()?)
    }
}
