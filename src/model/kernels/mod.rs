//! The world model's hot operations, written for the CPU backend through burn's
//! backend-extension mechanism: each op is a method of [`Kernels`], implemented for `flex`
//! (the kernels) and for `Autodiff<Flex>` (their backward passes). The functions the models
//! call ([`conv2d`], [`norm_act`], [`silu`]) use them on a `flex` build for f32 tensors and run
//! burn's own ops otherwise, so a cuda, wgpu or LibTorch build computes exactly what it did.
//!
//! Why: on `flex` a training step of the push world model spent more time around its
//! convolutions (a scalar im2col gather into an NHWC copy, a col2im scatter through a
//! transposed convolution, fresh zeroed buffers) than in their matrix products
//! (`benches/README.md` has the profile). Here a convolution's forward pass is a direct
//! register-tiled kernel over a padded copy of each image (or one matrix product per image
//! over a column matrix built by contiguous row copies), and its backward pass makes all
//! three gradients from one column matrix per image.
//!
//! Each op is checked against burn's reference op on random inputs, values and gradients
//! (`tests` below), and timed beside burn's and PyTorch's by `cargo bench --bench kernels`
//! (each op alone) and `cargo bench --bench world_model` (a training step, imagination).

mod conv;
mod direct;
mod norm;
mod pointwise;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension};
use burn::nn::conv::Conv2d;
use burn::nn::{GroupNorm, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::DType;
use burn::tensor::ops::ConvOptions;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

/// The ops this module provides, on `flex` and on `Autodiff<Flex>` (with their backward
/// passes). The functions below call them only on a `flex` build; any other backend runs
/// burn's ops, exactly as before.
#[backend_extension(Flex, Autodiff)]
pub trait Kernels: Backend {
    /// A 2-D convolution with a bias, `[B, Cin, H, W]` by `[Cout, Cin / groups, KH, KW]`
    /// plus `[Cout]`. (The extension macro passes no optional tensors; a convolution without
    /// a bias is burn's.)
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self>;

    /// Group norm with its affine `γ`, `β` (`[C]`), then a per-image scale and shift (`[B, C]`,
    /// adaptive group norm; zeros for none), then the activation:
    /// `act((x̂ γ + β) (1 + scale) + shift)`.
    #[allow(clippy::too_many_arguments)]
    fn kernel_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        scale: FloatTensor<Self>,
        shift: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
        activation: Activation,
    ) -> FloatTensor<Self>;

    /// `x σ(x)`, element-wise.
    fn kernel_silu(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl Kernels for Flex {
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        if !conv::handles(&x, &weight, &options) {
            return Self::conv2d(x, weight, Some(bias), options);
        }
        conv::forward(&x, &weight, &bias, &options)
    }

    fn kernel_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        scale: FloatTensor<Self>,
        shift: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
        activation: Activation,
    ) -> FloatTensor<Self> {
        norm::forward(
            &x,
            (&gamma, &beta),
            (&scale, &shift),
            groups,
            epsilon,
            activation,
        )
    }

    fn kernel_silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        pointwise::silu(&x)
    }
}

/// The gradients of a convolution with respect to its input, weight and bias.
fn conv2d_backward(
    x: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
    grad: FloatTensor<Flex>,
    options: ConvOptions<2>,
) -> (FloatTensor<Flex>, FloatTensor<Flex>, FloatTensor<Flex>) {
    if conv::handles(&x, &weight, &options) {
        return conv::backward(&x, &weight, &grad, &options);
    }
    use burn::backend::TensorMetadata;
    use burn::backend::ops::FloatTensorOps;
    let dx = Flex::conv2d_x_backward(x.clone(), weight.clone(), grad.clone(), options.clone());
    let dw = Flex::conv2d_weight_backward(x, weight, grad.clone(), options);
    let channels = grad.shape()[1];
    let db = Flex::float_sum_dims(grad, &[0, 2, 3]);
    (dx, dw, Flex::float_reshape(db, [channels].into()))
}

/// The backward step of [`Kernels::kernel_conv2d`] on `Autodiff<Flex>`.
#[derive(Debug)]
struct Conv2dBackward;

impl Backward<Flex, 3> for Conv2dBackward {
    type State = (NodeId, NodeId, ConvOptions<2>);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, weight, options) = ops.state;
        let x = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(x);
        let weight = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(weight);
        let (dx, dw, db) = conv2d_backward(x, weight, grad, options);
        for (node, grad) in [(node_x, dx), (node_weight, dw), (node_bias, db)] {
            if let Some(node) = node {
                grads.register::<Flex>(node.id, grad);
            }
        }
    }
}

/// The backward step of [`Kernels::kernel_norm_act`] on `Autodiff<Flex>`: the inputs are
/// kept, the statistics recomputed.
#[derive(Debug)]
struct NormActBackward;

impl Backward<Flex, 5> for NormActBackward {
    type State = ([NodeId; 5], usize, f64, Activation);

    fn backward(
        self,
        ops: Ops<Self::State, 5>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let grad = grads.consume::<Flex>(&ops.node);
        let ([x, gamma, beta, scale, shift], groups, epsilon, activation) = ops.state;
        let mut get = |id| checkpointer.retrieve_node_output::<FloatTensor<Flex>>(id);
        let (x, gamma, beta, scale, shift) =
            (get(x), get(gamma), get(beta), get(scale), get(shift));
        let (dx, dgamma, dbeta, ds, dt) = norm::backward(
            &x,
            (&gamma, &beta),
            (&scale, &shift),
            &grad,
            groups,
            epsilon,
            activation,
        );
        for (node, grad) in ops.parents.into_iter().zip([dx, dgamma, dbeta, ds, dt]) {
            if let Some(node) = node {
                grads.register::<Flex>(node.id, grad);
            }
        }
    }
}

/// The backward step of [`Kernels::kernel_silu`] on `Autodiff<Flex>`.
#[derive(Debug)]
struct SiluBackward;

impl Backward<Flex, 1> for SiluBackward {
    type State = NodeId;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let grad = grads.consume::<Flex>(&ops.node);
        let x = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(ops.state);
        let [node] = ops.parents;
        if let Some(node) = node {
            grads.register::<Flex>(node.id, pointwise::silu_backward(&x, &grad));
        }
    }
}

impl<C: CheckpointStrategy> Kernels for Autodiff<Flex, C> {
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        options: ConvOptions<2>,
    ) -> FloatTensor<Self> {
        let prep = Conv2dBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        let run = |x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>| {
            Flex::kernel_conv2d(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
                options.clone(),
            )
        };
        match prep {
            OpsKind::Tracked(mut prep) => {
                let state = (
                    prep.checkpoint(&x),
                    prep.checkpoint(&weight),
                    options.clone(),
                );
                prep.finish(state, run(x, weight, bias))
            }
            OpsKind::UnTracked(prep) => prep.finish(run(x, weight, bias)),
        }
    }

    fn kernel_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        scale: FloatTensor<Self>,
        shift: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
        activation: Activation,
    ) -> FloatTensor<Self> {
        let prep = NormActBackward
            .prepare::<C>([
                x.node(),
                gamma.node(),
                beta.node(),
                scale.node(),
                shift.node(),
            ])
            .compute_bound()
            .stateful();
        let inputs = [x, gamma, beta, scale, shift];
        let run = |[x, gamma, beta, scale, shift]: [FloatTensor<Self>; 5]| {
            Flex::kernel_norm_act(
                x.into_primitive(),
                gamma.into_primitive(),
                beta.into_primitive(),
                scale.into_primitive(),
                shift.into_primitive(),
                groups,
                epsilon,
                activation,
            )
        };
        match prep {
            OpsKind::Tracked(mut prep) => {
                let ids = inputs.each_ref().map(|t| prep.checkpoint(t));
                prep.finish((ids, groups, epsilon, activation), run(inputs))
            }
            OpsKind::UnTracked(prep) => prep.finish(run(inputs)),
        }
    }

    fn kernel_silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match SiluBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let state = prep.checkpoint(&x);
                prep.finish(state, Flex::kernel_silu(x.into_primitive()))
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::kernel_silu(x.into_primitive())),
        }
    }
}

/// Whether this build's models run on `flex`, the backend these kernels are for.
const ON_FLEX: bool = matches!(crate::build::BACKEND.as_bytes(), b"flex");

static BURN_OPS: AtomicBool = AtomicBool::new(false);

/// How a convolution's forward pass is computed on `flex`; every path gives the same bits
/// (tested), so only a benchmark chooses ([`conv_forward`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvForward {
    /// The direct kernel (`direct.rs`) where output rows are whole 4-wide vectors, on AVX2 +
    /// FMA, else [`ConvForward::Bands`]: the default.
    Direct,
    /// A column matrix built in bands of output rows, then a matrix product per band.
    Bands,
    /// The column matrix in one piece per image.
    OnePiece,
}

static CONV_FORWARD: AtomicU8 = AtomicU8::new(0);

/// Computes every convolution's forward pass by `path` from now on, process-wide, so that a
/// benchmark can time the paths side by side.
pub fn conv_forward(path: ConvForward) {
    CONV_FORWARD.store(path as u8, Ordering::Relaxed);
}

fn conv_forward_path() -> ConvForward {
    match CONV_FORWARD.load(Ordering::Relaxed) {
        1 => ConvForward::Bands,
        2 => ConvForward::OnePiece,
        _ => ConvForward::Direct,
    }
}

/// How a convolution's backward pass is computed on `flex` ([`conv_backward`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvBackward {
    /// Without the column matrix where the direct kernels take it (`direct.rs`, AVX2 + FMA):
    /// the weight gradient as a direct reduction over the padded input (output rows whole
    /// 8-wide vectors), and at stride 1 the input gradient as a direct convolution of the
    /// padded output gradient with the weights flipped; the rest as
    /// [`ConvBackward::Columns`]. The default.
    Direct,
    /// Both by the column matrix: the weight gradient `grad · colᵀ`, the input gradient
    /// `Wᵀ · grad` added back onto the image, each a matrix product. It sums the terms in
    /// another order, so its bits differ from the default's (by rounding: tested).
    Columns,
}

static CONV_BACKWARD: AtomicU8 = AtomicU8::new(0);

/// Computes every convolution's backward pass by `path` from now on, process-wide, so that
/// a benchmark can time the paths side by side. Nothing else calls it: the stages'
/// fingerprints assume the default.
pub fn conv_backward(path: ConvBackward) {
    CONV_BACKWARD.store(path as u8, Ordering::Relaxed);
}

fn conv_backward_path() -> ConvBackward {
    match CONV_BACKWARD.load(Ordering::Relaxed) {
        1 => ConvBackward::Columns,
        _ => ConvBackward::Direct,
    }
}

/// Runs burn's own ops instead of this module's, process-wide, so that a benchmark can time
/// both side by side in one run. Nothing else calls it: the stages' fingerprints assume this
/// module's kernels.
pub fn use_burn_ops(on: bool) {
    BURN_OPS.store(on, Ordering::Relaxed);
}

/// `conv.forward(x)` through [`Kernels::kernel_conv2d`]: the same padding, stride, dilation
/// and groups, so the same result up to rounding. A convolution without a bias, or with
/// `Same` padding, is burn's.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if !ON_FLEX || BURN_OPS.load(Ordering::Relaxed) {
        return conv.forward(x);
    }
    let padding = match conv.padding {
        PaddingConfig2d::Valid => [(0, 0), (0, 0)],
        PaddingConfig2d::Explicit(top, left, bottom, right) => [(top, bottom), (left, right)],
        PaddingConfig2d::Same => return conv.forward(x),
    };
    let Some(bias) = &conv.bias else {
        return conv.forward(x);
    };
    let options = ConvOptions::new_with_padding(conv.stride, padding, conv.dilation, conv.groups);
    let out = <Dispatch as Kernels>::kernel_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
        options,
    );
    Tensor::from_dispatch(out)
}

/// `activation(norm.forward(x) * (1 + scale) + shift)` in one op; `scale_shift` is
/// adaptive group norm's per-image `[B, C]` pair, `None` for a plain group norm.
pub fn norm_act(
    norm: &GroupNorm,
    x: Tensor<4>,
    scale_shift: Option<(Tensor<2>, Tensor<2>)>,
    activation: Activation,
) -> Tensor<4> {
    let [b, c, _, _] = x.dims();
    let (Some(gamma), Some(beta)) = (&norm.gamma, &norm.beta) else {
        return reference_norm_act(norm, x, scale_shift, activation);
    };
    if !ON_FLEX
        || BURN_OPS.load(Ordering::Relaxed)
        || x.dtype() != DType::F32
        || !norm::handles_shape(&x.dims(), norm.num_groups)
    {
        return reference_norm_act(norm, x, scale_shift, activation);
    }
    let device = x.device();
    let (scale, shift) = scale_shift.unwrap_or_else(|| {
        (
            Tensor::zeros([b, c], &device),
            Tensor::zeros([b, c], &device),
        )
    });
    let out = <Dispatch as Kernels>::kernel_norm_act(
        x.into_dispatch(),
        gamma.val().into_dispatch(),
        beta.val().into_dispatch(),
        scale.into_dispatch(),
        shift.into_dispatch(),
        norm.num_groups,
        norm.epsilon,
        activation,
    );
    Tensor::from_dispatch(out)
}

/// The U-Net's nonlinearity. SiLU is the published choice; hard-swish (x * relu6(x + 3) / 6,
/// MobileNetV3's piecewise-linear SiLU) needs no exponential; since `model::kernels` computes
/// SiLU's with a vectorised polynomial, the two cost about the same on `flex` (`cargo bench
/// --bench world_model` reports both).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    #[default]
    Silu,
    HardSwish,
}

impl Activation {
    pub fn is_silu(&self) -> bool {
        *self == Activation::Silu
    }

    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Silu => burn::tensor::activation::silu(x),
            Activation::HardSwish => burn::tensor::activation::hard_swish(x),
        }
    }
}

/// `x σ(x)` (burn's `silu`), in one pass each way.
pub fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !ON_FLEX || BURN_OPS.load(Ordering::Relaxed) || x.dtype() != DType::F32 {
        return burn::tensor::activation::silu(x);
    }
    Tensor::from_dispatch(<Dispatch as Kernels>::kernel_silu(x.into_dispatch()))
}

/// [`norm_act`] in burn's ops.
fn reference_norm_act(
    norm: &GroupNorm,
    x: Tensor<4>,
    scale_shift: Option<(Tensor<2>, Tensor<2>)>,
    activation: Activation,
) -> Tensor<4> {
    let [b, c, _, _] = x.dims();
    let h = norm.forward(x);
    let h = match scale_shift {
        Some((scale, shift)) => {
            h * (scale.reshape([b, c, 1, 1]) + 1.0) + shift.reshape([b, c, 1, 1])
        }
        None => h,
    };
    activation.apply(h)
}

#[cfg(test)]
mod tests;
