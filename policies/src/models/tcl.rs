//! The TCL baseline (time-contrastive learning, as in R3M): from one demonstration take frames
//! o_i, o_j, o_k with i < j < k, and a frame of another demonstration; the anchor o_i must be
//! closer (negative L2 distance) to o_j than to o_k or to the other demonstration's frame.

use crate::Result;
use crate::models::encoder::{EncoderConfig, EncoderInput, ViTacT};
use crate::models::losses::info_nce_neg_l2;
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TclConfig {
    pub encoder: EncoderConfig,
}

/// Frames of a TCL batch: four encoder inputs of the same batch size.
#[derive(Debug, Clone)]
pub struct TclBatch {
    pub anchor: EncoderInput,
    pub closer: EncoderInput,
    pub farther: EncoderInput,
    pub other_demo: EncoderInput,
}

#[derive(Debug, Clone)]
pub struct TclModel {
    pub encoder: ViTacT,
}

impl TclModel {
    pub fn new(config: &TclConfig, vb: candle_nn::VarBuilder) -> Result<Self> {
        Ok(Self { encoder: ViTacT::new(&config.encoder, vb.pp("encoder"))? })
    }

    /// InfoNCE over [closer, farther, other_demo] with `closer` the positive; all four frame sets
    /// are encoded in one batch.
    pub fn loss(&self, batch: &TclBatch) -> Result<Tensor> {
        let groups = [&batch.anchor, &batch.closer, &batch.farther, &batch.other_demo];
        let b = batch.anchor.images.dim(0)?;
        let images = Tensor::cat(&groups.map(|g| &g.images), 0)?;
        let tactile = groups
            .iter()
            .map(|g| g.tactile.as_ref())
            .collect::<Option<Vec<_>>>()
            .map(|t| Tensor::cat(&t, 0))
            .transpose()?;
        let z = self.encoder.forward(&EncoderInput { images, tactile })?;
        let anchor = z.narrow(0, 0, b)?;
        let candidates = Tensor::stack(&[z.narrow(0, b, b)?, z.narrow(0, 2 * b, b)?, z.narrow(0, 3 * b, b)?], 1)?;
        Ok(info_nce_neg_l2(&anchor, &candidates)?)
    }
}
