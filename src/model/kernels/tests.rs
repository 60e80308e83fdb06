//! Each kernel against burn's reference op on random inputs: values, and the gradients of a
//! random linear function of the output with respect to every input.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;

/// Largest |a - b| over max(1, |b|) across two tensors of the same shape.
fn relative_error<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let a = a.into_data().try_to_vec::<f32>().expect("f32 values");
    let b = b.into_data().try_to_vec::<f32>().expect("f32 values");
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f32::max)
}

struct Case {
    batch: usize,
    cin: usize,
    cout: usize,
    size: [usize; 2],
    kernel: usize,
    stride: usize,
    padding: usize,
    bias: bool,
}

fn check(case: Case) {
    // The device's generator is shared: hold the model lock, so that a test that seeds it
    // (`equal_weights_save_to_equal_bytes`) sees no draw of ours in between.
    let _exclusive = crate::model::exclusive();
    let device = crate::model::default_device().autodiff();
    let conv = Conv2dConfig::new([case.cin, case.cout], [case.kernel, case.kernel])
        .with_stride([case.stride, case.stride])
        .with_padding(PaddingConfig2d::Explicit(
            case.padding,
            case.padding,
            case.padding,
            case.padding,
        ))
        .with_bias(case.bias)
        .init(&device);
    let [h, w] = case.size;
    let x = Tensor::<4>::random(
        [case.batch, case.cin, h, w],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let reference = conv.forward(x.clone());
    let ours = super::conv2d(&conv, x.clone());
    let forward = relative_error(ours.clone(), reference.clone());
    assert!(forward < 1e-4, "forward differs by {forward}");

    let weights = Tensor::<4>::random(reference.dims(), Distribution::Normal(0.0, 1.0), &device);
    let x_ref = x.clone().require_grad();
    let x_ours = x.require_grad();
    let g_ref = (conv.forward(x_ref.clone()) * weights.clone())
        .sum()
        .backward();
    let g_ours = (super::conv2d(&conv, x_ours.clone()) * weights)
        .sum()
        .backward();
    let dx = relative_error(
        x_ours.grad(&g_ours).expect("x grad"),
        x_ref.grad(&g_ref).expect("x grad"),
    );
    assert!(dx < 1e-4, "input gradient differs by {dx}");
    let dw = relative_error(
        conv.weight.grad(&g_ours).expect("weight grad"),
        conv.weight.grad(&g_ref).expect("weight grad"),
    );
    assert!(dw < 1e-4, "weight gradient differs by {dw}");
    if let Some(bias) = &conv.bias {
        let db = relative_error(
            bias.grad(&g_ours).expect("bias grad"),
            bias.grad(&g_ref).expect("bias grad"),
        );
        assert!(db < 1e-4, "bias gradient differs by {db}");
    }
}

#[test]
fn a_3x3_convolution_matches_burns() {
    check(Case {
        batch: 3,
        cin: 5,
        cout: 8,
        size: [9, 7],
        kernel: 3,
        stride: 1,
        padding: 1,
        bias: true,
    });
}

#[test]
fn a_strided_convolution_matches_burns() {
    check(Case {
        batch: 2,
        cin: 8,
        cout: 8,
        size: [8, 11],
        kernel: 3,
        stride: 2,
        padding: 1,
        bias: true,
    });
}

#[test]
fn a_1x1_convolution_without_padding_matches_burns() {
    check(Case {
        batch: 2,
        cin: 6,
        cout: 4,
        size: [5, 5],
        kernel: 1,
        stride: 1,
        padding: 0,
        bias: true,
    });
}

#[test]
fn a_wide_padding_larger_than_the_kernel_reach_matches_burns() {
    check(Case {
        batch: 1,
        cin: 2,
        cout: 3,
        size: [4, 3],
        kernel: 3,
        stride: 1,
        padding: 2,
        bias: true,
    });
}

#[test]
fn convolutions_the_direct_kernel_takes_match_burns() {
    // Output rows of 16, 8 and 4 (the direct forward pass, `direct.rs`, in 8- and 4-wide
    // vectors) at strides 1, 2 and 3, an odd input width at stride 2 (the last column in the
    // even phase), 7 channels out (no tile divides them).
    for (size, kernel, stride, padding) in [
        ([6, 16], 3, 1, 1),
        ([10, 15], 3, 2, 1),
        ([7, 46], 5, 3, 2),
        ([8, 8], 3, 2, 1),
    ] {
        check(Case {
            batch: 2,
            cin: 3,
            cout: 7,
            size,
            kernel,
            stride,
            padding,
            bias: true,
        });
    }
}

#[test]
fn a_same_size_5x5_convolution_on_a_small_image_matches_burns() {
    // Output rows as long as input rows, taps reaching past both edges of a 3-row image.
    check(Case {
        batch: 2,
        cin: 2,
        cout: 3,
        size: [3, 4],
        kernel: 5,
        stride: 1,
        padding: 2,
        bias: true,
    });
}

fn check_norm(activation: super::Activation, adaptive: bool) {
    // The device's generator is shared: hold the model lock, so that a test that seeds it
    // (`equal_weights_save_to_equal_bytes`) sees no draw of ours in between.
    let _exclusive = crate::model::exclusive();
    use burn::nn::GroupNormConfig;
    let device = crate::model::default_device().autodiff();
    let (b, c, h, w) = (3, 16, 5, 7);
    let mut norm: burn::nn::GroupNorm = GroupNormConfig::new(8, c).init(&device);
    // Away from γ = 1, β = 0, so that their gradients are tested where they matter.
    let random = |mean| {
        burn::module::Param::from_tensor(Tensor::<1>::random(
            [c],
            Distribution::Normal(mean, 0.3),
            &device,
        ))
    };
    norm.gamma = Some(random(1.0));
    norm.beta = Some(random(0.0));
    let x = Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.5, 2.0), &device);
    let st = adaptive.then(|| {
        (
            Tensor::<2>::random([b, c], Distribution::Normal(0.0, 0.5), &device).require_grad(),
            Tensor::<2>::random([b, c], Distribution::Normal(0.0, 0.5), &device).require_grad(),
        )
    });
    let reference = super::reference_norm_act(&norm, x.clone(), st.clone(), activation);
    let ours = super::norm_act(&norm, x.clone(), st.clone(), activation);
    let forward = relative_error(ours, reference.clone());
    assert!(forward < 1e-4, "forward differs by {forward}");

    let weights = Tensor::<4>::random(reference.dims(), Distribution::Normal(0.0, 1.0), &device);
    let x_ref = x.clone().require_grad();
    let x_ours = x.require_grad();
    let g_ref = (super::reference_norm_act(&norm, x_ref.clone(), st.clone(), activation)
        * weights.clone())
    .sum()
    .backward();
    let g_ours = (super::norm_act(&norm, x_ours.clone(), st.clone(), activation) * weights)
        .sum()
        .backward();
    let pairs = [
        ("input", x_ours.grad(&g_ours), x_ref.grad(&g_ref)),
        (
            "gamma",
            norm.gamma
                .as_ref()
                .and_then(|p| p.grad(&g_ours))
                .map(|t| t.reshape([1, 1, 1, c])),
            norm.gamma
                .as_ref()
                .and_then(|p| p.grad(&g_ref))
                .map(|t| t.reshape([1, 1, 1, c])),
        ),
        (
            "beta",
            norm.beta
                .as_ref()
                .and_then(|p| p.grad(&g_ours))
                .map(|t| t.reshape([1, 1, 1, c])),
            norm.beta
                .as_ref()
                .and_then(|p| p.grad(&g_ref))
                .map(|t| t.reshape([1, 1, 1, c])),
        ),
    ];
    for (name, ours, reference) in pairs {
        let error = relative_error(
            ours.unwrap_or_else(|| panic!("{name} grad")),
            reference.unwrap_or_else(|| panic!("{name} grad")),
        );
        assert!(error < 1e-4, "{name} gradient differs by {error}");
    }
    if let Some((scale, shift)) = st {
        for (name, t) in [("scale", scale), ("shift", shift)] {
            let error = relative_error(
                t.grad(&g_ours).expect("grad").reshape([1, 1, b, c]),
                t.grad(&g_ref).expect("grad").reshape([1, 1, b, c]),
            );
            assert!(error < 1e-4, "{name} gradient differs by {error}");
        }
    }
}

#[test]
fn group_norm_with_silu_matches_burns() {
    check_norm(super::Activation::Silu, false);
}

#[test]
fn adaptive_group_norm_with_silu_matches_burns() {
    check_norm(super::Activation::Silu, true);
}

#[test]
fn adaptive_group_norm_with_hard_swish_matches_burns() {
    check_norm(super::Activation::HardSwish, true);
}

#[test]
fn the_polynomial_exponential_is_close_to_libms() {
    let mut worst = 0f32;
    for i in -8000..=8000 {
        let x = i as f32 / 100.0;
        let (ours, libm) = (super::pointwise::exp(x), x.exp());
        worst = worst.max((ours - libm).abs() / libm);
    }
    assert!(worst < 5e-7, "relative error {worst}");
}

#[test]
fn silu_matches_burns() {
    // The device's generator is shared: hold the model lock, so that a test that seeds it
    // (`equal_weights_save_to_equal_bytes`) sees no draw of ours in between.
    let _exclusive = crate::model::exclusive();
    let device = crate::model::default_device().autodiff();
    let x = Tensor::<3>::random([3, 7, 1001], Distribution::Normal(0.0, 4.0), &device);
    let weights = Tensor::<3>::random([3, 7, 1001], Distribution::Normal(0.0, 1.0), &device);
    let forward = relative_error(
        super::silu(x.clone()),
        burn::tensor::activation::silu(x.clone()),
    );
    assert!(forward < 1e-5, "forward differs by {forward}");
    let (x_ours, x_ref) = (x.clone().require_grad(), x.require_grad());
    let g_ours = (super::silu(x_ours.clone()) * weights.clone())
        .sum()
        .backward();
    let g_ref = (burn::tensor::activation::silu(x_ref.clone()) * weights)
        .sum()
        .backward();
    let dx = relative_error(
        x_ours.grad(&g_ours).expect("grad"),
        x_ref.grad(&g_ref).expect("grad"),
    );
    assert!(dx < 1e-5, "gradient differs by {dx}");
}

/// Pseudo-random values in [-1, 1) from a fixed seed (no draw from the device's generator).
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut state = seed;
    (0..len)
        .map(|_| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 40) as f32 / (1u64 << 23) as f32) - 1.0
        })
        .collect()
}

/// Whether two runs of values are the same bits, as many and in order.
fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.iter()
        .map(|v| v.to_bits())
        .eq(b.iter().map(|v| v.to_bits()))
}

#[test]
fn the_convolution_gives_the_same_bits_whatever_its_path() {
    use burn::tensor::ops::ConvOptions;
    // The U-Net's shapes: 3x3 convolutions at stride 1 and 2 over 16, 32 and 64 channels
    // (64 * 9 = 576 values per column: the matrix product splits its sum in two), a 1x1,
    // the policy's strided encoder, and odd ones: a channel count no tile divides, rows of 8
    // and 24, a 5x5 kernel, stride 3, padding on one side only or wider than the kernel.
    for (cin, cout, (h, w), kernel, stride, [top, left, bottom, right]) in [
        (16, 32, (32, 32), 3, 1, [1; 4]),
        (32, 32, (16, 16), 3, 2, [1; 4]),
        (64, 32, (16, 16), 3, 1, [1; 4]),
        (16, 32, (32, 32), 1, 1, [0; 4]),
        (17, 13, (8, 8), 3, 1, [1; 4]),
        (5, 7, (6, 24), 5, 1, [2; 4]),
        (3, 11, (10, 9), 3, 1, [0, 0, 1, 1]),
        (70, 5, (4, 16), 3, 1, [1; 4]),
        (3, 16, (32, 32), 3, 2, [1; 4]),
        (16, 32, (16, 16), 3, 2, [1; 4]),
        (4, 6, (20, 46), 5, 3, [2; 4]),
        (2, 3, (9, 16), 3, 1, [4, 4, 4, 4]),
        (32, 32, (8, 8), 3, 2, [1; 4]),
        (7, 9, (12, 12), 3, 1, [1; 4]),
    ] {
        let x = super::pointwise::tensor(values(2 * cin * h * w, 1), vec![2, cin, h, w]);
        let weights = super::pointwise::tensor(
            values(cout * cin * kernel * kernel, 2),
            vec![cout, cin, kernel, kernel],
        );
        let b = super::pointwise::tensor(values(cout, 3), vec![cout]);
        let mut options = ConvOptions::new([stride, stride], [top, left], [1, 1], 1);
        options.padding = [(top, bottom), (left, right)];
        let whole = super::conv::forward_in_bands(&x, &weights, &b, &options, Some(usize::MAX));
        let whole = super::pointwise::contiguous(&whole).to_vec();
        let same = |other: &[f32]| same_bits(&whole, other);
        let case = format!(
            "{cin} -> {cout} channels, {h}x{w}, kernel {kernel}, stride {stride}, \
             padding {top} {left} {bottom} {right}"
        );
        for band in [1, 3, 7] {
            let banded = super::conv::forward_in_bands(&x, &weights, &b, &options, Some(band));
            assert!(
                same(super::pointwise::contiguous(&banded)),
                "{case}: bands of {band} rows differ from one band"
            );
        }
        if let Some(direct) = super::conv::forward_direct(&x, &weights, &b, &options) {
            assert!(
                same(super::pointwise::contiguous(&direct)),
                "{case}: the direct kernel differs from the column matrix's product"
            );
        } else {
            let ow = (w + left + right - kernel) / stride + 1;
            #[cfg(target_arch = "x86_64")]
            assert!(
                ow % 4 != 0 || !std::arch::is_x86_feature_detected!("fma"),
                "{case}: the direct kernel should take this convolution"
            );
            let _ = ow;
        }
    }
}

#[test]
fn the_direct_gradients_are_the_column_matrixs_within_rounding() {
    use super::ConvBackward;
    use burn::tensor::ops::ConvOptions;
    // The U-Net's stride-1 shapes, a 1x1, a 5x5, padding on one side only; then shapes the
    // direct input gradient leaves to the column matrix (an input width no 4-wide vector
    // divides, padding wider than the kernel reaches, stride 2) and ones the direct weight
    // gradient leaves to it (output rows no 8-wide vector divides).
    for (cin, cout, (h, w), kernel, stride, [top, left, bottom, right], direct) in [
        (16, 32, (32, 32), 3, 1, [1; 4], (true, true)),
        (64, 32, (16, 16), 3, 1, [1; 4], (true, true)),
        (32, 16, (32, 32), 1, 1, [0; 4], (true, true)),
        (5, 7, (6, 24), 5, 1, [2; 4], (true, true)),
        (3, 8, (8, 12), 3, 1, [0, 1, 2, 1], (false, true)),
        (3, 11, (10, 9), 3, 1, [0, 0, 1, 1], (true, false)),
        (2, 3, (9, 16), 3, 1, [4; 4], (false, false)),
        (16, 32, (16, 16), 3, 2, [1; 4], (true, false)),
        (6, 5, (17, 33), 3, 2, [1; 4], (false, false)),
        (8, 13, (16, 32), 4, 2, [1; 4], (true, false)),
    ] {
        let x = super::pointwise::tensor(values(2 * cin * h * w, 1), vec![2, cin, h, w]);
        let weights = super::pointwise::tensor(
            values(cout * cin * kernel * kernel, 2),
            vec![cout, cin, kernel, kernel],
        );
        let mut options = ConvOptions::new([stride, stride], [top, left], [1, 1], 1);
        options.padding = [(top, bottom), (left, right)];
        let oh = (h + top + bottom - kernel) / stride + 1;
        let ow = (w + left + right - kernel) / stride + 1;
        let grad = super::pointwise::tensor(values(2 * cout * oh * ow, 3), vec![2, cout, oh, ow]);
        let case = format!(
            "{cin} -> {cout} channels, {h}x{w}, kernel {kernel}, stride {stride}, \
             padding {top} {left} {bottom} {right}"
        );
        let by = |path| {
            let (dx, dw, db) = super::conv::backward_by(&x, &weights, &grad, &options, path);
            [dx, dw, db].map(|t| super::pointwise::contiguous(&t).to_vec())
        };
        let [dx_columns, dw_columns, db_columns] = by(ConvBackward::Columns);
        let [dx_direct, dw_direct, db_direct] = by(ConvBackward::Direct);
        assert!(
            same_bits(&db_columns, &db_direct),
            "{case}: the bias gradient does not depend on the path"
        );
        // Relative to the sum's scale: a weight gradient sums 2 * OH * OW products.
        let error = |a: &[f32], b: &[f32]| {
            let scale = a.iter().map(|v| v.abs()).fold(1.0, f32::max);
            a.iter()
                .zip(b)
                .map(|(a, b)| (a - b).abs() / scale)
                .fold(0.0, f32::max)
        };
        for (what, a, b) in [
            ("input", &dx_columns, &dx_direct),
            ("weight", &dw_columns, &dw_direct),
        ] {
            let error = error(a, b);
            assert!(
                error < 1e-5,
                "{case}: the {what} gradients differ by {error}"
            );
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("fma") {
            assert_eq!(
                super::conv::direct_gradients(&x, &weights, &options),
                direct,
                "{case}: which gradients the direct kernels take (weight, input)"
            );
        }
    }
}
