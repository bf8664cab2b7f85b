//! Linear layers: candle_nn's parameters and initialisation, the bias added by the `kernels`
//! crate's op (its gradient summed row by row, bit for bit as candle's).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use kernels::add_bias;

/// `x @ weight^T + bias` over the last dimension of `x`, with candle_nn's parameter names
/// (`weight` [out, in], `bias` [out]) and initialisation, so checkpoints are interchangeable.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

/// A linear layer from `input` to `output` features, with a bias.
pub fn linear(input: usize, output: usize, vb: VarBuilder) -> Result<Linear> {
    let inner = candle_nn::linear(input, output, vb)?;
    Ok(Linear { weight: inner.weight().clone(), bias: inner.bias().cloned() })
}

/// A linear layer without a bias.
pub fn linear_no_bias(input: usize, output: usize, vb: VarBuilder) -> Result<Linear> {
    let inner = candle_nn::linear_no_bias(input, output, vb)?;
    Ok(Linear { weight: inner.weight().clone(), bias: None })
}

impl Module for Linear {
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let (output, input) = self.weight.dims2()?;
        let dims = xs.dims();
        if dims.last() != Some(&input) {
            candle_core::bail!("a linear layer of {input} inputs applied to {dims:?}");
        }
        // The leading dimensions as rows of one product, as candle_nn's layer does.
        let mut shape = dims.to_vec();
        shape.pop();
        let rows: usize = shape.iter().product();
        shape.push(output);
        let product = xs.contiguous()?.reshape((rows, input))?.matmul(&self.weight.t()?)?;
        let product = match &self.bias {
            Some(bias) => add_bias(&product, bias, 1)?,
            None => product,
        };
        product.reshape(shape)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn matches_candle_nn_linear_bit_for_bit_with_and_without_bias() {
        let dev = Device::Cpu;
        let varmap = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &dev);
        let ours = linear(6, 5, vb.pp("a")).expect("ours");
        let theirs = candle_nn::Linear::new(ours.weight.clone(), ours.bias.clone());
        let plain = linear_no_bias(6, 5, vb.pp("b")).expect("ours");
        let plain_theirs = candle_nn::Linear::new(plain.weight.clone(), None);
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 3, 6), &dev).expect("x")).expect("var");
        for (ours, theirs) in [(&ours, &theirs), (&plain, &plain_theirs)] {
            let gradients = |layer: &dyn Module| {
                let y = layer.forward(x.as_tensor()).expect("forward");
                let grads = (y.sqr().expect("sqr").sum_all().expect("sum")).backward().expect("backward");
                let mut values = vec![y.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("y")];
                for var in varmap.all_vars().iter().map(|v| v.as_tensor()).chain([x.as_tensor()]) {
                    if let Some(g) = grads.get(var) {
                        values.push(g.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("grad"));
                    }
                }
                values
            };
            let (a, b) = (gradients(ours), gradients(theirs));
            assert_eq!(a.len(), b.len(), "the same variables get gradients");
            assert_eq!(a.len(), if ours.bias.is_some() { 4 } else { 3 }, "output, weight, input and bias");
            assert_eq!(a, b, "values and gradients bit for bit");
        }
    }
}
