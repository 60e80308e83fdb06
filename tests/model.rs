//! The world model on tiny data: sampling is deterministic per seed, a tiny model overfits a
//! tiny dataset, training resumes exactly, and the model learns what actions do.

use burn::prelude::*;
use rand::SeedableRng;
use rand_pcg::Pcg64;

use flywheel::model::LrSchedule;
use flywheel::model::action_encoding::{ActionEncoder, EncodingKind};
use flywheel::model::edm::Sampler;
use flywheel::model::latent::{LatentConfig, LatentNet};
use flywheel::model::unet::UNetConfig;
use flywheel::model::world_model::{
    DiffusionNet, Network, ResidualBase, TrainSettings, Trainer, WorldModel, WorldModelSpec,
    windows,
};
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::run_episode;
use flywheel::sim::{EnvConfig, TaskKind};

/// A fresh diffusion network of the spec.
fn net(spec: &WorldModelSpec, device: &Device) -> DiffusionNet {
    match &spec.network {
        Network::Unet(unet) => DiffusionNet::new(unet, device),
        Network::Latent(_) => unreachable!("a diffusion spec"),
    }
}

/// The diffusion spec's U-Net.
fn unet(spec: &mut WorldModelSpec) -> &mut UNetConfig {
    match &mut spec.network {
        Network::Unet(unet) => unet,
        Network::Latent(_) => unreachable!("a diffusion spec"),
    }
}

fn spec(size: usize) -> WorldModelSpec {
    let encoder = ActionEncoder::new(EncodingKind::TwoHot, 11, vec![-1.0, -1.0], vec![1.0, 1.0]);
    let mut spec = WorldModelSpec {
        image_size: size,
        context_frames: 2,
        reference_frame: true,
        predict_residual: true,
        network: Network::Unet(UNetConfig {
            channels: vec![8, 16],
            blocks: 1,
            cond_dim: 16,
            in_channels: 0,
            out_channels: 3,
            cond_inputs: encoder.width(),
            cond_planes: false,
            activation: Default::default(),
        }),
        encoder,
    };
    let in_channels = spec.in_channels();
    unet(&mut spec).in_channels = in_channels;
    spec
}

#[test]
fn sampling_is_deterministic_for_a_seed() {
    let device = Device::flex();
    let spec = spec(16);
    device.seed(1);
    let model = WorldModel::new(&spec, &device);
    let context = Tensor::<4>::zeros([2, spec.in_channels() - 3, 16, 16], &device);
    let actions = Tensor::<2>::zeros([2, spec.encoder.width()], &device);
    let draw = |seed: u64| -> Vec<f32> {
        let mut rng = Pcg64::seed_from_u64(seed);
        model
            .predict(
                &spec,
                context.clone(),
                actions.clone(),
                &Sampler::default(),
                &mut rng,
            )
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    let (a, b, c) = (draw(5), draw(5), draw(6));
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert!(a.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)));
    // One denoising step works too (fast imagination).
    let mut rng = Pcg64::seed_from_u64(5);
    let one = Sampler {
        steps: 1,
        ..Sampler::default()
    };
    let out = model.predict(&spec, context, actions, &one, &mut rng);
    assert_eq!(out.dims(), [2, 3, 16, 16]);
}

#[test]
fn a_tiny_model_overfits_a_tiny_dataset() {
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 16,
        max_steps: 6,
    };
    let episodes = vec![run_episode(cfg, &Scripted::Expert, 3, 0)];
    let spec = spec(16);
    let device = Device::flex().autodiff();
    let settings = TrainSettings {
        steps: 0,
        batch_size: 8,
        lr: 2e-3,
        lr_schedule: LrSchedule::Constant,
        context_noise: 0.0,
        micro_batches: 1,
        ema_decay: 0.0,
        residual_base: ResidualBase::Clean,
    };
    let all = windows(&episodes);
    let mut trainer = Trainer::new(&spec, &device, 9);
    let first: f32 = (0..5)
        .map(|_| trainer.step(&spec, &settings, &episodes, &all, &device))
        .sum::<f32>()
        / 5.0;
    let mut last = Vec::new();
    for _ in 0..250 {
        last.push(trainer.step(&spec, &settings, &episodes, &all, &device));
    }
    let late: f32 = last[last.len() - 20..].iter().sum::<f32>() / 20.0;
    assert!(late < 0.35 * first && late < 0.25, "loss {first} -> {late}");
}

#[test]
fn training_resumed_from_a_checkpoint_continues_exactly() {
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 16,
        max_steps: 8,
    };
    let episodes: Vec<_> = (0..2)
        .map(|i| run_episode(cfg, &Scripted::Noisy { std: 0.3 }, i, i as i64))
        .collect();
    let spec = spec(16);
    let device = Device::flex().autodiff();
    let settings = TrainSettings {
        steps: 0,
        batch_size: 4,
        lr: 1e-3,
        lr_schedule: LrSchedule::Constant,
        context_noise: 0.1,
        micro_batches: 1,
        ema_decay: 0.0,
        residual_base: ResidualBase::Clean,
    };
    let all = windows(&episodes);
    let run = |trainer: &mut Trainer, steps: usize| -> Vec<f32> {
        (0..steps)
            .map(|_| trainer.step(&spec, &settings, &episodes, &all, &device))
            .collect()
    };
    let mut straight = Trainer::new(&spec, &device, 4);
    let losses = run(&mut straight, 6);

    let dir = tempfile::tempdir().unwrap();
    let mut first = Trainer::new(&spec, &device, 4);
    let mut resumed_losses = run(&mut first, 3);
    first
        .model()
        .clone()
        .save_file(dir.path().join("m.bpk"))
        .unwrap();
    first.optim.save(dir.path().join("o.bpk")).unwrap();
    let mut second = Trainer::new(&spec, &device, 4);
    second.replace_model(
        net(&spec, &device)
            .try_load_file(dir.path().join("m.bpk"))
            .unwrap(),
    );
    second.optim = second.optim.clone().load(dir.path().join("o.bpk")).unwrap();
    second.step = 3;
    resumed_losses.extend(run(&mut second, 3));
    for (a, b) in losses.iter().zip(&resumed_losses) {
        assert!(
            (a - b).abs() < 1e-5 * a.abs().max(1.0),
            "{losses:?} vs {resumed_losses:?}"
        );
    }
}

/// One-step predictions of `episodes`' windows with their own actions and with the reverse
/// ones, each as MSE to the real next frame (in [-1, 1] units).
fn own_and_reversed_action_error(
    model: &WorldModel,
    spec: &WorldModelSpec,
    episodes: &[flywheel::data::trajectory::Episode],
) -> (f32, f32) {
    use flywheel::model::world_model::batch;
    let device = Device::flex();
    let picks = windows(episodes);
    let mut rng = Pcg64::seed_from_u64(0);
    let own = batch(spec, episodes, &picks, 0.0, ResidualBase::Clean, &mut rng);
    let mut reversed_episodes = episodes.to_vec();
    for ep in &mut reversed_episodes {
        for f in &mut ep.frames {
            f.action.iter_mut().for_each(|a| *a = -*a);
        }
    }
    let reversed = batch(
        spec,
        &reversed_episodes,
        &picks,
        0.0,
        ResidualBase::Clean,
        &mut rng,
    );
    let error = |b: &flywheel::model::world_model::Batch| -> f32 {
        let (target, context, actions) = b.tensors(spec, &device);
        let mut rng = Pcg64::seed_from_u64(1);
        let s = spec.image_size;
        let n = b.size;
        let last = context.clone().slice([
            0..n,
            3 * spec.context_frames - 3..3 * spec.context_frames,
            0..s,
            0..s,
        ]);
        let next = model.predict(spec, context, actions, &Sampler::default(), &mut rng);
        // With predict_residual the batch's target is the change from the last frame.
        let real = if spec.predict_residual {
            target + last
        } else {
            target
        };
        (next - real).powi_scalar(2).mean().into_scalar()
    };
    (error(&own), error(&reversed))
}

/// 24 training and 6 held-out episodes of random actions on the reach task at `size` px.
fn random_reach(
    size: usize,
) -> (
    Vec<flywheel::data::trajectory::Episode>,
    Vec<flywheel::data::trajectory::Episode>,
) {
    let cfg = EnvConfig {
        task: TaskKind::Reach,
        image_size: size as u32,
        max_steps: 12,
    };
    let episodes = (0..24)
        .map(|i| run_episode(cfg, &Scripted::Random, 100 + i, i as i64))
        .collect();
    let heldout = (0..6)
        .map(|i| run_episode(cfg, &Scripted::Random, 900 + i, i as i64))
        .collect();
    (episodes, heldout)
}

/// The world model must learn what actions do: on the reach task with random actions (the
/// pusher alone, moved by the action), its one-step prediction with the recorded action must be
/// far closer to what happened than with the reverse action. A model that ignores actions
/// scores the same for both (and teaches a policy nothing). Measured here: 0.0013 vs 0.0107
/// with action planes; without them (adaptive group norm only) 0.0058 vs 0.0065, hardly better
/// than predicting no change (0.0061).
#[test]
fn the_world_model_learns_what_actions_do() {
    const SIZE: usize = 32;
    const STEPS: usize = 800;
    let (episodes, heldout) = random_reach(SIZE);
    let mut spec = spec(SIZE);
    unet(&mut spec).cond_planes = true;
    let device = Device::flex().autodiff();
    let settings = TrainSettings {
        steps: 0,
        batch_size: 16,
        lr: 2e-3,
        lr_schedule: LrSchedule::Constant,
        context_noise: 0.0,
        micro_batches: 1,
        ema_decay: 0.0,
        residual_base: ResidualBase::Clean,
    };
    let all = windows(&episodes);
    let mut trainer = Trainer::new(&spec, &device, 3);
    for _ in 0..STEPS {
        trainer.step(&spec, &settings, &episodes, &all, &device);
    }
    let model = WorldModel::Diffusion(trainer.model().valid());
    let (own, reversed) = own_and_reversed_action_error(&model, &spec, &heldout);
    eprintln!("one-step MSE: own actions {own}, reversed actions {reversed}");
    assert!(own < 0.5 * reversed, "own {own} vs reversed {reversed}");
}

/// The same for the latent world model, on the same data: its one-step prediction with the
/// recorded actions is closer to the real frame than with reversed ones, and rolling its own
/// frames forward keeps them frames (finite, in range).
#[test]
fn the_latent_world_model_learns_what_actions_do() {
    const SIZE: usize = 32;
    const STEPS: usize = 600;
    let (episodes, heldout) = random_reach(SIZE);
    let mut spec = spec(SIZE);
    let latent = LatentConfig {
        channels: 16,
        latent_channels: 8,
        hidden: 32,
        blocks: 2,
        unroll: 3,
        motion_weight: 10.0,
    };
    spec.network = Network::Latent(latent.clone());
    spec.predict_residual = false;
    let device = Device::flex().autodiff();
    let settings = TrainSettings {
        steps: 0,
        batch_size: 16,
        lr: 2e-3,
        lr_schedule: LrSchedule::Constant,
        context_noise: 0.0,
        micro_batches: 2,
        ema_decay: 0.0,
        residual_base: ResidualBase::Clean,
    };
    let all = windows(&episodes);
    let mut trainer = Trainer::start(&device, 3, |d| LatentNet::new(&spec, &latent, d));
    let losses: Vec<f32> = (0..STEPS)
        .map(|_| trainer.step(&spec, &settings, &episodes, &all, &device))
        .collect();
    let (first, last) = (
        losses[..20].iter().sum::<f32>(),
        losses[STEPS - 20..].iter().sum::<f32>(),
    );
    assert!(
        last < 0.2 * first,
        "loss {first} -> {last} (sums of 20 steps)"
    );
    let model = WorldModel::Latent(trainer.model().valid());
    let (own, reversed) = own_and_reversed_action_error(&model, &spec, &heldout);
    eprintln!("latent one-step MSE: own actions {own}, reversed actions {reversed}");
    assert!(own < 0.5 * reversed, "own {own} vs reversed {reversed}");
    let starts: Vec<_> = windows(&heldout).into_iter().step_by(7).collect();
    let mut rng = Pcg64::seed_from_u64(2);
    let rollouts = model
        .open_loop(
            &spec,
            &heldout,
            &starts,
            10,
            &Sampler::default(),
            8,
            &mut rng,
            &mut || {},
        )
        .unwrap();
    assert!(
        rollouts
            .iter()
            .flatten()
            .flatten()
            .all(|v| v.is_finite() && (-1.0..=1.0).contains(v))
    );
}

/// Compares the gradients two passes left for every float parameter of a module.
struct SameGradients<'a> {
    a: &'a burn::optim::GradientsParams,
    b: &'a burn::optim::GradientsParams,
    compared: usize,
    worst: f32,
}

impl burn::module::ModuleVisitor for SameGradients<'_> {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        let (Some(a), Some(b)) = (self.a.get::<D>(param.id), self.b.get::<D>(param.id)) else {
            panic!("a parameter has no gradient");
        };
        // Relative to the largest gradient of the parameter, with a floor for those a group
        // norm makes exactly zero (a bias before it), whose rounding noise is all there is:
        // about 1e-8, which against a floor of 1e-5 once came out at 1.2e-3 and failed. A
        // wrong split is off by the size of the gradients themselves (1e-3 and more).
        let scale = a.clone().abs().max().into_scalar::<f32>() + 1e-4;
        let diff = (a - b).abs().max().into_scalar::<f32>() / scale;
        self.worst = self.worst.max(diff);
        self.compared += 1;
    }
}

#[test]
fn a_batch_split_over_threads_has_the_gradients_of_one_pass() {
    use flywheel::model::edm::TrainingNoise;
    use flywheel::model::world_model::gradients;
    let mut spec = spec(16);
    unet(&mut spec).cond_planes = true;
    let device = Device::flex().autodiff();
    device.seed(3);
    let model = net(&spec, &device);
    let mut rng = Pcg64::seed_from_u64(9);
    let mut tensor = |dims: [usize; 4]| {
        let values = flywheel::model::edm::normal(&mut rng, dims.iter().product());
        Tensor::<4>::from_data(TensorData::new(values, dims), &device)
    };
    let target = tensor([6, 3, 16, 16]);
    let context = tensor([6, spec.in_channels() - 3, 16, 16]);
    let action = Tensor::<2>::from_data(
        TensorData::new(
            vec![0.1f32; 6 * spec.encoder.width()],
            [6, spec.encoder.width()],
        ),
        &device,
    );
    let noise = TrainingNoise::draw(&mut Pcg64::seed_from_u64(4), target.dims());
    let run = |parts| {
        gradients(
            &model,
            parts,
            [target.clone(), context.clone()],
            action.clone(),
            &noise,
        )
    };
    let (one_loss, one) = run(1);
    for parts in [2, 3] {
        let (loss, split) = run(parts);
        assert!(
            (loss - one_loss).abs() < 1e-5 * one_loss,
            "{loss} vs {one_loss}"
        );
        let mut check = SameGradients {
            a: &one,
            b: &split,
            compared: 0,
            worst: 0.0,
        };
        model.visit(&mut check);
        assert!(check.compared > 10);
        assert!(
            check.worst < 1e-3,
            "{parts} parts: relative gradient error {}",
            check.worst
        );
    }
}

/// 240 noisy push episodes of 8 steps at 32x32, the first 200 to train on. Many short
/// episodes: what varies is where the block, the goal and the agent start, and a few dozen
/// layouts are learnt by heart rather than read.
fn short_push_episodes() -> Vec<flywheel::data::trajectory::Episode> {
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: 32,
        max_steps: 8,
    };
    (0..240)
        .map(|i| run_episode(cfg, &Scripted::Noisy { std: 0.5 }, 500 + i, i as i64))
        .collect()
}

/// The root mean squared error of dimension `d` of states read from the `truth` frames.
fn state_rmse(read: &[Vec<f32>], truth: &[flywheel::model::reward::Labelled<'_>], d: usize) -> f32 {
    let sse: f32 = read
        .iter()
        .zip(truth)
        .map(|(p, l)| (p[d] - l.state.unwrap()[d]).powi(2))
        .sum();
    (sse / read.len() as f32).sqrt()
}

/// The reward model's progress head reads the task's progress potential (block to goal, agent
/// to block) off frames of layouts it never saw, better than their mean does; its state head
/// reads where the block is.
#[test]
fn the_progress_head_reads_the_task_state_from_frames() {
    use flywheel::model::reward::{self, RewardSpec, RewardTraining};
    let _exclusive = flywheel::model::exclusive();
    let episodes = short_push_episodes();
    let (train, heldout) = episodes.split_at(200);
    let label = |e: &flywheel::data::trajectory::Episode, t: usize| {
        TaskKind::Push.progress(&e.frames[t].state)
    };
    let data = reward::labelled_frames(train, &label);
    let spec = RewardSpec {
        image_size: 32,
        channels: 16,
        progress: reward::progress_scale(&data),
        state: reward::state_scale(&data),
        members: 2,
        keypoints: None,
    };
    let device = flywheel::model::default_device();
    let how = RewardTraining {
        steps: 600,
        batch_size: 32,
        lr: 1e-3,
        seed: 3,
    };
    let members: Vec<_> =
        reward::train_members(&spec, &data, how, &device.clone().autodiff(), &|| {})
            .unwrap()
            .into_iter()
            .map(|m| m.valid())
            .collect();
    let model = &members[0];
    let test = reward::labelled_frames(heldout, &label);
    let frames: Vec<&[u8]> = test.iter().map(|d| d.frame).collect();
    let truth: Vec<f32> = test.iter().map(|d| d.progress.unwrap()).collect();
    let predicted = model
        .progress(
            spec.progress.unwrap(),
            reward::frames_tensor(&frames, 32, &device),
        )
        .unwrap();
    let mean = truth.iter().sum::<f32>() / truth.len() as f32;
    let sse: f32 = predicted
        .iter()
        .zip(&truth)
        .map(|(p, t)| (p - t).powi(2))
        .sum();
    let sst: f32 = truth.iter().map(|t| (t - mean).powi(2)).sum();
    let r2 = 1.0 - sse / sst;
    // 0.53 measured (0.84 on the training frames); an untrained or mean-only head is <= 0.
    assert!(r2 > 0.4, "held-out R^2 {r2}");
    // The state head: the block's position on held-out frames, against the mean's error.
    let read = reward::read_state(model, &spec, &frames, &device);
    for d in [2, 3] {
        let truth: Vec<f32> = test.iter().map(|l| l.state.unwrap()[d]).collect();
        let mean = truth.iter().sum::<f32>() / truth.len() as f32;
        let sse: f32 = read
            .iter()
            .zip(&truth)
            .map(|(p, t)| (p[d] - t).powi(2))
            .sum();
        let sst: f32 = truth.iter().map(|t| (t - mean).powi(2)).sum();
        let r2 = 1.0 - sse / sst;
        // 0.92 and 0.89 measured.
        assert!(r2 > 0.75, "state dimension {d}: held-out R^2 {r2}");
    }
    // Two members trained apart read the same frames differently (refine's disagreement
    // penalty charges the spread), and their mean reads the block at least about as well as
    // one does. (How the spread tracks the reading's error is measured at full size, in
    // train_reward's metrics.json: docs/results/visible_success.md.)
    let distance = |s: &[f32]| TaskKind::Push.goal_distance(s);
    let (mean, spread) = reward::read_state_members(&members, &spec, &frames, &device, &distance);
    let average = spread.iter().sum::<f32>() / spread.len() as f32;
    assert!(average > 1e-3, "members that read alike: spread {average}");
    let rmse = |read: &[Vec<f32>], d: usize| state_rmse(read, &test, d);
    for d in [2, 3] {
        let (one, both) = (rmse(&read, d), rmse(&mean, d));
        assert!(
            both < 1.1 * one,
            "dimension {d}: mean of two {both}, one {one}"
        );
    }
}

/// Keypoints (spatial softmaxes over the encoder's second feature map) let the state head read
/// the agent (a 3 px disc beside the block) off frames of layouts it never saw more closely than
/// the coarse last grid alone, and the block no worse.
#[test]
fn keypoints_read_positions_more_closely_than_the_last_grid() {
    use flywheel::model::reward::{self, RewardSpec, RewardTraining};
    let _exclusive = flywheel::model::exclusive();
    let episodes = short_push_episodes();
    let (train, heldout) = episodes.split_at(200);
    let none = |_: &flywheel::data::trajectory::Episode, _: usize| None;
    let data = reward::labelled_frames(train, &none);
    let test = reward::labelled_frames(heldout, &none);
    let frames: Vec<&[u8]> = test.iter().map(|d| d.frame).collect();
    let device = flywheel::model::default_device();
    let rmse = |keypoints: Option<usize>| -> Vec<f32> {
        let spec = RewardSpec {
            image_size: 32,
            channels: 16,
            progress: None,
            state: reward::state_scale(&data),
            members: 1,
            keypoints,
        };
        let how = RewardTraining {
            steps: 600,
            batch_size: 32,
            lr: 1e-3,
            seed: 3,
        };
        let model = reward::train(
            &spec,
            &data,
            how,
            &device.clone().autodiff(),
            &mut |_, _| {},
        )
        .unwrap()
        .valid();
        let read = reward::read_state(&model, &spec, &frames, &device);
        (0..4).map(|d| state_rmse(&read, &test, d)).collect()
    };
    let (grid, keypoints) = (rmse(None), rmse(Some(16)));
    eprintln!("RMSE agent x, y, block x, y: grid {grid:?}, keypoints {keypoints:?}");
    // Measured (600 steps): the agent 0.187 / 0.184 with the grid alone, 0.127 / 0.075 with
    // keypoints; the block 0.042 / 0.042 and 0.033 / 0.042.
    for (d, bound) in [(0, 0.8), (1, 0.8), (2, 1.1), (3, 1.1)] {
        assert!(
            keypoints[d] < bound * grid[d],
            "dimension {d}: keypoints {} against the grid's {}",
            keypoints[d],
            grid[d]
        );
    }
}
