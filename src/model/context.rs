//! What a world model conditions on, apart from the networks: its spec (frame size, context
//! frames, reference frame, action encoding, which network with what shape) and the frames
//! and training windows it reads from episodes. The diffusion and latent networks
//! ([`super::world_model`], [`super::latent`]) both build on it, and neither on the other's
//! module for it.

use rand::Rng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::action_encoding::ActionEncoder;
use super::unet::UNetConfig;
use crate::data::trajectory::Episode;

/// Everything needed to rebuild a trained world model (saved next to its weights).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldModelSpec {
    pub image_size: usize,
    pub context_frames: usize,
    pub reference_frame: bool,
    /// Diffuse the change from the last frame instead of the frame itself: the static
    /// background then costs the model nothing, and copying the last frame is its zero.
    #[serde(default)]
    pub predict_residual: bool,
    pub encoder: ActionEncoder,
    /// Written as its one key (`unet` or `latent`), so a diffusion model's spec reads as it
    /// did before there were two networks.
    #[serde(flatten)]
    pub network: Network,
}

/// The network a world model predicts with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Network {
    /// The EDM diffusion U-Net (DIAMOND's).
    Unet(UNetConfig),
    /// A deterministic encoder / latent dynamics / decoder.
    Latent(LatentConfig),
}

impl WorldModelSpec {
    pub fn in_channels(&self) -> usize {
        3 + 3 * self.context_frames + if self.reference_frame { 3 } else { 0 }
    }
}

/// Shape of a latent world model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LatentConfig {
    /// Width of the encoder's and decoder's convolutions at full resolution (doubled below).
    #[serde(default = "sixteen")]
    pub channels: usize,
    /// Channels of the latent grid, which has a quarter of the frame's side (8x8 at 32x32).
    #[serde(default = "eight")]
    pub latent_channels: usize,
    /// Width of the dynamics blocks (a multiple of 8).
    #[serde(default = "sixty_four")]
    pub hidden: usize,
    /// Residual blocks of the dynamics.
    #[serde(default = "three")]
    pub blocks: usize,
    /// Steps of each training rollout from the real context (at least 1).
    #[serde(default = "eight")]
    pub unroll: usize,
    /// Weight of a pixel that changes from one real frame to the next in the rollout's loss,
    /// against 1 for one that does not: the agent and the block are a few percent of the
    /// frame, and a plain mean squared error learns the background first and them hardly.
    #[serde(default = "motion_weight")]
    pub motion_weight: f32,
}

fn motion_weight() -> f32 {
    10.0
}

fn sixteen() -> usize {
    16
}
fn eight() -> usize {
    8
}
fn sixty_four() -> usize {
    64
}
fn three() -> usize {
    3
}

impl Default for LatentConfig {
    fn default() -> Self {
        LatentConfig {
            channels: sixteen(),
            latent_channels: eight(),
            hidden: sixty_four(),
            blocks: three(),
            unroll: eight(),
            motion_weight: motion_weight(),
        }
    }
}

impl LatentConfig {
    /// What can be checked before the frame size is known.
    pub fn validate_shape(&self) -> Result<(), super::ModelError> {
        let invalid = |m: String| Err(super::ModelError::Invalid(m));
        if self.channels == 0 || self.latent_channels == 0 || self.blocks == 0 || self.unroll == 0 {
            return invalid(
                "latent: channels, latent_channels, blocks and unroll must be at least 1".into(),
            );
        }
        if !(self.motion_weight >= 0.0 && self.motion_weight.is_finite()) {
            return invalid(format!(
                "latent: motion_weight must be finite and not negative, not {}",
                self.motion_weight
            ));
        }
        if self.hidden == 0 || !self.hidden.is_multiple_of(8) {
            return invalid(format!(
                "latent: hidden {} must be a positive multiple of 8",
                self.hidden
            ));
        }
        Ok(())
    }

    /// [`Self::validate_shape`], and that the frame halves twice.
    pub fn validate(&self, image_size: usize) -> Result<(), super::ModelError> {
        self.validate_shape()?;
        if image_size < 4 || !image_size.is_multiple_of(4) {
            return Err(super::ModelError::Invalid(format!(
                "latent: image size {image_size} is not a multiple of 4"
            )));
        }
        Ok(())
    }
}

/// u8 RGB (HWC) -> f32 CHW in [-1, 1], appended to `out`.
pub fn push_frame(image: &[u8], size: usize, out: &mut Vec<f32>) {
    let plane = size * size;
    let start = out.len();
    out.resize(start + 3 * plane, 0.0);
    for (i, px) in image.chunks_exact(3).enumerate().take(plane) {
        for c in 0..3 {
            out[start + c * plane + i] = f32::from(px[c]) / 127.5 - 1.0;
        }
    }
}

/// f32 CHW in [-1, 1] -> packed RGB in [0, 1] (for metrics).
pub fn chw_to_unit_rgb(chw: &[f32], size: usize) -> Vec<f32> {
    let plane = size * size;
    let mut out = vec![0.0; 3 * plane];
    for i in 0..plane {
        for c in 0..3 {
            out[i * 3 + c] = ((chw[c * plane + i] + 1.0) / 2.0).clamp(0.0, 1.0);
        }
    }
    out
}

/// f32 CHW in [-1, 1] -> packed RGB u8, the trajectory table's pixel format.
pub fn chw_to_rgb8(chw: &[f32], size: usize) -> Vec<u8> {
    chw_to_unit_rgb(chw, size)
        .iter()
        .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// A training example: frame `t + 1` of episode `episode` given frames up to `t`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub episode: usize,
    pub t: usize,
}

/// Every (episode, t) with a next frame.
pub fn windows(episodes: &[Episode]) -> Vec<Window> {
    episodes
        .iter()
        .enumerate()
        .flat_map(|(e, ep)| {
            (0..ep.frames.len().saturating_sub(1)).map(move |t| Window { episode: e, t })
        })
        .collect()
}

/// The conditioning frames of window `t`: the last `context_frames` frames up to `t` (the first
/// frame repeated before the start), then the reference frame if used.
pub fn context_of(spec: &WorldModelSpec, episode: &Episode, t: usize, out: &mut Vec<f32>) {
    for k in 0..spec.context_frames {
        let idx = (t + k + 1).saturating_sub(spec.context_frames);
        push_frame(&episode.frames[idx].image, spec.image_size, out);
    }
    if spec.reference_frame {
        push_frame(&episode.frames[0].image, spec.image_size, out);
    }
}

/// [`context_of`], with Gaussian noise of a standard deviation drawn from [0, `context_noise`)
/// added to every value (none at 0): WoVR's augmentation of the context in training.
pub fn noised_context_of(
    spec: &WorldModelSpec,
    episode: &Episode,
    t: usize,
    context_noise: f32,
    rng: &mut Pcg64,
    out: &mut Vec<f32>,
) {
    let start = out.len();
    context_of(spec, episode, t, out);
    if context_noise > 0.0 {
        let level = rng.random_range(0.0..context_noise);
        for v in &mut out[start..] {
            *v += level * rng.sample::<f32, _>(rand_distr::StandardNormal);
        }
    }
}
