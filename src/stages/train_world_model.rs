//! `train_world_model`: trains a world model on a trajectory table: the diffusion U-Net, or
//! with `latent` a deterministic latent model.
//!
//! Inputs: `data` (a dataset directory or trajectory file). Outputs: `model/`
//! (`world_model.bpk` weights, `spec.json`), `curves/` (`loss.parquet`, `training.rrd`).
//! Checkpoints every `checkpoint_every` steps (weights, optimiser, losses), so a killed run
//! resumes mid-way; each step's batch comes from a generator seeded by (seed, step), so a
//! resumed run continues exactly as an uninterrupted one would.

use std::num::NonZeroUsize;

use burn::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use crate::data::trajectory::TrajectoryReader;
use crate::data::trajectory::table_path;
use crate::model::action_encoding::{ActionEncoder, EncodingKind};
use crate::model::latent::{LatentConfig, LatentNet};
use crate::model::unet::{Activation, UNetConfig};
use crate::model::world_model::{
    DiffusionNet, Network, ResidualBase, TrainSettings, Trainable, Trainer, Window, WorldModel,
    WorldModelSpec, windows,
};
use crate::model::{LrSchedule, WeightAverage};
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::store::{Checkpoints, StateWriter};

use crate::model::world_model::{SPEC, WEIGHTS};
use crate::viz::report::Chart;
/// The checkpoint's copy of the weight average.
const EMA: &str = "ema.bpk";

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrainWorldModelParams {
    /// Past frames the model sees (DIAMOND and World4RL use 4).
    #[serde(default = "four")]
    pub context_frames: NonZeroUsize,
    /// Keep the episode's first frame in the context (WoVR).
    #[serde(default = "yes")]
    pub reference_frame: bool,
    /// Predict the change from the last frame rather than the frame.
    #[serde(default = "yes")]
    pub predict_residual: bool,
    /// Max std of the noise added to context frames in training (WoVR; 0 turns it off).
    #[serde(default = "context_noise")]
    pub context_noise: f32,
    /// With `predict_residual`: the change from the noised last frame the model sees
    /// (`seen`, what imagination adds its prediction to), or from the `clean` one (before
    /// VERSION 2; the model cannot learn to undo its own errors, which then pile up over an
    /// imagined episode). `docs/results/imagination.md` measures both.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub residual_base: ResidualBase,
    #[serde(default = "two_hot")]
    pub action_encoding: EncodingKind,
    #[serde(default = "bins")]
    pub action_bins: NonZeroUsize,
    /// Also feed the encoded action to the U-Net's first convolution as constant image planes,
    /// besides adaptive group norm. With adaptive group norm alone, 2,400 steps on the push task
    /// hardly used the action (the pusher was imagined as a ring of every way it might move);
    /// with the planes a tiny model learns it in 800 steps (`tests/model.rs`, docs/results/world-model.md).
    #[serde(default = "yes")]
    pub action_planes: bool,
    #[serde(default = "channels")]
    pub channels: Vec<usize>,
    #[serde(default = "one")]
    pub blocks: usize,
    #[serde(default = "cond_dim")]
    pub cond_dim: usize,
    /// The U-Net's nonlinearity: `silu` (DIAMOND's) or `hard_swish` (no exponential: a faster
    /// training step on CPU, see `cargo bench --bench world_model`).
    #[serde(default, skip_serializing_if = "Activation::is_silu")]
    pub activation: Activation,
    pub steps: NonZeroUsize,
    #[serde(default = "batch")]
    pub batch_size: NonZeroUsize,
    /// Adam's learning rate. On the push task's small model, 2e-3 with `ema_decay: 0.995`
    /// trained in 1,200 steps a better model than this default did in 3,600 (docs/results/world-model.md).
    #[serde(default = "lr")]
    pub lr: f64,
    /// `cosine` anneals the rate to zero over `steps` (a fine-tuning's steps count from its own
    /// start).
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub lr_schedule: LrSchedule,
    /// Split each batch into this many parts trained on parallel threads (their gradients
    /// summed; 1.5x faster on two cores with `flex`); by default 1 on any other backend. The
    /// same gradients up to rounding, but rounding over thousands of steps changes the
    /// weights, so it is a param, not a machine setting.
    #[serde(default = "micro_batches")]
    #[schemars(default = "flex_micro_batches")]
    pub micro_batches: NonZeroUsize,
    /// Save an exponential moving average of the weights with this decay instead of the last
    /// iterate (0: the last iterate): the average of the last ~1 / (1 - decay) iterates is a
    /// calmer model than any one of them, and allows a higher `lr`.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub ema_decay: f32,
    #[serde(default = "checkpoint_every")]
    pub checkpoint_every: NonZeroUsize,
    /// Start from the world model wired as input `init` (its architecture and action encoding
    /// win over the ones given here) and train `steps` more: WoVR's fine-tuning on the
    /// refined policy's real rollouts.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fine_tune: bool,
    /// Draw about this share of each batch from the data's last `episodes` episodes (a
    /// `fold` appends the policy's new episodes last): a fine-tuning that learns most from
    /// where the refined policy goes (WoVR's PACE trains on its rollouts) without forgetting
    /// the rest. Unset: every frame pair alike.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub newest: Option<Newest>,
    /// Train a deterministic latent world model instead of the diffusion U-Net (`{}` takes
    /// every default): frames encoded to a grid a quarter of their side, the next grid
    /// predicted from the context's grids and the action, decoded back; trained on rollouts
    /// of `unroll` steps through its own frames (`model::latent`). The U-Net's `channels`,
    /// `blocks`, `cond_dim`, `activation`, `action_planes` and `predict_residual` do not apply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latent: Option<LatentConfig>,
}

/// `newest`: the data's last `episodes` episodes make `share` of the batches.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Newest {
    pub episodes: NonZeroUsize,
    /// In (0, 1): the windows of the newest episodes are repeated in the pool batches are
    /// drawn from until they make about this share of it.
    pub share: f32,
}

fn four() -> NonZeroUsize {
    super::count(4)
}
fn yes() -> bool {
    true
}
/// Measured on `pipelines/world_model.yaml` (docs/results/world-model.md): 0.6 beat 0.1 and 0.3 on PSNR up to 10
/// steps ahead and on the reward model's AUC on imagined frames.
fn context_noise() -> f32 {
    0.6
}
fn two_hot() -> EncodingKind {
    EncodingKind::TwoHot
}
fn bins() -> NonZeroUsize {
    super::count(21)
}
fn channels() -> Vec<usize> {
    vec![32, 64]
}
/// 2 on burn's `flex` backend, whose kernels keep only one of two cores busy; 1 on any other,
/// whose kernels use every core themselves (on LibTorch a split step took 0.115 s against
/// 0.086 s in one pass, `cargo bench --bench world_model`).
fn micro_batches() -> NonZeroUsize {
    if crate::build::BACKEND == crate::build::DEFAULT_BACKEND {
        flex_micro_batches()
    } else {
        super::count(1)
    }
}
/// The schema states the default build's value whatever the build that writes it.
fn flex_micro_batches() -> NonZeroUsize {
    super::count(2)
}
fn one() -> usize {
    1
}
fn cond_dim() -> usize {
    64
}
fn batch() -> NonZeroUsize {
    super::count(16)
}
fn lr() -> f64 {
    3e-4
}
fn checkpoint_every() -> NonZeroUsize {
    super::count(100)
}

/// Repeats the windows of the last `newest.episodes` of `episodes` episodes in `all` until
/// they make about `newest.share` of it (at least once, as they were); returns how many
/// times each is there. Deterministic: the pool's order is the windows' order.
fn weight_newest(all: &mut Vec<Window>, episodes: usize, newest: &Newest) -> usize {
    let first_new = episodes.saturating_sub(newest.episodes.get());
    let (new, old): (Vec<Window>, Vec<Window>) = all.iter().partition(|w| w.episode >= first_new);
    let repeats = super::repeats_for_share(newest.share, new.len(), old.len());
    *all = old;
    for _ in 0..repeats {
        all.extend_from_slice(&new);
    }
    repeats
}

/// What `flywheel report` draws from an artifact of this kind.
pub const CHARTS: &[Chart] = &[Chart::Curve {
    figure: "training_loss",
    title: "training losses",
    file: "curves/loss.parquet",
    x: "step",
    y: "loss",
    y_range: None,
    log_panels: true,
}];

pub struct TrainWorldModelStage;

#[derive(Serialize, Deserialize, Default)]
struct Progress {
    step: usize,
    #[serde(with = "crate::store::exact::f32s")]
    losses: Vec<f32>,
}

impl Stage for TrainWorldModelStage {
    type Params = TrainWorldModelParams;
    const KIND: &'static str = "train_world_model";
    const VERSION: u32 = 4;
    const ABOUT: &'static str = "train the EDM diffusion world model on trajectories";

    fn check(&self, p: &TrainWorldModelParams) -> Result<(), Invalid> {
        if !(0.0..1.0).contains(&p.ema_decay) {
            return Err(Invalid::at(
                "ema_decay",
                format!("ema_decay must be in [0, 1), not {}", p.ema_decay),
            ));
        }
        super::positive("lr", p.lr)?;
        if let Some(n) = &p.newest
            && !(n.share > 0.0 && n.share < 1.0)
        {
            return Err(Invalid::at(
                "newest.share",
                format!("newest.share must be in (0, 1), not {}", n.share),
            ));
        }
        match &p.latent {
            _ if p.fine_tune => {}
            Some(latent) => latent.validate_shape().map_err(|e| e.to_string())?,
            None => UNetConfig::validate_shape(&p.channels, p.blocks, p.cond_dim)
                .map_err(|e| e.to_string())?,
        }
        Ok(())
    }

    fn ports(&self, p: &TrainWorldModelParams) -> Ports {
        Ports {
            inputs: if p.fine_tune {
                vec!["data".into(), "init".into()]
            } else {
                vec!["data".into()]
            },
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["model".into(), "curves".into()],
        }
    }

    fn run(&self, p: &TrainWorldModelParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let (meta, episodes) = TrajectoryReader::read_all(&table_path(ctx.input("data")?))?;
        if meta.image_height != meta.image_width {
            return Err(failed(format!(
                "frames are {}x{}; the world model needs square frames",
                meta.image_width, meta.image_height
            )));
        }
        let image_size = meta.image_width as usize;
        let mut spec = new_spec(p, image_size, &episodes)?;
        let device = crate::model::default_device().autodiff();
        let init = if p.fine_tune {
            let (init_spec, model) = crate::model::world_model::load(ctx.input("init")?, &device)?;
            if init_spec.image_size != image_size {
                return Err(failed(format!(
                    "the init world model predicts {} px frames, the data has {image_size} px",
                    init_spec.image_size
                )));
            }
            spec = init_spec;
            Some(model)
        } else {
            None
        };
        let settings = TrainSettings {
            steps: p.steps.get(),
            batch_size: p.batch_size.get(),
            lr: p.lr,
            lr_schedule: p.lr_schedule,
            context_noise: p.context_noise,
            micro_batches: p.micro_batches.get(),
            ema_decay: p.ema_decay,
            residual_base: p.residual_base,
        };
        let mut all = windows(&episodes);
        if all.is_empty() {
            return Err(failed("the dataset has no frame pairs to learn from"));
        }
        if let Some(newest) = &p.newest {
            let repeats = weight_newest(&mut all, episodes.len(), newest);
            ctx.log(format!(
                "the last {} episodes' frame pairs are drawn {repeats}x as often",
                newest.episodes
            ));
        }

        let data = Data {
            episodes: &episodes,
            all: &all,
            settings: &settings,
        };
        let network = spec.network.clone();
        match (network, init) {
            (Network::Unet(config), None) => {
                train(p, ctx, &spec, data, None, |d| DiffusionNet::new(&config, d))
            }
            (Network::Unet(config), Some(WorldModel::Diffusion(init))) => {
                train(p, ctx, &spec, data, Some(init), |d| {
                    DiffusionNet::new(&config, d)
                })
            }
            (Network::Latent(config), None) => train(p, ctx, &spec, data, None, |d| {
                LatentNet::new(&spec, &config, d)
            }),
            (Network::Latent(config), Some(WorldModel::Latent(init))) => {
                train(p, ctx, &spec, data, Some(init), |d| {
                    LatentNet::new(&spec, &config, d)
                })
            }
            _ => Err(failed(
                "the init world model's weights are not of the network its spec names",
            )),
        }
    }
}

/// What training draws its batches from.
#[derive(Clone, Copy)]
struct Data<'a> {
    episodes: &'a [crate::data::trajectory::Episode],
    all: &'a [Window],
    settings: &'a TrainSettings,
}

/// Trains a model that `build` makes fresh (from `init` when fine-tuning), checkpointing as it
/// goes, and writes the outputs.
fn train<M: Trainable>(
    p: &TrainWorldModelParams,
    ctx: &mut StageContext<'_>,
    spec: &WorldModelSpec,
    data: Data<'_>,
    init: Option<M>,
    build: impl Fn(&Device) -> M,
) -> Result<(), StageError> {
    let Data {
        episodes,
        all,
        settings,
    } = data;
    let device = crate::model::default_device().autodiff();
    let mut trainer = Trainer::start(&device, ctx.seed(), &build);
    if let Some(model) = init {
        trainer.replace_model(model);
    }
    let ckpt = ctx.checkpoints().clone();
    let mut progress = resume(&mut trainer, &build, p.ema_decay, &ckpt, &device)?;
    if progress.step > 0 {
        ctx.log(format!("resuming from step {}", progress.step));
    }
    ctx.log(format!(
        "{} episodes, {} frame pairs, {} parameters",
        episodes.len(),
        all.len(),
        trainer.model().num_params()
    ));
    ctx.progress().set_total(p.steps.get() as u64);
    ctx.progress().set_position(trainer.step as u64);
    while trainer.step < p.steps.get() {
        let loss = trainer.step(spec, settings, episodes, all, &device);
        if !loss.is_finite() {
            return Err(failed(format!(
                "the loss diverged at step {}",
                trainer.step
            )));
        }
        progress.losses.push(loss);
        progress.step = trainer.step;
        ctx.progress().inc(1);
        if trainer.step.is_multiple_of(p.checkpoint_every.get()) && trainer.step < p.steps.get() {
            save_checkpoint(&trainer, &progress, &ckpt)?;
        }
        if trainer.step.is_multiple_of(50) {
            ctx.log(format!("step {} loss {loss:.4}", trainer.step));
        }
    }
    write_outputs(ctx, spec, &trainer, &progress)
}

/// A fresh model's spec: the network the parameters describe (the U-Net, or the latent model
/// with `latent`), with an action encoder fitted to the dataset's actions.
fn new_spec(
    p: &TrainWorldModelParams,
    image_size: usize,
    episodes: &[crate::data::trajectory::Episode],
) -> Result<WorldModelSpec, StageError> {
    let encoder = ActionEncoder::fit(
        p.action_encoding,
        p.action_bins.get(),
        episodes
            .iter()
            .flat_map(|e| e.transitions().map(|f| f.action.as_slice())),
    )
    .ok_or_else(|| failed("the dataset has no transitions"))?;
    let mut spec = WorldModelSpec {
        image_size,
        context_frames: p.context_frames.get(),
        reference_frame: p.reference_frame,
        predict_residual: p.predict_residual && p.latent.is_none(),
        network: Network::Unet(UNetConfig {
            channels: p.channels.clone(),
            blocks: p.blocks,
            cond_dim: p.cond_dim,
            in_channels: 0,
            out_channels: 3,
            cond_inputs: encoder.width(),
            cond_planes: p.action_planes,
            activation: p.activation,
        }),
        encoder,
    };
    let in_channels = spec.in_channels();
    match (&mut spec.network, &p.latent) {
        (network, Some(latent)) => {
            latent.validate(image_size)?;
            *network = Network::Latent(latent.clone());
        }
        (Network::Unet(unet), None) => {
            unet.in_channels = in_channels;
            unet.validate(image_size)?;
        }
        (Network::Latent(_), None) => unreachable!("built as a U-Net above"),
    }
    Ok(spec)
}

/// Loads the checkpoint, if any, into `trainer` (weights, optimiser, weight average, step) and
/// returns its progress; a fresh start returns step 0.
fn resume<M: Trainable>(
    trainer: &mut Trainer<M>,
    build: impl Fn(&Device) -> M,
    ema_decay: f32,
    ckpt: &Checkpoints,
    device: &Device,
) -> Result<Progress, StageError> {
    let Some(state) = ckpt.load_state()? else {
        return Ok(Progress::default());
    };
    let progress: Progress = serde_json::from_value(state.progress.clone())?;
    let model = build(device)
        .try_load_file(state.file("model.bpk")?)
        .map_err(|e| failed(format!("{e:?}")))?;
    trainer.replace_model(model);
    trainer.optim = trainer
        .optim
        .clone()
        .load(state.file("optim.bpk")?)
        .map_err(|e| failed(format!("{e:?}")))?;
    if ema_decay > 0.0 {
        let average = build(&crate::model::default_device())
            .try_load_file(state.file(EMA)?)
            .map_err(|e| failed(format!("{e:?}")))?;
        trainer.average = Some(WeightAverage::new(average, ema_decay));
    }
    trainer.step = progress.step;
    Ok(progress)
}

/// Saves what `resume` loads.
fn save_checkpoint<M: Trainable>(
    trainer: &Trainer<M>,
    progress: &Progress,
    ckpt: &Checkpoints,
) -> Result<(), StageError> {
    let model = trainer.model().clone();
    let optim = &trainer.optim;
    let average = trainer.average.as_ref().map(|a| a.average.clone());
    let mut files: Vec<(&str, StateWriter<'_>)> = vec![
        (
            "model.bpk",
            Box::new(move |path| model.save_file(path).map_err(|e| format!("{e:?}"))),
        ),
        (
            "optim.bpk",
            Box::new(move |path| optim.save(path).map_err(|e| format!("{e:?}"))),
        ),
    ];
    if let Some(average) = average {
        files.push((
            EMA,
            Box::new(move |path| average.save_file(path).map_err(|e| format!("{e:?}"))),
        ));
    }
    ckpt.save_state(trainer.step as u64, &serde_json::to_value(progress)?, files)?;
    Ok(())
}

/// The trained model (`model/`) and its loss curve (`curves/`).
fn write_outputs<M: Trainable>(
    ctx: &StageContext<'_>,
    spec: &WorldModelSpec,
    trainer: &Trainer<M>,
    progress: &Progress,
) -> Result<(), StageError> {
    let model_dir = ctx.output("model");
    std::fs::create_dir_all(&model_dir)
        .map_err(|e| StageError::io(model_dir.display().to_string(), e))?;
    crate::model::save_weights(trainer.final_model(), &model_dir.join(WEIGHTS))?;
    let spec_json = serde_json::to_vec_pretty(spec)?;
    std::fs::write(model_dir.join(SPEC), spec_json).map_err(|e| StageError::io(SPEC, e))?;

    let losses: Vec<f64> = progress.losses.iter().map(|&l| f64::from(l)).collect();
    super::artifacts::write_loss_curve(
        &ctx.output("curves"),
        ctx.stage(),
        "loss.parquet",
        "world_model/loss",
        &losses,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(episodes: usize, steps: usize) -> Vec<Window> {
        (0..episodes)
            .flat_map(|episode| (0..steps).map(move |t| Window { episode, t }))
            .collect()
    }

    #[test]
    fn the_newest_episodes_make_the_share_of_the_pool_asked_for() {
        let mut all = pool(12, 10);
        let newest = Newest {
            episodes: super::super::count(2),
            share: 0.5,
        };
        assert_eq!(weight_newest(&mut all, 12, &newest), 5);
        let new = all.iter().filter(|w| w.episode >= 10).count();
        assert_eq!((new, all.len()), (100, 200));
        // The old windows keep their order and appear once; a share below the newest
        // episodes' own keeps them once too.
        assert_eq!(all[..100], pool(10, 10)[..]);
        let mut all = pool(12, 10);
        let small = Newest {
            share: 0.05,
            ..newest
        };
        assert_eq!(weight_newest(&mut all, 12, &small), 1);
        assert_eq!(all, pool(12, 10));
    }
}
