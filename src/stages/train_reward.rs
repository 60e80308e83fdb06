//! `train_reward`: a frame success classifier (World4RL's reward model), trained with
//! class-balanced BCE on the success labels of `data` and reported on the held-out episodes of
//! `heldout`: accuracy, precision, recall (at p = 0.5) and ROC AUC.
//!
//! With a `world_model`, it also learns from that model's open-loop imagination of the same
//! episodes (their recorded actions, from a real context every `imagined.every` steps), each
//! imagined frame labelled with the real outcome of the step it imagines. A classifier trained
//! on real frames alone says "success" whenever a blurred, drifted imagined frame resembles one
//! (on push its ROC AUC on 10-step imagined rollouts was 0.75, against 0.999 on real frames),
//! and RL in imagination then optimises those errors; trained on both it estimates P(real
//! success | imagined frame), which is what a reward in imagination should be (AUC 0.94).
//!
//! Inputs: `data`, `heldout` (dataset directories or files), optional `world_model`. Outputs:
//! `model/` (`reward.bpk`, `spec.json`, `metrics.json`; with a world model the metrics also
//! cover held-out imagined frames).

use std::num::NonZeroUsize;

use burn::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use crate::data::trajectory::table_path;
use crate::data::trajectory::{Episode, TrajectoryReader};
use crate::model::edm::Sampler;
use crate::model::metrics::auc;
use crate::model::reward::{self, Labelled, RewardModel, RewardSpec, score, score_progress};
use crate::model::world_model::{ImaginedFrame, WorldModel, WorldModelSpec};
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::sim::TaskKind;

use crate::model::reward::SPEC;
pub const METRICS: &str = "metrics.json";

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrainRewardParams {
    #[serde(default = "channels")]
    pub channels: NonZeroUsize,
    #[serde(default = "steps")]
    pub steps: NonZeroUsize,
    #[serde(default = "batch")]
    pub batch_size: usize,
    #[serde(default = "lr")]
    pub lr: f64,
    /// How imagined frames are made when a `world_model` is wired.
    #[serde(default, skip_serializing_if = "ImaginedFrames::is_default")]
    pub imagined: ImaginedFrames,
    /// Also learn the task's progress potential from each frame (`TaskKind::progress` of the
    /// state the frame shows; imagined frames get their real frame's), a dense reward grounded
    /// in the task state for `refine`'s `progress_reward`. Needs a built-in task's states.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub progress: bool,
    /// Also learn to read the task state (`observation.state`) from each frame (imagined
    /// frames get their real frame's state), for `refine`'s `judge: state`: the task's own
    /// rules applied to the state read from an imagined frame. Needs states in the data.
    #[serde(default, skip_serializing_if = "super::is_default")]
    pub state: bool,
    /// Train this many models, each from its own initialisation and batches, into one
    /// artifact: `refine`'s `judge: state` reads their mean state, and its
    /// `disagreement_penalty` their spread. The first is the one model every other reader
    /// loads.
    #[serde(default = "super::one", skip_serializing_if = "super::is_one")]
    pub members: NonZeroUsize,
    /// With `state`: the state head also reads this many keypoints (the expected positions of
    /// spatial softmaxes over the encoder's second feature map), for positions finer than
    /// the encoder's last grid (docs/results/judge_bound.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<NonZeroUsize>,
    /// With `state`: the state fields (the data's `observation.state` names) that are angles
    /// in radians, e.g. PushT's `block_angle`: the head reads each as its cosine and sine and
    /// the reading is their atan2 in [0, 2π), where a regression of the angle itself jumps at
    /// the wrap; its held-out error is measured the shorter way round.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub angles: Vec<String>,
}

/// Each field defaults on its own, so `--set reward.params.imagined.sampler_steps=3` changes
/// one and keeps the others.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ImaginedFrames {
    /// Imagined steps per open-loop rollout (refine's horizon is the natural choice).
    pub horizon: NonZeroUsize,
    /// A rollout starts from the real context at every this many steps of an episode.
    pub every: NonZeroUsize,
    /// Denoising steps per imagined frame (refine's `sampler_steps`).
    pub sampler_steps: NonZeroUsize,
}

impl Default for ImaginedFrames {
    fn default() -> Self {
        ImaginedFrames {
            horizon: super::count(10),
            every: super::count(5),
            sampler_steps: super::count(1),
        }
    }
}

impl ImaginedFrames {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

fn channels() -> NonZeroUsize {
    super::count(16)
}
fn steps() -> NonZeroUsize {
    super::count(2000)
}
fn batch() -> usize {
    32
}
fn lr() -> f64 {
    1e-3
}

/// `metrics.json`: the classifier on the held-out real frames and, when trained with a world
/// model, on held-out imagined frames.
#[derive(Debug, Serialize, Deserialize)]
pub struct RewardMetrics {
    #[serde(flatten)]
    pub real: Classification,
    /// The progress head on the held-out real frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<ProgressFit>,
    /// The state head on the held-out real frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<StateFit>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imagined: Option<ImaginedMetrics>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct ImaginedMetrics {
    pub training_frames: usize,
    #[serde(flatten)]
    pub heldout: Classification,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<ProgressFit>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<StateFit>,
}

/// How well the state head reads held-out frames: root mean squared error per state
/// dimension (an angle's the shorter way round), and how often the task's rule on the state
/// it reads agrees with the frame's success label (overall, and on the successes), for tasks
/// with such a rule.
#[derive(Debug, Serialize, Deserialize)]
pub struct StateFit {
    pub rmse: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solved_agreement: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solved_recall: Option<f64>,
    /// With several members: their spread of the distance the success rule judges.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disagreement: Option<Disagreement>,
}

/// The members' spread (standard deviation) of the distance the task's success rule judges,
/// on held-out frames: its mean, and the correlation of spread and the mean reading's error
/// of that distance (does the spread say where the reading is wrong?).
#[derive(Debug, Serialize, Deserialize)]
pub struct Disagreement {
    pub mean_spread: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_correlation: Option<f64>,
}

impl StateFit {
    fn of(
        predicted: &[Vec<f32>],
        known: &[&Labelled<'_>],
        scales: &[reward::ProgressScale],
        task: Option<TaskKind>,
    ) -> StateFit {
        let n = predicted.len().max(1) as f64;
        let rmse = scales
            .iter()
            .enumerate()
            .map(|(d, scale)| {
                let sse: f64 = predicted
                    .iter()
                    .zip(known)
                    .map(|(p, l)| {
                        let truth = l.state.and_then(|s| s.get(d)).copied().unwrap_or(0.0);
                        f64::from(reward::state_difference(p[d], truth, scale)).powi(2)
                    })
                    .sum();
                (sse / n).sqrt()
            })
            .collect();
        let solved: Option<Vec<(bool, bool)>> = task.and_then(|task| {
            predicted
                .iter()
                .zip(known)
                .map(|(p, l)| Some((task.solved(p)?, l.success)))
                .collect()
        });
        let share = |pairs: &[(bool, bool)], keep: fn(&(bool, bool)) -> bool| {
            let kept: Vec<&(bool, bool)> = pairs.iter().filter(|p| keep(p)).collect();
            (!kept.is_empty())
                .then(|| kept.iter().filter(|(a, b)| a == b).count() as f64 / kept.len() as f64)
        };
        StateFit {
            rmse,
            solved_agreement: solved.as_deref().and_then(|s| share(s, |_| true)),
            solved_recall: solved
                .as_deref()
                .and_then(|s| share(s, |(_, label)| *label)),
            disagreement: None,
        }
    }
}

impl Disagreement {
    fn of(task: TaskKind, spread: &[f32], read: &[Vec<f32>], known: &[&Labelled<'_>]) -> Self {
        let pairs: Vec<(f64, f64)> = spread
            .iter()
            .zip(read)
            .zip(known)
            .filter_map(|((&u, r), l)| {
                let error = task.goal_distance(r)? - task.goal_distance(l.state?)?;
                Some((f64::from(u), f64::from(error.abs())))
            })
            .collect();
        let n = pairs.len().max(1) as f64;
        let (mu, me) = pairs
            .iter()
            .fold((0.0, 0.0), |(a, b), (u, e)| (a + u / n, b + e / n));
        let (cov, vu, ve) = pairs.iter().fold((0.0, 0.0, 0.0), |(c, x, y), (u, e)| {
            (
                c + (u - mu) * (e - me),
                x + (u - mu).powi(2),
                y + (e - me).powi(2),
            )
        });
        Disagreement {
            mean_spread: mu,
            error_correlation: (vu > 0.0 && ve > 0.0).then(|| cov / (vu * ve).sqrt()),
        }
    }
}

/// How well the progress head predicts held-out labels: root mean squared error (in the
/// potential's units) and the share of their variance it explains.
#[derive(Debug, Serialize, Deserialize)]
pub struct ProgressFit {
    pub rmse: f64,
    pub r2: f64,
}

impl ProgressFit {
    fn of(predicted: &[f32], labels: &[f32]) -> ProgressFit {
        let n = labels.len().max(1) as f64;
        let mean = labels.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let sse: f64 = predicted
            .iter()
            .zip(labels)
            .map(|(&p, &l)| (f64::from(p) - f64::from(l)).powi(2))
            .sum();
        let sst: f64 = labels.iter().map(|&l| (f64::from(l) - mean).powi(2)).sum();
        ProgressFit {
            rmse: (sse / n).sqrt(),
            r2: 1.0 - sse / sst.max(1e-12),
        }
    }
}

/// Accuracy, precision and recall at p = 0.5, and ROC AUC, on held-out frames.
#[derive(Debug, Serialize, Deserialize)]
pub struct Classification {
    pub heldout_frames: usize,
    pub heldout_positives: usize,
    pub accuracy: f64,
    pub precision: f64,
    pub recall: f64,
    pub auc: f64,
}

pub struct TrainRewardStage;

impl Stage for TrainRewardStage {
    type Params = TrainRewardParams;
    const KIND: &'static str = "train_reward";
    const VERSION: u32 = 4;
    const ABOUT: &'static str = "train the frame success classifier (reward model)";

    fn check(&self, p: &TrainRewardParams) -> Result<(), Invalid> {
        if p.batch_size < 2 {
            return Err(Invalid::at(
                "batch_size",
                format!("batch_size must be at least 2, not {}", p.batch_size),
            ));
        }
        super::positive("lr", p.lr)?;
        if (p.keypoints.is_some() || !p.angles.is_empty()) && !p.state {
            return Err("keypoints and angles are the state head's: set `state: true`".into());
        }
        Ok(())
    }

    fn ports(&self, _: &TrainRewardParams) -> Ports {
        Ports {
            inputs: vec!["data".into(), "heldout".into()],
            optional: vec!["world_model".into()],
            extra_inputs: false,
            outputs: vec!["model".into()],
        }
    }

    fn run(&self, p: &TrainRewardParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let (meta, train) = TrajectoryReader::read_all(&table_path(ctx.input("data")?))?;
        let (_, heldout) = TrajectoryReader::read_all(&table_path(ctx.input("heldout")?))?;
        let label = |e: &Episode, t: usize| -> Option<f32> {
            if !p.progress {
                return None;
            }
            TaskKind::named(&e.task)?.progress(&e.frames.get(t)?.state)
        };
        let image_size = meta.image_width as usize;
        let mut spec = RewardSpec {
            image_size,
            channels: p.channels.get(),
            progress: None,
            state: None,
            members: p.members.get(),
            keypoints: p.keypoints.map(NonZeroUsize::get),
        };
        let device = crate::model::default_device();
        let world_model = match ctx.optional_input("world_model") {
            Some(dir) => Some(crate::model::world_model::load(dir, &device)?),
            None => None,
        };
        if world_model.is_some() {
            ctx.log(format!(
                "imagining open-loop rollouts of {} steps from every {}th step of each episode",
                p.imagined.horizon, p.imagined.every
            ));
        }
        let imagine = |episodes: &[Episode], seed: u64| {
            imagine(p, world_model.as_ref(), image_size, episodes, seed)
        };
        let imagined_train = imagine(&train, ctx.seed())?;
        let mut data = reward::labelled_frames(&train, &label);
        let real_frames = data.len();
        data.extend(as_labelled(&imagined_train, &train, &label));
        fit_heads(p, &mut spec, &data, &table_path(ctx.input("data")?), &meta)?;
        ctx.log(format!(
            "{} training frames ({real_frames} real, {} imagined), {} of them successes",
            data.len(),
            imagined_train.len(),
            data.iter().filter(|d| d.success).count()
        ));
        let members = train_members(p, ctx, &spec, &data, &device)?;

        let judge = Judge {
            members: &members,
            spec: &spec,
            device: &device,
            task: meta.tasks.first().and_then(|t| TaskKind::named(t)),
        };
        let heldout_real = reward::labelled_frames(&heldout, &label);
        let imagined_test = match world_model {
            Some(_) => Some(imagine(&heldout, ctx.seed().wrapping_add(1))?),
            None => None,
        };
        let imagined = imagined_test
            .as_ref()
            .map(|test| (imagined_train.len(), as_labelled(test, &heldout, &label)));
        let metrics = judge.metrics(&heldout_real, imagined);
        ctx.log(format!("held-out: {metrics:?}"));

        save(&ctx.output("model"), members, &spec, &metrics)
    }
}

/// The reward model's members, each on its own thread, trained on `data`.
fn train_members(
    p: &TrainRewardParams,
    ctx: &StageContext<'_>,
    spec: &RewardSpec,
    data: &[Labelled],
    device: &Device,
) -> Result<Vec<RewardModel>, StageError> {
    ctx.progress()
        .set_total((p.steps.get() * p.members.get()) as u64);
    let progress = ctx.progress();
    let how = reward::RewardTraining {
        steps: p.steps.get(),
        batch_size: p.batch_size,
        lr: p.lr,
        seed: ctx.seed(),
    };
    if p.members.get() > 1 {
        ctx.log(format!("{} members, each on its own thread", p.members));
    }
    let members: Vec<RewardModel> =
        reward::train_members(spec, data, how, &device.clone().autodiff(), &|| {
            progress.inc(1)
        })?
        .into_iter()
        .map(|m| m.valid())
        .collect();
    Ok(members)
}

/// Open-loop imagined frames of `episodes`, labelled as the frames they were imagined from,
/// by the optional world model (none without one), which must draw `image_size` frames.
fn imagine(
    p: &TrainRewardParams,
    world_model: Option<&(WorldModelSpec, WorldModel)>,
    image_size: usize,
    episodes: &[Episode],
    seed: u64,
) -> Result<Vec<ImaginedFrame>, StageError> {
    let Some((wm_spec, wm)) = world_model else {
        return Ok(Vec::new());
    };
    if wm_spec.image_size != image_size {
        return Err(failed(format!(
            "the world model imagines {} pixel frames, the data has {image_size}",
            wm_spec.image_size
        )));
    }
    let sampler = Sampler {
        steps: p.imagined.sampler_steps.get(),
        ..Sampler::default()
    };
    let (horizon, every) = (p.imagined.horizon.get(), p.imagined.every.get());
    Ok(wm.labelled_imagination(wm_spec, episodes, horizon, every, &sampler, seed)?)
}

/// Imagined frames with the labels of the real frames they imagine.
fn as_labelled<'a>(
    frames: &'a [ImaginedFrame],
    episodes: &'a [Episode],
    label: &dyn Fn(&Episode, usize) -> Option<f32>,
) -> Vec<Labelled<'a>> {
    frames
        .iter()
        .map(|f| Labelled {
            frame: f.frame.as_slice(),
            success: f.success,
            progress: label(&episodes[f.episode], f.step),
            state: episodes[f.episode]
                .frames
                .get(f.step)
                .map(|real| real.state.as_slice())
                .filter(|s| !s.is_empty()),
        })
        .collect()
}

impl Classification {
    fn of(scores: &[f32], labels: &[bool]) -> Classification {
        let count = |f: &dyn Fn(bool, bool) -> bool| {
            scores
                .iter()
                .zip(labels)
                .filter(|(s, l)| f(**s > 0.5, **l))
                .count() as f64
        };
        let tp = count(&|p, l| p && l);
        let fp = count(&|p, l| p && !l);
        let fn_ = count(&|p, l| !p && l);
        let correct = count(&|p, l| p == l);
        Classification {
            heldout_frames: labels.len(),
            heldout_positives: labels.iter().filter(|l| **l).count(),
            accuracy: correct / labels.len().max(1) as f64,
            precision: tp / (tp + fp).max(1.0),
            recall: tp / (tp + fn_).max(1.0),
            auc: auc(scores, labels),
        }
    }
}

/// The progress and state heads' scales from the training frames' labels, where `p` asks for
/// the heads, and the state's angles by name (`table` and `meta` name the data in the error
/// when no frame has a label or a named angle is not one of its state fields).
fn fit_heads(
    p: &TrainRewardParams,
    spec: &mut RewardSpec,
    data: &[Labelled<'_>],
    table: &std::path::Path,
    meta: &crate::data::trajectory::DatasetMeta,
) -> Result<(), StageError> {
    let tasks = &meta.tasks;
    if p.progress {
        spec.progress = reward::progress_scale(data);
        if spec.progress.is_none() {
            return Err(failed(format!(
                "progress: no frame of {} has a progress label (it needs a built-in \
                 task's states; the data's tasks are {tasks:?})",
                table.display(),
            )));
        }
    }
    if p.state {
        spec.state = reward::state_scale(data);
        let Some(scales) = &mut spec.state else {
            return Err(failed(format!(
                "state: no frame of {} has a state to learn",
                table.display()
            )));
        };
        for name in &p.angles {
            let field = meta.state_names.iter().position(|n| n == name);
            match field.and_then(|i| scales.get_mut(i)) {
                Some(scale) => scale.circular = true,
                None => {
                    return Err(failed(format!(
                        "angles: `{name}` is not a state field of {} (its fields: {})",
                        table.display(),
                        meta.state_names.join(", ")
                    )));
                }
            }
        }
    }
    Ok(())
}

struct Judge<'a> {
    members: &'a [RewardModel],
    spec: &'a RewardSpec,
    device: &'a Device,
    task: Option<TaskKind>,
}

impl Judge<'_> {
    /// Every head's metrics on the held-out real frames and, with a world model, on its
    /// imagination of them (with how many imagined frames the members trained on).
    fn metrics(
        &self,
        heldout: &[Labelled<'_>],
        imagined: Option<(usize, Vec<Labelled<'_>>)>,
    ) -> RewardMetrics {
        RewardMetrics {
            real: self.classify(heldout),
            progress: self.fit(heldout),
            state: self.read(heldout),
            imagined: imagined.map(|(training_frames, test)| ImaginedMetrics {
                training_frames,
                heldout: self.classify(&test),
                progress: self.fit(&test),
                state: self.read(&test),
            }),
        }
    }

    fn classify(&self, test: &[Labelled<'_>]) -> Classification {
        let frames: Vec<&[u8]> = test.iter().map(|d| d.frame).collect();
        let labels: Vec<bool> = test.iter().map(|d| d.success).collect();
        Classification::of(
            &score(&self.members[0], self.spec, &frames, self.device),
            &labels,
        )
    }

    fn fit(&self, test: &[Labelled<'_>]) -> Option<ProgressFit> {
        self.spec.progress?;
        let known: Vec<&Labelled<'_>> = test.iter().filter(|d| d.progress.is_some()).collect();
        let frames: Vec<&[u8]> = known.iter().map(|d| d.frame).collect();
        let labels: Vec<f32> = known.iter().filter_map(|d| d.progress).collect();
        Some(ProgressFit::of(
            &score_progress(&self.members[0], self.spec, &frames, self.device),
            &labels,
        ))
    }

    fn read(&self, test: &[Labelled<'_>]) -> Option<StateFit> {
        let scales = self.spec.state.as_ref()?;
        let known: Vec<&Labelled<'_>> = test
            .iter()
            .filter(|d| d.state.is_some_and(|s| s.len() == scales.len()))
            .collect();
        let frames: Vec<&[u8]> = known.iter().map(|d| d.frame).collect();
        let task = self.task;
        let (mean, spread) =
            reward::read_state_members(self.members, self.spec, &frames, self.device, &|s| {
                task.and_then(|t| t.goal_distance(s))
            });
        let mut fit = StateFit::of(&mean, &known, scales, task);
        if self.members.len() > 1 {
            fit.disagreement = task.map(|t| Disagreement::of(t, &spread, &mean, &known));
        }
        Some(fit)
    }
}

/// The model directory: each member's weights, the spec and the held-out metrics.
fn save(
    dir: &std::path::Path,
    members: Vec<RewardModel>,
    spec: &RewardSpec,
    metrics: &RewardMetrics,
) -> Result<(), StageError> {
    std::fs::create_dir_all(dir).map_err(|e| StageError::io(dir.display().to_string(), e))?;
    for (k, member) in members.into_iter().enumerate() {
        crate::model::save_weights(member, &dir.join(reward::member_weights(k)))?;
    }
    std::fs::write(dir.join(SPEC), serde_json::to_vec_pretty(spec)?)
        .map_err(|e| StageError::io(SPEC, e))?;
    std::fs::write(dir.join(METRICS), serde_json::to_vec_pretty(metrics)?)
        .map_err(|e| StageError::io(METRICS, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imagined_frames_take_the_defaults_of_the_fields_not_given() {
        let p: TrainRewardParams =
            serde_json::from_str(r#"{"imagined": {"sampler_steps": 3}}"#).unwrap();
        assert_eq!(
            p.imagined,
            ImaginedFrames {
                sampler_steps: crate::stages::count(3),
                ..ImaginedFrames::default()
            }
        );
        let unknown = serde_json::from_str::<TrainRewardParams>(r#"{"imagined": {"steps": 3}}"#);
        assert!(
            unknown
                .unwrap_err()
                .to_string()
                .contains("unknown field `steps`")
        );
    }
}
