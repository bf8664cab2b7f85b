//! Random-shift augmentation of training images (DrQ's; Diffusion Policy and robomimic crop at
//! random for the same reason): each image is padded with copies of its edge pixels and cropped
//! back to its size at a random offset, so that a policy on a few demos cannot tell states apart
//! by exact pixel positions. Policies see unshifted images everywhere else, which is the centred
//! crop.

use crate::rng::Rng;
use crate::{PolicyError, Result};
use candle_core::Tensor;

/// Where each image's crop starts in its padded copy, `(row, column)`, each in `0..=2 * pad`:
/// `(pad, pad)` keeps the image as it is.
pub type Offset = (usize, usize);

/// `count` offsets for a shift of at most `pad` pixels, uniform in both directions.
pub fn draw_offsets(count: usize, pad: usize, rng: &mut Rng) -> Vec<Offset> {
    (0..count).map(|_| (rng.below(2 * pad + 1), rng.below(2 * pad + 1))).collect()
}

/// Images `[B, V, C, H, W]` shifted one by one, image `(b, v)` by `offsets[b * V + v]`.
pub fn shift_images(images: &Tensor, pad: usize, offsets: &[Offset]) -> Result<Tensor> {
    let (b, v, c, h, w) = images.dims5()?;
    if offsets.len() != b * v {
        return Err(PolicyError::Config(format!(
            "{} shift offsets for {b} x {v} images: one an image is needed",
            offsets.len()
        )));
    }
    if let Some(&(row, column)) = offsets.iter().find(|&&(row, column)| row.max(column) > 2 * pad) {
        return Err(PolicyError::Config(format!(
            "shift offset ({row}, {column}) is outside the {pad} pixels of padding on each side"
        )));
    }
    if pad == 0 {
        return Ok(images.clone());
    }
    let padded = images.reshape((b * v, c, h, w))?.pad_with_same(2, pad, pad)?.pad_with_same(3, pad, pad)?;
    let crops = offsets
        .iter()
        .enumerate()
        .map(|(i, &(row, column))| padded.narrow(0, i, 1)?.narrow(2, row, h)?.narrow(3, column, w))
        .collect::<candle_core::Result<Vec<_>>>()?;
    Ok(Tensor::cat(&crops, 0)?.reshape((b, v, c, h, w))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// One 1-channel 3x3 image per view holding 0..9 (+ 10 for the second view), row by row.
    fn images() -> Tensor {
        let values: Vec<f32> = (0..18).map(|i| i as f32).collect();
        Tensor::from_vec(values, (1, 2, 1, 3, 3), &Device::Cpu).expect("images")
    }

    fn rows(images: &Tensor, view: usize) -> Vec<Vec<f32>> {
        images.get(0).and_then(|x| x.get(view)).and_then(|x| x.get(0)).and_then(|x| x.to_vec2()).expect("view")
    }

    #[test]
    fn the_centred_offset_keeps_the_image() {
        let shifted = shift_images(&images(), 2, &[(2, 2), (2, 2)]).expect("shift");
        assert_eq!(rows(&shifted, 0), rows(&images(), 0));
        assert_eq!(rows(&shifted, 1), rows(&images(), 1));
    }

    #[test]
    fn each_image_moves_by_its_own_offset_with_its_edges_repeated() {
        // View 0 shifted one pixel down and right (its crop starts one pixel before the image),
        // view 1 one pixel up and left.
        let shifted = shift_images(&images(), 1, &[(0, 0), (2, 2)]).expect("shift");
        assert_eq!(rows(&shifted, 0), vec![vec![0., 0., 1.], vec![0., 0., 1.], vec![3., 3., 4.]]);
        assert_eq!(rows(&shifted, 1), vec![vec![13., 14., 14.], vec![16., 17., 17.], vec![16., 17., 17.]]);
    }

    #[test]
    fn offsets_stay_within_the_padding_and_cover_it() {
        let offsets = draw_offsets(2000, 2, &mut Rng::new(3));
        assert!(offsets.iter().all(|&(r, c)| r <= 4 && c <= 4));
        for extreme in [0, 4] {
            assert!(offsets.iter().any(|&(r, _)| r == extreme) && offsets.iter().any(|&(_, c)| c == extreme));
        }
        assert_eq!(offsets, draw_offsets(2000, 2, &mut Rng::new(3)), "one seed, one draw");
    }

    #[test]
    fn a_wrong_count_or_an_offset_past_the_padding_is_refused() {
        let err = shift_images(&images(), 1, &[(1, 1)]).expect_err("one offset for two images");
        assert!(err.to_string().contains("1 shift offsets for 1 x 2 images"), "{err}");
        let err = shift_images(&images(), 1, &[(1, 1), (3, 0)]).expect_err("past the padding");
        assert!(err.to_string().contains("(3, 0)"), "{err}");
    }
}
