//! Element-wise pieces shared by the kernels: an exponential without libm, the activations
//! and their derivatives, SiLU as an op of its own, and a switch to AVX2 registers.

use burn::tensor::TensorData;
use burn_flex::FlexTensor;
use rayon::prelude::*;

use super::Activation;

/// `e^x` without a libm call, branch-free so that loops of it vectorise: `x = n ln 2 + r`
/// with `|r| <= ln 2 / 2`, a degree-6 Taylor polynomial for `e^r` and `2^n` built from its
/// exponent bits: within 5e-7 of libm's relative to it on [-80, 80] (tested). Saturates below
/// -87 and above 88.
#[inline(always)]
pub(super) fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5 * 2^23: adding and subtracting it rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let bits = ((n as i32 + 127) as u32) << 23;
    p * f32::from_bits(bits)
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

#[inline(always)]
pub(super) fn act(kind: Activation, m: f32) -> f32 {
    match kind {
        Activation::Silu => m * sigmoid(m),
        Activation::HardSwish => m * (m + 3.0).clamp(0.0, 6.0) / 6.0,
    }
}

/// The activation's derivative at `m`.
#[inline(always)]
pub(super) fn act_grad(kind: Activation, m: f32) -> f32 {
    match kind {
        Activation::Silu => {
            let s = sigmoid(m);
            s * (1.0 + m * (1.0 - s))
        }
        Activation::HardSwish => {
            if m < -3.0 {
                0.0
            } else if m > 3.0 {
                1.0
            } else {
                (2.0 * m + 3.0) / 6.0
            }
        }
    }
}

/// Runs `body` inside a function compiled for AVX2 where the CPU has it, else directly. What
/// LLVM inlines into it uses the wider registers (the same operations with no FMA contraction,
/// so the same results); a closure it does not inline keeps the baseline (the profile found
/// `norm::backward`'s so, `benches/README.md`).
#[inline(always)]
pub(super) fn wide<R>(body: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2<R>(body: impl FnOnce() -> R) -> R {
            body()
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            return unsafe { avx2(body) };
        }
    }
    body()
}

/// Elements per parallel task of [`silu`].
const CHUNK: usize = 16 * 1024;

/// `x σ(x)`, element-wise.
pub(super) fn silu(x: &FlexTensor) -> FlexTensor {
    let x = values(x);
    let shape = x.layout().shape().to_vec();
    let xv = contiguous(&x);
    let mut y = vec![0f32; xv.len()];
    y.par_chunks_mut(CHUNK)
        .zip(xv.par_chunks(CHUNK))
        .for_each(|(y, x)| {
            wide(|| {
                for (y, x) in y.iter_mut().zip(x) {
                    *y = act(Activation::Silu, *x);
                }
            })
        });
    tensor(y, shape)
}

/// The gradient of [`silu`] at `x`, given the output's gradient `dy`.
pub(super) fn silu_backward(x: &FlexTensor, dy: &FlexTensor) -> FlexTensor {
    let (x, dy) = (values(x), values(dy));
    let shape = x.layout().shape().to_vec();
    let (xv, dyv) = (contiguous(&x), contiguous(&dy));
    let mut dx = vec![0f32; xv.len()];
    dx.par_chunks_mut(CHUNK)
        .zip(xv.par_chunks(CHUNK).zip(dyv.par_chunks(CHUNK)))
        .for_each(|(dx, (x, dy))| {
            wide(|| {
                for ((d, x), g) in dx.iter_mut().zip(x).zip(dy) {
                    *d = g * act_grad(Activation::Silu, *x);
                }
            })
        });
    tensor(dx, shape)
}

/// A tensor's values in row-major order (a copy only when it is not contiguous): read them
/// with [`contiguous`].
pub(super) fn values(t: &FlexTensor) -> FlexTensor {
    t.to_contiguous()
}

/// A row-major f32 tensor from its values.
pub(super) fn tensor(values: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// The values of a contiguous tensor.
pub(super) fn contiguous(t: &FlexTensor) -> &[f32] {
    let (start, end) = t
        .layout()
        .contiguous_offsets()
        .expect("a tensor made contiguous has contiguous offsets");
    &t.storage::<f32>()[start..end]
}
