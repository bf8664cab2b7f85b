//! Convolution layers: plain structs built from a `VarBuilder`, their ops in the `kernels` crate.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use kernels::{add_bias, conv2d, conv2d_relu};

/// A 2D convolution layer without bias (a norm follows), with `candle_nn::conv2d_no_bias`'s
/// parameter name and initialisation; [`Conv2d::with_relu`] makes it relu(conv(x)) in one op.
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
}

impl Conv2d {
    pub fn new(
        input: usize,
        output: usize,
        kernel: usize,
        stride: usize,
        padding: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight =
            vb.get_with_hints((output, input, kernel, kernel), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        Ok(Self { weight, stride, padding, relu: false })
    }

    /// The same layer followed by a ReLU, fused into the convolution.
    pub fn with_relu(self) -> Self {
        Self { relu: true, ..self }
    }
}

impl Module for Conv2d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let pad = (self.padding, self.padding);
        if self.relu {
            conv2d_relu(xs, &self.weight, self.stride, pad)
        } else {
            conv2d(xs, &self.weight, self.stride, pad)
        }
    }
}

/// A 1D convolution over [B, C, L], with bias; parameters as `candle_nn::conv1d`'s: `weight`
/// [out, in, kernel] (Kaiming normal) and `bias` [out].
#[derive(Debug, Clone)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    padding: usize,
    stride: usize,
}

impl Conv1d {
    pub fn new(
        input: usize,
        output: usize,
        kernel: usize,
        padding: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get_with_hints((output, input, kernel), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bound = 1.0 / ((input * kernel) as f64).sqrt();
        let bias = vb.get_with_hints(output, "bias", candle_nn::Init::Uniform { lo: -bound, up: bound })?;
        Ok(Self { weight: weight.unsqueeze(2)?, bias, padding, stride })
    }
}

impl Module for Conv1d {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let out = conv2d(&xs.unsqueeze(2)?, &self.weight, self.stride, (0, self.padding))?.squeeze(2)?;
        let length = out.dim(2)?;
        add_bias(&out, &self.bias, length)
    }
}

/// A 1D convolution with "same" padding for odd kernels.
pub fn conv1d_same(input: usize, output: usize, kernel: usize, vb: VarBuilder) -> Result<Conv1d> {
    Conv1d::new(input, output, kernel, kernel / 2, 1, vb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn conv1d_matches_a_hand_computed_example() {
        let vb = candle_nn::VarBuilder::zeros(candle_core::DType::F32, &Device::Cpu);
        let mut conv = conv1d_same(1, 1, 3, vb).expect("conv");
        conv.weight = Tensor::new(&[[[[1f32, 2.0, 3.0]]]], &Device::Cpu).expect("w");
        let x = Tensor::new(&[[[1f32, 0.0, 2.0]]], &Device::Cpu).expect("x");
        // Padded [0, 1, 0, 2, 0]: 0*1 + 1*2 + 0*3 = 2; 1 + 0 + 6 = 7; 0 + 4 + 0 = 4.
        let y = conv.forward(&x).expect("y").flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v");
        assert_eq!(y, vec![2.0, 7.0, 4.0]);
    }
}
