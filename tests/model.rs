//! The world model and reward model on tiny data: sampling is deterministic per seed, a tiny
//! model overfits a tiny dataset, the reward model separates success frames.

use burn::prelude::*;
use rand::SeedableRng;
use rand_pcg::Pcg64;

use flywheel::model::action_encoding::{ActionEncoder, EncodingKind};
use flywheel::model::edm::Sampler;
use flywheel::model::unet::UNetConfig;
use flywheel::model::world_model::{TrainSettings, Trainer, WorldModel, WorldModelSpec, windows};
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::run_episode;
use flywheel::sim::{EnvConfig, TaskKind};

fn spec(size: usize) -> WorldModelSpec {
    let encoder = ActionEncoder::new(EncodingKind::TwoHot, 11, vec![-1.0, -1.0], vec![1.0, 1.0]);
    let mut spec = WorldModelSpec {
        image_size: size,
        context_frames: 2,
        reference_frame: true,
        predict_residual: true,
        unet: UNetConfig {
            channels: vec![8, 16],
            blocks: 1,
            cond_dim: 16,
            in_channels: 0,
            out_channels: 3,
            cond_inputs: encoder.width(),
            activation: Default::default(),
        },
        encoder,
    };
    spec.unet.in_channels = spec.in_channels();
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
        context_noise: 0.0,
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
        context_noise: 0.1,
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
        WorldModel::new(&spec, &device)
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
