//! AdamW whose state (step and moments) can be saved and restored, so that a resumed run continues
//! bit for bit. Update rule as in PyTorch's `torch.optim.AdamW` (decoupled weight decay).

use crate::params::Params;
use crate::{PolicyError, Result};
use candle_core::backprop::GradStore;
use candle_core::{Shape, Tensor};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Gradients are rescaled so that their global L2 norm is at most this; `None` disables it.
    pub max_grad_norm: Option<f64>,
}

impl Default for AdamWConfig {
    /// Diffusion Policy's optimiser: lr 1e-4, betas (0.95, 0.999), weight decay 1e-6.
    fn default() -> Self {
        Self { lr: 1e-4, beta1: 0.95, beta2: 0.999, eps: 1e-8, weight_decay: 1e-6, max_grad_norm: Some(1.0) }
    }
}

/// First and second moments of one parameter, packed into one vector: m, then v.
#[derive(Debug, Clone)]
struct Moments(Tensor);

#[derive(Debug)]
pub struct AdamW {
    config: AdamWConfig,
    params: Params,
    step: u64,
    moments: BTreeMap<String, Moments>,
    /// Parameters whose names start with the prefix learn at the scaled rate (a pre-trained
    /// encoder fine-tuned more gently than the head on it).
    scaled: Option<(String, f64)>,
}

/// What one optimiser step saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Global L2 norm of the gradients before clipping.
    pub grad_norm: f64,
}

impl AdamW {
    pub fn new(params: Params, config: AdamWConfig) -> Self {
        Self { config, params, step: 0, moments: BTreeMap::new(), scaled: None }
    }

    /// The parameters named `prefix...` step at `scale` times the rate, their weight decay with it.
    pub fn with_scaled_lr(self, prefix: &str, scale: f64) -> Self {
        Self { scaled: Some((prefix.to_owned(), scale)), ..self }
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn config(&self) -> &AdamWConfig {
        &self.config
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// Applies one update from `grads`. Non-finite gradients are refused before any weight moves.
    pub fn step(&mut self, grads: &GradStore) -> Result<StepStats> {
        let vars = self.params.vars()?;
        let with_grads: Vec<_> = vars.iter().filter_map(|(name, var)| Some((name, var, grads.get(var)?))).collect();
        // Each variable on its own thread and the norm summed in order: the same values on any
        // number of threads.
        let squares = with_grads
            .par_iter()
            .map(|(_, _, grad)| kernels::sum_of_squares(grad))
            .collect::<candle_core::Result<Vec<f64>>>()?;
        let grad_norm = squares.iter().sum::<f64>().sqrt();
        if !grad_norm.is_finite() {
            let culprit = with_grads
                .iter()
                .zip(&squares)
                .find(|(_, s)| !s.is_finite())
                .map_or_else(|| "a gradient".to_owned(), |((name, _, _), _)| format!("the gradient of `{name}`"));
            return Err(PolicyError::NonFinite { step: self.step, what: culprit });
        }
        let scale = match self.config.max_grad_norm {
            Some(max) if grad_norm > max => max / grad_norm,
            _ => 1.0,
        };
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let (bias1, bias2) = (1.0 - c.beta1.powi(t), 1.0 - c.beta2.powi(t));
        let update = |lr: f64| kernels::AdamWUpdate {
            scale: scale as f32,
            lr: lr as f32,
            beta1: c.beta1 as f32,
            beta2: c.beta2 as f32,
            eps: c.eps as f32,
            decay: (1.0 - lr * c.weight_decay) as f32,
            inv_bias1: (1.0 / bias1) as f32,
            inv_bias2: (1.0 / bias2) as f32,
        };
        let (full, scaled) = (update(c.lr), self.scaled.as_ref().map(|(prefix, s)| (prefix, update(c.lr * s))));
        let moments = &self.moments;
        let updated = with_grads
            .par_iter()
            .map(|(name, var, grad)| -> Result<(String, Moments)> {
                let n = var.elem_count();
                let moments = match moments.get(*name) {
                    Some(Moments(m)) => m.clone(),
                    None => Tensor::zeros(2 * n, candle_core::DType::F32, var.device())?,
                };
                // Not tracked: the moments do not chain every step's graph onto the next.
                let update = match &scaled {
                    Some((prefix, scaled)) if name.starts_with(prefix.as_str()) => scaled,
                    _ => &full,
                };
                let packed = update.apply(var.as_tensor(), grad, &moments)?;
                var.set(&packed.narrow(0, 0, n)?.reshape(var.shape())?)?;
                Ok(((*name).clone(), Moments(packed.narrow(0, n, 2 * n)?)))
            })
            .collect::<Result<Vec<_>>>()?;
        self.moments.extend(updated);
        Ok(StepStats { grad_norm })
    }

    /// The moments as named tensors (`m.<param>`, `v.<param>`), for checkpoints.
    pub fn state_tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        let shapes: BTreeMap<String, Shape> =
            self.params.vars()?.into_iter().map(|(name, var)| (name, var.shape().clone())).collect();
        let mut tensors = BTreeMap::new();
        for (name, Moments(packed)) in &self.moments {
            let shape = shapes.get(name).ok_or_else(|| PolicyError::Config(format!("no parameter `{name}`")))?;
            let n = shape.elem_count();
            tensors.insert(format!("m.{name}"), packed.narrow(0, 0, n)?.reshape(shape)?);
            tensors.insert(format!("v.{name}"), packed.narrow(0, n, n)?.reshape(shape)?);
        }
        Ok(tensors)
    }

    /// Restores the step count and moments saved by [`AdamW::state_tensors`].
    pub fn load_state(&mut self, step: u64, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        let known: BTreeMap<String, Vec<usize>> =
            self.params.vars()?.into_iter().map(|(name, var)| (name, var.dims().to_vec())).collect();
        let mut moments = BTreeMap::new();
        for (key, m) in tensors {
            let Some(name) = key.strip_prefix("m.") else {
                continue;
            };
            let v = tensors
                .get(&format!("v.{name}"))
                .ok_or_else(|| PolicyError::Config(format!("optimizer state lacks v.{name}")))?;
            match known.get(name) {
                Some(dims) if dims == m.dims() && dims == v.dims() => {}
                _ => {
                    return Err(PolicyError::Config(format!("optimizer state for `{name}` does not fit the model")));
                }
            }
            moments.insert(name.to_owned(), Moments(Tensor::cat(&[m.flatten_all()?, v.flatten_all()?], 0)?));
        }
        self.step = step;
        self.moments = moments;
        Ok(())
    }
}

/// Learning rate at `step` of `total`: linear warm-up over `warmup` steps, then cosine decay to 0
/// (Diffusion Policy's schedule).
pub fn cosine_lr(base: f64, step: u64, total: u64, warmup: u64) -> f64 {
    if step < warmup {
        return base * (step + 1) as f64 / warmup as f64;
    }
    let progress = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    base * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn cosine_lr_warms_up_then_decays_to_zero() {
        assert!((cosine_lr(1.0, 0, 100, 10) - 0.1).abs() < 1e-12);
        assert!((cosine_lr(1.0, 10, 100, 10) - 1.0).abs() < 1e-12);
        assert!((cosine_lr(1.0, 55, 100, 10) - 0.5).abs() < 1e-12);
        assert!(cosine_lr(1.0, 100, 100, 10).abs() < 1e-12);
    }

    #[test]
    fn one_step_matches_the_adamw_formula() {
        let params = Params::new(0, &Device::Cpu);
        let w = params.var_builder().get_with_hints(1, "w", candle_nn::Init::Const(2.0)).expect("var");
        let config =
            AdamWConfig { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01, max_grad_norm: None };
        let mut opt = AdamW::new(params.clone(), config);
        // loss = w^2 -> grad = 2w = 4. First step: m_hat = g, v_hat = g^2, update = lr * sign(g).
        let loss = w.sqr().expect("sqr").sum_all().expect("sum");
        opt.step(&loss.backward().expect("backward")).expect("step");
        let after = params.tensors().expect("tensors")["w"].to_vec1::<f32>().expect("vec")[0];
        let expected = 2.0 * (1.0 - 0.1 * 0.01) - 0.1 * 4.0 / (4.0 + 1e-8);
        assert!((f64::from(after) - expected).abs() < 1e-6, "{after} vs {expected}");
        assert_eq!(opt.step_count(), 1);
    }

    #[test]
    fn a_scaled_prefix_steps_at_its_share_of_the_rate() {
        let params = Params::new(0, &Device::Cpu);
        let vb = params.var_builder();
        let head = vb.get_with_hints(1, "head.w", candle_nn::Init::Const(2.0)).expect("var");
        let encoder = vb.get_with_hints(1, "obs_encoder.w", candle_nn::Init::Const(2.0)).expect("var");
        let config =
            AdamWConfig { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01, max_grad_norm: None };
        let mut opt = AdamW::new(params.clone(), config).with_scaled_lr("obs_encoder.", 0.1);
        let loss = (head.sqr().expect("sqr") + encoder.sqr().expect("sqr")).expect("add").sum_all().expect("sum");
        opt.step(&loss.backward().expect("backward")).expect("step");
        let tensors = params.tensors().expect("tensors");
        let value = |name: &str| f64::from(tensors[name].to_vec1::<f32>().expect("vec")[0]);
        // The first step moves each weight by its rate (times the sign of its gradient), and
        // decays it by rate x weight decay.
        let moved = |lr: f64| 2.0 * (1.0 - lr * 0.01) - lr * 4.0 / (4.0 + 1e-8);
        assert!((value("head.w") - moved(0.1)).abs() < 1e-6, "{}", value("head.w"));
        assert!((value("obs_encoder.w") - moved(0.01)).abs() < 1e-6, "{}", value("obs_encoder.w"));
    }

    #[test]
    fn non_finite_gradients_are_refused_and_leave_weights_alone() {
        let params = Params::new(0, &Device::Cpu);
        let w = params.var_builder().get_with_hints(2, "w", candle_nn::Init::Const(1.0)).expect("var");
        let mut opt = AdamW::new(params.clone(), AdamWConfig::default());
        let loss = (w.log().expect("log") * f64::INFINITY).expect("inf").sum_all().expect("sum");
        let err = opt.step(&loss.backward().expect("backward")).expect_err("infinite gradient");
        assert!(matches!(&err, PolicyError::NonFinite { what, .. } if what.contains("`w`")), "{err}");
        assert_eq!(params.tensors().expect("t")["w"].to_vec1::<f32>().expect("v"), vec![1.0, 1.0]);
    }
}
