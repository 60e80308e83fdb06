//! The reward model: a small CNN that says whether a frame shows the task solved (World4RL
//! uses a ResNet-18 on larger frames; at 32-96 pixels four strided convolutions suffice).
//! Trained with class-balanced binary cross-entropy; frozen after training.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, silu};
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use super::world_model::push_frame;
use crate::data::trajectory::Episode;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardSpec {
    pub image_size: usize,
    pub channels: usize,
}

/// 3x3 convolutions of stride 2 between consecutive `widths`, each halving the frame: the
/// encoder of the reward model and of the policy.
pub fn strided_convs(widths: &[usize], device: &Device) -> Vec<Conv2d> {
    widths
        .windows(2)
        .map(|w| {
            Conv2dConfig::new([w[0], w[1]], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        })
        .collect()
}

#[derive(Module, Debug)]
pub struct RewardModel {
    convs: Vec<Conv2d>,
    head: Linear,
}

impl RewardModel {
    pub fn new(spec: &RewardSpec, device: &Device) -> RewardModel {
        let c = spec.channels;
        let widths = [3, c, 2 * c, 2 * c, 2 * c];
        let convs = strided_convs(&widths, device);
        RewardModel {
            convs,
            head: LinearConfig::new(2 * c, 1).init(device),
        }
    }

    /// Logits [B] for frames [B, 3, H, W] in [-1, 1].
    pub fn logits(&self, frames: Tensor<4>) -> Tensor<1> {
        let mut h = frames;
        for conv in &self.convs {
            h = silu(conv.forward(h));
        }
        let [b, c, hh, ww] = h.dims();
        let pooled = h.reshape([b, c, hh * ww]).mean_dim(2).reshape([b, c]);
        let out = self.head.forward(pooled);
        out.reshape([b])
    }

    /// P(success) per frame.
    pub fn probability(&self, frames: Tensor<4>) -> Vec<f32> {
        sigmoid(self.logits(frames))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default()
    }
}

/// Every frame of the episodes with its label: does this frame show success? Row t's
/// `next.success` describes frame t + 1; the first frame of an episode is never a success.
pub fn labelled_frames(episodes: &[Episode]) -> Vec<(&[u8], bool)> {
    let mut out = Vec::new();
    for e in episodes {
        for (t, f) in e.frames.iter().enumerate() {
            let label = t > 0 && e.frames[t - 1].success;
            out.push((f.image.as_slice(), label));
        }
    }
    out
}

pub fn frames_tensor(frames: &[&[u8]], size: usize, device: &Device) -> Tensor<4> {
    let mut data = Vec::with_capacity(frames.len() * 3 * size * size);
    for f in frames {
        push_frame(f, size, &mut data);
    }
    Tensor::from_data(TensorData::new(data, [frames.len(), 3, size, size]), device)
}

/// How to train the reward model.
#[derive(Clone, Copy, Debug)]
pub struct RewardTraining {
    pub steps: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub seed: u64,
}

/// Trains with class-balanced BCE: each batch draws positives and negatives equally, so the
/// rare success frames are not drowned out. Calls `on_step(step, loss)`.
pub fn train(
    spec: &RewardSpec,
    data: &[(&[u8], bool)],
    how: RewardTraining,
    device: &Device,
    on_step: &mut dyn FnMut(usize, f32),
) -> Result<RewardModel, String> {
    let RewardTraining {
        steps,
        batch_size,
        lr,
        seed,
    } = how;
    let positives: Vec<&[u8]> = data.iter().filter(|d| d.1).map(|d| d.0).collect();
    let negatives: Vec<&[u8]> = data.iter().filter(|d| !d.1).map(|d| d.0).collect();
    if positives.is_empty() || negatives.is_empty() {
        return Err(format!(
            "the reward model needs success and failure frames; got {} and {}",
            positives.len(),
            negatives.len()
        ));
    }
    device.seed(seed);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut model = RewardModel::new(spec, device);
    let mut optim = AdamConfig::new().init();
    let half = (batch_size / 2).max(1);
    for step in 0..steps {
        let mut frames: Vec<&[u8]> = Vec::with_capacity(2 * half);
        let mut labels = Vec::with_capacity(2 * half);
        for _ in 0..half {
            frames.push(positives[rng.random_range(0..positives.len())]);
            labels.push(1.0f32);
            frames.push(negatives[rng.random_range(0..negatives.len())]);
            labels.push(0.0);
        }
        let x = frames_tensor(&frames, spec.image_size, device);
        let y = Tensor::<1>::from_data(TensorData::new(labels, [2 * half]), device);
        let z = model.logits(x);
        // Numerically stable BCE with logits: max(z, 0) - z y + log(1 + exp(-|z|)).
        let loss =
            (z.clone().clamp_min(0.0) - z.clone() * y + (z.abs().neg().exp() + 1.0).log()).mean();
        on_step(step, loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(lr, model, grads);
    }
    Ok(model)
}
