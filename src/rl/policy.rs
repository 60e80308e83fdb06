//! The learned policy: a Gaussian over actions whose mean comes from a small CNN over the
//! latest frames (World4RL's stage-1 policy; the last two, as Diffusion Policy's
//! `n_obs_steps: 2`, show it which way things move), with a learned state-independent log-std
//! and a value head sharing the encoder. With `components` > 1 it is a mixture of that many
//! Gaussians (one log-std, a mean and a weight each, as a mixture density network), so that
//! where the demonstrations go two ways from nearly the same frame the policy takes one of
//! them instead of their average; it then acts with the likeliest component's mean. With
//! `chunk` > 1 its output is that many steps of action (an action chunk, as ACT and Diffusion
//! Policy predict), played out before it looks again.
//! Observations are planes `[C, H, W]` in [-1, 1], a policy's input its last `frames` of them
//! side by side, oldest first; a vector observation is `C x 1 x 1`, and then the encoder has
//! no convolutions.

use std::path::Path;
use std::sync::Mutex;

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, silu, tanh};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

use crate::model::edm::normal;
use crate::model::world_model::push_frame;
use crate::model::{ModelError, kernels};
use crate::sim::Observation;
use crate::sim::policy::{ActContext, Policy, Scripted};

/// Everything needed to rebuild a policy network (saved next to its weights).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicySpec {
    /// `[channels, height, width]` of an observation.
    pub obs_shape: [usize; 3],
    /// How many of the latest observations the network sees (1 for policies saved before).
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub frames: usize,
    /// Gaussian components of the action distribution (1 for policies saved before).
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub components: usize,
    /// Steps of action the policy commits to at once (an action chunk, as ACT and Diffusion
    /// Policy predict): its output is that many of the environment's actions, played one
    /// after the other before it looks again (1 for policies saved before).
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub chunk: usize,
    /// Width of the first convolution (doubled once); 0 for vector observations.
    pub channels: usize,
    pub hidden: usize,
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    pub init_log_std: f32,
}

fn one_frame() -> usize {
    1
}
fn is_one_frame(frames: &usize) -> bool {
    *frames == 1
}

impl PolicySpec {
    /// The width of the policy's output: [`Self::chunk`] of the environment's actions.
    pub fn action_dim(&self) -> usize {
        self.step_dim() * self.chunk()
    }

    /// The width of one of the environment's actions.
    pub fn step_dim(&self) -> usize {
        self.action_low.len()
    }

    /// Steps per decision (at least one).
    pub fn chunk(&self) -> usize {
        self.chunk.max(1)
    }

    /// The action bounds of the policy's output (the environment's, once per step of a chunk).
    pub fn bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let k = self.chunk();
        (self.action_low.repeat(k), self.action_high.repeat(k))
    }

    /// Mixture components (at least one).
    pub fn components(&self) -> usize {
        self.components.max(1)
    }

    /// The head's outputs: every component's mean, then (for a mixture) their logits.
    fn head_len(&self) -> usize {
        let k = self.components();
        self.action_dim() * k + if k > 1 { k } else { 0 }
    }

    /// The length of one observation.
    pub fn frame_len(&self) -> usize {
        self.obs_shape.iter().product()
    }

    /// The length of the network's input: [`Self::frames`] observations.
    pub fn obs_len(&self) -> usize {
        self.frames.max(1) * self.frame_len()
    }

    /// `[C x frames, H, W]`: the network's input.
    pub fn input_shape(&self) -> [usize; 3] {
        let [c, h, w] = self.obs_shape;
        [c * self.frames.max(1), h, w]
    }

    /// Appends the network's input at step `t` of an episode whose frames (packed RGB) `frame`
    /// gives: frames `t + 1 - frames ..= t`, oldest first, the first repeated for the steps
    /// before the episode began.
    pub fn push_input<'a>(&self, t: usize, frame: impl Fn(usize) -> &'a [u8], out: &mut Vec<f32>) {
        for back in (0..self.frames.max(1)).rev() {
            push_frame(frame(t.saturating_sub(back)), self.obs_shape[1], out);
        }
    }

    /// Strided convolutions halve the frame down to 4x4 (positions matter to a pusher, so the
    /// features are flattened, not pooled).
    fn conv_widths(&self) -> Vec<usize> {
        if self.channels == 0 {
            return Vec::new();
        }
        let mut widths = vec![self.input_shape()[0]];
        let mut size = self.obs_shape[1];
        while size > 4 && size.is_multiple_of(2) {
            let w = if widths.len() == 1 {
                self.channels
            } else {
                2 * self.channels
            };
            widths.push(w);
            size /= 2;
        }
        widths
    }

    fn feature_len(&self) -> usize {
        let widths = self.conv_widths();
        let halvings = widths.len().saturating_sub(1);
        let c = *widths.last().unwrap_or(&self.input_shape()[0]);
        c * (self.obs_shape[1] >> halvings) * (self.obs_shape[2] >> halvings)
    }
}

#[derive(Module, Debug)]
pub struct GaussianPolicy {
    convs: Vec<Conv2d>,
    trunk: Linear,
    trunk2: Linear,
    mean: Linear,
    value: Linear,
    log_std: Param<Tensor<1>>,
}

/// What the network says about a batch of observations.
pub struct PolicyOutput {
    /// [B, A], inside the action bounds: the action the policy acts with when it does not
    /// sample (a mixture's likeliest component's mean).
    pub mean: Tensor<2>,
    /// [A], clamped to [-5, 1].
    pub log_std: Tensor<1>,
    /// [B].
    pub value: Tensor<1>,
    /// A mixture's components; `None` for one Gaussian.
    pub mixture: Option<Mixture>,
}

/// The components of a mixture policy's output.
pub struct Mixture {
    /// [B, K, A], inside the action bounds.
    pub means: Tensor<3>,
    /// [B, K]: log-softmax of the components' logits.
    pub log_weights: Tensor<2>,
}

impl PolicyOutput {
    /// Log-density of each row of `action` [B, A]: [B].
    pub fn log_prob(&self, action: Tensor<2>) -> Tensor<1> {
        self.log_prob_at(action, self.log_std.clone())
    }

    /// Log-density of each row of `action` [B, A] with the components' log-std `log_std` [A]
    /// in place of the policy's own (behaviour cloning fits the means at a fixed one).
    pub fn log_prob_at(&self, action: Tensor<2>, log_std: Tensor<1>) -> Tensor<1> {
        let [b, a] = action.dims();
        match &self.mixture {
            None => {
                let log_std = log_std.reshape([1, a]);
                let z = (action - self.mean.clone()) / log_std.clone().exp();
                (z.powi_scalar(2) * -0.5 - log_std - 0.5 * LN_2PI)
                    .sum_dim(1)
                    .reshape([b])
            }
            Some(m) => {
                let k = m.log_weights.dims()[1];
                let log_std = log_std.reshape([1, 1, a]);
                let z = (action.reshape([b, 1, a]) - m.means.clone()) / log_std.clone().exp();
                let per = (z.powi_scalar(2) * -0.5 - log_std - 0.5 * LN_2PI)
                    .sum_dim(2)
                    .reshape([b, k])
                    + m.log_weights.clone();
                let max = per.clone().max_dim(1).detach();
                ((per - max.clone()).exp().sum_dim(1).log() + max).reshape([b])
            }
        }
    }
}

pub const LOG_STD_RANGE: (f32, f32) = (-5.0, 1.0);

impl GaussianPolicy {
    pub fn new(spec: &PolicySpec, device: &Device) -> GaussianPolicy {
        let widths = spec.conv_widths();
        let convs = crate::model::reward::strided_convs(&widths, device);
        let a = spec.action_dim();
        GaussianPolicy {
            convs,
            trunk: LinearConfig::new(spec.feature_len(), spec.hidden).init(device),
            trunk2: LinearConfig::new(spec.hidden, spec.hidden).init(device),
            mean: LinearConfig::new(spec.hidden, spec.head_len()).init(device),
            value: LinearConfig::new(spec.hidden, 1).init(device),
            log_std: Param::from_tensor(Tensor::full([a], spec.init_log_std, device)),
        }
    }

    /// `obs` [B, C, H, W]. The mean is squashed by tanh into the action bounds, so the policy
    /// never asks for what the robot cannot do.
    pub fn forward(&self, spec: &PolicySpec, obs: Tensor<4>) -> PolicyOutput {
        let device = obs.device();
        let b = obs.dims()[0];
        let mut h = obs;
        for conv in &self.convs {
            h = kernels::silu(kernels::conv2d(conv, h));
        }
        let flat = h.reshape([b as i32, -1]);
        let z = silu(self.trunk2.forward(silu(self.trunk.forward(flat))));
        let a = spec.action_dim();
        let (low, high) = spec.bounds();
        let low = Tensor::<1>::from_data(TensorData::new(low, [a]), &device);
        let high = Tensor::<1>::from_data(TensorData::new(high, [a]), &device);
        let mid = (low.clone() + high.clone()) / 2.0;
        let half = (high - low) / 2.0;
        let head = self.mean.forward(z.clone());
        let value = self.value.forward(z).reshape([b]);
        let log_std = self.log_std.val().clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
        let k = spec.components();
        if k == 1 {
            let mean = mid.reshape([1, a]) + half.reshape([1, a]) * tanh(head);
            return PolicyOutput {
                mean,
                log_std,
                value,
                mixture: None,
            };
        }
        let means = head.clone().slice([0..b, 0..a * k]).reshape([b, k, a]);
        let means = mid.reshape([1, 1, a]) + half.reshape([1, 1, a]) * tanh(means);
        let log_weights = log_softmax(head.slice([0..b, a * k..a * k + k]), 1);
        let likeliest = log_weights
            .clone()
            .argmax(1)
            .reshape([b, 1, 1])
            .expand([b, 1, a]);
        let mean = means.clone().gather(1, likeliest).reshape([b, a]);
        PolicyOutput {
            mean,
            log_std,
            value,
            mixture: Some(Mixture { means, log_weights }),
        }
    }

    /// Means, log-stds and values of a batch as host vectors (no gradient).
    pub fn act_batch(&self, spec: &PolicySpec, obs: &[f32], device: &Device) -> HostOutput {
        let b = obs.len() / spec.obs_len();
        let [c, hh, ww] = spec.input_shape();
        let x = Tensor::<4>::from_data(TensorData::new(obs.to_vec(), [b, c, hh, ww]), device);
        let out = self.forward(spec, x);
        let host = |t: TensorData| t.try_to_vec::<f32>().unwrap_or_default();
        HostOutput {
            mean: host(out.mean.into_data()),
            log_std: host(out.log_std.into_data()),
            value: host(out.value.into_data()),
            mixture: out.mixture.map(|m| HostMixture {
                components: spec.components(),
                means: host(m.means.into_data()),
                log_weights: host(m.log_weights.into_data()),
            }),
        }
    }
}

/// [`PolicyOutput`] copied to the host: `mean` is [B * A].
pub struct HostOutput {
    pub mean: Vec<f32>,
    pub log_std: Vec<f32>,
    pub value: Vec<f32>,
    pub mixture: Option<HostMixture>,
}

/// [`Mixture`] on the host: `means` [B * K * A], `log_weights` [B * K].
pub struct HostMixture {
    /// K.
    pub components: usize,
    pub means: Vec<f32>,
    pub log_weights: Vec<f32>,
}

impl HostOutput {
    /// Log-density of `action` under row `row`'s distribution.
    pub fn log_prob(&self, row: usize, action: &[f32]) -> f32 {
        let a = self.log_std.len();
        match &self.mixture {
            None => log_prob(action, &self.mean[row * a..(row + 1) * a], &self.log_std),
            Some(m) => {
                let k = m.components;
                let per: Vec<f32> = (0..k)
                    .map(|j| {
                        let c = (row * k + j) * a;
                        m.log_weights[row * k + j]
                            + log_prob(action, &m.means[c..c + a], &self.log_std)
                    })
                    .collect();
                let max = per.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                max + per.iter().map(|p| (p - max).exp()).sum::<f32>().ln()
            }
        }
    }
}

const LN_2PI: f32 = 1.837_877_1;

/// Log-density of `action` under a diagonal Gaussian.
pub fn log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((a, m), s)| {
            let z = (a - m) / s.exp();
            -0.5 * z * z - s - 0.5 * LN_2PI
        })
        .sum()
}

/// Samples a = mean + std * noise for a batch (a mixture's mean that of a component drawn by
/// its weight); returns actions and their log-densities.
pub fn sample(out: &HostOutput, rng: &mut Pcg64) -> (Vec<f32>, Vec<f32>) {
    let a = out.log_std.len();
    let noise = normal(rng, out.mean.len());
    let means = match &out.mixture {
        None => std::borrow::Cow::Borrowed(&out.mean),
        Some(m) => {
            let rows = out.mean.len() / a.max(1);
            let k = m.components;
            let mut means = Vec::with_capacity(out.mean.len());
            for row in 0..rows {
                let mut u: f32 = rng.random();
                let mut pick = k - 1;
                for j in 0..k {
                    u -= m.log_weights[row * k + j].exp();
                    if u < 0.0 {
                        pick = j;
                        break;
                    }
                }
                let c = (row * k + pick) * a;
                means.extend_from_slice(&m.means[c..c + a]);
            }
            std::borrow::Cow::Owned(means)
        }
    };
    let actions: Vec<f32> = means
        .iter()
        .zip(&noise)
        .enumerate()
        .map(|(i, (m, n))| m + out.log_std[i % a].exp() * n)
        .collect();
    let logp = actions
        .chunks(a)
        .enumerate()
        .map(|(row, act)| out.log_prob(row, act))
        .collect();
    (actions, logp)
}

pub const POLICY_TYPE: &str = "gaussian";
pub const WEIGHTS: &str = "policy.bpk";

/// `policy.json` of a learned policy.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyFile {
    /// Always [`POLICY_TYPE`]; scripted policies use their own types.
    #[serde(rename = "type")]
    pub kind: String,
    /// Recorded in trajectory tables as the behaviour policy.
    pub name: String,
    pub spec: PolicySpec,
    /// Where the policy's training came from, counted as WoVR counts a method's real budget.
    #[serde(default)]
    pub budget: Budget,
}

/// A policy's real-data budget: the behaviours that were its demonstrations (cloned; both a
/// method and its baselines start from them) and how many real episodes beyond those its
/// training used, directly or through the models it learned in.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    #[serde(default)]
    pub demonstrations: Vec<String>,
    #[serde(default)]
    pub real_episodes: u64,
}

/// Writes a policy artifact: `policy.json` and the weights.
pub fn save(
    dir: &Path,
    name: &str,
    spec: &PolicySpec,
    model: &GaussianPolicy,
    budget: Budget,
) -> Result<(), ModelError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ModelError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    crate::model::save_weights(model.clone(), &dir.join(WEIGHTS))?;
    let file = PolicyFile {
        kind: POLICY_TYPE.into(),
        name: name.into(),
        spec: spec.clone(),
        budget,
    };
    let json = serde_json::to_vec_pretty(&file).expect("a policy file serialises");
    let path = dir.join(crate::sim::policy::POLICY_FILE);
    std::fs::write(&path, json).map_err(io(&path))
}

/// Reads a learned policy artifact's `policy.json` (its spec and budget), not its weights.
pub fn read_file(dir: &Path) -> Result<PolicyFile, ModelError> {
    Ok(crate::data::read_json(
        &dir.join(crate::sim::policy::POLICY_FILE),
    )?)
}

/// Loads a learned policy artifact.
pub fn load(dir: &Path, device: &Device) -> Result<(PolicyFile, GaussianPolicy), ModelError> {
    let path = dir.join(crate::sim::policy::POLICY_FILE);
    let file = read_file(dir)?;
    if file.kind != POLICY_TYPE {
        return Err(ModelError::Invalid(format!(
            "{}: type `{}` is not a learned policy",
            path.display(),
            file.kind
        )));
    }
    let model =
        crate::model::load_weights(GaussianPolicy::new(&file.spec, device), &dir.join(WEIGHTS))?;
    Ok((file, model))
}

/// A learned policy acting in the ground-truth simulator, one observation at a time. The
/// network sits behind a mutex because episodes run on rayon threads; each call is a batch of
/// one, so results do not depend on which thread asks first.
pub struct NeuralPolicy {
    name: String,
    spec: PolicySpec,
    model: Mutex<GaussianPolicy>,
    device: Device,
    /// Act with the mean (evaluation) instead of sampling (exploration, data collection).
    deterministic: bool,
}

impl NeuralPolicy {
    pub fn new(
        file: PolicyFile,
        model: GaussianPolicy,
        device: Device,
        deterministic: bool,
    ) -> Self {
        NeuralPolicy {
            name: file.name,
            spec: file.spec,
            model: Mutex::new(model),
            device,
            deterministic,
        }
    }
}

impl Policy for NeuralPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    /// A policy with chunks of `k` steps decides at steps `0, k, 2k, ...` and plays the
    /// chunk out: at step `t` it recomputes the chunk from the frames it saw at the step it
    /// decided (`t - t % k`, which the history holds) and plays its element `t % k`. Sampled
    /// chunks draw their noise from the episode and that step, so every step of a chunk plays
    /// the same draw.
    fn act(&self, obs: &Observation, ctx: &ActContext<'_>, rng: &mut Pcg64) -> Vec<f32> {
        let t = ctx.history.len();
        let k = self.spec.chunk();
        let decided = t - t % k;
        let mut x = Vec::with_capacity(self.spec.obs_len());
        let frame = |i: usize| {
            ctx.history
                .get(i)
                .map_or(obs.image.as_slice(), |f| f.as_slice())
        };
        self.spec.push_input(decided, frame, &mut x);
        let out = {
            let model = self
                .model
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            model.act_batch(&self.spec, &x, &self.device)
        };
        let chunk = if self.deterministic {
            out.mean
        } else if k == 1 {
            sample(&out, rng).0
        } else {
            let seed = crate::seed::mix(ctx.episode, CHUNK_NOISE, decided as u64);
            sample(&out, &mut Pcg64::seed_from_u64(seed)).0
        };
        let (a, j) = (self.spec.step_dim(), t - decided);
        chunk[j * a..(j + 1) * a].to_vec()
    }
}

/// The tag of a sampled chunk's noise stream.
const CHUNK_NOISE: u64 = 0x6368_756e_6b00_0000;

/// Loads any policy artifact: a learned one (`"type": "gaussian"`) or a scripted one. The
/// simulator knows only the scripted kinds; this is where learned ones join them.
pub fn load_any(path: &Path, deterministic: bool) -> Result<Box<dyn Policy>, ModelError> {
    let (dir, file) = policy_paths(path);
    let value: serde_json::Value = crate::data::read_json(&file)?;
    if value.get("type").and_then(|t| t.as_str()) == Some(POLICY_TYPE) {
        let device = crate::model::default_device();
        let (file, model) = load(&dir, &device)?;
        Ok(Box::new(NeuralPolicy::new(
            file,
            model,
            device,
            deterministic,
        )))
    } else {
        let scripted: Scripted = serde_json::from_value(value).map_err(|e| {
            ModelError::Invalid(format!("{}: not a policy description: {e}", file.display()))
        })?;
        Ok(Box::new(scripted))
    }
}

/// Whether a policy artifact is a learned one (its runs need the model lock).
pub fn is_learned(path: &Path) -> bool {
    crate::data::read_json::<serde_json::Value>(&policy_paths(path).1)
        .ok()
        .and_then(|v| {
            v.get("type")
                .and_then(|t| t.as_str())
                .map(|t| t == POLICY_TYPE)
        })
        .unwrap_or(false)
}

/// (artifact directory, description file) of a policy given as either.
fn policy_paths(path: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    if path.is_dir() {
        (
            path.to_path_buf(),
            path.join(crate::sim::policy::POLICY_FILE),
        )
    } else {
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        (dir, path.to_path_buf())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::env::{push_frames, repeat_frames};

    fn spec(frames: usize) -> PolicySpec {
        PolicySpec {
            obs_shape: [3, 8, 8],
            frames,
            components: 1,
            chunk: 1,
            channels: 4,
            hidden: 8,
            action_low: vec![-1.0; 2],
            action_high: vec![1.0; 2],
            init_log_std: -1.0,
        }
    }

    #[test]
    fn a_two_frame_policy_sees_the_frame_before_and_a_one_frame_policy_does_not() {
        let device = crate::model::default_device();
        let frame = |v: u8| vec![v; 8 * 8 * 3];
        let obs = Observation {
            image: frame(200),
            state: vec![],
        };
        let expert = Vec::new;
        let models = [1, 2].map(|frames| GaussianPolicy::new(&spec(frames), &device));
        let act = |frames: usize, history: &[Vec<u8>]| {
            let s = spec(frames);
            let file = PolicyFile {
                kind: POLICY_TYPE.into(),
                name: "p".into(),
                spec: s.clone(),
                budget: Budget::default(),
            };
            let model = models[frames - 1].clone();
            let policy = NeuralPolicy::new(file, model, device.clone(), true);
            let ctx = ActContext {
                expert: &expert,
                low: &[-1.0, -1.0],
                high: &[1.0, 1.0],
                episode: 0,
                history,
            };
            policy.act(&obs, &ctx, &mut rand::SeedableRng::seed_from_u64(0))
        };
        let (dark, light) = ([frame(0)], [frame(255)]);
        assert_ne!(act(2, &dark), act(2, &light));
        assert_eq!(act(1, &dark), act(1, &light));
        // At the first step the latest frame stands in for the one before.
        assert_eq!(act(2, &[]), act(2, &[frame(9), frame(200)]));
    }

    #[test]
    fn a_policy_with_chunks_plays_the_chunk_it_decided_at_its_last_decision() {
        let device = crate::model::default_device();
        let frame = |v: u8| vec![v; 8 * 8 * 3];
        let s = PolicySpec {
            chunk: 3,
            ..spec(1)
        };
        assert_eq!((s.action_dim(), s.step_dim()), (6, 2));
        let model = GaussianPolicy::new(&s, &device);
        let input = |v: u8| {
            let (image, mut x) = (frame(v), Vec::new());
            s.push_input(0, |_| image.as_slice(), &mut x);
            x
        };
        // What the network says at the frames of steps 0 and 3, where it decides.
        let at_0 = model.act_batch(&s, &input(10), &device);
        let at_3 = model.act_batch(&s, &input(240), &device);
        let file = PolicyFile {
            kind: POLICY_TYPE.into(),
            name: "p".into(),
            spec: s.clone(),
            budget: Budget::default(),
        };
        let expert = Vec::new;
        let act = |policy: &NeuralPolicy, history: &[Vec<u8>], now: u8, episode: u64| {
            let ctx = ActContext {
                expert: &expert,
                low: &[-1.0, -1.0],
                high: &[1.0, 1.0],
                episode,
                history,
            };
            let obs = Observation {
                image: frame(now),
                state: vec![],
            };
            policy.act(&obs, &ctx, &mut rand::SeedableRng::seed_from_u64(episode))
        };
        let mean = NeuralPolicy::new(file.clone(), model.clone(), device.clone(), true);
        let seen = [frame(10), frame(60), frame(90), frame(240), frame(250)];
        // Steps 0-2 play the chunk decided at step 0, whatever they see since; step 3 decides
        // again from its own frame.
        for t in 0..5 {
            let (chunk, decided) = if t < 3 { (&at_0, 0) } else { (&at_3, 3) };
            let j = t - decided;
            assert_eq!(
                act(&mean, &seen[..t], [10, 60, 90, 240, 250][t], 0),
                chunk.mean[j * 2..(j + 1) * 2].to_vec(),
                "step {t}"
            );
        }
        // A sampled chunk is one draw too: the steps after a decision replay it exactly, and
        // another episode draws another.
        let sampled = NeuralPolicy::new(file, model, device.clone(), false);
        let (first, second) = (
            act(&sampled, &seen[..0], 10, 5),
            act(&sampled, &seen[..1], 60, 5),
        );
        let again = act(&sampled, &seen[..1], 60, 5);
        assert_eq!(second, again);
        assert_ne!(first, second);
        assert_ne!(act(&sampled, &seen[..1], 60, 6), second);
    }

    fn vector_spec(components: usize) -> PolicySpec {
        PolicySpec {
            obs_shape: [1, 1, 1],
            frames: 1,
            components,
            chunk: 1,
            channels: 0,
            hidden: 16,
            action_low: vec![-1.0; 2],
            action_high: vec![1.0; 2],
            init_log_std: -1.0,
        }
    }

    #[test]
    fn a_mixture_s_log_density_is_the_same_on_the_host_and_in_the_graph() {
        let device = crate::model::default_device();
        for components in [1, 3] {
            let spec = vector_spec(components);
            let model = GaussianPolicy::new(&spec, &device);
            let obs = [0.3, -0.7];
            let actions = [0.2, -0.5, -0.9, 0.4];
            let host = model.act_batch(&spec, &obs, &device);
            let x = Tensor::<4>::from_data(TensorData::new(obs.to_vec(), [2, 1, 1, 1]), &device);
            let a = Tensor::<2>::from_data(TensorData::new(actions.to_vec(), [2, 2]), &device);
            let graph = model.forward(&spec, x).log_prob(a).into_data();
            let graph = graph.try_to_vec::<f32>().expect("floats");
            for row in 0..2 {
                let on_host = host.log_prob(row, &actions[row * 2..row * 2 + 2]);
                assert!(
                    (on_host - graph[row]).abs() < 1e-4,
                    "{on_host} vs {}",
                    graph[row]
                );
            }
            // A mixture's density is its weights' average of its components' densities.
            if let Some(m) = &host.mixture {
                let density: f32 = (0..components)
                    .map(|j| {
                        let c = j * 2;
                        m.log_weights[j].exp()
                            * log_prob(&actions[..2], &m.means[c..c + 2], &host.log_std).exp()
                    })
                    .sum();
                assert!((density.ln() - host.log_prob(0, &actions[..2])).abs() < 1e-4);
                let weights: f32 = m.log_weights[..components].iter().map(|w| w.exp()).sum();
                assert!((weights - 1.0).abs() < 1e-5);
            }
        }
    }

    /// Where the demonstrator goes right or left from the same observation, MSE clones the
    /// average (a stop) and a two-component mixture clones one of the two ways.
    #[test]
    fn a_mixture_clones_one_of_two_ways_where_mse_clones_a_stop() {
        use burn::optim::{AdamConfig, GradientsParams};
        let _exclusive = crate::model::exclusive();
        let device = crate::model::default_device().autodiff();
        device.seed(5);
        let acted = |components: usize| {
            let spec = vector_spec(components);
            let mut model = GaussianPolicy::new(&spec, &device);
            let mut optim = AdamConfig::new().init();
            let obs = Tensor::<4>::full([64, 1, 1, 1], 0.5, &device);
            let ways: Vec<f32> = (0..64)
                .flat_map(|i| [if i % 2 == 0 { 0.8 } else { -0.8 }, 0.0])
                .collect();
            let act = Tensor::<2>::from_data(TensorData::new(ways, [64, 2]), &device);
            for _ in 0..400 {
                let out = model.forward(&spec, obs.clone());
                let loss = if out.mixture.is_some() {
                    let log_std = Tensor::<1>::full([2], spec.init_log_std, &device);
                    -out.log_prob_at(act.clone(), log_std).mean()
                } else {
                    (out.mean - act.clone()).powi_scalar(2).mean()
                };
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = optim.step(1e-2, model, grads);
            }
            let host = model
                .valid()
                .act_batch(&spec, &[0.5], &crate::model::default_device());
            host.mean[0]
        };
        let (one, two) = (acted(1), acted(2));
        assert!(one.abs() < 0.1, "MSE's action {one}");
        assert!((two.abs() - 0.8).abs() < 0.1, "the mixture's action {two}");
    }

    #[test]
    fn frame_stacks_shift_oldest_first() {
        let s = spec(2);
        let episode = [vec![10u8; 192], vec![20u8; 192], vec![30u8; 192]];
        let input = |t: usize| {
            let mut out = Vec::new();
            s.push_input(t, |k| episode[k].as_slice(), &mut out);
            out
        };
        let one = |v: u8| {
            let mut out = Vec::new();
            push_frame(&[v; 192], 8, &mut out);
            out
        };
        assert_eq!(input(0), [one(10), one(10)].concat());
        assert_eq!(input(2), [one(20), one(30)].concat());
        // The batch forms give the same inputs as the episode form.
        let len = s.frame_len();
        let start = repeat_frames(&[one(10), one(11)].concat(), 2, len);
        assert_eq!(start, [one(10), one(10), one(11), one(11)].concat());
        let next = push_frames(&start, &[one(20), one(21)].concat(), len);
        assert_eq!(next, [one(10), one(20), one(11), one(21)].concat());
        assert_eq!(next[..2 * len], input(1)[..]);
    }
}
