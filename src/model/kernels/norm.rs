//! Group norm, its affine, adaptive group norm's per-image scale and shift, and the
//! activation, as one pass on `flex` tensors (f32, `[B, C, H, W]`):
//! `y = act((x̂ γ + β) (1 + s) + t)` with `x̂` the input normalised over each group of
//! channels. Three reads of the input forward (mean, variance, output) where burn's ops make
//! a dozen passes and keep their intermediates for the backward pass; the backward pass
//! recomputes the statistics from the input. Images run in parallel; per-image γ and β
//! gradients are summed in image order. Sums run over 8 fixed lanes, so they vectorise and
//! their rounding does not depend on the CPU.

use burn_flex::FlexTensor;
use rayon::prelude::*;

use super::Activation;
use super::pointwise::{act, act_grad, contiguous, tensor, values, wide};

/// Whether [`forward`] and [`backward`] take a `[B, C, H, W]` input in `groups` groups
/// (else burn's ops do); [`super::norm_act`] sends only f32 tensors.
pub(super) fn handles_shape(shape: &[usize; 4], groups: usize) -> bool {
    groups > 0 && shape[1].is_multiple_of(groups) && shape[2] * shape[3] > 0
}

const LANES: usize = 8;

/// `Σ f(a[i])` over 8 lanes, then the lanes in order.
#[inline(always)]
fn lane_sum(a: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = a.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (l, v) in acc.iter_mut().zip(chunk) {
            *l += f(*v);
        }
    }
    let mut total = acc.iter().sum::<f32>();
    for v in rest {
        total += f(*v);
    }
    total
}

/// `Σ f(a[i], b[i])` over 8 lanes, then the lanes in order.
#[inline(always)]
fn lane_sum2(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for ((l, u), v) in acc.iter_mut().zip(x).zip(y) {
            *l += f(*u, *v);
        }
    }
    let mut total = acc.iter().sum::<f32>();
    for (u, v) in ra.iter().zip(rb) {
        total += f(*u, *v);
    }
    total
}

/// The sizes of one call.
#[derive(Clone, Copy)]
struct Geometry {
    batch: usize,
    channels: usize,
    groups: usize,
    /// Pixels per channel.
    hw: usize,
    epsilon: f32,
    activation: Activation,
}

impl Geometry {
    fn per_group(&self) -> usize {
        self.channels / self.groups
    }

    fn image(&self) -> usize {
        self.channels * self.hw
    }
}

/// Mean and reciprocal standard deviation of one group's values.
#[inline(always)]
fn stats(block: &[f32], epsilon: f32) -> (f32, f32) {
    let count = block.len() as f32;
    let mean = lane_sum(block, |v| v) / count;
    let var = lane_sum(block, |v| (v - mean) * (v - mean)) / count;
    (mean, 1.0 / (var + epsilon).sqrt())
}

/// Per image: `x`, `s`, `t` of that image, `y` to fill.
#[inline(always)]
fn forward_image(
    g: &Geometry,
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    st: (&[f32], &[f32]),
    y: &mut [f32],
) {
    let cpg = g.per_group();
    for group in 0..g.groups {
        let span = group * cpg * g.hw..(group + 1) * cpg * g.hw;
        let (mean, rstd) = stats(&x[span.clone()], g.epsilon);
        for c in group * cpg..(group + 1) * cpg {
            let k = 1.0 + st.0[c];
            let a = gamma[c] * rstd * k;
            let b = (beta[c] - gamma[c] * mean * rstd) * k + st.1[c];
            let plane = c * g.hw..(c + 1) * g.hw;
            for (out, v) in y[plane.clone()].iter_mut().zip(&x[plane]) {
                *out = act(g.activation, v * a + b);
            }
        }
    }
}

/// Per image: fills `dx`, and this image's rows of the γ, β, s and t gradients.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
#[inline(always)]
fn backward_image(
    g: &Geometry,
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    st: (&[f32], &[f32]),
    dy: &[f32],
    dx: &mut [f32],
    grads: (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
) {
    let (dgamma, dbeta, ds, dt) = grads;
    let cpg = g.per_group();
    let count = (cpg * g.hw) as f32;
    for group in 0..g.groups {
        let span = group * cpg * g.hw..(group + 1) * cpg * g.hw;
        let (mean, rstd) = stats(&x[span.clone()], g.epsilon);
        // dm into dx; per channel Σ dm and Σ dm x̂; over the group Σ dx̂ and Σ dx̂ x̂.
        let (mut s1, mut s2) = (0f32, 0f32);
        for c in group * cpg..(group + 1) * cpg {
            let k = 1.0 + st.0[c];
            let a = gamma[c] * rstd * k;
            let b = (beta[c] - gamma[c] * mean * rstd) * k + st.1[c];
            let plane = c * g.hw..(c + 1) * g.hw;
            for ((d, v), gy) in dx[plane.clone()]
                .iter_mut()
                .zip(&x[plane.clone()])
                .zip(&dy[plane.clone()])
            {
                *d = gy * act_grad(g.activation, v * a + b);
            }
            let sum_dm = lane_sum(&dx[plane.clone()], |d| d);
            let sum_dm_xhat =
                lane_sum2(&dx[plane.clone()], &x[plane], |d, v| d * (v - mean) * rstd);
            dt[c] = sum_dm;
            ds[c] = gamma[c] * sum_dm_xhat + beta[c] * sum_dm;
            dbeta[c] = k * sum_dm;
            dgamma[c] = k * sum_dm_xhat;
            s1 += k * gamma[c] * sum_dm;
            s2 += k * gamma[c] * sum_dm_xhat;
        }
        let (m1, m2) = (s1 / count, s2 / count);
        for c in group * cpg..(group + 1) * cpg {
            let scale = (1.0 + st.0[c]) * gamma[c];
            let plane = c * g.hw..(c + 1) * g.hw;
            for (d, v) in dx[plane.clone()].iter_mut().zip(&x[plane]) {
                let xhat = (v - mean) * rstd;
                *d = rstd * (*d * scale - m1 - xhat * m2);
            }
        }
    }
}

/// [`backward_image`] compiled for AVX2 where the CPU has it (the same operations, so the
/// same results). Not through [`wide`]: its closure was too large for LLVM to inline into the
/// AVX2 wrapper, so the loops ran at baseline width (the profile in `benches/README.md`).
#[allow(clippy::too_many_arguments)]
fn backward_image_wide(
    g: &Geometry,
    x: &[f32],
    (gamma, beta): (&[f32], &[f32]),
    st: (&[f32], &[f32]),
    dy: &[f32],
    dx: &mut [f32],
    grads: (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        fn avx2(
            g: &Geometry,
            x: &[f32],
            gamma: &[f32],
            beta: &[f32],
            st: (&[f32], &[f32]),
            dy: &[f32],
            dx: &mut [f32],
            grads: (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
        ) {
            backward_image(g, x, gamma, beta, st, dy, dx, grads)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            return unsafe { avx2(g, x, gamma, beta, st, dy, dx, grads) };
        }
    }
    backward_image(g, x, gamma, beta, st, dy, dx, grads)
}

#[allow(clippy::too_many_arguments)]
fn geometry(x: &FlexTensor, groups: usize, epsilon: f64, activation: Activation) -> Geometry {
    let shape = x.layout().shape();
    Geometry {
        batch: shape[0],
        channels: shape[1],
        groups,
        hw: shape[2] * shape[3],
        epsilon: epsilon as f32,
        activation,
    }
}

/// `act((x̂ γ + β) (1 + s) + t)`; `s`, `t` are `[B, C]`, `γ`, `β` `[C]`.
pub(super) fn forward(
    x: &FlexTensor,
    (gamma, beta): (&FlexTensor, &FlexTensor),
    (scale, shift): (&FlexTensor, &FlexTensor),
    groups: usize,
    epsilon: f64,
    activation: Activation,
) -> FlexTensor {
    let g = geometry(x, groups, epsilon, activation);
    let shape = x.layout().shape().to_vec();
    let (x, gamma, beta, scale, shift) = (
        values(x),
        values(gamma),
        values(beta),
        values(scale),
        values(shift),
    );
    let (xv, gv, bv, sv, tv) = (
        contiguous(&x),
        contiguous(&gamma),
        contiguous(&beta),
        contiguous(&scale),
        contiguous(&shift),
    );
    let mut y = vec![0f32; g.batch * g.image()];
    y.par_chunks_mut(g.image()).enumerate().for_each(|(b, y)| {
        let c = g.channels;
        let st = (&sv[b * c..][..c], &tv[b * c..][..c]);
        let x = &xv[b * g.image()..][..g.image()];
        wide(|| forward_image(&g, x, gv, bv, st, y));
    });
    tensor(y, shape)
}

/// The gradients of [`forward`] with respect to `x`, `γ`, `β`, `s` and `t`, given the
/// output's gradient `dy`.
#[allow(clippy::type_complexity)]
pub(super) fn backward(
    x: &FlexTensor,
    (gamma, beta): (&FlexTensor, &FlexTensor),
    (scale, shift): (&FlexTensor, &FlexTensor),
    dy: &FlexTensor,
    groups: usize,
    epsilon: f64,
    activation: Activation,
) -> (FlexTensor, FlexTensor, FlexTensor, FlexTensor, FlexTensor) {
    let g = geometry(x, groups, epsilon, activation);
    let shape = x.layout().shape().to_vec();
    let (x, gamma, beta, scale, shift, dy) = (
        values(x),
        values(gamma),
        values(beta),
        values(scale),
        values(shift),
        values(dy),
    );
    let (xv, gv, bv, sv, tv, dyv) = (
        contiguous(&x),
        contiguous(&gamma),
        contiguous(&beta),
        contiguous(&scale),
        contiguous(&shift),
        contiguous(&dy),
    );
    let c = g.channels;
    let mut dx = vec![0f32; g.batch * g.image()];
    let mut dgammas = vec![0f32; g.batch * c];
    let mut dbetas = vec![0f32; g.batch * c];
    let mut ds = vec![0f32; g.batch * c];
    let mut dt = vec![0f32; g.batch * c];
    dx.par_chunks_mut(g.image())
        .zip(dgammas.par_chunks_mut(c))
        .zip(dbetas.par_chunks_mut(c))
        .zip(ds.par_chunks_mut(c))
        .zip(dt.par_chunks_mut(c))
        .enumerate()
        .for_each(|(b, ((((dx, dgamma), dbeta), ds), dt))| {
            let st = (&sv[b * c..][..c], &tv[b * c..][..c]);
            let x = &xv[b * g.image()..][..g.image()];
            let dy = &dyv[b * g.image()..][..g.image()];
            backward_image_wide(&g, x, (gv, bv), st, dy, dx, (dgamma, dbeta, ds, dt));
        });
    let sum_rows = |rows: &[f32]| {
        let mut total = vec![0f32; c];
        for row in rows.chunks(c) {
            for (t, v) in total.iter_mut().zip(row) {
                *t += v;
            }
        }
        total
    };
    let (dgamma, dbeta) = (sum_rows(&dgammas), sum_rows(&dbetas));
    (
        tensor(dx, shape),
        tensor(dgamma, vec![c]),
        tensor(dbeta, vec![c]),
        tensor(ds, vec![g.batch, c]),
        tensor(dt, vec![g.batch, c]),
    )
}
