//! `pretrain_policy`: behaviour cloning of the Gaussian policy on demonstrations (World4RL's
//! stage 1). The mean regresses onto the demonstrated actions (MSE); with `components` > 1
//! the mixture's means and weights maximise the demonstrations' likelihood at the log-std
//! `init_log_std` instead (a mixture density network: where the demonstrator goes two ways
//! from nearly the same frame, a component takes each way, where MSE averages them to a
//! stop). With `chunk` > 1 the policy predicts the next `chunk` actions at once. The log-std
//! stays at `init_log_std`, the exploration RL starts from; the value head regresses onto the
//! discounted success return of each step (gamma^(steps to success), 0 on failed episodes),
//! so PPO starts with a critic that already knows what success looks like.
//!
//! Inputs: `data` (a trajectory table). Outputs: `policy/` (`policy.json`, `policy.bpk`),
//! `curves/` (`bc.parquet`, `training.rrd`).

use std::num::NonZeroUsize;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use crate::data::trajectory::table_path;
use crate::data::trajectory::{DatasetMeta, Episode, TrajectoryReader};
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::rl::policy::{self, GaussianPolicy, PolicySpec};
use crate::viz::report::Chart;

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PretrainPolicyParams {
    /// Behaviour policies (the table's `policy` column) whose episodes are demonstrations.
    #[serde(default = "expert")]
    pub demonstrations: Vec<String>,
    /// Use only the first this many demonstration episodes (a scarce-demo regime); all if
    /// unset.
    #[serde(default)]
    pub episodes: Option<usize>,
    /// Width of the first convolution.
    #[serde(default = "channels")]
    pub channels: usize,
    #[serde(default = "hidden")]
    pub hidden: NonZeroUsize,
    #[serde(default = "steps")]
    pub steps: NonZeroUsize,
    #[serde(default = "batch")]
    pub batch_size: NonZeroUsize,
    #[serde(default = "lr")]
    pub lr: f64,
    /// The policy's log standard deviation after cloning (its exploration noise in RL).
    #[serde(default = "init_log_std")]
    pub init_log_std: f32,
    /// Discount of the value head's targets.
    #[serde(default = "gamma")]
    pub gamma: f32,
    /// How many of the latest frames the policy sees, side by side (1: the latest alone; 2:
    /// the one before too, as Diffusion Policy's `n_obs_steps: 2`, so that it sees which way
    /// things move). Every stage that runs the policy gives it as many.
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub frames: NonZeroUsize,
    /// Gaussian components of the policy's action distribution (1: one Gaussian, its mean
    /// fitted by MSE; more: a mixture fitted by likelihood, which acts with its likeliest
    /// component's mean). Refinement keeps the mixture.
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub components: NonZeroUsize,
    /// Steps of action the policy predicts and plays at once (an action chunk, as ACT and
    /// Diffusion Policy: 1, a step at a time). The targets are each step's next `chunk`
    /// demonstrated actions (the last one repeated past the episode's end). Every stage that
    /// runs the policy plays its chunks out; refinement keeps them.
    #[serde(default = "one_frame", skip_serializing_if = "is_one_frame")]
    pub chunk: NonZeroUsize,
}

fn expert() -> Vec<String> {
    vec!["expert".into()]
}
fn channels() -> usize {
    16
}
fn hidden() -> NonZeroUsize {
    super::count(128)
}
fn steps() -> NonZeroUsize {
    super::count(1000)
}
fn batch() -> NonZeroUsize {
    super::count(64)
}
fn lr() -> f64 {
    1e-3
}
fn init_log_std() -> f32 {
    -1.0
}
fn gamma() -> f32 {
    0.97
}
fn one_frame() -> NonZeroUsize {
    NonZeroUsize::MIN
}
fn is_one_frame(frames: &NonZeroUsize) -> bool {
    frames.get() == 1
}

/// What `flywheel report` draws from an artifact of this kind.
pub const CHARTS: &[Chart] = &[Chart::Curve {
    figure: "training_loss",
    title: "training losses",
    file: "curves/bc.parquet",
    x: "step",
    y: "loss",
    y_range: None,
    log_panels: true,
}];

pub struct PretrainPolicyStage;

/// Discounted success return of every transition: gamma^(k - t) where k is the first
/// transition that succeeds; 0 before a failure.
pub fn value_targets(episode: &Episode, gamma: f32) -> Vec<f32> {
    let n = episode.transitions().count();
    let solved = episode.frames[..n].iter().position(|f| f.success);
    (0..n)
        .map(|t| match solved {
            Some(k) if t <= k => gamma.powi((k - t) as i32),
            _ => 0.0,
        })
        .collect()
}

impl Stage for PretrainPolicyStage {
    type Params = PretrainPolicyParams;
    const KIND: &'static str = "pretrain_policy";
    const VERSION: u32 = 4;
    const ABOUT: &'static str = "behaviour-clone the Gaussian policy (and its value head)";

    fn check(&self, p: &PretrainPolicyParams) -> Result<(), Invalid> {
        if p.demonstrations.is_empty() {
            return Err(Invalid::at(
                "demonstrations",
                "demonstrations: name at least one demonstration policy",
            ));
        }
        super::positive("lr", p.lr)?;
        Ok(())
    }

    fn ports(&self, _: &PretrainPolicyParams) -> Ports {
        Ports {
            inputs: vec!["data".into()],
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["policy".into(), "curves".into()],
        }
    }

    fn run(&self, p: &PretrainPolicyParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let (meta, episodes) = TrajectoryReader::read_all(&table_path(ctx.input("data")?))?;
        let demos = demonstrations(p, &episodes)?;
        let spec = policy_spec(p, &meta)?;
        // (episode, t, value target) of every demonstrated transition.
        let mut samples: Vec<(usize, usize, f32)> = Vec::new();
        for (e, ep) in demos.iter().enumerate() {
            for (t, v) in value_targets(ep, p.gamma).into_iter().enumerate() {
                samples.push((e, t, v));
            }
        }
        ctx.log(format!(
            "cloning {} transitions of {} demonstration episodes ({} succeeded)",
            samples.len(),
            demos.len(),
            demos.iter().filter(|e| e.success).count()
        ));

        let device = crate::model::default_device().autodiff();
        device.seed(ctx.seed());
        let mut rng = Pcg64::seed_from_u64(ctx.seed());
        let mut model = GaussianPolicy::new(&spec, &device);
        let mut optim = AdamConfig::new().init();
        let a = spec.action_dim();
        let mut losses = Vec::with_capacity(p.steps.get());
        ctx.progress().set_total(p.steps.get() as u64);
        for step in 0..p.steps.get() {
            let b = p.batch_size.get();
            let (obs, act, val) = draw_batch(&spec, &demos, &samples, b, &mut rng);
            let [c, h, w] = spec.input_shape();
            let obs = Tensor::<4>::from_data(TensorData::new(obs, [b, c, h, w]), &device);
            let act = Tensor::<2>::from_data(TensorData::new(act, [b, a]), &device);
            let val = Tensor::<1>::from_data(TensorData::new(val, [b]), &device);
            let out = model.forward(&spec, obs);
            let value_loss = (out.value.clone() - val).powi_scalar(2).mean();
            let loss = if out.mixture.is_some() {
                let log_std = Tensor::<1>::full([a], p.init_log_std, &device);
                value_loss - out.log_prob_at(act, log_std).mean()
            } else {
                (out.mean - act).powi_scalar(2).mean() + value_loss
            };
            let value = loss.clone().into_scalar::<f32>();
            if !value.is_finite() {
                return Err(failed(format!("the loss diverged at step {step}")));
            }
            losses.push(f64::from(value));
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(p.lr, model, grads);
            ctx.progress().inc(1);
            if (step + 1) % 100 == 0 {
                ctx.log(format!("step {} loss {value:.5}", step + 1));
            }
        }

        // Cloned from demonstrations only: no real episode beyond them.
        let budget = policy::Budget {
            demonstrations: p.demonstrations.clone(),
            real_episodes: 0,
        };
        policy::save(&ctx.output("policy"), "bc", &spec, &model.valid(), budget)?;
        super::artifacts::write_loss_curve(
            &ctx.output("curves"),
            ctx.stage(),
            "bc.parquet",
            "bc/loss",
            &losses,
        )
    }
}

/// The policy's network for `meta`'s frames and actions; refused for frames that are not
/// square.
fn policy_spec(p: &PretrainPolicyParams, meta: &DatasetMeta) -> Result<PolicySpec, StageError> {
    if meta.image_height != meta.image_width {
        return Err(failed("the policy needs square frames"));
    }
    let s = meta.image_width as usize;
    Ok(PolicySpec {
        obs_shape: [3, meta.image_height as usize, s],
        frames: p.frames.get(),
        components: p.components.get(),
        chunk: p.chunk.get(),
        channels: p.channels,
        hidden: p.hidden.get(),
        action_low: meta.action_low.clone(),
        action_high: meta.action_high.clone(),
        init_log_std: p.init_log_std,
    })
}

/// `b` transitions drawn from `samples` (episode, step, value target): the policy's inputs,
/// the demonstrated actions (a chunk's worth, the last one repeated past the episode's end)
/// and the value targets, flat.
fn draw_batch(
    spec: &PolicySpec,
    demos: &[&Episode],
    samples: &[(usize, usize, f32)],
    b: usize,
    rng: &mut Pcg64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (mut obs, mut act, mut val) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..b {
        let (e, t, v) = samples[rng.random_range(0..samples.len())];
        let frames = &demos[e].frames;
        spec.push_input(t, |k| frames[k].image.as_slice(), &mut obs);
        let last = demos[e].transitions().count() - 1;
        for j in 0..spec.chunk() {
            act.extend_from_slice(&frames[(t + j).min(last)].action);
        }
        val.push(v);
    }
    (obs, act, val)
}

/// The episodes of `p.demonstrations` (the first `p.episodes` of them, when set); none is an
/// error naming the policies the data has.
fn demonstrations<'a>(
    p: &PretrainPolicyParams,
    episodes: &'a [Episode],
) -> Result<Vec<&'a Episode>, StageError> {
    let mut demos: Vec<&Episode> = episodes
        .iter()
        .filter(|e| p.demonstrations.contains(&e.policy))
        .collect();
    if let Some(n) = p.episodes {
        demos.truncate(n);
    }
    if demos.is_empty() {
        let found: std::collections::BTreeSet<&str> =
            episodes.iter().map(|e| e.policy.as_str()).collect();
        return Err(failed(format!(
            "no episodes of {:?} in the data (it has {found:?})",
            p.demonstrations
        )));
    }
    Ok(demos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::trajectory::Frame;

    fn episode(successes: &[bool]) -> Episode {
        let mut frames: Vec<Frame> = successes
            .iter()
            .map(|&success| Frame {
                image: vec![],
                state: vec![],
                action: vec![0.0],
                reward: 0.0,
                done: false,
                success,
                terminal: false,
            })
            .collect();
        frames.push(Frame {
            terminal: true,
            ..frames[0].clone()
        });
        Episode {
            index: 0,
            task: "t".into(),
            policy: "expert".into(),
            seed: 0,
            fps: 10.0,
            success: successes.iter().any(|s| *s),
            frames,
        }
    }

    #[test]
    fn value_targets_discount_to_the_first_success() {
        let v = value_targets(&episode(&[false, false, true]), 0.5);
        assert_eq!(v, vec![0.25, 0.5, 1.0]);
        let v = value_targets(&episode(&[false, false]), 0.5);
        assert_eq!(v, vec![0.0, 0.0]);
    }
}
