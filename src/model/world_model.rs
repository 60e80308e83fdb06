//! The learned simulator: a model of the next frame given the last `context_frames` frames
//! (optionally with the episode's first frame as a fixed reference, WoVR's stabiliser) and the
//! encoded action. Two networks: a conditional diffusion model (DIAMOND's, [`DiffusionNet`])
//! and a deterministic latent model ([`super::latent::LatentNet`]); [`WorldModel`] is either,
//! and everything that imagines goes through it. Knows nothing about pipelines or YAML.

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub use super::context::{
    LatentConfig, Network, Window, WorldModelSpec, chw_to_rgb8, chw_to_unit_rgb, context_of,
    noised_context_of, push_frame, windows,
};
use super::edm::{self, Sampler, TrainingNoise};
use super::latent::LatentNet;
use super::unet::{UNet, UNetConfig};
use crate::data::trajectory::Episode;

/// The files of a world model artifact (`train_world_model`'s `model` output).
pub const WEIGHTS: &str = "world_model.bpk";
pub const SPEC: &str = "spec.json";

/// Loads a trained world model from its artifact directory ([`SPEC`] and [`WEIGHTS`]).
pub fn load(
    dir: &std::path::Path,
    device: &Device,
) -> Result<(WorldModelSpec, WorldModel), super::ModelError> {
    let spec: WorldModelSpec = crate::data::read_json(&dir.join(SPEC))?;
    let path = dir.join(WEIGHTS);
    let model = match &spec.network {
        Network::Unet(config) => WorldModel::Diffusion(super::load_weights(
            DiffusionNet::new(config, device),
            &path,
        )?),
        Network::Latent(config) => {
            config.validate(spec.image_size)?;
            WorldModel::Latent(super::load_weights(
                LatentNet::new(&spec, config, device),
                &path,
            )?)
        }
    };
    Ok((spec, model))
}

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrainSettings {
    pub steps: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub lr_schedule: super::LrSchedule,
    /// Context frames get Gaussian noise with a standard deviation drawn from [0, this] (in the
    /// [-1, 1] pixel scale) during training, so the model learns to correct its own errors.
    pub context_noise: f32,
    /// The batch is split into this many equal parts whose gradients are computed on parallel
    /// threads and summed: burn's CPU kernels keep only about one core busy on a model this
    /// small. The noise is drawn before the split, so only the gradients' rounding changes;
    /// over thousands of steps that still changes the weights, so it is not a machine setting.
    pub micro_batches: usize,
    /// Decay of the exponential moving average of the weights that is saved in place of the
    /// last iterate; 0 keeps the last iterate.
    pub ema_decay: f32,
    /// Which frame a residual target is the change from (with `predict_residual`).
    pub residual_base: ResidualBase,
}

/// What a residual world model is trained to add its prediction to. Imagination adds it to the
/// last frame the model sees, which is its own, imperfect, prediction; training with
/// `context_noise` shows it a noised last frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ResidualBase {
    /// The change from the clean last frame: the noise in the context is not the model's to
    /// undo, so an error in its input carries into its output unchanged (the ghost trails of
    /// earlier models; kept to reproduce their studies).
    Clean,
    /// The change from the (noised) last frame the model sees, as imagination uses it: the
    /// target includes undoing the noise, so the model learns to correct its input.
    #[default]
    Seen,
}

/// The diffusion world model's network.
#[derive(Module, Debug)]
pub struct DiffusionNet {
    pub unet: UNet,
}

impl DiffusionNet {
    pub fn new(config: &UNetConfig, device: &Device) -> DiffusionNet {
        DiffusionNet {
            unet: UNet::new(config, device),
        }
    }
}

/// A trained world model, whichever its network.
// Held one at a time by the stage that uses it: boxing the larger network would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum WorldModel {
    Diffusion(DiffusionNet),
    Latent(LatentNet),
}

impl WorldModel {
    /// A fresh model of the spec's network (weights from the device's generator).
    pub fn new(spec: &WorldModelSpec, device: &Device) -> WorldModel {
        match &spec.network {
            Network::Unet(config) => WorldModel::Diffusion(DiffusionNet::new(config, device)),
            Network::Latent(config) => WorldModel::Latent(LatentNet::new(spec, config, device)),
        }
    }

    pub fn num_params(&self) -> usize {
        match self {
            WorldModel::Diffusion(net) => net.num_params(),
            WorldModel::Latent(net) => net.num_params(),
        }
    }

    /// Predicts the next frames of a batch of rollouts: `context` [B, ctx, H, W] in [-1, 1],
    /// `actions` already encoded [B, width]. Returns [B, 3, H, W] clamped to [-1, 1]. The
    /// diffusion model draws its noise from `rng` with `sampler`; the latent model uses neither.
    pub fn predict(
        &self,
        spec: &WorldModelSpec,
        context: Tensor<4>,
        actions: Tensor<2>,
        sampler: &Sampler,
        rng: &mut Pcg64,
    ) -> Tensor<4> {
        match self {
            WorldModel::Diffusion(net) => net.predict(spec, context, actions, sampler, rng),
            WorldModel::Latent(net) => net.predict(spec, context, actions),
        }
    }
}

/// A batch as host vectors.
pub struct Batch {
    pub target: Vec<f32>,
    pub context: Vec<f32>,
    pub action: Vec<f32>,
    pub size: usize,
}

pub fn batch(
    spec: &WorldModelSpec,
    episodes: &[Episode],
    picks: &[Window],
    context_noise: f32,
    residual_base: ResidualBase,
    rng: &mut Pcg64,
) -> Batch {
    let mut b = Batch {
        target: Vec::new(),
        context: Vec::new(),
        action: Vec::new(),
        size: picks.len(),
    };
    let plane = 3 * spec.image_size * spec.image_size;
    for w in picks {
        let ep = &episodes[w.episode];
        let context_start = b.context.len();
        noised_context_of(spec, ep, w.t, context_noise, rng, &mut b.context);
        let start = b.target.len();
        push_frame(&ep.frames[w.t + 1].image, spec.image_size, &mut b.target);
        if spec.predict_residual {
            let mut base = Vec::with_capacity(plane);
            match residual_base {
                ResidualBase::Clean => {
                    push_frame(&ep.frames[w.t].image, spec.image_size, &mut base)
                }
                ResidualBase::Seen => {
                    let last = context_start + (spec.context_frames - 1) * plane;
                    base.extend_from_slice(&b.context[last..last + plane]);
                }
            }
            for (v, c) in b.target[start..].iter_mut().zip(base) {
                *v -= c;
            }
        }
        spec.encoder
            .encode_into(&ep.frames[w.t].action, &mut b.action);
    }
    b
}

impl Batch {
    pub fn tensors(
        &self,
        spec: &WorldModelSpec,
        device: &Device,
    ) -> (Tensor<4>, Tensor<4>, Tensor<2>) {
        let s = spec.image_size;
        let n = self.size;
        let ctx_ch = spec.in_channels() - 3;
        (
            Tensor::from_data(TensorData::new(self.target.clone(), [n, 3, s, s]), device),
            Tensor::from_data(
                TensorData::new(self.context.clone(), [n, ctx_ch, s, s]),
                device,
            ),
            Tensor::from_data(
                TensorData::new(self.action.clone(), [n, spec.encoder.width()]),
                device,
            ),
        )
    }
}

/// A network [`Trainer`] can train: the mean loss of a batch of training windows and its
/// gradients, every random number (noise, augmentation) drawn from `rng`.
pub trait Trainable: Module + Sync + 'static {
    fn batch_gradients(
        &self,
        spec: &WorldModelSpec,
        settings: &TrainSettings,
        episodes: &[Episode],
        picks: &[Window],
        rng: &mut Pcg64,
        device: &Device,
    ) -> (f32, GradientsParams);
}

impl Trainable for DiffusionNet {
    fn batch_gradients(
        &self,
        spec: &WorldModelSpec,
        settings: &TrainSettings,
        episodes: &[Episode],
        picks: &[Window],
        rng: &mut Pcg64,
        device: &Device,
    ) -> (f32, GradientsParams) {
        let b = batch(
            spec,
            episodes,
            picks,
            settings.context_noise,
            settings.residual_base,
            rng,
        );
        let (target, context, action) = b.tensors(spec, device);
        let noise = TrainingNoise::draw(rng, target.dims());
        let parts = settings.micro_batches.clamp(1, settings.batch_size);
        gradients(self, parts, [target, context], action, &noise)
    }
}

impl Trainable for LatentNet {
    fn batch_gradients(
        &self,
        spec: &WorldModelSpec,
        settings: &TrainSettings,
        episodes: &[Episode],
        picks: &[Window],
        rng: &mut Pcg64,
        device: &Device,
    ) -> (f32, GradientsParams) {
        let Network::Latent(config) = &spec.network else {
            unreachable!("a latent network is trained with a latent spec");
        };
        let sequences =
            super::latent::sequences(spec, episodes, picks, config, settings.context_noise, rng);
        split_gradients(
            self,
            picks.len(),
            settings.micro_batches,
            device,
            |net, lo, hi| net.loss(spec, &sequences.slice(lo, hi), device),
        )
    }
}

/// The state of a training run that a checkpoint must keep.
pub struct Trainer<M = DiffusionNet> {
    /// `None` only while the optimiser owns the model inside `step`.
    model: Option<M>,
    pub optim: burn::optim::ModuleOptimizer,
    pub step: usize,
    seed: u64,
    /// The moving average of the weights (plain device), when `ema_decay` > 0.
    pub average: Option<super::WeightAverage<M>>,
}

impl Trainer<DiffusionNet> {
    /// A fresh diffusion model of the spec's U-Net.
    pub fn new(spec: &WorldModelSpec, device: &Device, seed: u64) -> Trainer<DiffusionNet> {
        Trainer::start(device, seed, |device| match &spec.network {
            Network::Unet(config) => DiffusionNet::new(config, device),
            Network::Latent(_) => panic!("Trainer::new builds a diffusion model"),
        })
    }
}

impl<M: Trainable> Trainer<M> {
    /// A fresh model from `build`, after seeding the device with `seed` (its initial weights).
    pub fn start(device: &Device, seed: u64, build: impl FnOnce(&Device) -> M) -> Trainer<M> {
        device.seed(seed);
        Trainer {
            model: Some(build(device)),
            optim: AdamConfig::new().init(),
            step: 0,
            seed,
            average: None,
        }
    }

    /// One optimisation step on a random batch; returns the loss. The batch and the noise come
    /// from a generator seeded by (seed, step), so a trainer restored at step k (weights, Adam
    /// state, `step`) continues exactly as an uninterrupted one.
    pub fn step(
        &mut self,
        spec: &WorldModelSpec,
        settings: &TrainSettings,
        episodes: &[Episode],
        all: &[Window],
        device: &Device,
    ) -> f32 {
        let mut rng = Pcg64::seed_from_u64(crate::seed::mix(
            self.seed,
            crate::seed::TRAIN,
            self.step as u64 ^ 0x574D_0000_0000,
        ));
        let picks: Vec<Window> = (0..settings.batch_size)
            .map(|_| all[rng.random_range(0..all.len())])
            .collect();
        let model = self
            .model
            .take()
            .expect("the model is back after every step");
        let (value, grads) =
            model.batch_gradients(spec, settings, episodes, &picks, &mut rng, device);
        let lr = settings
            .lr_schedule
            .at(settings.lr, self.step, settings.steps);
        let model = self.optim.step(lr, model, grads);
        if settings.ema_decay > 0.0 {
            let current = model.clone().valid();
            match &mut self.average {
                Some(average) => average.update(&current, self.step),
                None => self.average = Some(super::WeightAverage::new(current, settings.ema_decay)),
            }
        }
        self.model = Some(model);
        self.step += 1;
        value
    }

    pub fn model(&self) -> &M {
        self.model
            .as_ref()
            .expect("the model is back after every step")
    }

    /// The weights to keep: the moving average when there is one, else the last iterate (on
    /// the plain device either way).
    pub fn final_model(&self) -> M {
        match &self.average {
            Some(average) => average.average.clone(),
            None => self.model().clone().valid(),
        }
    }

    pub fn replace_model(&mut self, model: M) {
        self.model = Some(model);
    }
}

/// The mean loss over a batch and its gradients, the batch split into `parts` slices along
/// its first axis whose gradients are computed on parallel threads and summed (each slice's
/// loss weighted by its share): the same gradients as one pass, up to float rounding.
pub fn gradients(
    model: &DiffusionNet,
    parts: usize,
    [target, context]: [Tensor<4>; 2],
    action: Tensor<2>,
    noise: &TrainingNoise,
) -> (f32, GradientsParams) {
    let n = target.dims()[0];
    let device = target.device();
    split_gradients(model, n, parts, &device, |replica, lo, hi| {
        edm::loss(
            &replica.unet,
            target.clone().narrow(0, lo, hi - lo),
            context.clone().narrow(0, lo, hi - lo),
            action.clone().narrow(0, lo, hi - lo),
            noise.slice(lo, hi),
        )
    })
}

/// The mean of `loss` over a batch of `n` and its gradients, the batch split into `parts`
/// slices (`loss(replica, lo, hi)`: the mean loss of items `lo..hi`) whose gradients are
/// computed on parallel threads and summed, each weighted by its share.
fn split_gradients<M: Module + Sync>(
    model: &M,
    n: usize,
    parts: usize,
    device: &Device,
    loss: impl Fn(&M, usize, usize) -> Tensor<1> + Sync,
) -> (f32, GradientsParams) {
    let parts = parts.clamp(1, n.max(1));
    let part = |k: usize| {
        let (lo, hi) = (k * n / parts, (k + 1) * n / parts);
        // Its own leaves, so its own autodiff graph (same parameter ids, so the gradients add
        // up): parts sharing the model's leaves share one graph, and deadlocked on its lock.
        let replica = model.clone().fork(device);
        let loss = loss(&replica, lo, hi) * ((hi - lo) as f32 / n as f32);
        let value = loss.clone().into_scalar::<f32>();
        (
            value,
            GradientsParams::from_grads(loss.backward(), &replica),
        )
    };
    if parts <= 1 {
        return part(0);
    }
    // Plain threads, not rayon tasks, so that a part never waits inside another's.
    let results: Vec<(f32, GradientsParams)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..parts).map(|k| scope.spawn(move || part(k))).collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a gradient thread panicked"))
            .collect()
    });
    let mut total = 0.0;
    let mut sum = burn::optim::GradientsAccumulator::new();
    for (value, grads) in results {
        total += value;
        sum.accumulate(model, grads);
    }
    (total, sum.grads())
}

impl DiffusionNet {
    /// [`WorldModel::predict`] by sampling the diffusion model.
    pub fn predict(
        &self,
        spec: &WorldModelSpec,
        context: Tensor<4>,
        actions: Tensor<2>,
        sampler: &Sampler,
        rng: &mut Pcg64,
    ) -> Tensor<4> {
        let b = context.dims()[0];
        let s = spec.image_size;
        let last = spec.predict_residual.then(|| {
            let c = 3 * spec.context_frames;
            context.clone().slice([0..b, c - 3..c, 0..s, 0..s])
        });
        let out = sampler.sample(&self.unet, [b, 3, s, s], context, actions, rng);
        match last {
            Some(last) => (out + last).clamp(-1.0, 1.0),
            None => out.clamp(-1.0, 1.0),
        }
    }
}

impl WorldModel {
    /// Open-loop imagination with the recorded actions: from the real context window of each
    /// start, `horizon` predicted frames (CHW in [-1, 1]), each fed back as context for the next.
    /// `result[i][k - 1]` predicts frame `t + k` of start `i`. Past an episode's end the last
    /// action is repeated, so a batch rolls in lockstep; those frames have no real counterpart
    /// and callers skip them. Starts run `batch` at a time (one batch draws the same noise as
    /// a single call would); `on_step` is told after every imagined step of a batch.
    #[allow(clippy::too_many_arguments)]
    pub fn open_loop(
        &self,
        spec: &WorldModelSpec,
        episodes: &[Episode],
        starts: &[Window],
        horizon: usize,
        sampler: &Sampler,
        batch: usize,
        rng: &mut Pcg64,
        on_step: &mut dyn FnMut(),
    ) -> Result<Vec<Vec<Vec<f32>>>, super::ModelError> {
        let s = spec.image_size;
        let plane = 3 * s * s;
        let device = crate::model::default_device();
        let mut out = Vec::with_capacity(starts.len());
        for chunk in starts.chunks(batch.max(1)) {
            let b = chunk.len();
            let mut windows: Vec<Vec<Vec<f32>>> = Vec::with_capacity(b);
            let mut references: Vec<Vec<f32>> = Vec::with_capacity(b);
            for w in chunk {
                let mut ctx = Vec::with_capacity(spec.in_channels() * s * s);
                context_of(spec, &episodes[w.episode], w.t, &mut ctx);
                let frames: Vec<Vec<f32>> = ctx.chunks(plane).map(<[f32]>::to_vec).collect();
                windows.push(frames[..spec.context_frames].to_vec());
                references.push(frames.get(spec.context_frames).cloned().unwrap_or_default());
            }
            let mut imagined: Vec<Vec<Vec<f32>>> = vec![Vec::with_capacity(horizon); b];
            let ctx_ch = spec.in_channels() - 3;
            for k in 1..=horizon {
                let mut context = Vec::with_capacity(b * ctx_ch * s * s);
                let mut actions = Vec::with_capacity(b * spec.encoder.width());
                for (i, w) in chunk.iter().enumerate() {
                    for f in &windows[i] {
                        context.extend_from_slice(f);
                    }
                    if spec.reference_frame {
                        context.extend_from_slice(&references[i]);
                    }
                    let ep = &episodes[w.episode];
                    let t = (w.t + k - 1).min(ep.frames.len().saturating_sub(2));
                    spec.encoder.encode_into(&ep.frames[t].action, &mut actions);
                }
                let context =
                    Tensor::<4>::from_data(TensorData::new(context, [b, ctx_ch, s, s]), &device);
                let actions = Tensor::<2>::from_data(
                    TensorData::new(actions, [b, spec.encoder.width()]),
                    &device,
                );
                let next = self
                    .predict(spec, context, actions, sampler, rng)
                    .into_data()
                    .try_into_vec::<f32>()
                    .map_err(|e| super::ModelError::Invalid(format!("imagined frames: {e:?}")))?;
                for i in 0..b {
                    let frame = next[i * plane..(i + 1) * plane].to_vec();
                    windows[i].remove(0);
                    windows[i].push(frame.clone());
                    imagined[i].push(frame);
                }
                on_step();
            }
            out.extend(imagined);
        }
        Ok(out)
    }

    /// Open-loop frames of `episodes` for judging a reward model on imagination: a rollout of
    /// `horizon` steps with the recorded actions from the real context at every `every`-th
    /// step (refine's keyframe starts), each imagined frame as RGB u8 with the episode and
    /// step of the real frame it imagines, whose labels it takes (frame j shows success when
    /// step j - 1 succeeded, as in [`crate::model::reward::labelled_frames`]).
    pub fn labelled_imagination(
        &self,
        spec: &WorldModelSpec,
        episodes: &[Episode],
        horizon: usize,
        every: usize,
        sampler: &Sampler,
        seed: u64,
    ) -> Result<Vec<ImaginedFrame>, super::ModelError> {
        let starts: Vec<Window> = episodes
            .iter()
            .enumerate()
            .flat_map(|(episode, e)| {
                (0..e.frames.len().saturating_sub(1))
                    .step_by(every.max(1))
                    .map(move |t| Window { episode, t })
            })
            .collect();
        let mut rng = Pcg64::seed_from_u64(seed);
        let rollouts = self.open_loop(
            spec,
            episodes,
            &starts,
            horizon,
            sampler,
            64,
            &mut rng,
            &mut || {},
        )?;
        let mut out = Vec::new();
        for (w, frames) in starts.iter().zip(rollouts) {
            let e = &episodes[w.episode];
            for (k, frame) in frames.iter().enumerate() {
                let j = w.t + k + 1;
                if j >= e.frames.len() {
                    break;
                }
                out.push(ImaginedFrame {
                    frame: chw_to_rgb8(frame, spec.image_size),
                    episode: w.episode,
                    step: j,
                    success: e.frames[j - 1].success,
                });
            }
        }
        Ok(out)
    }
}

/// One frame of [`WorldModel::labelled_imagination`]: what it imagines, and of which real frame.
#[derive(Clone, Debug)]
pub struct ImaginedFrame {
    pub frame: Vec<u8>,
    pub episode: usize,
    /// The step of the real frame it imagines.
    pub step: usize,
    /// That real frame's success label.
    pub success: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::trajectory::Frame;
    use crate::model::action_encoding::{ActionEncoder, EncodingKind};
    use crate::model::unet::Activation;

    fn episode(size: usize) -> Episode {
        let frames = (0..3u8)
            .map(|k| Frame {
                image: (0..size * size * 3)
                    .map(|i| (i as u8).wrapping_mul(7).wrapping_add(40 * k))
                    .collect(),
                state: vec![],
                action: vec![f32::from(k)],
                reward: 0.0,
                done: k == 1,
                success: false,
                terminal: k == 2,
            })
            .collect();
        Episode {
            index: 0,
            task: "t".into(),
            policy: "p".into(),
            seed: 0,
            fps: 10.0,
            success: false,
            frames,
        }
    }

    /// A residual target plus the frame it is the change from gives the clean next frame:
    /// with `seen` that frame is the noised last context frame the model is shown.
    #[test]
    fn a_residual_target_is_the_change_from_its_base() {
        let size = 4;
        let e = episode(size);
        let encoder = ActionEncoder::fit(
            EncodingKind::TwoHot,
            3,
            e.frames.iter().map(|f| f.action.as_slice()),
        )
        .unwrap();
        let spec = WorldModelSpec {
            image_size: size,
            context_frames: 2,
            reference_frame: true,
            predict_residual: true,
            network: Network::Unet(UNetConfig {
                channels: vec![8],
                blocks: 1,
                cond_dim: 8,
                in_channels: 12,
                out_channels: 3,
                cond_inputs: encoder.width(),
                cond_planes: false,
                activation: Activation::default(),
            }),
            encoder,
        };
        let episodes = [e];
        let picks = [Window { episode: 0, t: 1 }];
        let plane = 3 * size * size;
        let mut next = Vec::new();
        push_frame(&episodes[0].frames[2].image, size, &mut next);
        let mut current = Vec::new();
        push_frame(&episodes[0].frames[1].image, size, &mut current);
        for base in [ResidualBase::Clean, ResidualBase::Seen] {
            let mut rng = Pcg64::seed_from_u64(3);
            let b = batch(&spec, &episodes, &picks, 0.5, base, &mut rng);
            let last = &b.context[plane..2 * plane];
            let from: &[f32] = match base {
                ResidualBase::Clean => &current,
                ResidualBase::Seen => last,
            };
            assert!(
                last.iter().zip(&current).any(|(a, b)| (a - b).abs() > 1e-3),
                "noised"
            );
            for i in 0..plane {
                assert!(
                    (b.target[i] + from[i] - next[i]).abs() < 1e-5,
                    "{base:?} pixel {i}"
                );
            }
        }
    }

    /// A diffusion model's spec is written as it was before there were two networks (its
    /// U-Net under `unet`, nothing else new), so its artifacts keep their bytes; a latent
    /// model's under `latent`; both read back equal.
    #[test]
    fn a_spec_names_its_network_by_one_key() {
        let encoder = ActionEncoder::new(EncodingKind::TwoHot, 5, vec![-1.0], vec![1.0]);
        let unet = UNetConfig {
            channels: vec![8],
            blocks: 1,
            cond_dim: 8,
            in_channels: 9,
            out_channels: 3,
            cond_inputs: encoder.width(),
            cond_planes: false,
            activation: Activation::default(),
        };
        let mut spec = WorldModelSpec {
            image_size: 8,
            context_frames: 1,
            reference_frame: true,
            predict_residual: true,
            encoder,
            network: Network::Unet(unet.clone()),
        };
        // The spec as it was written before.
        #[derive(Serialize)]
        struct Before<'a> {
            image_size: usize,
            context_frames: usize,
            reference_frame: bool,
            predict_residual: bool,
            encoder: &'a ActionEncoder,
            unet: &'a UNetConfig,
        }
        let before = Before {
            image_size: 8,
            context_frames: 1,
            reference_frame: true,
            predict_residual: true,
            encoder: &spec.encoder,
            unet: &unet,
        };
        assert_eq!(
            serde_json::to_string_pretty(&spec).unwrap(),
            serde_json::to_string_pretty(&before).unwrap()
        );
        let json = serde_json::to_value(&spec).unwrap();
        let back: WorldModelSpec = serde_json::from_value(json).unwrap();
        assert_eq!(back, spec);
        spec.network = Network::Latent(LatentConfig::default());
        let json = serde_json::to_value(&spec).unwrap();
        assert!(json.get("unet").is_none() && json["latent"]["unroll"] == 8);
        let back: WorldModelSpec = serde_json::from_value(json).unwrap();
        assert_eq!(back, spec);
    }
}
