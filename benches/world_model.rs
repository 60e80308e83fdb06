//! The default flywheel's world model (`pipelines/push.yaml`: channels [16, 32], cond 32,
//! action planes) on this machine: one training step (batch 16, 32x32) and imagined frames per
//! second (batch 32, 3 Euler steps and 1 step), with the reference run of the identical network
//! in PyTorch (`benches/torch_world_model.py`) side by side when `python3 -c "import torch"`
//! works; once with DIAMOND's SiLU and once with hard-swish. `cargo bench --bench world_model`.

use std::process::Command;
use std::time::Instant;

use burn::prelude::*;
use rand::SeedableRng;
use rand_pcg::Pcg64;

use flywheel::model::LrSchedule;
use flywheel::model::action_encoding::{ActionEncoder, EncodingKind};
use flywheel::model::edm::Sampler;
use flywheel::model::unet::{Activation, UNetConfig};
use flywheel::model::world_model::{
    Network, ResidualBase, TrainSettings, Trainer, WorldModelSpec, windows,
};
use flywheel::sim::policy::Scripted;
use flywheel::sim::rollout::run_episode;
use flywheel::sim::{EnvConfig, TaskKind};

/// The allocator the `flywheel` binary runs with (src/main.rs).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

const CHANNELS: [usize; 2] = [16, 32];
const COND: usize = 32;

/// The diffusion spec's U-Net.
fn unet(spec: &mut WorldModelSpec) -> &mut UNetConfig {
    match &mut spec.network {
        Network::Unet(unet) => unet,
        Network::Latent(_) => unreachable!("a diffusion spec"),
    }
}

fn main() {
    for activation in [Activation::Silu, Activation::HardSwish] {
        bench(activation);
    }
}

fn bench(activation: Activation) {
    let name = match activation {
        Activation::Silu => "silu",
        Activation::HardSwish => "hard_swish",
    };
    let size = 32;
    let encoder = ActionEncoder::new(EncodingKind::TwoHot, 21, vec![-1.0, -1.0], vec![1.0, 1.0]);
    let mut spec = WorldModelSpec {
        image_size: size,
        context_frames: 4,
        reference_frame: true,
        predict_residual: true,
        network: Network::Unet(UNetConfig {
            channels: CHANNELS.to_vec(),
            blocks: 1,
            cond_dim: COND,
            in_channels: 0,
            out_channels: 3,
            cond_inputs: encoder.width(),
            cond_planes: true,
            activation,
        }),
        encoder,
    };
    let in_channels = spec.in_channels();
    unet(&mut spec).in_channels = in_channels;
    let cfg = EnvConfig {
        task: TaskKind::Push,
        image_size: size as u32,
        max_steps: 50,
    };
    let episodes: Vec<_> = (0..8)
        .map(|i| run_episode(cfg, &Scripted::Noisy { std: 0.3 }, i, i as i64))
        .collect();
    let all = windows(&episodes);
    let settings = TrainSettings {
        steps: 0,
        batch_size: 16,
        lr: 3e-4,
        lr_schedule: LrSchedule::Constant,
        context_noise: 0.1,
        micro_batches: 1,
        ema_decay: 0.0,
        residual_base: ResidualBase::Clean,
    };
    let device = flywheel::model::default_device().autodiff();
    let mut trainer = Trainer::new(&spec, &device, 1);
    println!(
        "world model ({name}): {} parameters, 32x32, context 4 + reference, action planes",
        trainer.model().num_params()
    );
    for _ in 0..3 {
        trainer.step(&spec, &settings, &episodes, &all, &device);
    }
    // burn's own ops, flywheel's kernels (`model::kernels`) and the kernels with the column
    // matrix's backward pass (`ConvBackward::Columns`, not the default), each in one pass and
    // with the batch split over two threads, alternated (best of three rounds of ten steps
    // each) so that load on the machine hits all six alike.
    let halves = TrainSettings {
        micro_batches: 2,
        ema_decay: 0.0,
        ..settings.clone()
    };
    // [burn ops, kernels, kernels with the column matrix's backward] x [one pass, split]
    use flywheel::model::kernels::ConvBackward;
    let mut best = [[f64::MAX; 2]; 3];
    for _ in 0..3 {
        for (ops, row) in best.iter_mut().enumerate() {
            flywheel::model::kernels::use_burn_ops(ops == 0);
            flywheel::model::kernels::conv_backward(if ops == 2 {
                ConvBackward::Columns
            } else {
                ConvBackward::Direct
            });
            for (settings, best) in [&settings, &halves].into_iter().zip(row.iter_mut()) {
                let n = 10;
                let start = Instant::now();
                for _ in 0..n {
                    trainer.step(&spec, settings, &episodes, &all, &device);
                }
                *best = best.min(start.elapsed().as_secs_f64() / n as f64);
            }
        }
    }
    flywheel::model::kernels::conv_backward(ConvBackward::Direct);
    let backend = flywheel::build::BACKEND;
    for (ops, [one, split]) in ["burn ops", "kernels", "kernels, columns bwd"]
        .iter()
        .zip(best)
    {
        println!(
            "  {backend} {ops:<18} train step (batch 16) {one:>8.3} s   (2 x 8 threads) {split:>8.3} s"
        );
    }
    println!(
        "  ratio burn ops / kernels, train step: {:.2}x (split: {:.2}x)",
        best[0][0] / best[1][0],
        best[0][1] / best[1][1]
    );
    let [train, split] = best[1];
    let [columns, columns_split] = best[2];

    let base = flywheel::model::default_device();
    let model = trainer.model().valid();
    let b = 32;
    let context = Tensor::<4>::zeros([b, spec.in_channels() - 3, size, size], &base);
    let actions = Tensor::<2>::zeros([b, spec.encoder.width()], &base);
    for steps in [3, 1] {
        let sampler = Sampler {
            steps,
            ..Sampler::default()
        };
        let mut rng = Pcg64::seed_from_u64(0);
        let mut rates = [0.0; 2];
        for _ in 0..2 {
            for (ops, rate) in rates.iter_mut().enumerate() {
                flywheel::model::kernels::use_burn_ops(ops == 0);
                let _ = model
                    .predict(&spec, context.clone(), actions.clone(), &sampler, &mut rng)
                    .into_data();
                let start = Instant::now();
                let reps = 3;
                for _ in 0..reps {
                    let _ = model
                        .predict(&spec, context.clone(), actions.clone(), &sampler, &mut rng)
                        .into_data();
                }
                let per = start.elapsed().as_secs_f64() / reps as f64;
                *rate = f64::max(*rate, b as f64 / per);
            }
        }
        println!(
            "  {backend} imagined frames/s ({steps} step{}): burn ops {:>7.1}, kernels {:>7.1}",
            if steps == 1 { " " } else { "s" },
            rates[0],
            rates[1]
        );
    }
    flywheel::model::kernels::use_burn_ops(false);

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/torch_world_model.py");
    match Command::new("python3")
        .args([
            script,
            name,
            &format!("{},{}", CHANNELS[0], CHANNELS[1]),
            &COND.to_string(),
            "1",
        ])
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .output()
    {
        Ok(out) if out.status.success() => {
            let text = String::from_utf8_lossy(&out.stdout);
            print!("{text}");
            if let Some(torch) = text
                .lines()
                .find(|l| l.contains("train step"))
                .and_then(|l| l.split_whitespace().rev().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
            {
                println!(
                    "  ratio burn / torch, train step: {:.2}x (split over 2 threads: {:.2}x); \
                     with the column matrix's backward {:.2}x ({:.2}x)",
                    train / torch,
                    split / torch,
                    columns / torch,
                    columns_split / torch
                );
            }
        }
        Ok(out) => println!(
            "  (PyTorch reference not run: {})",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => println!("  (PyTorch reference not run: {e})"),
    }
}
