//! The pre-training losses, as the paper and DynaMo define them.

use candle_core::{D, Result, Tensor};

/// Mean over the batch of 1 - cos(pred_i, target_i); `pred` and `target` are [N, d].
pub fn cosine_term(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    let dot = (pred * target)?.sum(D::Minus1)?;
    let norms = (pred.sqr()?.sum(D::Minus1)?.sqrt()? * target.sqr()?.sum(D::Minus1)?.sqrt()?)?;
    let cos = (dot / (norms + 1e-8)?)?;
    (cos.neg()? + 1.0)?.mean_all()
}

/// Each row less the batch's mean row: what sets one frame apart from the others.
pub fn batch_centred(xs: &Tensor) -> Result<Tensor> {
    xs.broadcast_sub(&xs.mean_keepdim(0)?)
}

/// VICReg's variance term of a batch [N, d]: the mean over dimensions of max(0, floor - std),
/// the std unbiased and kept off zero by 1e-4 inside the root (VICReg's). It is largest for a
/// batch of identical rows, which the cosine and covariance terms leave unpunished.
pub fn variance_floor(xs: &Tensor, floor: f64) -> Result<Tensor> {
    let n = xs.dim(0)?;
    let variance = (batch_centred(xs)?.sqr()?.sum(0)? / (n.saturating_sub(1).max(1)) as f64)?;
    ((variance + 1e-4)?.sqrt()?.neg()? + floor)?.relu()?.mean_all()
}

/// DynaMo's covariance regulariser of a batch [N, d]: the sum of the squared off-diagonal entries
/// of its covariance matrix (unbiased, N - 1), divided by d. It keeps the dimensions decorrelated.
pub fn covariance_regulariser(xs: &Tensor) -> Result<Tensor> {
    let (n, d) = xs.dims2()?;
    let centred = xs.broadcast_sub(&xs.mean_keepdim(0)?)?;
    let cov = (centred.t()?.matmul(&centred)? / (n.saturating_sub(1).max(1)) as f64)?;
    let off_diagonal =
        (cov.sqr()?.sum_all()? - cov.sqr()?.mul(&Tensor::eye(d, cov.dtype(), cov.device())?)?.sum_all()?)?;
    off_diagonal / d as f64
}

/// KL(N(mu, exp(logvar)) || N(0, I)), summed over dimensions and averaged over the batch.
pub fn kl_standard_normal(mu: &Tensor, logvar: &Tensor) -> Result<Tensor> {
    let terms = ((logvar.exp()? + mu.sqr()?)? - 1.0)?.sub(logvar)?;
    (terms.sum(D::Minus1)? * 0.5)?.mean_all()
}

/// InfoNCE with similarity = negative L2 distance (as in R3M): `anchors` [N, d], `candidates`
/// [N, C, d] with the positive at index 0. Returns the mean of -log softmax(sim)[0].
pub fn info_nce_neg_l2(anchors: &Tensor, candidates: &Tensor) -> Result<Tensor> {
    let diff = candidates.broadcast_sub(&anchors.unsqueeze(1)?)?;
    // The small constant keeps the gradient of the square root finite at zero distance.
    let sim = (diff.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?.neg()?;
    let max = sim.max_keepdim(D::Minus1)?.detach();
    let shifted = sim.broadcast_sub(&max)?;
    let log_norm = shifted.exp()?.sum_keepdim(D::Minus1)?.log()?;
    let log_prob = shifted.broadcast_sub(&log_norm)?;
    log_prob.narrow(1, 0, 1)?.neg()?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn t(values: &[f32], shape: &[usize]) -> Tensor {
        Tensor::from_vec(values.to_vec(), shape, &Device::Cpu).expect("tensor")
    }

    fn scalar(x: Tensor) -> f32 {
        x.to_scalar::<f32>().expect("scalar")
    }

    #[test]
    fn covariance_regulariser_matches_a_hand_computation() {
        // X = [[1,2],[3,4],[5,9]]: mean (3,5), centred [[-2,-3],[0,-1],[2,4]],
        // cov_01 = (6 + 0 + 8) / 2 = 7, off-diagonal squares 2 * 49 = 98, over d = 2: 49.
        let x = t(&[1.0, 2.0, 3.0, 4.0, 5.0, 9.0], &[3, 2]);
        assert!((scalar(covariance_regulariser(&x).expect("cov")) - 49.0).abs() < 1e-4);
        // Decorrelated columns cost nothing.
        let x = t(&[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0], &[4, 2]);
        assert!(scalar(covariance_regulariser(&x).expect("cov")).abs() < 1e-6);
    }

    #[test]
    fn the_cosine_term_matches_hand_values() {
        // Orthogonal: 1 - 0 = 1; parallel: 1 - 1 = 0; the mean is 0.5.
        let pred = t(&[1.0, 0.0, 1.0, 1.0], &[2, 2]);
        let target = t(&[0.0, 1.0, 2.0, 2.0], &[2, 2]);
        assert!((scalar(cosine_term(&pred, &target).expect("cos")) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_variance_floor_punishes_identical_rows_and_spares_spread_ones() {
        // Identical rows: std sqrt(1e-4) = 0.01 in both dimensions, 1 - 0.01 = 0.99.
        let same = t(&[1.7, -0.3, 1.7, -0.3, 1.7, -0.3], &[3, 2]);
        assert!((scalar(variance_floor(&same, 1.0).expect("variance")) - 0.99).abs() < 1e-5);
        // Columns with std 2 and 4 clear a floor of 1.
        let spread = t(&[-2.0, 4.0, 0.0, 0.0, 2.0, -4.0], &[3, 2]);
        assert!(scalar(variance_floor(&spread, 1.0).expect("variance")).abs() < 1e-6);
        let centred = batch_centred(&spread).expect("centred").to_vec2::<f32>().expect("rows");
        assert_eq!(centred, vec![vec![-2.0, 4.0], vec![0.0, 0.0], vec![2.0, -4.0]]);
    }

    #[test]
    fn kl_matches_the_closed_form() {
        // mu = [1, 0], logvar = [0, ln 2]: 0.5 * ((1 + 1 - 1 - 0) + (2 + 0 - 1 - ln 2)) = 0.6534264.
        let mu = t(&[1.0, 0.0], &[1, 2]);
        let logvar = t(&[0.0, std::f32::consts::LN_2], &[1, 2]);
        assert!((scalar(kl_standard_normal(&mu, &logvar).expect("kl")) - 0.653_426_4).abs() < 1e-5);
        let zeros = t(&[0.0; 4], &[2, 2]);
        assert!(scalar(kl_standard_normal(&zeros, &zeros).expect("kl")).abs() < 1e-7);
    }

    #[test]
    fn info_nce_matches_a_hand_computation() {
        // Anchor at the origin; candidates at distances 1 (positive), 2 and 5:
        // logits [-1, -2, -5]; loss = 1 + ln(e^-1 + e^-2 + e^-5) = 0.326562.
        let anchor = t(&[0.0, 0.0], &[1, 2]);
        let candidates = t(&[1.0, 0.0, 0.0, 2.0, 3.0, 4.0], &[1, 3, 2]);
        assert!((scalar(info_nce_neg_l2(&anchor, &candidates).expect("nce")) - 0.326_562).abs() < 1e-5);
    }
}
