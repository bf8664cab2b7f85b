//! Held-out scoring of a policy while it trains, and the rule that ends training: validation
//! episodes (never trained on) scored every few hundred steps with the EMA weights, and a plateau
//! of their open-loop action error.

use crate::models::policy::{DiffusionPolicy, Normalizer};
use crate::models::unet::ConditionalUnet1d;
use crate::rng::Rng;
use crate::training::policy::window_frames;
use crate::{PolicyError, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// When and how a policy is validated, and when it stops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidationConfig {
    /// Optimiser steps between validations.
    pub every: u64,
    /// Windows of the validation episodes scored each time, spread evenly over their frames.
    pub windows: usize,
    /// Validations in a row without a new best action error after which training stops; 0 trains
    /// the whole budget.
    pub patience: u64,
    /// Relative drop below the best action error that counts as a new best.
    pub min_improvement: f64,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self { every: 250, windows: 128, patience: 0, min_improvement: 0.02 }
    }
}

impl ValidationConfig {
    pub fn validate(&self) -> Result<()> {
        if self.every == 0 || self.windows == 0 {
            return Err(PolicyError::Config("validation `every` and `windows` must be positive".into()));
        }
        if !(0.0..1.0).contains(&self.min_improvement) {
            return Err(PolicyError::Config(format!(
                "validation min_improvement {} must be in [0, 1)",
                self.min_improvement
            )));
        }
        Ok(())
    }
}

/// A plateau of a falling metric: stops once `patience` values in a row failed to beat the best by
/// the relative margin `min_improvement`.
#[derive(Debug, Clone, PartialEq)]
pub struct Plateau {
    patience: u64,
    min_improvement: f64,
    best: f64,
    since_best: u64,
}

impl Plateau {
    pub fn new(patience: u64, min_improvement: f64) -> Self {
        Self { patience, min_improvement, best: f64::INFINITY, since_best: 0 }
    }

    /// Takes the next value; returns whether training should stop now.
    pub fn observe(&mut self, value: f64) -> bool {
        if value < self.best * (1.0 - self.min_improvement) {
            self.best = value;
            self.since_best = 0;
        } else {
            self.best = self.best.min(value);
            self.since_best += 1;
        }
        self.reached()
    }

    /// Whether the plateau has been reached (never with a patience of 0).
    pub fn reached(&self) -> bool {
        self.patience > 0 && self.since_best >= self.patience
    }

    pub fn best(&self) -> f64 {
        self.best
    }
}

/// What one validation measured, with the EMA weights on the held-out windows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidationScores {
    /// The DDPM loss at fixed timesteps and noise.
    pub loss: f64,
    /// Mean squared error of the executed actions of DDIM-sampled chunks, in normalised units
    /// ([-1, 1] per dimension): the metric of the plateau rule.
    pub action_mse: f64,
    /// Mean distance between sampled and demonstrated positions (x, y, z), in millimetres.
    pub position_mm: f64,
    /// Mean absolute yaw difference, in radians.
    pub yaw_rad: f64,
    /// Mean absolute gripper-closure difference (closure in [0, 1]).
    pub gripper: f64,
}

/// The fixed windows of the validation episodes and the fixed noise they are scored with, so that
/// successive validations differ only by the weights.
#[derive(Debug)]
pub struct ValidationSet {
    /// Per window, the observation frames (t-H+1..t) and the action frames (t..t+K-1).
    pub obs_frames: Vec<usize>,
    pub action_frames: Vec<usize>,
    pub tasks: Vec<usize>,
    timesteps: Vec<usize>,
    loss_noise: Tensor,
    sample_noise: Tensor,
}

impl ValidationSet {
    /// Up to `windows` windows spread evenly over the frames of `episodes` (`(first frame,
    /// length)`), whose task labels are `tasks`; `None` when there are no validation episodes.
    pub fn new(
        episodes: &[(usize, usize)],
        tasks: &[usize],
        policy: &DiffusionPolicy,
        windows: usize,
        rng: &mut Rng,
    ) -> Result<Option<Self>> {
        let frames: usize = episodes.iter().map(|e| e.1).sum();
        if frames == 0 {
            return Ok(None);
        }
        let c = &policy.config;
        let (h, k) = (c.obs_horizon, c.action_horizon);
        let count = windows.min(frames);
        let (mut obs_frames, mut action_frames, mut window_tasks) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..count {
            // Frame `at` of all validation frames, as (episode, t): `at < frames` keeps it in range.
            let (mut at, mut episode) = (i * frames / count, 0);
            while at >= episodes[episode].1 {
                at -= episodes[episode].1;
                episode += 1;
            }
            let (start, len) = episodes[episode];
            let (obs, actions) = window_frames(start, len, at, h, k);
            obs_frames.extend(obs);
            action_frames.extend(actions);
            window_tasks.push(tasks.get(episode).copied().unwrap_or(0));
        }
        let device = policy.params.device();
        let shape = (count, k, c.action_dim);
        Ok(Some(Self {
            obs_frames,
            action_frames,
            tasks: window_tasks,
            timesteps: (0..count).map(|_| rng.below(c.schedule.train_steps)).collect(),
            loss_noise: rng.normal_tensor(shape, 0.0, 1.0, device)?,
            sample_noise: rng.normal_tensor(shape, 0.0, 1.0, device)?,
        }))
    }

    /// Scores the policy's EMA weights given the windows' conditioning `cond` [W, cond_dim] and
    /// their demonstrated action chunks, `actions` normalised [W, K, A] and `raw` in raw units
    /// (the action vector is `[x, y, z, yaw, gripper]`, as targets or as deltas).
    pub fn score(
        &self,
        policy: &DiffusionPolicy,
        unet: &ConditionalUnet1d,
        cond: &Tensor,
        actions: &Tensor,
        raw: &[Vec<f32>],
        norm: &Normalizer,
    ) -> Result<ValidationScores> {
        let noisy = policy.schedule.add_noise(actions, &self.loss_noise, &self.timesteps)?;
        let predicted = unet.forward(&noisy, &self.timesteps, cond)?;
        let loss = f64::from((predicted - &self.loss_noise)?.sqr()?.mean_all()?.to_scalar::<f32>()?);
        let executed = policy.config.actions_executed;
        let sampled = policy
            .sample_with(unet, cond, Some(self.sample_noise.clone()), &mut Rng::new(0))?
            .narrow(1, 0, executed)?;
        let action_mse =
            f64::from((&sampled - actions.narrow(1, 0, executed)?)?.sqr()?.mean_all()?.to_scalar::<f32>()?);
        let sampled = norm.denormalize(&sampled)?.to_vec3::<f32>()?;
        let k = policy.config.action_horizon;
        let (mut position, mut yaw, mut gripper, mut n) = (0.0, 0.0, 0.0, 0.0);
        for (w, chunk) in sampled.iter().enumerate() {
            for (j, got) in chunk.iter().enumerate() {
                let want = &raw[self.action_frames[w * k + j]];
                if got.len() < 5 || want.len() < 5 {
                    return Err(PolicyError::Config("validation expects [x, y, z, yaw, gripper] actions".into()));
                }
                let d = |i: usize| f64::from(got[i] - want[i]);
                position += (d(0).powi(2) + d(1).powi(2) + d(2).powi(2)).sqrt() * 1000.0;
                yaw += d(3).abs();
                gripper += d(4).abs();
                n += 1.0;
            }
        }
        Ok(ValidationScores { loss, action_mse, position_mm: position / n, yaw_rad: yaw / n, gripper: gripper / n })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plateau_stops_after_its_patience_and_not_before() {
        let mut plateau = Plateau::new(3, 0.05);
        // Falling by more than 5% each time: never a plateau.
        for v in [1.0, 0.8, 0.6, 0.5, 0.45, 0.42] {
            assert!(!plateau.observe(v), "{v} still improves");
        }
        // Within 5% of the best twice, then a real improvement resets the count.
        assert!(!plateau.observe(0.41));
        assert!(!plateau.observe(0.43));
        assert!(!plateau.observe(0.30));
        assert!(!plateau.observe(0.30));
        assert!(!plateau.observe(0.29));
        assert!(plateau.observe(0.31), "three validations without a 5% gain");
        assert!((plateau.best() - 0.29).abs() < 1e-12);
        let mut never = Plateau::new(0, 0.05);
        assert!((0..100).all(|_| !never.observe(1.0)), "patience 0 trains the whole budget");
    }
}
