//! `world_model_eval`: how faithful the world model is. Open-loop rollouts on held-out real
//! episodes, driven by their real actions, compared frame by frame with what really happened:
//! MSE, PSNR and SSIM at each horizon, beside the copy-last-frame baseline; and whether the
//! reward model judges imagined frames as it judges the real ones. The same rollouts driven by
//! another episode's actions show whether the model listens to actions at all: a model that
//! ignores them (and so cannot teach a policy anything) scores the same either way.
//!
//! Inputs: `world_model` (a `train_world_model` model), `reward` (a `train_reward` model),
//! `heldout` (episodes neither model trained on). Outputs: `report/` (`fidelity.json`,
//! `fidelity.parquet`, `rollouts.rrd` with imagined beside real frames, `rollouts.png`: the
//! same as a contact sheet, with the other-actions rollout as a third row).

use std::num::NonZeroUsize;

use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::failed;
use crate::data::trajectory::table_path;
use crate::data::trajectory::{Episode, TrajectoryReader};
use crate::model::edm::Sampler;
use crate::model::metrics::{auc, mse, psnr, ssim};
use crate::model::reward::{RewardModel, RewardSpec};
use crate::model::world_model::{ImaginedFrame, Window, chw_to_rgb8, chw_to_unit_rgb};
use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};
use crate::sim::TaskKind;
use crate::viz::RolloutPair;
use crate::viz::report::Chart;

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WorldModelEvalParams {
    #[serde(default = "horizons")]
    pub horizons: Vec<NonZeroUsize>,
    /// Denoising steps per imagined frame.
    #[serde(default = "three")]
    pub sampler_steps: NonZeroUsize,
    #[serde(default)]
    pub heun: bool,
    /// Held-out episodes to roll out (the first ones of `heldout`).
    #[serde(default = "episodes")]
    pub episodes: NonZeroUsize,
    /// Episodes shown in the Rerun recording.
    #[serde(default = "preview")]
    pub preview_episodes: usize,
    /// The reward model is also judged the way `refine` uses it: on open-loop rollouts of
    /// this many steps from a real context at every `keyframe_every`-th step.
    #[serde(default = "ten")]
    pub keyframe_horizon: NonZeroUsize,
    #[serde(default = "five")]
    pub keyframe_every: NonZeroUsize,
}

fn ten() -> NonZeroUsize {
    super::count(10)
}
fn five() -> NonZeroUsize {
    super::count(5)
}

fn horizons() -> Vec<NonZeroUsize> {
    [1, 5, 10, 25, 50].map(super::count).to_vec()
}
fn three() -> NonZeroUsize {
    super::count(3)
}
fn episodes() -> NonZeroUsize {
    super::count(32)
}
fn preview() -> usize {
    4
}

/// `fidelity.json`. Per-horizon lists align with `horizons`; a horizon no held-out episode
/// reaches has `null` metrics and 0 episodes.
#[derive(Debug, Serialize, Deserialize)]
pub struct Fidelity {
    pub horizons: Vec<usize>,
    pub episodes: Vec<usize>,
    pub mse: Vec<Option<f64>>,
    pub psnr: Vec<Option<f64>>,
    pub ssim: Vec<Option<f64>>,
    pub psnr_copy_last: Vec<Option<f64>>,
    pub ssim_copy_last: Vec<Option<f64>>,
    /// PSNR of the rollouts from the same first frames driven by the next episode's actions
    /// instead of their own (with a single held-out episode, its own). `psnr` above this is
    /// what the actions are worth to the model.
    pub psnr_other_actions: Vec<Option<f64>>,
    /// ROC AUC of the reward model on the held-out real frames.
    pub reward_auc: f64,
    /// ROC AUC of the reward model on imagined frames, against the real frames' labels.
    pub reward_auc_imagined: f64,
    /// Fraction of imagined frames the reward model classifies (p > 0.5) as it does the real
    /// frame at the same step.
    pub reward_agreement: f64,
    /// ROC AUC of the reward model on imagined frames of keyframe-started rollouts of
    /// `keyframe_horizon` steps (what `refine` rewards), against the real labels.
    pub reward_auc_keyframes: f64,
    pub keyframe_horizon: usize,
    pub sampler_steps: usize,
    /// Of the held-out episodes that succeed within the longest horizon, the share whose
    /// open-loop imagination (their own actions, from the first frame) *shows* success, read
    /// from the pixels ([`crate::sim::TaskKind::depicted_success`]; push only). A reward
    /// computed from imagined frames can only reward what they show.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub successes_shown: Option<f64>,
    /// Of those that do not succeed, the share whose imagination shows success anyway.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failures_shown_succeeding: Option<f64>,
}

/// What `flywheel report` draws from an artifact of this kind.
pub const CHARTS: &[Chart] = &[Chart::Fidelity {
    file: "report/fidelity.json",
}];

pub struct WorldModelEvalStage;

/// Frames per row of `rollouts.png`.
const SHEET_FRAMES: usize = 16;

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

impl Stage for WorldModelEvalStage {
    type Params = WorldModelEvalParams;
    const KIND: &'static str = "world_model_eval";
    const VERSION: u32 = 5;
    const ABOUT: &'static str = "open-loop fidelity of the world model on held-out episodes";

    fn check(&self, p: &WorldModelEvalParams) -> Result<(), Invalid> {
        if p.horizons.is_empty() {
            return Err(Invalid::at(
                "horizons",
                "horizons must name at least one horizon",
            ));
        }
        Ok(())
    }

    fn ports(&self, _: &WorldModelEvalParams) -> Ports {
        Ports {
            inputs: vec!["world_model".into(), "reward".into(), "heldout".into()],
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["report".into()],
        }
    }

    fn run(&self, p: &WorldModelEvalParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let _exclusive = crate::model::exclusive();
        let device = crate::model::default_device();
        let (spec, wm) = crate::model::world_model::load(ctx.input("world_model")?, &device)?;
        let (rspec, reward) = crate::model::reward::load(ctx.input("reward")?, &device)?;
        let (meta, mut episodes) = TrajectoryReader::read_all(&table_path(ctx.input("heldout")?))?;
        if meta.image_width as usize != spec.image_size {
            return Err(failed(format!(
                "held-out frames are {} pixels, the world model's {}",
                meta.image_width, spec.image_size
            )));
        }
        episodes.truncate(p.episodes.get());
        if episodes.is_empty() {
            return Err(failed("no held-out episodes"));
        }
        let s = spec.image_size;
        let horizon = p.horizons.iter().map(|h| h.get()).max().unwrap_or(1);
        let b = episodes.len();
        let sampler = Sampler {
            steps: p.sampler_steps.get(),
            heun: p.heun,
            ..Sampler::default()
        };
        // imagined[e][k - 1] is the prediction of frame k, from the real first frame; every
        // rollout set draws the same noise, so only the actions differ between them.
        let firsts: Vec<Window> = (0..b).map(|episode| Window { episode, t: 0 }).collect();
        ctx.progress().set_total(2 * horizon as u64);
        let progress = ctx.progress();
        let imagine = |driven_by: &[crate::data::trajectory::Episode]| {
            let mut rng = Pcg64::seed_from_u64(ctx.seed());
            wm.open_loop(
                &spec,
                driven_by,
                &firsts,
                horizon,
                &sampler,
                b,
                &mut rng,
                &mut || progress.inc(1),
            )
        };
        let imagined = imagine(&episodes)?;
        // The counterfactual: the same first frames, the next episode's actions.
        let imagined_other = imagine(&with_next_actions(&episodes))?;

        let mut fid = Fidelity {
            horizons: p.horizons.iter().map(|h| h.get()).collect(),
            episodes: Vec::new(),
            mse: Vec::new(),
            psnr: Vec::new(),
            ssim: Vec::new(),
            psnr_copy_last: Vec::new(),
            ssim_copy_last: Vec::new(),
            psnr_other_actions: Vec::new(),
            reward_auc: f64::NAN,
            reward_auc_imagined: f64::NAN,
            reward_agreement: f64::NAN,
            reward_auc_keyframes: f64::NAN,
            keyframe_horizon: p.keyframe_horizon.get(),
            sampler_steps: p.sampler_steps.get(),
            successes_shown: None,
            failures_shown_succeeding: None,
        };
        pixel_metrics(&mut fid, &episodes, &imagined, &imagined_other, s);

        let scored = Scored {
            episodes: &episodes,
            imagined: &imagined,
            horizon,
            size: s,
        };
        let keyframed = wm.labelled_imagination(
            &spec,
            &episodes,
            p.keyframe_horizon.get(),
            p.keyframe_every.get(),
            &sampler,
            ctx.seed().wrapping_add(1),
        )?;
        scored.reward_metrics(&mut fid, &reward, &rspec, &keyframed);
        log(ctx, &fid);

        let dir = ctx.output("report");
        std::fs::create_dir_all(&dir).map_err(|e| StageError::io(dir.display().to_string(), e))?;
        write_tables(&dir, &fid)?;
        let previews = Previews {
            episodes: &episodes,
            imagined: &imagined,
            other: &imagined_other,
            size: s,
            horizon,
        };
        previews.write(&dir, ctx.stage(), p.preview_episodes)
    }
}

/// PSNR, SSIM and MSE at each of `fid.horizons` over the episodes long enough, beside copying
/// the first frame and beside the other episode's actions.
fn pixel_metrics(
    fid: &mut Fidelity,
    episodes: &[Episode],
    imagined: &[Vec<Vec<f32>>],
    imagined_other: &[Vec<Vec<f32>>],
    s: usize,
) {
    let unit_real = |e: usize, k: usize| -> Vec<f32> {
        episodes[e].frames[k]
            .image
            .iter()
            .map(|&v| f32::from(v) / 255.0)
            .collect()
    };
    let b = episodes.len();
    let horizons = fid.horizons.clone();
    for &h in &horizons {
        let (mut m, mut ps, mut ss, mut pc, mut sc, mut po) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for e in 0..b {
            if episodes[e].frames.len() <= h {
                continue;
            }
            let real = unit_real(e, h);
            let pred = chw_to_unit_rgb(&imagined[e][h - 1], s);
            let first = unit_real(e, 0);
            m.push(mse(&pred, &real));
            ps.push(psnr(&pred, &real).min(100.0));
            ss.push(ssim(&pred, &real, s, s));
            pc.push(psnr(&first, &real).min(100.0));
            sc.push(ssim(&first, &real, s, s));
            let other = chw_to_unit_rgb(&imagined_other[e][h - 1], s);
            po.push(psnr(&other, &real).min(100.0));
        }
        fid.episodes.push(m.len());
        fid.mse.push(mean(&m));
        fid.psnr.push(mean(&ps));
        fid.ssim.push(mean(&ss));
        fid.psnr_copy_last.push(mean(&pc));
        fid.ssim_copy_last.push(mean(&sc));
        fid.psnr_other_actions.push(mean(&po));
    }
}

/// The share of real successes (and of real failures) whose imagination from the first frame
/// shows success, by the task's reading of the frames; each episode's imagined frames are the
/// next of `imagined` in order.
fn shown_success(
    task: TaskKind,
    episodes: &[Episode],
    imagined: &[&[u8]],
    horizon: usize,
    s: usize,
) -> (Option<f64>, Option<f64>) {
    let mut tally = [(0usize, 0usize); 2];
    let mut scored = imagined.iter().copied();
    for ep in episodes {
        let steps = ep.frames.len().min(horizon + 1).saturating_sub(1);
        let solved = ep.frames[..steps].iter().any(|f| f.success);
        let shown = task.episode_shows_success(&ep.frames[0].image, scored.by_ref().take(steps), s)
            == Some(true);
        let t = &mut tally[usize::from(solved)];
        *t = (t.0 + 1, t.1 + usize::from(shown));
    }
    let share = |(n, k): (usize, usize)| (n > 0).then(|| k as f64 / n as f64);
    (share(tally[1]), share(tally[0]))
}

/// `fidelity.json` and `fidelity.parquet` (one row per horizon).
fn write_tables(dir: &std::path::Path, fid: &Fidelity) -> Result<(), StageError> {
    let json = serde_json::to_vec_pretty(fid)?;
    std::fs::write(dir.join("fidelity.json"), json)
        .map_err(|e| StageError::io("fidelity.json", e))?;
    let col = |v: &[Option<f64>]| v.iter().map(|x| x.unwrap_or(f64::NAN)).collect::<Vec<_>>();
    crate::data::scalars::write_columns(
        &dir.join("fidelity.parquet"),
        &[
            ("horizon", fid.horizons.iter().map(|&h| h as f64).collect()),
            ("episodes", fid.episodes.iter().map(|&n| n as f64).collect()),
            ("psnr", col(&fid.psnr)),
            ("ssim", col(&fid.ssim)),
            ("psnr_copy_last", col(&fid.psnr_copy_last)),
            ("psnr_other_actions", col(&fid.psnr_other_actions)),
            ("ssim_copy_last", col(&fid.ssim_copy_last)),
        ],
    )?;
    Ok(())
}

/// The imagined rollouts shown beside the real episodes.
struct Previews<'a> {
    episodes: &'a [Episode],
    imagined: &'a [Vec<Vec<f32>>],
    other: &'a [Vec<Vec<f32>>],
    size: usize,
    horizon: usize,
}

impl Previews<'_> {
    /// `rollouts.rrd` (real beside imagined, the first `count` episodes) and `rollouts.png`
    /// (real, imagined, imagined with the other episode's actions).
    fn write(&self, dir: &std::path::Path, stage: &str, count: usize) -> Result<(), StageError> {
        let (s, horizon) = (self.size, self.horizon);
        let pairs: Vec<RolloutPair> = self
            .episodes
            .iter()
            .enumerate()
            .take(count)
            .map(|(e, ep)| {
                let n = ep.frames.len().min(horizon + 1);
                RolloutPair {
                    episode: ep.index,
                    real: ep.frames[..n].iter().map(|f| f.image.clone()).collect(),
                    imagined: std::iter::once(ep.frames[0].image.clone())
                        .chain(self.imagined[e][..n - 1].iter().map(|f| chw_to_rgb8(f, s)))
                        .collect(),
                }
            })
            .collect();
        crate::viz::save_rollouts(&dir.join("rollouts.rrd"), stage, s as u32, &pairs)?;
        let sheet_rows: Vec<Vec<Vec<u8>>> = pairs
            .iter()
            .enumerate()
            .flat_map(|(e, pair)| {
                let other = std::iter::once(self.episodes[e].frames[0].image.clone())
                    .chain(self.other[e].iter().map(|f| chw_to_rgb8(f, s)))
                    .take(pair.real.len())
                    .collect();
                [pair.real.clone(), pair.imagined.clone(), other]
            })
            .collect();
        Ok(crate::viz::save_contact_sheet(
            &dir.join("rollouts.png"),
            s,
            &sheet_rows,
            SHEET_FRAMES,
        )?)
    }
}
/// Each episode with the next one's actions (the last episode takes the first's), past the
/// donor's end its last action: the counterfactual the other-actions PSNR imagines.
fn with_next_actions(episodes: &[Episode]) -> Vec<Episode> {
    let b = episodes.len();
    (0..b)
        .map(|e| {
            let mut ep = episodes[e].clone();
            let donor = &episodes[(e + 1) % b].frames;
            for (t, frame) in ep.frames.iter_mut().enumerate() {
                frame
                    .action
                    .clone_from(&donor[t.min(donor.len() - 1)].action);
            }
            ep
        })
        .collect()
}

/// The held-out episodes and their open-loop imagination (`imagined[e][k - 1]` is frame k).
struct Scored<'a> {
    episodes: &'a [Episode],
    imagined: &'a [Vec<Vec<f32>>],
    horizon: usize,
    size: usize,
}

impl Scored<'_> {
    /// The reward model on real and on imagined frames of the scored steps, on keyframe
    /// rollouts (`keyframed`), and the success the imagination shows.
    fn reward_metrics(
        &self,
        fid: &mut Fidelity,
        reward: &RewardModel,
        rspec: &RewardSpec,
        keyframed: &[ImaginedFrame],
    ) {
        let device = crate::model::default_device();
        let (s, horizon) = (self.size, self.horizon);
        let mut real_frames: Vec<&[u8]> = Vec::new();
        let mut labels = Vec::new();
        let mut imagined_u8: Vec<Vec<u8>> = Vec::new();
        for (e, ep) in self.episodes.iter().enumerate() {
            for k in 1..ep.frames.len().min(horizon + 1) {
                real_frames.push(&ep.frames[k].image);
                labels.push(ep.frames[k - 1].success);
                imagined_u8.push(chw_to_rgb8(&self.imagined[e][k - 1], s));
            }
        }
        let imagined_refs: Vec<&[u8]> = imagined_u8.iter().map(Vec::as_slice).collect();
        if let Some(task) = self.episodes.first().and_then(|e| TaskKind::named(&e.task)) {
            (fid.successes_shown, fid.failures_shown_succeeding) =
                shown_success(task, self.episodes, &imagined_refs, horizon, s);
        }
        let p_real = crate::model::reward::score(reward, rspec, &real_frames, &device);
        let p_imagined = crate::model::reward::score(reward, rspec, &imagined_refs, &device);
        fid.reward_auc = auc(&p_real, &labels);
        fid.reward_auc_imagined = auc(&p_imagined, &labels);
        let keyframe_frames: Vec<&[u8]> = keyframed.iter().map(|f| f.frame.as_slice()).collect();
        let keyframe_labels: Vec<bool> = keyframed.iter().map(|f| f.success).collect();
        fid.reward_auc_keyframes = auc(
            &crate::model::reward::score(reward, rspec, &keyframe_frames, &device),
            &keyframe_labels,
        );
        fid.reward_agreement = p_real
            .iter()
            .zip(&p_imagined)
            .filter(|(a, b)| (**a > 0.5) == (**b > 0.5))
            .count() as f64
            / p_real.len().max(1) as f64;
    }
}

fn log(ctx: &StageContext<'_>, fid: &Fidelity) {
    for (i, &h) in fid.horizons.iter().enumerate() {
        ctx.log(format!(
            "h={h:>3}: psnr {:?} (copy-last {:?}, other actions {:?}), ssim {:?} (copy-last {:?}), {} episodes",
            fid.psnr[i],
            fid.psnr_copy_last[i],
            fid.psnr_other_actions[i],
            fid.ssim[i],
            fid.ssim_copy_last[i],
            fid.episodes[i]
        ));
    }
    ctx.log(format!(
        "reward AUC: real {:.3}, imagined from first frames {:.3}, imagined {}-step keyframe rollouts {:.3}",
        fid.reward_auc, fid.reward_auc_imagined, fid.keyframe_horizon, fid.reward_auc_keyframes
    ));
    ctx.log(format!(
        "imagination shows success in {:?} of the real successes, {:?} of the failures",
        fid.successes_shown, fid.failures_shown_succeeding
    ));
}
