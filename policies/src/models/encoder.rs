//! ViTacT: the visuo-tactile encoder. One token per camera view from a ResNet-style CNN, one token
//! per finger from 1D convolutions over its taxels, fused by a transformer decoder whose learned
//! query tokens attend to the view and tactile tokens; the queries become the latent state x_t.

use crate::nn::GroupNorm;
use crate::nn::add_bias;
use crate::nn::{Conv2d, DecoderLayer, LayerNorm, Linear, ResidualBlock2d, conv1d_same, groups_for, linear};
use crate::{PolicyError, Result};
use candle_core::{D, DType, Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

/// How a CNN turns its last feature map into a vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pooling {
    /// The mean over positions: keeps what is in view, loses where it is.
    Average,
    /// Spatial softmax (Levine et al.; Diffusion Policy's and robomimic's image encoders): a 1x1
    /// convolution to `keypoints` maps, a softmax over each map's positions, and each map's
    /// expected (x, y) in [-1, 1]. Keeps where things are, which grasping needs.
    SpatialSoftmax { keypoints: usize },
}

/// A ResNet-style image trunk: a stride-2 stem, residual stages (the first block of each has its
/// stage's stride), a pooling and a linear projection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CnnConfig {
    /// Output channels of the stem and of each stage.
    pub channels: Vec<usize>,
    /// Stride of each stage's first block (one per stage: `channels.len() - 1` values).
    pub stage_strides: Vec<usize>,
    /// Residual blocks per stage.
    pub blocks_per_stage: usize,
    pub pooling: Pooling,
}

impl CnnConfig {
    /// Sized for a 2-core CPU: 16-32-64-128 channels, one block a stage, and the last stage at
    /// the resolution of the one before so that a 32 px image leaves a 4x4 map for the keypoints.
    pub fn small() -> Self {
        Self {
            channels: vec![16, 32, 64, 128],
            stage_strides: vec![2, 2, 1],
            blocks_per_stage: 1,
            pooling: Pooling::SpatialSoftmax { keypoints: 32 },
        }
    }

    /// ResNet-18's widths and depth (64-64-128-256-512, two blocks a stage), with Diffusion
    /// Policy's 32-keypoint spatial softmax in place of global average pooling.
    pub fn resnet18() -> Self {
        Self {
            channels: vec![64, 64, 128, 256, 512],
            stage_strides: vec![1, 2, 2, 2],
            blocks_per_stage: 2,
            pooling: Pooling::SpatialSoftmax { keypoints: 32 },
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(PolicyError::Config(m));
        if self.channels.is_empty() || self.channels.contains(&0) {
            return bad(format!("CNN channels must be positive, got {:?}", self.channels));
        }
        if self.stage_strides.len() + 1 != self.channels.len() || self.stage_strides.contains(&0) {
            return bad(format!(
                "CNN stage_strides {:?} must give a positive stride for each of the {} stages",
                self.stage_strides,
                self.channels.len() - 1
            ));
        }
        if self.pooling == (Pooling::SpatialSoftmax { keypoints: 0 }) {
            return bad("spatial softmax needs at least one keypoint".into());
        }
        Ok(())
    }
}

/// Spatial softmax over [B, C, H, W] maps: [B, 2C], each map's expected x then y in [-1, 1].
pub fn spatial_softmax(maps: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = maps.dims4()?;
    let grid = |n: usize| -> Result<Vec<f32>> {
        Ok((0..n).map(|i| if n == 1 { 0.0 } else { -1.0 + 2.0 * i as f32 / (n - 1) as f32 }).collect())
    };
    let (xs, ys) = (grid(w)?, grid(h)?);
    let position: Vec<f32> = (0..h * w).flat_map(|i| [xs[i % w], ys[i / w]]).collect();
    let position = Tensor::from_vec(position, (h * w, 2), maps.device())?;
    let weights = crate::nn::softmax_last_dim(&maps.reshape((b * c, h * w))?)?;
    Ok(weights.matmul(&position)?.reshape((b, 2 * c))?)
}

#[derive(Debug, Clone)]
pub struct Cnn {
    stem: Conv2d,
    stem_norm: GroupNorm,
    blocks: Vec<ResidualBlock2d>,
    /// The 1x1 convolution to keypoint maps, for spatial softmax pooling.
    keypoints: Option<Conv2d>,
    proj: Linear,
}

impl Cnn {
    pub fn new(config: &CnnConfig, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        config.validate()?;
        let Some((&stem_ch, stages)) = config.channels.split_first() else {
            return Err(PolicyError::Config("a CNN needs at least one channel count".into()));
        };
        let stem = Conv2d::new(3, stem_ch, 3, 2, 1, vb.pp("stem"))?;
        let stem_norm = GroupNorm::new(groups_for(stem_ch), stem_ch, 1e-5, vb.pp("stem_norm"))?.with_relu();
        let mut blocks = Vec::new();
        let mut input = stem_ch;
        for (s, (&output, &stage_stride)) in stages.iter().zip(&config.stage_strides).enumerate() {
            for b in 0..config.blocks_per_stage.max(1) {
                let stride = if b == 0 { stage_stride } else { 1 };
                blocks.push(ResidualBlock2d::new(input, output, stride, vb.pp(format!("stage{s}.block{b}")))?);
                input = output;
            }
        }
        let (keypoints, pooled) = match config.pooling {
            Pooling::Average => (None, input),
            Pooling::SpatialSoftmax { keypoints } => {
                (Some(Conv2d::new(input, keypoints, 1, 1, 0, vb.pp("keypoints"))?), 2 * keypoints)
            }
        };
        let proj = linear(pooled, out_dim, vb.pp("proj"))?;
        Ok(Self { stem, stem_norm, blocks, keypoints, proj })
    }

    /// Images [B, 3, H, W] in [0, 1] to features [B, out_dim].
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        // To [-1, 1] in one pass: 2x - 1 rounds as (x - 0.5) * 2 does, to the same values on [0, 1].
        let mut x = self.stem_norm.forward(&self.stem.forward(&images.affine(2.0, -1.0)?)?)?;
        for block in &self.blocks {
            x = block.forward(&x)?;
        }
        let pooled = match &self.keypoints {
            None => x.mean(D::Minus1)?.mean(D::Minus1)?,
            Some(keypoints) => spatial_softmax(&keypoints.forward(&x)?)?,
        };
        Ok(self.proj.forward(&pooled)?)
    }
}

/// The encoder's shape. `small` is the default, sized for a 2-core CPU; `paper` follows the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Camera views per observation.
    pub views: usize,
    /// One CNN for every view (true) or one per view.
    pub shared_cnn: bool,
    pub cnn: CnnConfig,
    /// Whether tactile tokens are used: off gives the no-tactile condition with the same code.
    pub tactile: bool,
    /// Fingers (tactile pads) per observation.
    pub fingers: usize,
    /// Taxels per pad.
    pub taxels: usize,
    /// Channels of the two 1D convolutions over a pad's taxels.
    pub tactile_channels: [usize; 2],
    /// Width of the tokens inside the transformer.
    pub token_dim: usize,
    pub heads: usize,
    pub layers: usize,
    /// Learned query tokens of the decoder.
    pub queries: usize,
    /// Dimension d of the latent state x_t.
    pub latent_dim: usize,
    /// A linear map of the view tokens added to the latent beside the decoder's queries, so the
    /// latent can keep linearly what the CNNs see; off in both presets (configs saved before it
    /// existed read as off).
    #[serde(default)]
    pub token_skip: bool,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self::small()
    }
}

impl EncoderConfig {
    pub fn small() -> Self {
        Self {
            views: 3,
            shared_cnn: true,
            cnn: CnnConfig::small(),
            tactile: true,
            fingers: 2,
            taxels: 16,
            tactile_channels: [16, 32],
            token_dim: 64,
            heads: 4,
            layers: 2,
            queries: 2,
            latent_dim: 64,
            token_skip: false,
        }
    }

    pub fn paper() -> Self {
        Self {
            shared_cnn: false,
            cnn: CnnConfig::resnet18(),
            tactile_channels: [32, 64],
            token_dim: 256,
            heads: 8,
            layers: 4,
            queries: 4,
            latent_dim: 256,
            ..Self::small()
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(PolicyError::Config(m));
        if self.views == 0 || self.queries == 0 || self.latent_dim == 0 || self.layers == 0 {
            return bad("views, queries, layers and latent_dim must be positive".into());
        }
        if self.heads == 0 || !self.token_dim.is_multiple_of(self.heads) {
            return bad(format!("token_dim {} is not divisible into {} heads", self.token_dim, self.heads));
        }
        if self.tactile && (self.fingers == 0 || self.taxels == 0) {
            return bad("tactile input needs fingers and taxels".into());
        }
        self.cnn.validate()
    }
}

/// One observation batch for the encoder.
#[derive(Debug, Clone)]
pub struct EncoderInput {
    /// [B, views, 3, H, W], values in [0, 1].
    pub images: Tensor,
    /// [B, fingers, taxels], normalised readings; ignored when tactile is off.
    pub tactile: Option<Tensor>,
}

#[derive(Debug, Clone)]
pub struct TactileEncoder {
    conv1: crate::nn::Conv1d,
    conv2: crate::nn::Conv1d,
    proj: Linear,
}

impl TactileEncoder {
    fn new(config: &EncoderConfig, vb: VarBuilder) -> Result<Self> {
        let [c1, c2] = config.tactile_channels;
        Ok(Self {
            conv1: conv1d_same(1, c1, 3, vb.pp("conv1"))?,
            conv2: conv1d_same(c1, c2, 3, vb.pp("conv2"))?,
            proj: linear(c2, config.token_dim, vb.pp("proj"))?,
        })
    }

    /// [B, fingers, taxels] to tokens [B, fingers, token_dim].
    fn forward(&self, tactile: &Tensor) -> Result<Tensor> {
        let (b, fingers, taxels) = tactile.dims3()?;
        let x = tactile.reshape((b * fingers, 1, taxels))?;
        let x = self.conv1.forward(&x)?.relu()?;
        let x = self.conv2.forward(&x)?.relu()?.mean(D::Minus1)?;
        Ok(self.proj.forward(&x)?.reshape((b, fingers, ()))?)
    }
}

#[derive(Debug, Clone)]
pub struct ViTacT {
    config: EncoderConfig,
    cnns: Vec<Cnn>,
    tactile: Option<TactileEncoder>,
    /// Learned embedding of each token's source: one per view, then one per finger.
    source_embedding: Tensor,
    queries: Tensor,
    layers: Vec<DecoderLayer>,
    norm: LayerNorm,
    out: Linear,
    /// The view tokens' linear path into the latent, when `token_skip` is on.
    token_skip: Option<Linear>,
}

impl ViTacT {
    pub fn new(config: &EncoderConfig, vb: VarBuilder) -> Result<Self> {
        config.validate()?;
        let cnn_count = if config.shared_cnn { 1 } else { config.views };
        let cnns = (0..cnn_count)
            .map(|i| Cnn::new(&config.cnn, config.token_dim, vb.pp(format!("cnn{i}"))))
            .collect::<Result<_>>()?;
        let tactile = config.tactile.then(|| TactileEncoder::new(config, vb.pp("tactile"))).transpose()?;
        let sources = config.views + if config.tactile { config.fingers } else { 0 };
        let init = candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 };
        Ok(Self {
            source_embedding: vb.get_with_hints((sources, config.token_dim), "source_embedding", init)?,
            queries: vb.get_with_hints((config.queries, config.token_dim), "queries", init)?,
            layers: (0..config.layers)
                .map(|i| DecoderLayer::new(config.token_dim, config.heads, vb.pp(format!("layer{i}"))))
                .collect::<candle_core::Result<_>>()?,
            norm: LayerNorm::new(config.token_dim, vb.pp("norm"))?,
            out: linear(config.queries * config.token_dim, config.latent_dim, vb.pp("out"))?,
            token_skip: config
                .token_skip
                .then(|| linear(config.views * config.token_dim, config.latent_dim, vb.pp("token_skip")))
                .transpose()?,
            config: config.clone(),
            cnns,
            tactile,
        })
    }

    pub fn config(&self) -> &EncoderConfig {
        &self.config
    }

    /// The camera views' tokens before the transformer fuses them, [B, views, token_dim]: what the
    /// CNNs see, for probing where a representation loses it.
    pub fn view_tokens(&self, images: &Tensor) -> Result<Tensor> {
        let dims = images.dims();
        let &[b, views, 3, _, _] = dims else {
            return Err(PolicyError::Shape {
                name: "images",
                got: dims.to_vec(),
                expected: "[B, views, 3, H, W]".into(),
            });
        };
        if views != self.config.views {
            return Err(PolicyError::Shape {
                name: "images",
                got: dims.to_vec(),
                expected: format!("{} views", self.config.views),
            });
        }
        if self.config.shared_cnn {
            let flat = images.reshape((b * views, 3, dims[3], dims[4]))?;
            Ok(self.cnns[0].forward(&flat)?.reshape((b, views, ()))?)
        } else {
            let per_view = (0..views)
                .map(|v| self.cnns[v].forward(&images.narrow(1, v, 1)?.squeeze(1)?))
                .collect::<Result<Vec<_>>>()?;
            Ok(Tensor::stack(&per_view, 1)?)
        }
    }

    /// The latent state x_t, [B, latent_dim].
    pub fn forward(&self, input: &EncoderInput) -> Result<Tensor> {
        let view_tokens = self.view_tokens(&input.images)?;
        let b = view_tokens.dim(0)?;
        let tokens = match (&self.tactile, &input.tactile) {
            (Some(encoder), Some(tactile)) => {
                let expected = [b, self.config.fingers, self.config.taxels];
                if tactile.dims() != expected {
                    return Err(PolicyError::Shape {
                        name: "tactile",
                        got: tactile.dims().to_vec(),
                        expected: format!("{expected:?}"),
                    });
                }
                Tensor::cat(&[&view_tokens, &encoder.forward(tactile)?], 1)?
            }
            (Some(_), None) => {
                return Err(PolicyError::Shape {
                    name: "tactile",
                    got: vec![],
                    expected: "a tactile tensor (tactile is on)".into(),
                });
            }
            (None, _) => view_tokens.clone(),
        };
        // Every sample's tokens plus the source embeddings, and every sample's copy of the
        // queries, as biases over the batch: their gradients sum over it row by row (candle's
        // broadcast and repeat take those sums as a strided reduction and as a node per sample).
        let context = add_bias(&tokens, &self.source_embedding.flatten_all()?, 1)?;
        let zeros = Tensor::zeros((b, self.config.queries, self.config.token_dim), DType::F32, self.queries.device())?;
        let mut queries = add_bias(&zeros, &self.queries.flatten_all()?, 1)?;
        for layer in &self.layers {
            queries = layer.forward(&queries, &context)?;
        }
        let queries = self.norm.forward(&queries)?.reshape((b, ()))?;
        let latent = self.out.forward(&queries)?;
        match &self.token_skip {
            Some(skip) => Ok((latent + skip.forward(&view_tokens.flatten_from(1)?)?)?),
            None => Ok(latent),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn spatial_softmax_gives_each_maps_expected_position() {
        // Map 0 peaks at row 0, column 2 of a 2x3 grid (x = 1, y = -1); map 1 is flat (centre).
        // Map 2 weighs columns 0 and 1 of row 1 equally: x = (-1 + 0) / 2, y = 1.
        let (peak, low) = (30f32, -30f32);
        let maps = Tensor::new(
            &[[
                [[low, low, peak], [low, low, low]],
                [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
                [[low, low, low], [peak, peak, low]],
            ]],
            &Device::Cpu,
        )
        .expect("maps");
        let got = spatial_softmax(&maps).expect("pool").flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v");
        let want = [1.0, -1.0, 0.0, 0.0, -0.5, 1.0];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-5, "{got:?} != {want:?}");
        }
    }

    #[test]
    fn a_token_skip_adds_its_own_weights_and_configs_saved_without_it_read_as_off() {
        let params = |token_skip: bool| {
            let params = crate::params::Params::new(0, &Device::Cpu);
            ViTacT::new(&EncoderConfig { token_skip, ..EncoderConfig::small() }, params.var_builder())
                .expect("encoder");
            params.count().expect("count")
        };
        let small = EncoderConfig::small();
        // One 192 x 64 map and its bias: the three 64-wide view tokens into the 64-wide latent.
        assert_eq!(params(true) - params(false), 3 * 64 * 64 + 64);
        let mut saved = serde_json::to_value(&small).expect("json");
        saved.as_object_mut().expect("object").remove("token_skip");
        let read: EncoderConfig = serde_json::from_value(saved).expect("read");
        assert_eq!(read, small);
    }

    #[test]
    fn cnn_configs_with_mismatched_strides_or_no_keypoints_are_refused() {
        let mut config = CnnConfig::small();
        config.stage_strides.pop();
        assert!(matches!(config.validate(), Err(PolicyError::Config(m)) if m.contains("stage_strides")));
        let config = CnnConfig { pooling: Pooling::SpatialSoftmax { keypoints: 0 }, ..CnnConfig::small() };
        assert!(matches!(config.validate(), Err(PolicyError::Config(m)) if m.contains("keypoint")));
        assert!(CnnConfig::small().validate().is_ok() && CnnConfig::resnet18().validate().is_ok());
    }
}
