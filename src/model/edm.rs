//! EDM (Karras et al. 2022) preconditioning, training loss and samplers, as DIAMOND uses them:
//! sigma_data 0.5, log-normal training noise (loc -0.4, scale 1.2), a few Euler or Heun steps
//! on a Karras schedule at sampling time. All randomness is drawn from a seeded generator on
//! the host, so results do not depend on the backend's random numbers.

use burn::prelude::*;
use rand::Rng;
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;

pub const SIGMA_DATA: f32 = 0.5;
pub const TRAIN_LOG_SIGMA_MEAN: f32 = -0.4;
pub const TRAIN_LOG_SIGMA_STD: f32 = 1.2;

/// The preconditioning coefficients at noise level `sigma`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Precond {
    pub c_in: f32,
    pub c_skip: f32,
    pub c_out: f32,
    pub c_noise: f32,
}

pub fn precond(sigma: f32) -> Precond {
    let sd2 = SIGMA_DATA * SIGMA_DATA;
    let s2 = sigma * sigma + sd2;
    Precond {
        c_in: 1.0 / s2.sqrt(),
        c_skip: sd2 / s2,
        c_out: sigma * SIGMA_DATA / s2.sqrt(),
        c_noise: sigma.ln() / 4.0,
    }
}

/// Karras et al.'s schedule of `steps` noise levels from `sigma_max` to `sigma_min`, then 0.
pub fn karras_sigmas(steps: usize, sigma_min: f32, sigma_max: f32, rho: f32) -> Vec<f32> {
    let steps = steps.max(1);
    let (lo, hi) = (sigma_min.powf(1.0 / rho), sigma_max.powf(1.0 / rho));
    let mut sigmas: Vec<f32> = (0..steps)
        .map(|i| match i {
            // The ends exactly, not through a lossy power round trip.
            0 => sigma_max,
            _ if i == steps - 1 => sigma_min,
            _ => (hi + i as f32 / (steps - 1) as f32 * (lo - hi)).powf(rho),
        })
        .collect();
    sigmas.push(0.0);
    sigmas
}

pub fn normal(rng: &mut Pcg64, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect()
}

/// Per-sample coefficient tensors of shape [B, 1, 1, 1].
fn column(values: Vec<f32>, device: &Device) -> Tensor<4> {
    let b = values.len();
    Tensor::<1>::from_data(TensorData::new(values, [b]), device).reshape([b, 1, 1, 1])
}

/// A network F to precondition: (c_in * x ++ context, c_noise, conditioning) -> output.
pub trait Network {
    fn raw(&self, x_in: Tensor<4>, c_noise: Tensor<1>, cond: Tensor<2>) -> Tensor<4>;
}

impl Network for super::unet::UNet {
    fn raw(&self, x_in: Tensor<4>, c_noise: Tensor<1>, cond: Tensor<2>) -> Tensor<4> {
        self.forward(x_in, c_noise, cond)
    }
}

/// D(x; sigma) = c_skip x + c_out F(c_in x, c_noise), with `context` frames concatenated to the
/// network's input channels.
pub fn denoise<N: Network>(
    net: &N,
    noisy: Tensor<4>,
    sigmas: &[f32],
    context: Tensor<4>,
    cond: Tensor<2>,
) -> Tensor<4> {
    let device = noisy.device();
    let p: Vec<Precond> = sigmas.iter().map(|&s| precond(s)).collect();
    let c_in = column(p.iter().map(|p| p.c_in).collect(), &device);
    let c_skip = column(p.iter().map(|p| p.c_skip).collect(), &device);
    let c_out = column(p.iter().map(|p| p.c_out).collect(), &device);
    let b = sigmas.len();
    let c_noise = Tensor::<1>::from_data(
        TensorData::new(p.iter().map(|p| p.c_noise).collect(), [b]),
        &device,
    );
    let x_in = Tensor::cat(vec![noisy.clone() * c_in, context], 1);
    noisy * c_skip + net.raw(x_in, c_noise, cond) * c_out
}

/// The noise of one training batch: a log-normal level per example and a standard normal
/// draw per pixel. Drawn apart from the loss so that a batch split into parts (computed on
/// parallel threads) trains on exactly the noise the whole batch would.
pub struct TrainingNoise {
    pub sigmas: Vec<f32>,
    pub eps: Vec<f32>,
}

impl TrainingNoise {
    pub fn draw(rng: &mut Pcg64, dims: [usize; 4]) -> TrainingNoise {
        let sigmas = (0..dims[0])
            .map(|_| {
                (TRAIN_LOG_SIGMA_MEAN + TRAIN_LOG_SIGMA_STD * rng.sample::<f32, _>(StandardNormal))
                    .exp()
            })
            .collect();
        TrainingNoise {
            sigmas,
            eps: normal(rng, dims.iter().product()),
        }
    }

    /// Examples `lo..hi`.
    pub fn slice(&self, lo: usize, hi: usize) -> TrainingNoise {
        let per = self.eps.len() / self.sigmas.len().max(1);
        TrainingNoise {
            sigmas: self.sigmas[lo..hi].to_vec(),
            eps: self.eps[lo * per..hi * per].to_vec(),
        }
    }
}

/// The EDM training loss on clean `target` frames: MSE between F's output and the
/// preconditioned target, at the given noise.
pub fn loss<N: Network>(
    net: &N,
    target: Tensor<4>,
    context: Tensor<4>,
    cond: Tensor<2>,
    noise: TrainingNoise,
) -> Tensor<1> {
    let device = target.device();
    let dims = target.dims();
    let b = dims[0];
    let TrainingNoise { sigmas, eps } = noise;
    let p: Vec<Precond> = sigmas.iter().map(|&s| precond(s)).collect();
    let eps = Tensor::<4>::from_data(TensorData::new(eps, dims), &device);
    let noisy = target.clone() + eps * column(sigmas, &device);
    let c_in = column(p.iter().map(|p| p.c_in).collect(), &device);
    let c_skip = column(p.iter().map(|p| p.c_skip).collect(), &device);
    let c_out = column(p.iter().map(|p| p.c_out).collect(), &device);
    let c_noise = Tensor::<1>::from_data(
        TensorData::new(p.iter().map(|p| p.c_noise).collect(), [b]),
        &device,
    );
    let goal = (target - noisy.clone() * c_skip) / c_out;
    let x_in = Tensor::cat(vec![noisy * c_in, context], 1);
    let out = net.raw(x_in, c_noise, cond);
    (out - goal).powi_scalar(2).mean()
}

/// How to sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampler {
    pub steps: usize,
    pub heun: bool,
    pub sigma_min: f32,
    pub sigma_max: f32,
    pub rho: f32,
}

impl Default for Sampler {
    /// DIAMOND's imagination setting: 3 Euler steps, sigma in [0.002, 5], rho 7.
    fn default() -> Self {
        Sampler {
            steps: 3,
            heun: false,
            sigma_min: 2e-3,
            sigma_max: 5.0,
            rho: 7.0,
        }
    }
}

impl Sampler {
    /// Draws next frames [B, 3, H, W] given context and conditioning, starting from noise drawn
    /// from `rng`. Batches of at least `2 * MIN_PART` run as two halves on two threads (burn's
    /// CPU kernels keep about one core busy on a network this small); every frame's noise is
    /// drawn before the split, so the result depends on the batch alone.
    pub fn sample<N: Network + Sync>(
        &self,
        net: &N,
        shape: [usize; 4],
        context: Tensor<4>,
        cond: Tensor<2>,
        rng: &mut Pcg64,
    ) -> Tensor<4> {
        const MIN_PART: usize = 4;
        let device = context.device();
        let b = shape[0];
        let sigmas = karras_sigmas(self.steps, self.sigma_min, self.sigma_max, self.rho);
        let n: usize = shape.iter().product();
        let x = Tensor::<4>::from_data(TensorData::new(normal(rng, n), shape), &device) * sigmas[0];
        if b < 2 * MIN_PART {
            return self.denoise_from(net, x, &sigmas, context, cond);
        }
        let half = b / 2;
        let part = |lo: usize, len: usize| {
            self.denoise_from(
                net,
                x.clone().narrow(0, lo, len),
                &sigmas,
                context.clone().narrow(0, lo, len),
                cond.clone().narrow(0, lo, len),
            )
        };
        let (first, second) = std::thread::scope(|scope| {
            let second = scope.spawn(|| part(half, b - half));
            let first = part(0, half);
            (first, second.join().expect("a sampling thread panicked"))
        });
        Tensor::cat(vec![first, second], 0)
    }

    /// The sampler's steps from `x` at noise level `sigmas[0]` down the schedule.
    fn denoise_from<N: Network>(
        &self,
        net: &N,
        mut x: Tensor<4>,
        sigmas: &[f32],
        context: Tensor<4>,
        cond: Tensor<2>,
    ) -> Tensor<4> {
        let b = x.dims()[0];
        for i in 0..sigmas.len() - 1 {
            let (s, s_next) = (sigmas[i], sigmas[i + 1]);
            let denoised = denoise(net, x.clone(), &vec![s; b], context.clone(), cond.clone());
            let d = (x.clone() - denoised) / s;
            let euler = x.clone() + d.clone() * (s_next - s);
            x = if self.heun && s_next > 0.0 {
                let denoised2 = denoise(
                    net,
                    euler.clone(),
                    &vec![s_next; b],
                    context.clone(),
                    cond.clone(),
                );
                let d2 = (euler - denoised2) / s_next;
                x + (d + d2) * (0.5 * (s_next - s))
            } else {
                euler
            };
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preconditioning_follows_the_edm_formulas() {
        for sigma in [0.002f32, 0.1, 0.5, 1.0, 5.0, 80.0] {
            let p = precond(sigma);
            let sd = SIGMA_DATA;
            assert!((p.c_skip - sd * sd / (sigma * sigma + sd * sd)).abs() < 1e-6);
            assert!((p.c_out - sigma * sd / (sigma * sigma + sd * sd).sqrt()).abs() < 1e-5);
            assert!((p.c_in - 1.0 / (sigma * sigma + sd * sd).sqrt()).abs() < 1e-5);
            assert!((p.c_noise - sigma.ln() / 4.0).abs() < 1e-6);
            // c_skip^2 sd^2 + c_out^2 ... the effective target has unit variance:
            // c_skip^2 * sigma^2 + (1 - c_skip)^2 * sd^2 = c_out^2.
            let lhs = p.c_skip.powi(2) * sigma * sigma + (1.0 - p.c_skip).powi(2) * sd * sd;
            assert!((lhs - p.c_out.powi(2)).abs() < 1e-3 * p.c_out.powi(2).max(1e-6));
        }
        // At sigma = sigma_data the skip and output paths weigh equally.
        let p = precond(SIGMA_DATA);
        assert!((p.c_skip - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_karras_schedule_runs_from_max_to_min_then_zero() {
        let s = karras_sigmas(3, 0.002, 5.0, 7.0);
        assert_eq!(s.len(), 4);
        assert!((s[0] - 5.0).abs() < 1e-4 && (s[2] - 0.002).abs() < 1e-6 && s[3] == 0.0);
        assert!(s[0] > s[1] && s[1] > s[2]);
        assert_eq!(karras_sigmas(1, 0.002, 5.0, 7.0), vec![5.0, 0.0]);
    }
}
