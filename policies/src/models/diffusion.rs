//! The DDPM noise schedule (squaredcos_cap_v2, epsilon prediction) and the DDIM sampler, as in
//! Diffusion Policy's use of `diffusers` (`set_alpha_to_one`, `clip_sample`, "leading" timesteps).

use crate::{PolicyError, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScheduleConfig {
    /// DDPM training timesteps.
    pub train_steps: usize,
    /// DDIM steps at inference.
    pub inference_steps: usize,
    /// Clip the predicted clean sample to [-1, 1] (actions are normalised to that range).
    pub clip_sample: bool,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self { train_steps: 100, inference_steps: 10, clip_sample: true }
    }
}

/// Cumulative signal levels of the schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    config: ScheduleConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

/// The squaredcos_cap_v2 signal level at fraction `t` of the way (Nichol & Dhariwal, 2021).
fn alpha_bar(t: f64) -> f64 {
    ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2)
}

impl NoiseSchedule {
    pub fn new(config: ScheduleConfig) -> Result<Self> {
        let n = config.train_steps;
        if n == 0 || config.inference_steps == 0 || config.inference_steps > n {
            return Err(PolicyError::Config(format!(
                "need 0 < inference_steps ({}) <= train_steps ({n})",
                config.inference_steps
            )));
        }
        let betas: Vec<f64> = (0..n)
            .map(|i| (1.0 - alpha_bar((i + 1) as f64 / n as f64) / alpha_bar(i as f64 / n as f64)).min(0.999))
            .collect();
        let alphas_cumprod = betas
            .iter()
            .scan(1.0, |acc, beta| {
                *acc *= 1.0 - beta;
                Some(*acc)
            })
            .collect();
        Ok(Self { config, betas, alphas_cumprod })
    }

    pub fn config(&self) -> &ScheduleConfig {
        &self.config
    }

    pub fn betas(&self) -> &[f64] {
        &self.betas
    }

    pub fn alphas_cumprod(&self) -> &[f64] {
        &self.alphas_cumprod
    }

    /// q(x_t | x_0): sqrt(ab_t) x0 + sqrt(1 - ab_t) noise, with one timestep per batch row.
    /// `x0` and `noise` are [B, ...].
    pub fn add_noise(&self, x0: &Tensor, noise: &Tensor, timesteps: &[usize]) -> Result<Tensor> {
        let b = x0.dim(0)?;
        if timesteps.len() != b || timesteps.iter().any(|&t| t >= self.config.train_steps) {
            return Err(PolicyError::Config(format!(
                "{} timesteps for a batch of {b}, each below {}",
                timesteps.len(),
                self.config.train_steps
            )));
        }
        let mut shape = vec![1; x0.rank()];
        shape[0] = b;
        let signal: Vec<f32> = timesteps.iter().map(|&t| self.alphas_cumprod[t].sqrt() as f32).collect();
        let noise_level: Vec<f32> = timesteps.iter().map(|&t| (1.0 - self.alphas_cumprod[t]).sqrt() as f32).collect();
        let signal = Tensor::from_vec(signal, shape.as_slice(), x0.device())?;
        let noise_level = Tensor::from_vec(noise_level, shape.as_slice(), x0.device())?;
        Ok((x0.broadcast_mul(&signal)? + noise.broadcast_mul(&noise_level)?)?)
    }

    /// The DDIM timesteps, from noisiest to cleanest ("leading" spacing: 90, 80, ..., 0 for 10 of 100).
    pub fn inference_timesteps(&self) -> Vec<usize> {
        let ratio = self.config.train_steps / self.config.inference_steps;
        (0..self.config.inference_steps).rev().map(|i| i * ratio).collect()
    }

    /// One deterministic DDIM step (eta = 0) from `sample` at `t`, given the predicted noise.
    pub fn ddim_step(&self, sample: &Tensor, predicted_noise: &Tensor, t: usize) -> Result<Tensor> {
        let ratio = self.config.train_steps / self.config.inference_steps;
        let ab_t = self.alphas_cumprod[t];
        // set_alpha_to_one: the step past t = 0 lands on the clean sample.
        let ab_prev = t.checked_sub(ratio).map_or(1.0, |prev| self.alphas_cumprod[prev]);
        let mut x0 = ((sample - (predicted_noise * (1.0 - ab_t).sqrt())?)? / ab_t.sqrt())?;
        if self.config.clip_sample {
            x0 = x0.clamp(-1.0f32, 1.0f32)?;
        }
        let eps = if self.config.clip_sample {
            // Recompute the noise that is consistent with the clipped x0, as diffusers does.
            ((sample - (&x0 * ab_t.sqrt())?)? / (1.0 - ab_t).sqrt())?
        } else {
            predicted_noise.clone()
        };
        Ok(((x0 * ab_prev.sqrt())? + (eps * (1.0 - ab_prev).sqrt())?)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn schedule_matches_its_closed_form() {
        let schedule = NoiseSchedule::new(ScheduleConfig::default()).expect("schedule");
        let ab = schedule.alphas_cumprod();
        assert_eq!(ab.len(), 100);
        for (i, &value) in ab.iter().enumerate().take(99) {
            let closed = alpha_bar((i + 1) as f64 / 100.0) / alpha_bar(0.0);
            assert!((value - closed).abs() < 1e-9, "step {i}: {value} vs {closed}");
        }
        assert!((schedule.betas()[99] - 0.999).abs() < 1e-12, "the last beta is capped");
        assert!(ab.windows(2).all(|w| w[1] < w[0]));
        assert_eq!(schedule.inference_timesteps(), vec![90, 80, 70, 60, 50, 40, 30, 20, 10, 0]);
    }

    #[test]
    fn add_noise_interpolates_signal_and_noise() {
        let schedule = NoiseSchedule::new(ScheduleConfig::default()).expect("schedule");
        let x0 = Tensor::ones((2, 3), candle_core::DType::F32, &Device::Cpu).expect("x0");
        let noise = x0.zeros_like().expect("zeros");
        let noisy = schedule.add_noise(&x0, &noise, &[0, 50]).expect("noise").to_vec2::<f32>().expect("vec");
        assert!((f64::from(noisy[0][0]) - schedule.alphas_cumprod()[0].sqrt()).abs() < 1e-6);
        assert!((f64::from(noisy[1][2]) - schedule.alphas_cumprod()[50].sqrt()).abs() < 1e-6);
        assert!(schedule.add_noise(&x0, &noise, &[0, 100]).is_err());
    }

    #[test]
    fn ddim_with_the_true_noise_recovers_the_clean_sample() {
        let schedule =
            NoiseSchedule::new(ScheduleConfig { clip_sample: false, ..ScheduleConfig::default() }).expect("schedule");
        let x0 = Tensor::new(&[[0.3f32, -0.7]], &Device::Cpu).expect("x0");
        let noise = Tensor::new(&[[1.1f32, 0.4]], &Device::Cpu).expect("noise");
        let mut sample = schedule.add_noise(&x0, &noise, &[90]).expect("noisy");
        for t in schedule.inference_timesteps() {
            sample = schedule.ddim_step(&sample, &noise, t).expect("step");
        }
        let out = sample.to_vec2::<f32>().expect("vec");
        assert!((out[0][0] - 0.3).abs() < 1e-4 && (out[0][1] + 0.7).abs() < 1e-4, "{out:?}");
    }
}
