//! The denoising network: a 2-D U-Net with residual blocks, group norm, and noise-level and
//! action conditioning injected by adaptive group norm (DIAMOND's design).

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::interpolate::{Interpolate2dConfig, InterpolateMode};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use schemars::JsonSchema;

use super::kernels::{conv2d as conv, norm_act};
use serde::{Deserialize, Serialize};

pub use super::kernels::Activation;

const NOISE_FEATURES: usize = 64;

/// Shape of a U-Net.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct UNetConfig {
    /// Channels per resolution level (multiples of 8); each level after the first halves the
    /// resolution.
    pub channels: Vec<usize>,
    /// Residual blocks per level.
    pub blocks: usize,
    /// Width of the conditioning vector.
    pub cond_dim: usize,
    pub in_channels: usize,
    pub out_channels: usize,
    /// Width of the extra conditioning input (the encoded action).
    pub cond_inputs: usize,
    /// Also tile the conditioning input over the image as extra input channels, so the first
    /// convolution sees the action beside every pixel (besides adaptive group norm).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub cond_planes: bool,
    /// The nonlinearity (DIAMOND's SiLU by default).
    #[serde(default, skip_serializing_if = "Activation::is_silu")]
    pub activation: Activation,
}

impl UNetConfig {
    /// What can be checked before the frame size is known.
    pub fn validate_shape(
        channels: &[usize],
        blocks: usize,
        cond_dim: usize,
    ) -> Result<(), super::ModelError> {
        if channels.is_empty() || channels.iter().any(|c| *c == 0 || c % 8 != 0) {
            return Err(super::ModelError::Invalid(format!(
                "channels {channels:?} must be non-empty multiples of 8"
            )));
        }
        if blocks == 0 || cond_dim == 0 {
            return Err(super::ModelError::Invalid(
                "blocks and cond_dim must be at least 1".into(),
            ));
        }
        Ok(())
    }

    /// [`Self::validate_shape`], and that `image_size` halves cleanly at every level.
    pub fn validate(&self, image_size: usize) -> Result<(), super::ModelError> {
        Self::validate_shape(&self.channels, self.blocks, self.cond_dim)?;
        let factor = 1usize << (self.channels.len() - 1);
        if !image_size.is_multiple_of(factor) {
            return Err(super::ModelError::Invalid(format!(
                "image size {image_size} is not divisible by {factor} ({} levels)",
                self.channels.len()
            )));
        }
        Ok(())
    }
}

/// A 3x3 convolution padded to keep the size (halving it at stride 2).
pub(crate) fn conv3(cin: usize, cout: usize, stride: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(device)
}

fn norm(channels: usize, device: &Device) -> GroupNorm {
    GroupNormConfig::new(8.min(channels), channels).init(device)
}

#[derive(Module, Debug)]
pub struct ResBlock {
    norm1: GroupNorm,
    conv1: Conv2d,
    /// Scale and shift of the second norm, from the conditioning vector.
    ada: Linear,
    norm2: GroupNorm,
    conv2: Conv2d,
    skip: Option<Conv2d>,
    #[module(skip)]
    activation: Activation,
}

impl ResBlock {
    fn new(cin: usize, cout: usize, config: &UNetConfig, device: &Device) -> ResBlock {
        Self::with(cin, cout, config.cond_dim, config.activation, device)
    }

    /// A block from `cin` to `cout` channels whose second norm is scaled and shifted by a
    /// `cond_dim`-wide conditioning vector.
    pub(crate) fn with(
        cin: usize,
        cout: usize,
        cond_dim: usize,
        activation: Activation,
        device: &Device,
    ) -> ResBlock {
        ResBlock {
            activation,
            norm1: norm(cin, device),
            conv1: conv3(cin, cout, 1, device),
            ada: LinearConfig::new(cond_dim, 2 * cout).init(device),
            norm2: norm(cout, device),
            conv2: conv3(cout, cout, 1, device),
            skip: (cin != cout).then(|| Conv2dConfig::new([cin, cout], [1, 1]).init(device)),
        }
    }

    pub(crate) fn forward(&self, x: Tensor<4>, cond: Tensor<2>) -> Tensor<4> {
        let [b, _, _, _] = x.dims();
        let act = self.activation;
        let h = conv(&self.conv1, norm_act(&self.norm1, x.clone(), None, act));
        let c = h.dims()[1];
        let ada = self.ada.forward(cond);
        let scale = ada.clone().slice([0..b, 0..c]);
        let shift = ada.slice([0..b, c..2 * c]);
        let h = conv(
            &self.conv2,
            norm_act(&self.norm2, h, Some((scale, shift)), act),
        );
        let s = match &self.skip {
            Some(skip) => conv(skip, x),
            None => x,
        };
        h + s
    }
}

#[derive(Module, Debug)]
pub struct Level {
    blocks: Vec<ResBlock>,
    /// Down: strided conv after the blocks. Up: conv after nearest upsampling, before them.
    resample: Option<Conv2d>,
}

#[derive(Module, Debug)]
pub struct UNet {
    noise_in: Linear,
    noise_out: Linear,
    cond_in: Linear,
    conv_in: Conv2d,
    down: Vec<Level>,
    mid: Vec<ResBlock>,
    up: Vec<Level>,
    norm_out: GroupNorm,
    conv_out: Conv2d,
    #[module(skip)]
    activation: Activation,
    #[module(skip)]
    cond_planes: bool,
}

impl UNet {
    pub fn new(config: &UNetConfig, device: &Device) -> UNet {
        let ch = &config.channels;
        let n = ch.len();
        let down = (0..n)
            .map(|i| {
                let cin = if i == 0 { ch[0] } else { ch[i - 1] };
                Level {
                    blocks: (0..config.blocks)
                        .map(|k| {
                            ResBlock::new(if k == 0 { cin } else { ch[i] }, ch[i], config, device)
                        })
                        .collect(),
                    resample: (i + 1 < n).then(|| conv3(ch[i], ch[i], 2, device)),
                }
            })
            .collect();
        let mid = vec![
            ResBlock::new(ch[n - 1], ch[n - 1], config, device),
            ResBlock::new(ch[n - 1], ch[n - 1], config, device),
        ];
        // Up levels in the order they run: deepest first.
        let up = (0..n)
            .rev()
            .map(|i| {
                let below = if i + 1 < n { ch[i + 1] } else { ch[n - 1] };
                Level {
                    resample: (i + 1 < n).then(|| conv3(below, below, 1, device)),
                    blocks: (0..config.blocks)
                        .map(|k| {
                            ResBlock::new(
                                if k == 0 { below + ch[i] } else { ch[i] },
                                ch[i],
                                config,
                                device,
                            )
                        })
                        .collect(),
                }
            })
            .collect();
        let planes = if config.cond_planes {
            config.cond_inputs
        } else {
            0
        };
        UNet {
            noise_in: LinearConfig::new(NOISE_FEATURES, config.cond_dim).init(device),
            noise_out: LinearConfig::new(config.cond_dim, config.cond_dim).init(device),
            cond_in: LinearConfig::new(config.cond_inputs.max(1), config.cond_dim).init(device),
            conv_in: conv3(config.in_channels + planes, ch[0], 1, device),
            cond_planes: config.cond_planes,
            down,
            mid,
            up,
            norm_out: norm(ch[0], device),
            conv_out: conv3(ch[0], config.out_channels, 1, device),
            activation: config.activation,
        }
    }

    /// Sinusoidal features of the noise level: [B] -> [B, 64].
    fn noise_features(c_noise: Tensor<1>) -> Tensor<2> {
        let device = c_noise.device();
        let b = c_noise.dims()[0];
        let half = NOISE_FEATURES / 2;
        let freqs: Vec<f32> = (0..half)
            .map(|k| (-(10000f32).ln() * k as f32 / half as f32).exp() * 1000.0)
            .collect();
        let freqs =
            Tensor::<1>::from_data(TensorData::new(freqs, [half]), &device).reshape([1, half]);
        let arg = c_noise.reshape([b, 1]) * freqs;
        Tensor::cat(vec![arg.clone().sin(), arg.cos()], 1)
    }

    /// x: [B, in_channels, H, W]; c_noise: [B]; cond: [B, cond_inputs].
    pub fn forward(&self, x: Tensor<4>, c_noise: Tensor<1>, cond: Tensor<2>) -> Tensor<4> {
        let act = self.activation;
        let noise = self
            .noise_out
            .forward(act.apply(self.noise_in.forward(Self::noise_features(c_noise))));
        let x = if self.cond_planes {
            let [b, _, hh, ww] = x.dims();
            let k = cond.dims()[1];
            let planes = cond.clone().reshape([b, k, 1, 1]).expand([b, k, hh, ww]);
            Tensor::cat(vec![x, planes], 1)
        } else {
            x
        };
        let cond = act.apply(noise + self.cond_in.forward(cond));
        let mut h = conv(&self.conv_in, x);
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            for block in &level.blocks {
                h = block.forward(h, cond.clone());
            }
            skips.push(h.clone());
            if let Some(resample) = &level.resample {
                h = conv(resample, h);
            }
        }
        for block in &self.mid {
            h = block.forward(h, cond.clone());
        }
        for level in &self.up {
            if let Some(resample) = &level.resample {
                let [_, _, hh, ww] = h.dims();
                let up = Interpolate2dConfig::new()
                    .with_output_size(Some([hh * 2, ww * 2]))
                    .with_mode(InterpolateMode::Nearest)
                    .with_align_corners(false)
                    .init();
                h = conv(resample, up.forward(h));
            }
            let skip = skips.pop().expect("one skip per level");
            h = Tensor::cat(vec![h, skip], 1);
            for block in &level.blocks {
                h = block.forward(h, cond.clone());
            }
        }
        conv(&self.conv_out, norm_act(&self.norm_out, h, None, act))
    }
}
