//! Normalisation layers (GroupNorm, LayerNorm) with candle_nn's parameter names and
//! initialisation; each is one fused op of the `kernels` crate each way.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

/// GroupNorm over [B, C, ...] with a per-channel scale and shift, candle_nn's parameter names
/// (`weight`, `bias`) and initialisation; [`GroupNorm::with_relu`] adds a fused ReLU.
#[derive(Debug, Clone)]
pub struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: usize,
    eps: f32,
    relu: bool,
}

impl GroupNorm {
    pub fn new(groups: usize, channels: usize, eps: f32, vb: VarBuilder) -> Result<Self> {
        if groups == 0 || !channels.is_multiple_of(groups) {
            candle_core::bail!("GroupNorm: {channels} channels do not split into {groups} groups");
        }
        let weight = vb.get_with_hints(channels, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self { weight, bias, groups, eps, relu: false })
    }

    /// The same norm followed by a ReLU, in the same pass.
    pub fn with_relu(self) -> Self {
        Self { relu: true, ..self }
    }
}

impl Module for GroupNorm {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        kernels::group_norm(xs, &self.weight, &self.bias, self.groups, self.eps, self.relu)
    }
}

/// Layer normalisation over the last dimension with a per-feature scale and shift (`weight`,
/// `bias`, initialised to one and zero).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f32,
}

impl LayerNorm {
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?,
            eps: 1e-5,
        })
    }
}

impl Module for LayerNorm {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        kernels::layer_norm(xs, &self.weight, &self.bias, self.eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn refuses_inputs_of_another_width() {
        let vb = candle_nn::VarBuilder::zeros(DType::F32, &Device::Cpu);
        let norm = LayerNorm::new(8, vb).expect("norm");
        let wrong = Tensor::zeros((2, 6), DType::F32, &Device::Cpu).expect("x");
        let err = norm.forward(&wrong).expect_err("6 features for 8");
        assert!(err.to_string().contains("8 features"), "{err}");
    }

    #[test]
    fn group_norms_refuse_channels_that_do_not_split_into_groups_and_mismatched_inputs() {
        let vb = candle_nn::VarBuilder::zeros(DType::F32, &Device::Cpu);
        assert!(GroupNorm::new(3, 8, 1e-5, vb.clone()).is_err());
        let norm = GroupNorm::new(2, 8, 1e-5, vb).expect("norm");
        let wrong = Tensor::zeros((2, 6, 4), DType::F32, &Device::Cpu).expect("x");
        assert!(norm.forward(&wrong).is_err());
    }
}
