//! AdamW whose state (step and moments) can be saved and restored, so that a resumed run continues
//! bit for bit. Update rule as in PyTorch's `torch.optim.AdamW` (decoupled weight decay).

use crate::params::Params;
use crate::{PolicyError, Result};
use candle_core::Tensor;
use candle_core::backprop::GradStore;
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

/// First and second moments of one parameter.
#[derive(Debug, Clone)]
struct Moments {
    m: Tensor,
    v: Tensor,
}

#[derive(Debug)]
pub struct AdamW {
    config: AdamWConfig,
    params: Params,
    step: u64,
    moments: BTreeMap<String, Moments>,
}

/// What one optimiser step saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Global L2 norm of the gradients before clipping.
    pub grad_norm: f64,
}

impl AdamW {
    pub fn new(params: Params, config: AdamWConfig) -> Self {
        Self { config, params, step: 0, moments: BTreeMap::new() }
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
        let mut sum_sq = 0.0f64;
        for (_, _, grad) in &with_grads {
            sum_sq += f64::from(grad.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
        let grad_norm = sum_sq.sqrt();
        if !grad_norm.is_finite() {
            let culprit = with_grads
                .iter()
                .find(|(_, _, g)| {
                    g.sqr()
                        .and_then(|s| s.sum_all())
                        .and_then(|s| s.to_scalar::<f32>())
                        .map_or(true, |v| !v.is_finite())
                })
                .map_or_else(|| "a gradient".to_owned(), |(name, _, _)| format!("the gradient of `{name}`"));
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
        for (name, var, grad) in with_grads {
            // Detached, so that the moments do not chain every step's graph onto the next.
            let grad = (grad.detach() * scale)?;
            let moments = match self.moments.get(name) {
                Some(m) => m.clone(),
                None => Moments { m: grad.zeros_like()?, v: grad.zeros_like()? },
            };
            let m = ((&moments.m * c.beta1)? + (&grad * (1.0 - c.beta1))?)?;
            let v = ((&moments.v * c.beta2)? + (grad.sqr()? * (1.0 - c.beta2))?)?;
            let m_hat = (&m / bias1)?;
            let v_hat = (&v / bias2)?;
            let decayed = (var.as_tensor().detach() * (1.0 - c.lr * c.weight_decay))?;
            let update = (m_hat / (v_hat.sqrt()? + c.eps)?)?;
            var.set(&(decayed - (update * c.lr)?)?.detach())?;
            self.moments.insert(name.clone(), Moments { m: m.detach(), v: v.detach() });
        }
        Ok(StepStats { grad_norm })
    }

    /// The moments as named tensors (`m.<param>`, `v.<param>`), for checkpoints.
    pub fn state_tensors(&self) -> BTreeMap<String, Tensor> {
        self.moments
            .iter()
            .flat_map(|(name, m)| [(format!("m.{name}"), m.m.clone()), (format!("v.{name}"), m.v.clone())])
            .collect()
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
            moments.insert(name.to_owned(), Moments { m: m.clone(), v: v.clone() });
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
