//! The latent world model: each frame encoded to a small grid of features (a quarter of the
//! frame's side), the next grid predicted from the last ones and the action by residual blocks
//! conditioned on the action (adaptive group norm, as the U-Net's), and decoded back to a
//! frame. One deterministic pass per imagined step, no sampling. It is trained end to end on
//! rollouts of `unroll` steps that go on from its own decoded frames, re-encoded as imagination
//! re-encodes them, so the errors it learns to correct are the ones it makes when it imagines
//! (DreamerV3 and IRIS roll a latent forward; here every step passes through the frame, which
//! is what the policy and the judges read). Knows nothing about pipelines or YAML.

use burn::nn::conv::Conv2d;
use burn::nn::interpolate::{Interpolate2dConfig, InterpolateMode};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use rand_pcg::Pcg64;

pub use super::context::LatentConfig;
use super::context::{Window, WorldModelSpec, noised_context_of, push_frame};
use super::kernels::{conv2d as conv, norm_act, silu};
use super::unet::{Activation, ResBlock, conv3};
use crate::data::trajectory::Episode;

fn up2(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    Interpolate2dConfig::new()
        .with_output_size(Some([2 * h, 2 * w]))
        .with_mode(InterpolateMode::Nearest)
        .with_align_corners(false)
        .init()
        .forward(x)
}

#[derive(Module, Debug)]
pub struct LatentNet {
    /// Frame -> grid: full, half and quarter resolution, then a 3x3 to the latent channels.
    encoder: Vec<Conv2d>,
    to_latent: Conv2d,
    /// The action's conditioning vector for the blocks.
    action_in: Linear,
    action_out: Linear,
    dynamics_in: Conv2d,
    blocks: Vec<ResBlock>,
    dynamics_norm: GroupNorm,
    dynamics_out: Conv2d,
    /// Grid -> frame: quarter, half and full resolution.
    from_latent: Conv2d,
    decoder: Vec<Conv2d>,
    to_frame: Conv2d,
}

impl LatentNet {
    pub fn new(spec: &WorldModelSpec, config: &LatentConfig, device: &Device) -> LatentNet {
        let c = config.channels;
        let z = config.latent_channels;
        let h = config.hidden;
        let width = spec.encoder.width();
        let grids = spec.context_frames + usize::from(spec.reference_frame);
        LatentNet {
            encoder: vec![
                conv3(3, c, 1, device),
                conv3(c, 2 * c, 2, device),
                conv3(2 * c, 2 * c, 2, device),
            ],
            to_latent: conv3(2 * c, z, 1, device),
            action_in: LinearConfig::new(width.max(1), h).init(device),
            action_out: LinearConfig::new(h, h).init(device),
            dynamics_in: conv3(grids * z + width, h, 1, device),
            blocks: (0..config.blocks)
                .map(|_| ResBlock::with(h, h, h, Activation::Silu, device))
                .collect(),
            dynamics_norm: GroupNormConfig::new(8.min(h), h).init(device),
            dynamics_out: conv3(h, z, 1, device),
            from_latent: conv3(z, 2 * c, 1, device),
            decoder: vec![conv3(2 * c, 2 * c, 1, device), conv3(2 * c, c, 1, device)],
            to_frame: conv3(c, 3, 1, device),
        }
    }

    /// Frames [B, 3, S, S] in [-1, 1] -> grids [B, latent_channels, S / 4, S / 4].
    pub fn encode(&self, frames: Tensor<4>) -> Tensor<4> {
        let mut h = frames;
        for layer in &self.encoder {
            h = silu(conv(layer, h));
        }
        conv(&self.to_latent, h)
    }

    /// Grids -> frames (not clamped: training sees the raw output).
    pub fn decode(&self, grids: Tensor<4>) -> Tensor<4> {
        let h = silu(conv(&self.from_latent, grids));
        let h = silu(conv(&self.decoder[0], up2(h)));
        let h = silu(conv(&self.decoder[1], up2(h)));
        conv(&self.to_frame, h)
    }

    /// The next grid from the context's grids ([B, grids * latent_channels, s, s], the last
    /// frame's last among the context frames, the reference's after them) and the encoded
    /// action [B, width]: the last frame's grid plus the predicted change.
    fn next(&self, grids: Tensor<4>, last: Tensor<4>, action: Tensor<2>) -> Tensor<4> {
        let [b, _, s, _] = grids.dims();
        let width = action.dims()[1];
        let planes = action
            .clone()
            .reshape([b, width, 1, 1])
            .expand([b, width, s, s]);
        let cond = self
            .action_out
            .forward(silu(self.action_in.forward(action)));
        let mut h = conv(&self.dynamics_in, Tensor::cat(vec![grids, planes], 1));
        for block in &self.blocks {
            h = block.forward(h, cond.clone());
        }
        let change = conv(
            &self.dynamics_out,
            norm_act(&self.dynamics_norm, h, None, Activation::Silu),
        );
        last + change
    }

    /// Encodes each 3-channel frame of a context [B, 3 * n, S, S] -> [B, n * z, s, s].
    fn encode_context(&self, context: Tensor<4>) -> Tensor<4> {
        let [b, channels, size, _] = context.dims();
        let n = channels / 3;
        let frames = context.reshape([b * n, 3, size, size]);
        let grids = self.encode(frames);
        let [_, z, s, _] = grids.dims();
        grids.reshape([b, n * z, s, s])
    }

    /// The next frames of a batch: `context` [B, ctx, H, W] in [-1, 1] (the context frames, then
    /// the reference frame if the spec has one), `actions` encoded [B, width]. Returns
    /// [B, 3, H, W] clamped to [-1, 1].
    pub fn predict(
        &self,
        spec: &WorldModelSpec,
        context: Tensor<4>,
        actions: Tensor<2>,
    ) -> Tensor<4> {
        let grids = self.encode_context(context);
        let [b, _, s, _] = grids.dims();
        let z = grids.dims()[1] / (spec.context_frames + usize::from(spec.reference_frame));
        let last_at = (spec.context_frames - 1) * z;
        let last = grids
            .clone()
            .slice([0..b, last_at..last_at + z, 0..s, 0..s]);
        self.decode(self.next(grids, last, actions))
            .clamp(-1.0, 1.0)
    }

    /// The training loss of a batch of [`Sequences`]: the squared error of every frame of each
    /// rollout (imagined from the real context, each step's frame re-encoded into the context
    /// of the next, as [`Self::predict`] does) against the real one where the episode has one,
    /// each pixel weighted by [`Sequences::weight`], averaged over those frames; plus the plain
    /// mean squared error of decoding the real last context frame.
    pub fn loss(&self, spec: &WorldModelSpec, batch: &Sequences, device: &Device) -> Tensor<1> {
        let n = batch.size;
        let size = spec.image_size;
        let plane = 3 * size * size;
        let ctx_ch = 3 * (spec.context_frames + usize::from(spec.reference_frame));
        let context = Tensor::<4>::from_data(
            TensorData::new(batch.context.clone(), [n, ctx_ch, size, size]),
            device,
        );
        let grids = self.encode_context(context.clone());
        let [_, _, s, _] = grids.dims();
        let z = grids.dims()[1] / (ctx_ch / 3);
        let k = spec.context_frames;
        let mut window: Vec<Tensor<4>> = (0..k)
            .map(|i| grids.clone().slice([0..n, i * z..(i + 1) * z, 0..s, 0..s]))
            .collect();
        let reference = spec
            .reference_frame
            .then(|| grids.clone().slice([0..n, k * z..(k + 1) * z, 0..s, 0..s]));
        let last_frame = context.slice([0..n, 3 * (k - 1)..3 * k, 0..size, 0..size]);
        let reconstruction = (self.decode(window[k - 1].clone()) - last_frame)
            .powi_scalar(2)
            .mean();
        let width = spec.encoder.width();
        let steps = batch.mask.len() / n;
        let mut rollout: Option<Tensor<1>> = None;
        let mut kept = 0.0f32;
        for j in 0..steps {
            let action = Tensor::<2>::from_data(
                TensorData::new(
                    batch.action[j * n * width..(j + 1) * n * width].to_vec(),
                    [n, width],
                ),
                device,
            );
            let mut parts = window.clone();
            if let Some(r) = &reference {
                parts.push(r.clone());
            }
            let next = self.next(Tensor::cat(parts, 1), window[k - 1].clone(), action);
            let frame = self.decode(next);
            let mask = &batch.mask[j * n..(j + 1) * n];
            let here = mask.iter().sum::<f32>();
            if here > 0.0 {
                let target = Tensor::<4>::from_data(
                    TensorData::new(
                        batch.target[j * n * plane..(j + 1) * n * plane].to_vec(),
                        [n, 3, size, size],
                    ),
                    device,
                );
                let weight = Tensor::<4>::from_data(
                    TensorData::new(
                        batch.weight[j * n * plane..(j + 1) * n * plane].to_vec(),
                        [n, 3, size, size],
                    ),
                    device,
                );
                let mask = Tensor::<1>::from_data(TensorData::new(mask.to_vec(), [n]), device);
                let per_frame = ((frame.clone() - target).powi_scalar(2) * weight)
                    .reshape([n, plane])
                    .mean_dim(1)
                    .reshape([n]);
                let sum = (per_frame * mask).sum();
                rollout = Some(match rollout {
                    Some(r) => r + sum,
                    None => sum,
                });
                kept += here;
            }
            if j + 1 < steps {
                window.remove(0);
                window.push(self.encode(frame.clamp(-1.0, 1.0)));
            }
        }
        // Every imagined frame the episodes have counts alike, whatever its step.
        match rollout {
            Some(r) => reconstruction + r / kept,
            None => reconstruction,
        }
    }
}

/// Training rollouts as host vectors, time-major: step `j` of sequence `i` is at `j * size + i`.
pub struct Sequences {
    /// The real context of each sequence [size, ctx, S, S].
    pub context: Vec<f32>,
    /// [unroll, size, 3, S, S]: the real frames the rollout imagines.
    pub target: Vec<f32>,
    /// Each target pixel's weight in the loss ([`LatentConfig::motion_weight`]), normalised
    /// to a mean of 1 over each frame.
    pub weight: Vec<f32>,
    /// [unroll, size, width]: the recorded actions.
    pub action: Vec<f32>,
    /// [unroll, size]: 1 where the episode has the frame, 0 past its end.
    pub mask: Vec<f32>,
    pub size: usize,
}

impl Sequences {
    /// Sequences `lo..hi` (for a batch split over threads).
    pub fn slice(&self, lo: usize, hi: usize) -> Sequences {
        let n = self.size;
        let steps = self.mask.len() / n.max(1);
        let per = |v: &[f32], len: usize| -> Vec<f32> {
            (0..steps)
                .flat_map(|j| v[(j * n + lo) * len..(j * n + hi) * len].iter().copied())
                .collect()
        };
        let context_len = self.context.len() / n.max(1);
        Sequences {
            context: self.context[lo * context_len..hi * context_len].to_vec(),
            target: per(&self.target, self.target.len() / (steps * n).max(1)),
            weight: per(&self.weight, self.weight.len() / (steps * n).max(1)),
            action: per(&self.action, self.action.len() / (steps * n).max(1)),
            mask: per(&self.mask, 1),
            size: hi - lo,
        }
    }
}

/// The rollouts that start at `picks`: `unroll` steps of recorded actions from each window's
/// real context (noised as the diffusion model's is, [`noised_context_of`]); past the
/// episode's end the last action repeats and the mask is 0.
pub fn sequences(
    spec: &WorldModelSpec,
    episodes: &[Episode],
    picks: &[Window],
    config: &LatentConfig,
    context_noise: f32,
    rng: &mut Pcg64,
) -> Sequences {
    let unroll = config.unroll;
    let n = picks.len();
    let plane = 3 * spec.image_size * spec.image_size;
    let mut out = Sequences {
        context: Vec::new(),
        target: vec![0.0; unroll * n * plane],
        weight: vec![1.0; unroll * n * plane],
        action: Vec::with_capacity(unroll * n * spec.encoder.width()),
        mask: vec![0.0; unroll * n],
        size: n,
    };
    for w in picks {
        noised_context_of(
            spec,
            &episodes[w.episode],
            w.t,
            context_noise,
            rng,
            &mut out.context,
        );
    }
    let mut frame = Vec::with_capacity(plane);
    let mut before = Vec::with_capacity(plane);
    for j in 0..unroll {
        for (i, w) in picks.iter().enumerate() {
            let e = &episodes[w.episode];
            let last = e.frames.len().saturating_sub(2);
            let t = w.t + j;
            spec.encoder
                .encode_into(&e.frames[t.min(last)].action, &mut out.action);
            if t < e.frames.len() - 1 {
                frame.clear();
                push_frame(&e.frames[t + 1].image, spec.image_size, &mut frame);
                before.clear();
                push_frame(&e.frames[t].image, spec.image_size, &mut before);
                let at = (j * n + i) * plane;
                out.target[at..at + plane].copy_from_slice(&frame);
                motion_weights(
                    &before,
                    &frame,
                    config.motion_weight,
                    &mut out.weight[at..at + plane],
                );
                out.mask[j * n + i] = 1.0;
            }
        }
    }
    out
}

/// Per pixel of a CHW frame pair (all three channels alike): `1 + motion_weight` where any
/// channel changes by more than 2/255 of the range, else 1, then scaled to a mean of 1.
fn motion_weights(before: &[f32], after: &[f32], motion_weight: f32, out: &mut [f32]) {
    let plane = out.len() / 3;
    for i in 0..plane {
        let moved =
            (0..3).any(|c| (after[c * plane + i] - before[c * plane + i]).abs() > 4.0 / 255.0);
        let w = if moved { 1.0 + motion_weight } else { 1.0 };
        for c in 0..3 {
            out[c * plane + i] = w;
        }
    }
    let mean = out.iter().sum::<f32>() / out.len().max(1) as f32;
    for w in out.iter_mut() {
        *w /= mean;
    }
}
