//! The diffusion policy: pi(a_t..a_{t+K-1} | x_{t-H+1}..x_t, u). Observation features (encoder
//! latents and proprioception over the last H steps) and the task label u condition a 1D U-Net
//! through FiLM; it is trained as a DDPM with epsilon prediction and sampled with DDIM. Actions and
//! proprioception are normalised to [-1, 1] from dataset statistics. An EMA of the weights is kept
//! and used for sampling, as in Diffusion Policy.

use crate::models::diffusion::{NoiseSchedule, ScheduleConfig};
use crate::models::unet::{ConditionalUnet1d, UnetConfig};
use crate::params::Params;
use crate::rng::Rng;
use crate::{PolicyError, Result};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Observation steps the policy sees (H).
    pub obs_horizon: usize,
    /// Actions predicted per chunk (K).
    pub action_horizon: usize,
    /// Actions of each chunk executed before predicting again (receding horizon).
    pub actions_executed: usize,
    /// Width of the per-step observation features (encoder latents and proprioception).
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Number of task labels u (one-hot).
    pub tasks: usize,
    pub unet_down_dims: Vec<usize>,
    pub kernel_size: usize,
    pub step_embed_dim: usize,
    pub schedule: ScheduleConfig,
    /// EMA warm-up as in Diffusion Policy: decay = 1 - (1 + step)^-power, capped at `ema_max`.
    pub ema_power: f64,
    pub ema_max: f64,
}

impl PolicyConfig {
    /// Sized for a 2-core CPU: H = 2, and Diffusion Policy's chunking, K = 16 predicted and 8
    /// executed (docs/training.md has the measurements behind it).
    pub fn small(obs_dim: usize, action_dim: usize) -> Self {
        Self {
            obs_horizon: 2,
            action_horizon: 16,
            actions_executed: 8,
            obs_dim,
            action_dim,
            tasks: 2,
            unet_down_dims: vec![32, 64, 128],
            kernel_size: 5,
            step_embed_dim: 32,
            schedule: ScheduleConfig::default(),
            ema_power: 0.75,
            ema_max: 0.9999,
        }
    }

    /// The paper's H = K = 16 with Diffusion Policy's U-Net widths.
    pub fn paper(obs_dim: usize, action_dim: usize) -> Self {
        Self {
            obs_horizon: 16,
            action_horizon: 16,
            actions_executed: 8,
            unet_down_dims: vec![256, 512, 1024],
            step_embed_dim: 128,
            ..Self::small(obs_dim, action_dim)
        }
    }

    pub fn unet(&self) -> UnetConfig {
        UnetConfig {
            action_dim: self.action_dim,
            cond_dim: self.obs_horizon * self.obs_dim + self.tasks,
            down_dims: self.unet_down_dims.clone(),
            kernel_size: self.kernel_size,
            step_embed_dim: self.step_embed_dim,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.obs_horizon == 0 || self.obs_dim == 0 || self.action_dim == 0 || self.tasks == 0 {
            return Err(PolicyError::Config("obs_horizon, obs_dim, action_dim and tasks must be positive".into()));
        }
        if self.actions_executed == 0 || self.actions_executed > self.action_horizon {
            return Err(PolicyError::Config(format!(
                "actions_executed {} must be in 1..={}",
                self.actions_executed, self.action_horizon
            )));
        }
        if !(0.0..=1.0).contains(&self.ema_max) || self.ema_power <= 0.0 {
            return Err(PolicyError::Config("ema_max must be in [0, 1] and ema_power positive".into()));
        }
        self.unet().check_horizon(self.action_horizon)?;
        NoiseSchedule::new(self.schedule).map(|_| ())
    }

    /// The EMA decay after `step` optimiser steps.
    pub fn ema_decay(&self, step: u64) -> f64 {
        (1.0 - (1.0 + step as f64).powf(-self.ema_power)).clamp(0.0, self.ema_max)
    }
}

/// Per-dimension min-max normalisation to [-1, 1]. A constant dimension maps to 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl Normalizer {
    /// Statistics of `rows` (each of the same length), refusing non-finite values.
    pub fn fit<'a>(rows: impl IntoIterator<Item = &'a [f32]>) -> Result<Self> {
        let mut min: Vec<f32> = Vec::new();
        let mut max: Vec<f32> = Vec::new();
        for row in rows {
            if min.is_empty() {
                min = row.to_vec();
                max = row.to_vec();
            }
            if row.len() != min.len() || row.iter().any(|v| !v.is_finite()) {
                return Err(PolicyError::Config("normaliser rows must be finite and of one length".into()));
            }
            for (i, &v) in row.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        if min.is_empty() {
            return Err(PolicyError::Config("cannot fit a normaliser on no data".into()));
        }
        Ok(Self { min, max })
    }

    fn scale_offset(&self) -> (Vec<f32>, Vec<f32>) {
        self.min
            .iter()
            .zip(&self.max)
            .map(|(&lo, &hi)| {
                let range = hi - lo;
                if range > 1e-6 { (2.0 / range, -1.0 - 2.0 * lo / range) } else { (0.0, 0.0) }
            })
            .unzip()
    }

    /// Maps raw values [..., dim] to [-1, 1].
    pub fn normalize(&self, xs: &Tensor) -> Result<Tensor> {
        let (scale, offset) = self.scale_offset();
        let n = scale.len();
        let scale = Tensor::from_vec(scale, n, xs.device())?;
        let offset = Tensor::from_vec(offset, n, xs.device())?;
        Ok(xs.broadcast_mul(&scale)?.broadcast_add(&offset)?)
    }

    /// Maps [-1, 1] back to raw values.
    pub fn denormalize(&self, xs: &Tensor) -> Result<Tensor> {
        let n = self.min.len();
        let half_range: Vec<f32> = self.min.iter().zip(&self.max).map(|(lo, hi)| (hi - lo) / 2.0).collect();
        let centre: Vec<f32> = self.min.iter().zip(&self.max).map(|(lo, hi)| (hi + lo) / 2.0).collect();
        let half_range = Tensor::from_vec(half_range, n, xs.device())?;
        let centre = Tensor::from_vec(centre, n, xs.device())?;
        Ok(xs.broadcast_mul(&half_range)?.broadcast_add(&centre)?)
    }
}

/// The policy's networks: the trained U-Net and its EMA copy.
#[derive(Debug)]
pub struct DiffusionPolicy {
    pub config: PolicyConfig,
    pub schedule: NoiseSchedule,
    pub params: Params,
    pub unet: ConditionalUnet1d,
    pub ema_params: Params,
    pub ema_unet: ConditionalUnet1d,
}

impl DiffusionPolicy {
    pub fn new(config: PolicyConfig, seed: u64, device: &Device) -> Result<Self> {
        config.validate()?;
        let params = Params::new(seed, device);
        let unet = ConditionalUnet1d::new(&config.unet(), params.var_builder())?;
        let ema_params = Params::new(seed, device);
        let ema_unet = ConditionalUnet1d::new(&config.unet(), ema_params.var_builder())?;
        ema_params.copy_from(&params)?;
        Ok(Self { schedule: NoiseSchedule::new(config.schedule)?, config, params, unet, ema_params, ema_unet })
    }

    /// The conditioning vector from observation features [B, H, obs_dim] and task labels.
    pub fn condition(&self, obs: &Tensor, tasks: &[usize]) -> Result<Tensor> {
        let c = &self.config;
        let b = obs.dim(0)?;
        if obs.dims() != [b, c.obs_horizon, c.obs_dim] || tasks.len() != b || tasks.iter().any(|&t| t >= c.tasks) {
            return Err(PolicyError::Shape {
                name: "observation features",
                got: obs.dims().to_vec(),
                expected: format!("[B, {}, {}] with B task labels below {}", c.obs_horizon, c.obs_dim, c.tasks),
            });
        }
        let mut one_hot = vec![0f32; b * c.tasks];
        for (row, &task) in tasks.iter().enumerate() {
            one_hot[row * c.tasks + task] = 1.0;
        }
        let one_hot = Tensor::from_vec(one_hot, (b, c.tasks), obs.device())?;
        Ok(Tensor::cat(&[obs.reshape((b, ()))?, one_hot], 1)?)
    }

    /// The DDPM training loss: MSE between the true and the predicted noise, at one uniformly
    /// drawn timestep per row. `actions` are normalised, [B, K, action_dim].
    pub fn loss(&self, cond: &Tensor, actions: &Tensor, rng: &mut Rng) -> Result<Tensor> {
        let (timesteps, noise) = self.draw_noise(actions.dims(), rng)?;
        self.loss_at(cond, actions, &timesteps, &noise)
    }

    /// A timestep per row and the noise of a batch of action chunks of shape `dims`.
    pub fn draw_noise(&self, dims: &[usize], rng: &mut Rng) -> Result<(Vec<usize>, Tensor)> {
        let b = dims.first().copied().unwrap_or(0);
        let timesteps: Vec<usize> = (0..b).map(|_| rng.below(self.config.schedule.train_steps)).collect();
        let noise = rng.normal_tensor(dims, 0.0, 1.0, self.params.device())?;
        Ok((timesteps, noise))
    }

    /// The DDPM loss at given timesteps and noise.
    pub fn loss_at(&self, cond: &Tensor, actions: &Tensor, timesteps: &[usize], noise: &Tensor) -> Result<Tensor> {
        let noisy = self.schedule.add_noise(actions, noise, timesteps)?;
        let predicted = self.unet.forward(&noisy, timesteps, cond)?;
        Ok((predicted - noise)?.sqr()?.mean_all()?)
    }

    /// Folds the trained weights into the EMA copy after optimiser step `step`.
    pub fn update_ema(&self, step: u64) -> Result<()> {
        self.ema_params.ema_update(&self.params, self.config.ema_decay(step))
    }

    /// Samples a normalised action chunk [B, K, action_dim] with DDIM from the EMA weights. The
    /// starting noise is `noise` when given (for deterministic tests), else drawn from `rng`.
    pub fn sample(&self, cond: &Tensor, noise: Option<Tensor>, rng: &mut Rng) -> Result<Tensor> {
        self.sample_with(&self.ema_unet, cond, noise, rng)
    }

    /// The EMA U-Net over its weights as plain tensors: it follows every EMA update but records no
    /// graph, so its convolutions take the direct kernel rather than keeping patches for a
    /// backward that never comes. Its values match [`Self::ema_unet`]'s up to rounding.
    pub fn ema_unet_without_graph(&self) -> Result<ConditionalUnet1d> {
        ConditionalUnet1d::new(&self.config.unet(), self.ema_params.read_only()?)
    }

    /// [`Self::sample`] through `unet` (the EMA U-Net or [`Self::ema_unet_without_graph`]).
    pub fn sample_with(
        &self,
        unet: &ConditionalUnet1d,
        cond: &Tensor,
        noise: Option<Tensor>,
        rng: &mut Rng,
    ) -> Result<Tensor> {
        let b = cond.dim(0)?;
        let shape = (b, self.config.action_horizon, self.config.action_dim);
        let mut x = match noise {
            Some(noise) => noise,
            None => rng.normal_tensor(shape, 0.0, 1.0, cond.device())?,
        };
        for t in self.schedule.inference_timesteps() {
            let eps = unet.forward(&x, &vec![t; b], cond)?;
            x = self.schedule.ddim_step(&x, &eps, t)?;
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn normalizer_maps_the_range_to_minus_one_one_and_back() {
        let rows: Vec<Vec<f32>> = vec![vec![0.0, 10.0, 5.0], vec![2.0, 20.0, 5.0], vec![1.0, 15.0, 5.0]];
        let norm = Normalizer::fit(rows.iter().map(Vec::as_slice)).expect("fit");
        let x = Tensor::new(&[[0.0f32, 20.0, 5.0], [1.0, 15.0, 5.0]], &Device::Cpu).expect("x");
        let n = norm.normalize(&x).expect("normalize").to_vec2::<f32>().expect("vec");
        assert_eq!(n, vec![vec![-1.0, 1.0, 0.0], vec![0.0, 0.0, 0.0]]);
        let back = norm.denormalize(&Tensor::new(&[[-1.0f32, 1.0, 0.0]], &Device::Cpu).expect("t")).expect("d");
        assert_eq!(back.to_vec2::<f32>().expect("vec"), vec![vec![0.0, 20.0, 5.0]]);
        assert!(Normalizer::fit([[f32::NAN].as_slice()]).is_err());
    }

    #[test]
    fn ema_decay_warms_up_and_caps() {
        let config = PolicyConfig::small(4, 2);
        assert_eq!(config.ema_decay(0), 0.0);
        assert!((config.ema_decay(15) - (1.0 - 16f64.powf(-0.75))).abs() < 1e-12);
        assert_eq!(config.ema_decay(u64::MAX / 2), 0.9999);
        assert!(PolicyConfig { actions_executed: 17, ..config.clone() }.validate().is_err());
        assert!(PolicyConfig { action_horizon: 6, ..config }.validate().is_err(), "6 does not halve twice");
    }

    #[test]
    fn the_ema_unet_without_graph_samples_what_the_ema_unet_does_and_follows_its_updates() -> Result<()> {
        let dev = Device::Cpu;
        let config = PolicyConfig::small(4, 2);
        let policy = DiffusionPolicy::new(config.clone(), 3, &dev)?;
        let view = policy.ema_unet_without_graph()?;
        let mut rng = Rng::new(5);
        let cond = policy.condition(&rng.normal_tensor((3, config.obs_horizon, 4), 0.0, 1.0, &dev)?, &[0, 0, 0])?;
        let noise = rng.normal_tensor((3, config.action_horizon, 2), 0.0, 1.0, &dev)?;
        let worst =
            |a: &Tensor, b: &Tensor| -> Result<f32> { Ok((a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?) };
        let sample = |unet: &ConditionalUnet1d| policy.sample_with(unet, &cond, Some(noise.clone()), &mut Rng::new(0));
        let (tracked, plain) = (sample(&policy.ema_unet)?, sample(&view)?);
        assert!(!plain.track_op(), "the view recorded a graph");
        assert!(worst(&tracked, &plain)? < 1e-4, "the view samples other actions");
        // Move the trained weights and fold them in: the view reads the updated EMA weights.
        let moved: BTreeMap<String, Tensor> =
            policy.params.tensors()?.into_iter().map(|(n, t)| Ok((n, (t + 0.05)?))).collect::<Result<_>>()?;
        policy.params.load_tensors(&moved)?;
        policy.update_ema(1000)?;
        let (tracked_after, plain_after) = (sample(&policy.ema_unet)?, sample(&view)?);
        assert!(worst(&plain, &plain_after)? > 1e-3, "the view did not follow the EMA update");
        assert!(worst(&tracked_after, &plain_after)? < 1e-4);
        Ok(())
    }
}
