//! Each of `model::kernels`' ops alone, forward and backward of a random linear function of the
//! output, on the U-Net's widest activations (batch 16, 32 channels, 32x32): burn's ops and the
//! kernels alternated (best of three rounds of 20 calls), with PyTorch's same op
//! (`benches/torch_kernels.py`) beside them when `python3 -c "import torch"` works; then the
//! convolution's forward pass by each path (one column matrix, bands of rows, the direct kernel)
//! and its forward and backward passes by each path of the backward pass.
//! `cargo bench --bench kernels`.

use std::collections::HashMap;
use std::process::Command;
use std::time::Instant;

use burn::nn::conv::Conv2dConfig;
use burn::nn::{GroupNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::Distribution;

use flywheel::model::kernels;
use flywheel::model::unet::Activation;

/// The allocator the `flywheel` binary runs with (src/main.rs).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// A named call to time.
type Op<'a> = Box<dyn Fn() + 'a>;

const B: usize = 16;
const C: usize = 32;
const S: usize = 32;

/// Best seconds per call of `run` (forward and backward), burn's ops and the kernels alternated.
fn time(run: &dyn Fn()) -> [f64; 2] {
    let mut best = [f64::MAX; 2];
    for _ in 0..3 {
        for (ops, best) in best.iter_mut().enumerate() {
            kernels::use_burn_ops(ops == 0);
            run();
            let start = Instant::now();
            for _ in 0..20 {
                run();
            }
            *best = best.min(start.elapsed().as_secs_f64() / 20.0);
        }
    }
    kernels::use_burn_ops(false);
    best
}

fn main() {
    let device = flywheel::model::default_device().autodiff();
    let random =
        |dims: [usize; 4]| Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device);
    let backward = |out: Tensor<4>| {
        let _ = (out * 0.5).sum().backward();
    };
    let conv = |stride| {
        Conv2dConfig::new([C, C], [3, 3])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device)
    };
    let (conv1, conv2) = (conv(1), conv(2));
    let norm = GroupNormConfig::new(8, C).init(&device);
    let x = random([B, C, S, S]);
    let scale = Tensor::<2>::random([B, C], Distribution::Normal(0.0, 1.0), &device).require_grad();
    let shift = Tensor::<2>::random([B, C], Distribution::Normal(0.0, 1.0), &device).require_grad();
    let ops: Vec<(&str, Op)> = vec![
        (
            "conv3x3",
            Box::new(|| backward(kernels::conv2d(&conv1, x.clone().require_grad()))),
        ),
        (
            "conv3x3_stride2",
            Box::new(|| backward(kernels::conv2d(&conv2, x.clone().require_grad()))),
        ),
        (
            "norm_act",
            Box::new(|| {
                backward(kernels::norm_act(
                    &norm,
                    x.clone().require_grad(),
                    Some((scale.clone(), shift.clone())),
                    Activation::Silu,
                ))
            }),
        ),
        (
            "silu",
            Box::new(|| backward(kernels::silu(x.clone().require_grad()))),
        ),
    ];
    let torch = torch_times();
    println!(
        "{B}x{C}x{S}x{S}, forward + backward, ms per call: burn ops | kernels | PyTorch 2 threads"
    );
    for (name, run) in &ops {
        let [burn, ours] = time(run.as_ref());
        let reference = torch.get(*name).copied();
        println!(
            "  {name:<16} {:>8.2} | {:>8.2} | {:>8}   kernels / burn {:.2}x{}",
            burn * 1e3,
            ours * 1e3,
            reference.map_or("-".into(), |t| format!("{:.2}", t * 1e3)),
            ours / burn,
            reference.map_or(String::new(), |t| format!(
                ", kernels / torch {:.2}x",
                ours / t
            )),
        );
    }
    paths(&device);
    backward_paths(&device);
}

/// The kernels' convolution forward and backward by the backward pass's two paths (the
/// column matrix's products; the direct kernels, the default),
/// alternated, best of five rounds of 20 calls, on the U-Net's stride-1 3x3 shapes.
fn backward_paths(device: &Device) {
    use kernels::ConvBackward;
    println!("conv3x3 forward + backward, ms per call: backward by columns | direct");
    for (cin, size) in [(16, 32), (32, 32), (32, 16), (64, 16)] {
        let conv = Conv2dConfig::new([cin, C], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(device);
        let x = Tensor::<4>::random([B, cin, size, size], Distribution::Normal(0.0, 1.0), device);
        let mut best = [f64::MAX; 2];
        for _ in 0..5 {
            for (path, best) in [ConvBackward::Columns, ConvBackward::Direct]
                .iter()
                .zip(best.iter_mut())
            {
                kernels::conv_backward(*path);
                let start = Instant::now();
                for _ in 0..20 {
                    let out = kernels::conv2d(&conv, x.clone().require_grad());
                    let _ = (out * 0.5).sum().backward();
                }
                *best = best.min(start.elapsed().as_secs_f64() / 20.0);
            }
        }
        kernels::conv_backward(ConvBackward::Direct);
        println!(
            "  {cin:>2} -> {C} channels, {size}x{size}: {:>6.2} | {:>6.2}   direct / columns {:.2}x",
            best[0] * 1e3,
            best[1] * 1e3,
            best[1] / best[0]
        );
    }
}

/// The kernels' convolution forward alone (imagination's case) by each path: its column
/// matrix in one piece, in bands of output rows, and the direct kernel (the default),
/// alternated, best of five rounds of 20 calls, on the U-Net's 3x3 shapes (batch 16, 32
/// channels out).
fn paths(device: &Device) {
    use kernels::ConvForward;
    let order = [
        ConvForward::OnePiece,
        ConvForward::Bands,
        ConvForward::Direct,
    ];
    println!("conv3x3 forward, ms per call: one column matrix | bands of rows | direct");
    for (cin, size, stride) in [
        (16, 32, 1),
        (32, 32, 1),
        (32, 32, 2),
        (32, 16, 1),
        (64, 16, 1),
    ] {
        let conv = Conv2dConfig::new([cin, C], [3, 3])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(device);
        let x = Tensor::<4>::random([B, cin, size, size], Distribution::Normal(0.0, 1.0), device);
        let mut best = [f64::MAX; 3];
        for _ in 0..5 {
            for (path, best) in order.iter().zip(best.iter_mut()) {
                kernels::conv_forward(*path);
                let start = Instant::now();
                for _ in 0..20 {
                    std::hint::black_box(kernels::conv2d(&conv, x.clone()));
                }
                *best = best.min(start.elapsed().as_secs_f64() / 20.0);
            }
        }
        kernels::conv_forward(ConvForward::Direct);
        println!(
            "  {cin:>2} -> {C} channels, {size}x{size}, stride {stride}: {:>6.2} | {:>6.2} | {:>6.2}   bands / one {:.2}x, direct / one {:.2}x",
            best[0] * 1e3,
            best[1] * 1e3,
            best[2] * 1e3,
            best[1] / best[0],
            best[2] / best[0]
        );
    }
}

/// `op -> seconds` from the PyTorch script, empty when it cannot run.
fn torch_times() -> HashMap<String, f64> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/torch_kernels.py");
    match Command::new("python3")
        .arg(script)
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .output()
    {
        Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|line| {
                let mut words = line.split_whitespace();
                (words.next() == Some("torch")).then_some(())?;
                let name = words.next()?.to_owned();
                Some((name, words.next()?.parse().ok()?))
            })
            .collect(),
        Ok(out) => {
            println!(
                "(PyTorch reference not run: {})",
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            HashMap::new()
        }
        Err(e) => {
            println!("(PyTorch reference not run: {e})");
            HashMap::new()
        }
    }
}
