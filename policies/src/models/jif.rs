//! JIF pre-training: joint inverse and forward dynamics in latent space, on action-free human
//! demonstrations.
//!
//! The student encoder maps o_t and o_{t+F} to x_t and x_{t+F}. The inverse dynamics model
//! h(z_t | x_t, x_{t+F}) is a Gaussian over a low-dimensional latent action (reparameterised
//! sample, KL to N(0, I) weighted by beta); the forward dynamics model f(x_t, z_t) predicts
//! x_{t+F}. The target comes from an EMA teacher encoder with stop-gradient. Loss: the DynaMo loss
//! (1 - cosine + lambda * covariance regulariser) plus beta * KL.
//!
//! Read literally, the paper's equation regularises the forward model's predictions and compares
//! raw vectors by cosine: nothing then stops the encoder from mapping every frame to nearly one
//! point, whose cosine with the teacher's is nearly 1 (a collapse: the latents keep the gripper
//! and lose the object). [`Objective`] says which reading a run uses; the default is DynaMo's
//! placement of the regulariser on the encoder's own outputs, cosine on batch-centred vectors
//! (a frame must be told from the batch's mean to score) and VICReg's variance floor.

use crate::models::encoder::{EncoderConfig, EncoderInput, ViTacT};
use crate::models::losses::{batch_centred, cosine_term, covariance_regulariser, kl_standard_normal, variance_floor};
use crate::nn::Mlp;
use crate::params::Params;
use crate::rng::Rng;
use crate::{PolicyError, Result};
use candle_core::{Module, Tensor};
use serde::{Deserialize, Serialize};

/// Which latents the covariance regulariser decorrelates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Regularised {
    /// The forward model's predictions, as the paper's equation is written.
    Predictions,
    /// The student encoder's outputs x_t and x_{t+F}, as DynaMo's reference code does.
    Latents,
}

/// How the predictions are scored and the latents kept from collapsing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Objective {
    pub regularised: Regularised,
    /// Cosine between batch-centred predictions and targets instead of raw ones.
    pub centred_cosine: bool,
    /// Weight of VICReg's variance floor (std of each latent dimension at least 1) on the
    /// student's latents; 0 leaves it out.
    pub variance_weight: f64,
}

impl Objective {
    /// The paper's equation as written: covariance of the predictions, raw cosine, no floor.
    pub fn literal() -> Self {
        Self { regularised: Regularised::Predictions, centred_cosine: false, variance_weight: 0.0 }
    }

    /// The default: DynaMo's placement of the regulariser, centred cosine and a variance floor.
    pub fn anti_collapse() -> Self {
        Self { regularised: Regularised::Latents, centred_cosine: true, variance_weight: 1.0 }
    }
}

impl Default for Objective {
    fn default() -> Self {
        Self::anti_collapse()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JifConfig {
    pub encoder: EncoderConfig,
    /// Dimension of the latent action z_t.
    pub latent_action_dim: usize,
    /// Hidden width of the inverse and forward dynamics MLPs.
    pub hidden_dim: usize,
    /// Frames between o_t and o_{t+F}.
    pub frame_offset: usize,
    /// Weight of the KL term.
    pub beta: f64,
    /// Weight of the covariance regulariser.
    pub lambda: f64,
    /// Teacher EMA rate at the start and at the end of training (cosine schedule between).
    pub ema_start: f64,
    pub ema_end: f64,
    /// Which reading of the loss; configs saved before it existed read as the literal one.
    #[serde(default = "Objective::literal")]
    pub objective: Objective,
}

impl Default for JifConfig {
    fn default() -> Self {
        Self {
            encoder: EncoderConfig::small(),
            latent_action_dim: 8,
            hidden_dim: 256,
            frame_offset: 6,
            beta: 1e-3,
            lambda: 0.04,
            ema_start: 0.99,
            ema_end: 1.0,
            objective: Objective::default(),
        }
    }
}

impl JifConfig {
    pub fn paper() -> Self {
        Self { encoder: EncoderConfig::paper(), hidden_dim: 1024, latent_action_dim: 16, ..Self::default() }
    }

    pub fn validate(&self) -> Result<()> {
        self.encoder.validate()?;
        let ema_ok = |r: f64| (0.0..=1.0).contains(&r);
        if self.latent_action_dim == 0 || self.hidden_dim == 0 || self.frame_offset == 0 {
            return Err(PolicyError::Config("latent_action_dim, hidden_dim and frame_offset must be positive".into()));
        }
        if !(self.beta >= 0.0 && self.lambda >= 0.0 && ema_ok(self.ema_start) && ema_ok(self.ema_end)) {
            return Err(PolicyError::Config("beta and lambda must be >= 0 and the EMA rates in [0, 1]".into()));
        }
        if !(self.objective.variance_weight >= 0.0 && self.objective.variance_weight.is_finite()) {
            return Err(PolicyError::Config(format!(
                "variance_weight {} must be finite and >= 0",
                self.objective.variance_weight
            )));
        }
        Ok(())
    }

    /// The teacher's EMA rate at `step` of `total`: cosine from `ema_start` to `ema_end`.
    pub fn ema_rate(&self, step: u64, total: u64) -> f64 {
        let progress = if total == 0 { 1.0 } else { (step as f64 / total as f64).min(1.0) };
        self.ema_end - (self.ema_end - self.ema_start) * ((std::f64::consts::PI * progress).cos() + 1.0) / 2.0
    }
}

/// The trainable part: the student encoder and the two dynamics models.
#[derive(Debug, Clone)]
pub struct JifModel {
    pub encoder: ViTacT,
    inverse: Mlp,
    forward_dynamics: Mlp,
    latent_action_dim: usize,
}

/// The loss terms of one batch.
#[derive(Debug, Clone)]
pub struct JifLoss {
    pub total: Tensor,
    pub cosine: Tensor,
    pub covariance: Tensor,
    /// The variance floor's term (zero when its weight is).
    pub variance: Tensor,
    pub kl: Tensor,
    /// The student's x_t, for collapse diagnostics.
    pub latents: Tensor,
}

impl JifModel {
    pub fn new(config: &JifConfig, vb: candle_nn::VarBuilder) -> Result<Self> {
        config.validate()?;
        let d = config.encoder.latent_dim;
        let z = config.latent_action_dim;
        Ok(Self {
            encoder: ViTacT::new(&config.encoder, vb.pp("encoder"))?,
            inverse: Mlp::new(2 * d, config.hidden_dim, 2 * z, vb.pp("inverse"))?,
            forward_dynamics: Mlp::new(d + z, config.hidden_dim, d, vb.pp("forward"))?,
            latent_action_dim: z,
        })
    }

    /// The loss for observations `now` (o_t) and `later` (o_{t+F}); `teacher` encodes the target.
    /// The reparameterisation noise comes from `rng`.
    pub fn loss(
        &self,
        config: &JifConfig,
        teacher: &ViTacT,
        now: &EncoderInput,
        later: &EncoderInput,
        rng: &mut Rng,
    ) -> Result<JifLoss> {
        let b = now.images.dim(0)?;
        let both = EncoderInput {
            images: Tensor::cat(&[&now.images, &later.images], 0)?,
            tactile: match (&now.tactile, &later.tactile) {
                (Some(a), Some(c)) => Some(Tensor::cat(&[a, c], 0)?),
                _ => None,
            },
        };
        // The student and the teacher encode independently: on two threads, side by side (the
        // same values as one after the other; each network alone scales poorly to two cores).
        let (x, target) = rayon::join(|| self.encoder.forward(&both), || teacher.forward(later));
        let (x, target) = (x?, target?.detach());
        let (x_t, x_later) = (x.narrow(0, 0, b)?, x.narrow(0, b, b)?);
        let stats = self.inverse.forward(&Tensor::cat(&[&x_t, &x_later], 1)?)?;
        let z = self.latent_action_dim;
        let (mu, logvar) = (stats.narrow(1, 0, z)?, stats.narrow(1, z, z)?.clamp(-10.0f32, 10.0f32)?);
        let eps = rng.normal_tensor((b, z), 0.0, 1.0, mu.device())?;
        let z_t = (&mu + (logvar.affine(0.5, 0.0)?.exp()? * eps)?)?;
        let predicted = self.forward_dynamics.forward(&Tensor::cat(&[&x_t, &z_t], 1)?)?;
        let DynamicsTerms { weighted, cosine, covariance, variance } = dynamics_terms(config, &predicted, &target, &x)?;
        let kl = kl_standard_normal(&mu, &logvar)?;
        let total = (weighted + (&kl * config.beta)?)?;
        Ok(JifLoss { total, cosine, covariance, variance, kl, latents: x_t })
    }
}

/// The terms of the dynamics loss, and their sum as a JIF step weighs them.
#[derive(Debug, Clone)]
pub struct DynamicsTerms {
    /// cosine + lambda * covariance + variance_weight * variance: the loss less the KL term.
    pub weighted: Tensor,
    pub cosine: Tensor,
    pub covariance: Tensor,
    pub variance: Tensor,
}

/// The cosine, covariance and variance terms of [`Objective`] for the forward model's `predicted`
/// latents, the teacher's `target` (detached here) and the student's `latents` of both frames.
/// With [`Objective::literal`], `weighted` is the DynaMo loss as the paper writes it.
pub fn dynamics_terms(
    config: &JifConfig,
    predicted: &Tensor,
    target: &Tensor,
    latents: &Tensor,
) -> Result<DynamicsTerms> {
    let objective = &config.objective;
    let target = target.detach();
    let cosine = if objective.centred_cosine {
        cosine_term(&batch_centred(predicted)?, &batch_centred(&target)?)?
    } else {
        cosine_term(predicted, &target)?
    };
    let covariance = match objective.regularised {
        Regularised::Predictions => covariance_regulariser(predicted)?,
        Regularised::Latents => covariance_regulariser(latents)?,
    };
    let variance = if objective.variance_weight > 0.0 {
        variance_floor(latents, 1.0)?
    } else {
        Tensor::zeros((), latents.dtype(), latents.device())?
    };
    let weighted = ((&cosine + (&covariance * config.lambda)?)? + (&variance * config.objective.variance_weight)?)?;
    Ok(DynamicsTerms { weighted, cosine, covariance, variance })
}

/// A JIF learner: the student (trained) and the teacher (an EMA of the student).
#[derive(Debug)]
pub struct Jif {
    pub config: JifConfig,
    pub student_params: Params,
    pub teacher_params: Params,
    pub student: JifModel,
    pub teacher: ViTacT,
}

impl Jif {
    /// A student initialised from `seed` and a teacher that starts as its copy.
    pub fn new(config: JifConfig, seed: u64, device: &candle_core::Device) -> Result<Self> {
        let student_params = Params::new(seed, device);
        let student = JifModel::new(&config, student_params.var_builder())?;
        let teacher_params = Params::new(seed, device);
        // Creates the teacher's variables.
        ViTacT::new(&config.encoder, teacher_params.var_builder().pp("encoder"))?;
        teacher_params.load_tensors(&student_params.tensors_with_prefix("encoder.")?)?;
        // Its module reads them in place as plain tensors: the target takes no gradient, so its
        // forward records no graph and its convolutions keep no patches for a backward.
        let teacher = ViTacT::new(&config.encoder, teacher_params.read_only()?.pp("encoder"))?;
        Ok(Self { config, student_params, teacher_params, student, teacher })
    }

    /// Moves the teacher towards the student's encoder at the scheduled rate. The teacher's
    /// variables are the student's `encoder.*`, so the EMA pairs them by name.
    pub fn update_teacher(&self, step: u64, total: u64) -> Result<()> {
        self.teacher_params.ema_update(&self.student_params, self.config.ema_rate(step, total))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("values")
    }

    /// The dynamics terms' weighted sum.
    fn objective_total(config: &JifConfig, predicted: &Tensor, target: &Tensor, latents: &Tensor) -> f32 {
        let terms = dynamics_terms(config, predicted, target, latents).expect("terms");
        terms.weighted.to_scalar::<f32>().expect("total")
    }

    #[test]
    fn the_literal_objective_is_the_dynamo_loss_by_hand() -> Result<()> {
        // Orthogonal then parallel rows: cosine term 0.5. The centred prediction [[0,-0.5],[0,0.5]]
        // has no off-diagonal covariance, so the loss is the cosine term.
        let pred = Tensor::new(&[[1.0f32, 0.0], [1.0, 1.0]], &Device::Cpu)?;
        let target = Tensor::new(&[[0.0f32, 1.0], [2.0, 2.0]], &Device::Cpu)?;
        let config = JifConfig { objective: Objective::literal(), ..JifConfig::default() };
        let terms = dynamics_terms(&config, &pred, &target, &target)?;
        let value = |t: &Tensor| t.to_scalar::<f32>();
        assert!((value(&terms.weighted)? - 0.5).abs() < 1e-6 && (value(&terms.cosine)? - 0.5).abs() < 1e-6);
        assert!(value(&terms.covariance)?.abs() < 1e-6 && value(&terms.variance)? == 0.0);
        Ok(())
    }

    #[test]
    fn a_collapsed_batch_is_not_at_the_objectives_minimum_but_is_at_the_literal_ones() -> Result<()> {
        let dev = Device::Cpu;
        let mut rng = Rng::new(4);
        // Collapse: every latent one point, the prediction matching the target exactly.
        let point = rng.normal_tensor((1, 16), 1.7, 0.1, &dev)?;
        let collapsed = point.broadcast_as((32, 16))?.contiguous()?;
        // Spread latents, predicted exactly.
        let spread = rng.normal_tensor((32, 16), 0.0, 1.5, &dev)?;
        let anti = JifConfig::default();
        let literal = JifConfig { objective: Objective::literal(), ..JifConfig::default() };
        let (at_collapse, at_spread) = (
            objective_total(&anti, &collapsed, &collapsed, &collapsed),
            objective_total(&anti, &spread, &spread, &spread),
        );
        assert!(at_collapse > at_spread + 0.5, "collapse {at_collapse} vs spread {at_spread}");
        // The literal reading scores the collapse at its minimum, 0.
        assert!(objective_total(&literal, &collapsed, &collapsed, &collapsed).abs() < 1e-5);
        Ok(())
    }

    #[test]
    fn the_teacher_records_no_graph_and_follows_its_variables() -> Result<()> {
        let dev = Device::Cpu;
        let config = JifConfig::default();
        let jif = Jif::new(config.clone(), 0, &dev)?;
        let mut rng = Rng::new(1);
        let input = EncoderInput {
            images: rng.uniform_tensor((2, 3, 3, 32, 32), 0.0, 1.0, &dev)?,
            tactile: Some(rng.normal_tensor((2, 2, 16), 0.0, 1.0, &dev)?),
        };
        let before = jif.teacher.forward(&input)?;
        assert!(!before.track_op(), "the teacher's forward recorded a graph");
        // Move the student, then the teacher halfway towards it.
        let moved: std::collections::BTreeMap<String, Tensor> = jif
            .student_params
            .tensors()?
            .into_iter()
            .map(|(name, t)| Ok((name, (t + 0.05)?)))
            .collect::<candle_core::Result<_>>()?;
        jif.student_params.load_tensors(&moved)?;
        jif.teacher_params.ema_update(&jif.student_params, 0.5)?;
        let after = jif.teacher.forward(&input)?;
        assert_ne!(values(&before), values(&after), "the teacher did not follow its variables");
        // The values of a module on the variables themselves, up to rounding: its convolutions,
        // which could take a gradient, keep patches and take their product instead of the
        // direct kernel.
        let on_vars = ViTacT::new(&config.encoder, jif.teacher_params.var_builder().pp("encoder"))?;
        let worst = values(&after)
            .iter()
            .zip(values(&on_vars.forward(&input)?))
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-4, "the teacher's module is off the variables' by {worst}");
        Ok(())
    }
}
