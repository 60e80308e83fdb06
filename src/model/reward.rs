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

use super::kernels;
use super::world_model::push_frame;
use crate::data::trajectory::Episode;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardSpec {
    pub image_size: usize,
    pub channels: usize,
    /// A second head that regresses the task's progress potential from the frame (a dense
    /// reward grounded in the task state); its targets' mean and spread, so that it predicts in
    /// the potential's own units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<ProgressScale>,
    /// A third head that reads the task state (`observation.state`: positions of the agent
    /// and the objects) from the frame; each dimension's mean and spread, so that it predicts
    /// in the state's own units. The task's rules then judge the state it reads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<Vec<ProgressScale>>,
    /// Independently trained copies (own initialisation, own batches) in the artifact: their
    /// mean reading of the state is the state judge's, their spread its uncertainty (a
    /// MOPO/MOReL-style ensemble). 1: one model.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub members: usize,
    /// The state head also reads this many keypoints: a 1x1 convolution of the encoder's
    /// second feature map (a quarter of the frame's side) to as many maps, each turned into
    /// the expected position of its spatial softmax (a deep spatial autoencoder's keypoints,
    /// Finn et al. 2016), so that positions are read to a fraction of a feature cell rather
    /// than through the coarse grid the last convolution leaves. `None`: no keypoints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<usize>,
}

fn one() -> usize {
    1
}
fn is_one(n: &usize) -> bool {
    *n == 1
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProgressScale {
    pub mean: f32,
    pub std: f32,
    /// A state dimension that is an angle in radians (PushT's block angle): the state head
    /// reads its cosine and sine, whose atan2 in [0, 2π) is the reading (a regression of
    /// the angle itself jumps where it wraps); `mean` and `std` are then unused.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub circular: bool,
}

impl ProgressScale {
    /// A spread of 1 about 0: values in their own units.
    pub const UNIT: ProgressScale = ProgressScale {
        mean: 0.0,
        std: 1.0,
        circular: false,
    };
}

/// The state head's outputs for `scales`: one per dimension, and a second (the sine) for
/// each circular one, after all the others.
fn state_outputs(scales: &[ProgressScale]) -> usize {
    scales.len() + scales.iter().filter(|s| s.circular).count()
}

/// The standardised targets of a state for the head (see [`state_outputs`]).
fn state_targets(state: &[f32], scales: &[ProgressScale]) -> Vec<f32> {
    let mut out: Vec<f32> = state
        .iter()
        .zip(scales)
        .map(|(v, s)| {
            if s.circular {
                v.cos()
            } else {
                (v - s.mean) / s.std
            }
        })
        .collect();
    out.extend(
        state
            .iter()
            .zip(scales)
            .filter(|(_, s)| s.circular)
            .map(|(v, _)| v.sin()),
    );
    out
}

/// A state in its own units from the head's outputs for it (the inverse of [`state_targets`]).
fn state_of_outputs(row: &[f32], scales: &[ProgressScale]) -> Vec<f32> {
    let mut sines = row[scales.len().min(row.len())..].iter();
    row.iter()
        .zip(scales)
        .map(|(v, s)| {
            if s.circular {
                let sin = sines.next().copied().unwrap_or(0.0);
                sin.atan2(*v).rem_euclid(std::f32::consts::TAU)
            } else {
                v * s.std + s.mean
            }
        })
        .collect()
}

/// The difference `a - b` of two readings of a dimension: on a circle, the shorter way.
pub fn state_difference(a: f32, b: f32, scale: &ProgressScale) -> f32 {
    if scale.circular {
        let d = (a - b).rem_euclid(std::f32::consts::TAU);
        if d > std::f32::consts::PI {
            d - std::f32::consts::TAU
        } else {
            d
        }
    } else {
        a - b
    }
}

/// A frame with its labels: does it show success, and (where known) the task's progress
/// potential in the state it shows.
#[derive(Clone, Copy, Debug)]
pub struct Labelled<'a> {
    pub frame: &'a [u8],
    pub success: bool,
    pub progress: Option<f32>,
    /// The task state the frame shows (an imagined frame: its real frame's), where known.
    pub state: Option<&'a [f32]>,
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
    /// Regresses the standardised progress potential (with `RewardSpec::progress`).
    progress_head: Option<ProgressHead>,
    /// Regresses the standardised task state (with `RewardSpec::state`).
    state_head: Option<ProgressHead>,
    /// Maps the second feature map to keypoint maps for the state head (with
    /// `RewardSpec::keypoints`).
    keypoints: Option<Conv2d>,
}

/// The expected position of each map's spatial softmax, in [-1, 1] of the map's width and
/// height (cell centres): `[B, K, H, W]` to `[B, 2K]`, every x before every y.
pub fn soft_argmax(maps: Tensor<4>) -> Tensor<2> {
    let [b, k, h, w] = maps.dims();
    let device = maps.device();
    let p = burn::tensor::activation::softmax(maps.reshape([b, k, h * w]), 2);
    let centre = |i: usize, n: usize| (2 * i + 1) as f32 / n as f32 - 1.0;
    let xs: Vec<f32> = (0..h * w).map(|i| centre(i % w, w)).collect();
    let ys: Vec<f32> = (0..h * w).map(|i| centre(i / w, h)).collect();
    let grid = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [1, 1, h * w]), &device);
    let x = (p.clone() * grid(xs)).sum_dim(2).reshape([b, k]);
    let y = (p * grid(ys)).sum_dim(2).reshape([b, k]);
    Tensor::cat(vec![x, y], 1)
}

/// A small MLP over the spatial features: a distance between things is not linear in them.
#[derive(Module, Debug)]
pub struct ProgressHead {
    hidden: Linear,
    out: Linear,
}

impl ProgressHead {
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.out.forward(silu(self.hidden.forward(x)))
    }
}

impl RewardModel {
    pub fn new(spec: &RewardSpec, device: &Device) -> RewardModel {
        let c = spec.channels;
        let widths = [3, c, 2 * c, 2 * c, 2 * c];
        let convs = strided_convs(&widths, device);
        // Features keep their positions for the progress head (where things are is the
        // point); the classifier averages them away. Each convolution halves, rounding up.
        let side = (0..convs.len()).fold(spec.image_size, |s, _| s.div_ceil(2));
        RewardModel {
            convs,
            head: LinearConfig::new(2 * c, 1).init(device),
            progress_head: spec.progress.map(|_| ProgressHead {
                hidden: LinearConfig::new(2 * c * side * side, 64).init(device),
                out: LinearConfig::new(64, 1).init(device),
            }),
            state_head: spec.state.as_ref().map(|dims| ProgressHead {
                hidden: LinearConfig::new(
                    2 * c * side * side + 2 * spec.keypoints.unwrap_or(0),
                    64,
                )
                .init(device),
                out: LinearConfig::new(64, state_outputs(dims)).init(device),
            }),
            keypoints: spec
                .keypoints
                .filter(|_| spec.state.is_some())
                .map(|k| Conv2dConfig::new([2 * c, k], [1, 1]).init(device)),
        }
    }

    /// The encoder's last feature map and, when asked for and the model has them, the
    /// keypoints of its second (`[B, 2K]`).
    fn encode(&self, frames: Tensor<4>, keypoints: bool) -> (Tensor<4>, Option<Tensor<2>>) {
        let mut h = frames;
        let mut read = None;
        for (i, conv) in self.convs.iter().enumerate() {
            h = kernels::silu(kernels::conv2d(conv, h));
            if i == 1
                && keypoints
                && let Some(k) = &self.keypoints
            {
                read = Some(soft_argmax(kernels::conv2d(k, h.clone())));
            }
        }
        (h, read)
    }

    fn features(&self, frames: Tensor<4>) -> Tensor<4> {
        self.encode(frames, false).0
    }

    fn classify(&self, h: Tensor<4>) -> Tensor<1> {
        let [b, c, hh, ww] = h.dims();
        let pooled = h.reshape([b, c, hh * ww]).mean_dim(2).reshape([b, c]);
        self.head.forward(pooled).reshape([b])
    }

    /// Logits [B] for frames [B, 3, H, W] in [-1, 1].
    pub fn logits(&self, frames: Tensor<4>) -> Tensor<1> {
        self.classify(self.features(frames))
    }

    /// Logits and standardised progress ([B] each; progress `None` without its head).
    pub fn forward_both(&self, frames: Tensor<4>) -> (Tensor<1>, Option<Tensor<1>>) {
        let h = self.features(frames);
        let [b, c, hh, ww] = h.dims();
        let progress = self.progress_head.as_ref().map(|head| {
            head.forward(h.clone().reshape([b, c * hh * ww]))
                .reshape([b])
        });
        (self.classify(h), progress)
    }

    /// The standardised task state [B, D] (`None` without its head).
    fn state_standardised(&self, frames: Tensor<4>) -> Option<Tensor<2>> {
        let head = self.state_head.as_ref()?;
        let (h, keypoints) = self.encode(frames, true);
        let [b, c, hh, ww] = h.dims();
        let flat = h.reshape([b, c * hh * ww]);
        Some(head.forward(match keypoints {
            Some(k) => Tensor::cat(vec![flat, k], 1),
            None => flat,
        }))
    }

    /// The task state each frame shows, in the state's own units (`scales` is the spec's
    /// `state`); `None` without the head.
    pub fn state(&self, scales: &[ProgressScale], frames: Tensor<4>) -> Option<Vec<Vec<f32>>> {
        let out = self.state_standardised(frames)?;
        let values = out.into_data().try_to_vec::<f32>().ok()?;
        Some(
            values
                .chunks(state_outputs(scales).max(1))
                .map(|row| state_of_outputs(row, scales))
                .collect(),
        )
    }

    /// P(success) per frame.
    pub fn probability(&self, frames: Tensor<4>) -> Vec<f32> {
        sigmoid(self.logits(frames))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default()
    }

    /// P(success) per frame and, with `scale` (the spec's `progress`), the progress potential
    /// in its own units, from one pass of the encoder.
    pub fn score(
        &self,
        frames: Tensor<4>,
        scale: Option<ProgressScale>,
    ) -> (Vec<f32>, Option<Vec<f32>>) {
        let to_vec = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
        let Some(scale) = scale else {
            return (self.probability(frames), None);
        };
        let (logits, progress) = self.forward_both(frames);
        let progress = progress.map(|p| {
            to_vec(p)
                .into_iter()
                .map(|v| v * scale.std + scale.mean)
                .collect()
        });
        (to_vec(sigmoid(logits)), progress)
    }

    /// The task's progress potential per frame, in its own units (`scale` is the spec's
    /// `progress`); `None` without the head.
    pub fn progress(&self, scale: ProgressScale, frames: Tensor<4>) -> Option<Vec<f32>> {
        let (_, progress) = self.forward_both(frames);
        let values = progress?.into_data().try_to_vec::<f32>().ok()?;
        Some(
            values
                .into_iter()
                .map(|v| v * scale.std + scale.mean)
                .collect(),
        )
    }
}

/// Every frame of the episodes with its label: does this frame show success? Row t's
/// `next.success` describes frame t + 1; the first frame of an episode is never a success.
/// `progress` gives a frame's progress label from its episode and step, where there is one.
pub fn labelled_frames<'a>(
    episodes: &'a [Episode],
    progress: &dyn Fn(&Episode, usize) -> Option<f32>,
) -> Vec<Labelled<'a>> {
    let mut out = Vec::new();
    for e in episodes {
        for (t, f) in e.frames.iter().enumerate() {
            out.push(Labelled {
                frame: f.image.as_slice(),
                success: t > 0 && e.frames[t - 1].success,
                progress: progress(e, t),
                state: Some(f.state.as_slice()).filter(|s| !s.is_empty()),
            });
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

/// Each state dimension's mean and spread over the frames that have a state, for
/// [`RewardSpec::state`]; `None` when none has one.
pub fn state_scale(data: &[Labelled<'_>]) -> Option<Vec<ProgressScale>> {
    let states: Vec<&[f32]> = data.iter().filter_map(|d| d.state).collect();
    let dims = states.first()?.len();
    (0..dims)
        .map(|i| scale_of(states.iter().filter_map(|s| s.get(i).copied())))
        .collect()
}

/// The mean and spread of the progress labels, for [`RewardSpec::progress`]; `None` when no
/// frame has one.
pub fn progress_scale(data: &[Labelled<'_>]) -> Option<ProgressScale> {
    scale_of(data.iter().filter_map(|d| d.progress))
}

fn scale_of(values: impl Iterator<Item = f32>) -> Option<ProgressScale> {
    let values: Vec<f64> = values.map(f64::from).collect();
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Some(ProgressScale {
        mean: mean as f32,
        std: (var.sqrt() as f32).max(1e-6),
        circular: false,
    })
}

/// Trains with class-balanced BCE: each batch draws positives and negatives equally, so the
/// rare success frames are not drowned out. With `spec.progress`, the progress head learns
/// the standardised progress labels by squared error on a second batch of as many frames,
/// drawn uniformly from those with a label. Calls `on_step(step, loss)`.
pub fn train(
    spec: &RewardSpec,
    data: &[Labelled<'_>],
    how: RewardTraining,
    device: &Device,
    on_step: &mut dyn FnMut(usize, f32),
) -> Result<RewardModel, super::ModelError> {
    device.seed(how.seed);
    let model = RewardModel::new(spec, device);
    super::materialise(&model);
    fit(model, spec, data, how, device, on_step)
}

/// `spec.members` models trained as [`train`] trains one: all initialised in turn from the
/// same device seed, then each fitted on its own thread with its own batches (member k draws
/// them with seed `how.seed + k`; member 0 is exactly [`train`]'s model). Calls `on_step()`
/// once per step of any member.
pub fn train_members(
    spec: &RewardSpec,
    data: &[Labelled<'_>],
    how: RewardTraining,
    device: &Device,
    on_step: &(dyn Fn() + Sync),
) -> Result<Vec<RewardModel>, super::ModelError> {
    device.seed(how.seed);
    let models: Vec<RewardModel> = (0..spec.members.max(1))
        .map(|_| {
            let model = RewardModel::new(spec, device);
            super::materialise(&model);
            model
        })
        .collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = models
            .into_iter()
            .enumerate()
            .map(|(k, model)| {
                let how = RewardTraining {
                    seed: how.seed.wrapping_add(k as u64),
                    ..how
                };
                scope.spawn(move || fit(model, spec, data, how, device, &mut |_, _| on_step()))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(super::ModelError::Invalid(
                        "a reward model member's training thread panicked".into(),
                    ))
                })
            })
            .collect()
    })
}

/// Trains `model` (see [`train`]).
fn fit(
    mut model: RewardModel,
    spec: &RewardSpec,
    data: &[Labelled<'_>],
    how: RewardTraining,
    device: &Device,
    on_step: &mut dyn FnMut(usize, f32),
) -> Result<RewardModel, super::ModelError> {
    let RewardTraining {
        steps,
        batch_size,
        lr,
        seed,
    } = how;
    let positives: Vec<&Labelled<'_>> = data.iter().filter(|d| d.success).collect();
    let negatives: Vec<&Labelled<'_>> = data.iter().filter(|d| !d.success).collect();
    if positives.is_empty() || negatives.is_empty() {
        return Err(super::ModelError::Invalid(format!(
            "the reward model needs success and failure frames; got {} and {}",
            positives.len(),
            negatives.len()
        )));
    }
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut optim = AdamConfig::new().init();
    let half = (batch_size / 2).max(1);
    let scale = spec.progress.unwrap_or(ProgressScale::UNIT);
    // The progress head learns from frames drawn uniformly from those with a label (success
    // is rare; the classifier's balanced batches would skew it towards the goal).
    let with_progress: Vec<&Labelled<'_>> = data.iter().filter(|d| d.progress.is_some()).collect();
    // The state head likewise, from frames whose state is known and as long as the spec says.
    let dims = spec.state.as_ref().map_or(0, Vec::len);
    let with_state: Vec<&Labelled<'_>> = data
        .iter()
        .filter(|d| d.state.is_some_and(|s| s.len() == dims))
        .collect();
    for step in 0..steps {
        let mut frames: Vec<&[u8]> = Vec::with_capacity(2 * half);
        let mut labels = Vec::with_capacity(2 * half);
        for _ in 0..half {
            frames.push(positives[rng.random_range(0..positives.len())].frame);
            labels.push(1.0f32);
            frames.push(negatives[rng.random_range(0..negatives.len())].frame);
            labels.push(0.0);
        }
        let b = 2 * half;
        let x = frames_tensor(&frames, spec.image_size, device);
        let y = Tensor::<1>::from_data(TensorData::new(labels, [b]), device);
        let z = model.logits(x);
        // Numerically stable BCE with logits: max(z, 0) - z y + log(1 + exp(-|z|)).
        let mut loss =
            (z.clone().clamp_min(0.0) - z.clone() * y + (z.abs().neg().exp() + 1.0).log()).mean();
        if spec.progress.is_some() && !with_progress.is_empty() {
            let (frames, targets): (Vec<&[u8]>, Vec<f32>) = (0..b)
                .map(|_| {
                    let d = with_progress[rng.random_range(0..with_progress.len())];
                    let v = d.progress.unwrap_or(scale.mean);
                    (d.frame, (v - scale.mean) / scale.std)
                })
                .unzip();
            let (_, pred) = model.forward_both(frames_tensor(&frames, spec.image_size, device));
            if let Some(pred) = pred {
                let target = Tensor::<1>::from_data(TensorData::new(targets, [b]), device);
                loss = loss + (pred - target).powi_scalar(2).mean();
            }
        }
        if let Some(scales) = &spec.state
            && !with_state.is_empty()
        {
            let d = state_outputs(scales);
            let (frames, targets): (Vec<&[u8]>, Vec<Vec<f32>>) = (0..b)
                .map(|_| {
                    let l = with_state[rng.random_range(0..with_state.len())];
                    (l.frame, state_targets(l.state.unwrap_or_default(), scales))
                })
                .unzip();
            if let Some(pred) =
                model.state_standardised(frames_tensor(&frames, spec.image_size, device))
            {
                let target =
                    Tensor::<2>::from_data(TensorData::new(targets.concat(), [b, d]), device);
                loss = loss + (pred - target).powi_scalar(2).mean();
            }
        }
        on_step(step, loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(lr, model, grads);
    }
    Ok(model)
}

/// The files of a reward model artifact (`train_reward`'s `model` output).
pub const WEIGHTS: &str = "reward.bpk";
pub const SPEC: &str = "spec.json";

/// The weights file of member `k` of an artifact with [`RewardSpec::members`] ([`WEIGHTS`]
/// for the first, so a one-model reader loads it).
pub fn member_weights(k: usize) -> String {
    if k == 0 {
        WEIGHTS.to_string()
    } else {
        format!("reward.{k}.bpk")
    }
}

/// Loads every member of a trained reward model ([`RewardSpec::members`]; one without).
pub fn load_members(
    dir: &std::path::Path,
    device: &Device,
) -> Result<(RewardSpec, Vec<RewardModel>), super::ModelError> {
    let spec: RewardSpec = crate::data::read_json(&dir.join(SPEC))?;
    let members = (0..spec.members.max(1))
        .map(|k| {
            super::load_weights(
                RewardModel::new(&spec, device),
                &dir.join(member_weights(k)),
            )
        })
        .collect::<Result<_, _>>()?;
    Ok((spec, members))
}

/// The members' mean reading of each frame's state and, per frame, the spread of `of` over
/// the members' readings (their population standard deviation; 0 for one member). `None`
/// without a state head.
pub fn read_state_ensemble(
    members: &[RewardModel],
    scales: &[ProgressScale],
    frames: Tensor<4>,
    of: &dyn Fn(&[f32]) -> Option<f32>,
) -> Option<(Vec<Vec<f32>>, Vec<f32>)> {
    let readings: Vec<Vec<Vec<f32>>> = members
        .iter()
        .map(|m| m.state(scales, frames.clone()))
        .collect::<Option<_>>()?;
    let first = readings.first()?;
    let k = readings.len() as f32;
    // An angle's mean is the direction of its members' mean unit vector.
    let mean = (0..first.len())
        .map(|i| {
            scales
                .iter()
                .enumerate()
                .map(|(d, scale)| {
                    let values = readings.iter().map(|r| r[i][d]);
                    if scale.circular {
                        let (s, c) =
                            values.fold((0.0, 0.0), |(s, c), v| (s + v.sin(), c + v.cos()));
                        s.atan2(c).rem_euclid(std::f32::consts::TAU)
                    } else {
                        values.sum::<f32>() / k
                    }
                })
                .collect()
        })
        .collect();
    let spread = (0..first.len())
        .map(|i| {
            let values: Vec<f32> = readings.iter().filter_map(|r| of(&r[i])).collect();
            spread(&values)
        })
        .collect();
    Some((mean, spread))
}

/// The standard deviation of the finite values among `values` (0 with fewer than two: one
/// reading has nothing to disagree with).
pub fn spread(values: &[f32]) -> f32 {
    let finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.len() < 2 {
        return 0.0;
    }
    let n = finite.len() as f32;
    let mean = finite.iter().sum::<f32>() / n;
    (finite.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n).sqrt()
}

/// Loads a trained reward model from its artifact directory ([`SPEC`] and [`WEIGHTS`]; the
/// first member of an ensemble).
pub fn load(
    dir: &std::path::Path,
    device: &Device,
) -> Result<(RewardSpec, RewardModel), super::ModelError> {
    let spec: RewardSpec = crate::data::read_json(&dir.join(SPEC))?;
    let model = super::load_weights(RewardModel::new(&spec, device), &dir.join(WEIGHTS))?;
    Ok((spec, model))
}

/// The progress head's prediction for many frames, in batches (empty without the head).
pub fn score_progress(
    model: &RewardModel,
    spec: &RewardSpec,
    frames: &[&[u8]],
    device: &Device,
) -> Vec<f32> {
    let Some(scale) = spec.progress else {
        return Vec::new();
    };
    frames
        .chunks(256)
        .flat_map(|chunk| {
            model
                .progress(scale, frames_tensor(chunk, spec.image_size, device))
                .unwrap_or_default()
        })
        .collect()
}

/// The state head's reading of many frames, in batches (empty without the head).
pub fn read_state(
    model: &RewardModel,
    spec: &RewardSpec,
    frames: &[&[u8]],
    device: &Device,
) -> Vec<Vec<f32>> {
    let Some(scales) = &spec.state else {
        return Vec::new();
    };
    frames
        .chunks(256)
        .flat_map(|chunk| {
            model
                .state(scales, frames_tensor(chunk, spec.image_size, device))
                .unwrap_or_default()
        })
        .collect()
}

/// [`read_state_ensemble`] for many frames, in batches: the members' mean reading and the
/// spread of `of` per frame (both empty without a state head).
pub fn read_state_members(
    members: &[RewardModel],
    spec: &RewardSpec,
    frames: &[&[u8]],
    device: &Device,
    of: &dyn Fn(&[f32]) -> Option<f32>,
) -> (Vec<Vec<f32>>, Vec<f32>) {
    let Some(scales) = &spec.state else {
        return (Vec::new(), Vec::new());
    };
    let mut mean = Vec::with_capacity(frames.len());
    let mut spread = Vec::with_capacity(frames.len());
    for chunk in frames.chunks(256) {
        let x = frames_tensor(chunk, spec.image_size, device);
        if let Some((m, s)) = read_state_ensemble(members, scales, x, of) {
            mean.extend(m);
            spread.extend(s);
        }
    }
    (mean, spread)
}

/// P(success) for many frames, in batches.
pub fn score(
    model: &RewardModel,
    spec: &RewardSpec,
    frames: &[&[u8]],
    device: &Device,
) -> Vec<f32> {
    frames
        .chunks(256)
        .flat_map(|chunk| model.probability(frames_tensor(chunk, spec.image_size, device)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A spec with `members` copies and a few labelled 8x8 frames.
    fn tiny(members: usize) -> (RewardSpec, Vec<Vec<u8>>) {
        let spec = RewardSpec {
            image_size: 8,
            channels: 4,
            progress: None,
            state: Some(vec![ProgressScale::UNIT; 2]),
            members,
            keypoints: None,
        };
        let frames = (0..8u8).map(|i| vec![i * 30; 8 * 8 * 3]).collect();
        (spec, frames)
    }

    #[test]
    fn an_angle_is_read_as_a_point_on_a_circle() {
        let angle = ProgressScale {
            circular: true,
            ..ProgressScale::UNIT
        };
        let scales = [
            ProgressScale {
                mean: 2.0,
                std: 4.0,
                circular: false,
            },
            angle,
        ];
        // Targets: the standardised position, the angle's cosine, then its sine.
        let targets = state_targets(&[6.0, 0.1], &scales);
        assert_eq!(targets.len(), state_outputs(&scales));
        assert!((targets[0] - 1.0).abs() < 1e-6);
        assert!(
            (targets[1] - 0.1f32.cos()).abs() < 1e-6 && (targets[2] - 0.1f32.sin()).abs() < 1e-6
        );
        let back = state_of_outputs(&targets, &scales);
        assert!(
            (back[0] - 6.0).abs() < 1e-5 && (back[1] - 0.1).abs() < 1e-5,
            "{back:?}"
        );
        // Just below 2π reads as such, not as a negative angle; and it is 0.2 from 0.1.
        let wrapped = state_of_outputs(&state_targets(&[6.0, -0.1], &scales), &scales);
        let tau = std::f32::consts::TAU;
        assert!((wrapped[1] - (tau - 0.1)).abs() < 1e-5, "{wrapped:?}");
        assert!((state_difference(wrapped[1], 0.1, &angle) + 0.2).abs() < 1e-5);
        assert_eq!(state_difference(3.0, 1.0, &scales[0]), 2.0);
        // A spec without angles keeps its bytes.
        let json = serde_json::to_string(&scales[0]).unwrap();
        assert_eq!(json, r#"{"mean":2.0,"std":4.0}"#);
    }

    #[test]
    fn the_first_member_is_the_one_model_train_gives() {
        // The device's generator is shared with the tests that seed it.
        let _exclusive = crate::model::exclusive();
        let (spec, frames) = tiny(2);
        let states: Vec<[f32; 2]> = (0..8).map(|i| [i as f32 / 8.0, 0.5]).collect();
        let data: Vec<Labelled<'_>> = frames
            .iter()
            .zip(&states)
            .enumerate()
            .map(|(i, (f, s))| Labelled {
                frame: f,
                success: i >= 6,
                progress: None,
                state: Some(s.as_slice()),
            })
            .collect();
        let how = RewardTraining {
            steps: 3,
            batch_size: 4,
            lr: 1e-2,
            seed: 5,
        };
        let device = crate::model::default_device().autodiff();
        let one = train(&spec, &data, how, &device, &mut |_, _| {}).unwrap();
        let members = train_members(&spec, &data, how, &device, &|| {}).unwrap();
        assert_eq!(members.len(), 2);
        let x = frames_tensor(&[&frames[3]], 8, &device);
        let read = |m: &RewardModel| m.state_standardised(x.clone()).unwrap().into_data();
        assert_eq!(read(&one), read(&members[0]));
        assert_ne!(read(&members[0]), read(&members[1]));
    }
}
