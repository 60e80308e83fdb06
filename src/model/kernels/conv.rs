//! 2-D convolution on `flex` tensors (f32, NCHW, one group, no dilation): per image, a column
//! matrix `[Cin * KH * KW, OH * OW]` built by contiguous row copies of the input planes (a
//! stride-1 kernel row is the input row shifted, its edges zero), then one matrix product.
//! The backward pass rebuilds the same column matrix per image for the weight gradient and
//! scatters `Wᵀ · grad` back by the same row mapping for the input gradient. Images run in
//! parallel; per-image weight gradients are summed in image order, so results do not depend on
//! how rayon splits the work.

use burn::tensor::DType;
use burn::tensor::ops::ConvOptions;
use burn_flex::FlexTensor;
use rayon::prelude::*;

use super::pointwise::{contiguous, tensor, values};

/// Whether [`forward`] and [`backward`] take this convolution (else burn's op does).
pub(super) fn handles(x: &FlexTensor, weight: &FlexTensor, options: &ConvOptions<2>) -> bool {
    let (xs, ws) = (x.layout().shape(), weight.layout().shape());
    x.dtype() == DType::F32
        && weight.dtype() == DType::F32
        && xs.num_dims() == 4
        && ws.num_dims() == 4
        && options.groups == 1
        && options.dilation == [1, 1]
        && xs[1] == ws[1]
        && xs[2] + options.padding[0].0 + options.padding[0].1 >= ws[2]
        && xs[3] + options.padding[1].0 + options.padding[1].1 >= ws[3]
}

/// The sizes of one convolution.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    batch: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    kh: usize,
    kw: usize,
    sh: usize,
    sw: usize,
    pt: usize,
    pl: usize,
    oh: usize,
    ow: usize,
}

impl Geometry {
    fn new(x: &FlexTensor, weight: &FlexTensor, options: &ConvOptions<2>) -> Geometry {
        let (xs, ws) = (x.layout().shape(), weight.layout().shape());
        let [(pt, pb), (pl, pr)] = options.padding;
        let [sh, sw] = options.stride;
        let (h, w, kh, kw) = (xs[2], xs[3], ws[2], ws[3]);
        Geometry {
            batch: xs[0],
            cin: xs[1],
            h,
            w,
            cout: ws[0],
            kh,
            kw,
            sh,
            sw,
            pt,
            pl,
            oh: (h + pt + pb - kh) / sh + 1,
            ow: (w + pl + pr - kw) / sw + 1,
        }
    }

    /// Rows of the column matrix.
    fn k(&self) -> usize {
        self.cin * self.kh * self.kw
    }

    /// Columns of the column matrix: output pixels.
    fn n(&self) -> usize {
        self.oh * self.ow
    }

    fn image(&self) -> usize {
        self.cin * self.h * self.w
    }

    /// The output indices `lo..hi` along one axis whose input index `o * stride + tap - pad`
    /// falls inside `0..size`.
    fn valid(out: usize, size: usize, stride: usize, tap: usize, pad: usize) -> (usize, usize) {
        let lo = if tap >= pad {
            0
        } else {
            (pad - tap).div_ceil(stride)
        };
        let hi = if size + pad > tap {
            ((size - 1 + pad - tap) / stride + 1).min(out)
        } else {
            0
        };
        (lo.min(out), hi.max(lo.min(out)))
    }
}

/// Fills `col` (`[K, N]`) from one image `x` (`[Cin, H, W]`); every element is written.
fn im2col(g: &Geometry, x: &[f32], col: &mut [f32]) {
    let n = g.n();
    for c in 0..g.cin {
        let plane = &x[c * g.h * g.w..][..g.h * g.w];
        for i in 0..g.kh {
            let (ylo, yhi) = Geometry::valid(g.oh, g.h, g.sh, i, g.pt);
            for j in 0..g.kw {
                let (xlo, xhi) = Geometry::valid(g.ow, g.w, g.sw, j, g.pl);
                let row = &mut col[((c * g.kh + i) * g.kw + j) * n..][..n];
                row[..ylo * g.ow].fill(0.0);
                row[yhi * g.ow..].fill(0.0);
                for oy in ylo..yhi {
                    let src = &plane[(oy * g.sh + i - g.pt) * g.w..][..g.w];
                    let dst = &mut row[oy * g.ow..][..g.ow];
                    dst[..xlo].fill(0.0);
                    dst[xhi..].fill(0.0);
                    if g.sw == 1 {
                        let start = xlo + j - g.pl;
                        dst[xlo..xhi].copy_from_slice(&src[start..start + (xhi - xlo)]);
                    } else {
                        for (ox, d) in dst[xlo..xhi].iter_mut().enumerate() {
                            *d = src[(xlo + ox) * g.sw + j - g.pl];
                        }
                    }
                }
            }
        }
    }
}

/// Adds `col` (`[K, N]`) back into one image's gradient `dx` (`[Cin, H, W]`): the transpose
/// of [`im2col`].
fn col2im(g: &Geometry, col: &[f32], dx: &mut [f32]) {
    let n = g.n();
    for c in 0..g.cin {
        let plane = &mut dx[c * g.h * g.w..][..g.h * g.w];
        for i in 0..g.kh {
            let (ylo, yhi) = Geometry::valid(g.oh, g.h, g.sh, i, g.pt);
            for j in 0..g.kw {
                let (xlo, xhi) = Geometry::valid(g.ow, g.w, g.sw, j, g.pl);
                let row = &col[((c * g.kh + i) * g.kw + j) * n..][..n];
                for oy in ylo..yhi {
                    let dst = &mut plane[(oy * g.sh + i - g.pt) * g.w..][..g.w];
                    let src = &row[oy * g.ow..][..g.ow];
                    if g.sw == 1 {
                        let start = xlo + j - g.pl;
                        for (d, s) in dst[start..start + (xhi - xlo)]
                            .iter_mut()
                            .zip(&src[xlo..xhi])
                        {
                            *d += s;
                        }
                    } else {
                        for ox in xlo..xhi {
                            dst[ox * g.sw + j - g.pl] += src[ox];
                        }
                    }
                }
            }
        }
    }
}

/// Row-major matrices as (pointer, column stride, row stride) for [`gemm`].
struct Mat<T> {
    ptr: T,
    cs: isize,
    rs: isize,
}

fn rm(ptr: *const f32, cols: usize) -> Mat<*const f32> {
    Mat {
        ptr,
        cs: 1,
        rs: cols as isize,
    }
}

/// The transpose of a row-major `[rows, cols]` matrix.
fn tr(ptr: *const f32, cols: usize) -> Mat<*const f32> {
    Mat {
        ptr,
        cs: cols as isize,
        rs: 1,
    }
}

/// `dst (m x n, row-major) = [dst +] lhs (m x k) · rhs (k x n)`, on the calling thread.
fn gemm(
    dst: &mut [f32],
    (m, n, k): (usize, usize, usize),
    accumulate: bool,
    lhs: Mat<*const f32>,
    rhs: Mat<*const f32>,
) {
    assert!(dst.len() >= m * n);
    // SAFETY: `dst` holds m * n values; the callers build `lhs` and `rhs` from slices that
    // hold the m x k and k x n values their strides address.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.ptr,
            lhs.cs,
            lhs.rs,
            rhs.ptr,
            rhs.cs,
            rhs.rs,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// The convolution: `[B, Cout, OH, OW]`.
pub(super) fn forward(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    options: &ConvOptions<2>,
) -> FlexTensor {
    let g = Geometry::new(x, weight, options);
    let (x, weight) = (values(x), values(weight));
    let (xv, wv) = (contiguous(&x), contiguous(&weight));
    let bias = values(bias);
    let bv = contiguous(&bias);
    let (k, n) = (g.k(), g.n());
    let mut out = vec![0f32; g.batch * g.cout * n];
    out.par_chunks_mut(g.cout * n).enumerate().for_each_init(
        || vec![0f32; k * n],
        |col, (b, out)| {
            im2col(&g, &xv[b * g.image()..][..g.image()], col);
            for (row, value) in out.chunks_mut(n).zip(bv) {
                row.fill(*value);
            }
            gemm(
                out,
                (g.cout, n, k),
                true,
                rm(wv.as_ptr(), k),
                rm(col.as_ptr(), n),
            );
        },
    );
    tensor(out, vec![g.batch, g.cout, g.oh, g.ow])
}

/// The gradients of [`forward`] with respect to `x`, `weight` and the bias, given the
/// output's gradient `grad`.
pub(super) fn backward(
    x: &FlexTensor,
    weight: &FlexTensor,
    grad: &FlexTensor,
    options: &ConvOptions<2>,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let g = Geometry::new(x, weight, options);
    let (x, weight, grad) = (values(x), values(weight), values(grad));
    let (xv, wv, gv) = (contiguous(&x), contiguous(&weight), contiguous(&grad));
    let (k, n) = (g.k(), g.n());
    let mut dx = vec![0f32; g.batch * g.image()];
    // Each image's weight and bias gradient in its own row, summed in image order below.
    let mut dws = vec![0f32; g.batch * g.cout * k];
    let mut dbs = vec![0f32; g.batch * g.cout];
    dx.par_chunks_mut(g.image())
        .zip(dws.par_chunks_mut(g.cout * k))
        .zip(dbs.par_chunks_mut(g.cout))
        .enumerate()
        .for_each_init(
            || vec![0f32; k * n],
            |col, (b, ((dx, dw), db))| {
                let gb = &gv[b * g.cout * n..][..g.cout * n];
                im2col(&g, &xv[b * g.image()..][..g.image()], col);
                // dW_b = grad_b · colᵀ
                gemm(
                    dw,
                    (g.cout, k, n),
                    false,
                    rm(gb.as_ptr(), n),
                    tr(col.as_ptr(), n),
                );
                for (d, row) in db.iter_mut().zip(gb.chunks(n)) {
                    *d = row.iter().sum();
                }
                // dcol = Wᵀ · grad_b, into the column buffer, then back onto the image.
                gemm(
                    col,
                    (k, n, g.cout),
                    false,
                    tr(wv.as_ptr(), k),
                    rm(gb.as_ptr(), n),
                );
                col2im(&g, col, dx);
            },
        );
    let mut dw = vec![0f32; g.cout * k];
    for image in dws.chunks(g.cout * k) {
        for (d, s) in dw.iter_mut().zip(image) {
            *d += s;
        }
    }
    let mut db = vec![0f32; g.cout];
    for image in dbs.chunks(g.cout) {
        for (d, s) in db.iter_mut().zip(image) {
            *d += s;
        }
    }
    (
        tensor(dx, vec![g.batch, g.cin, g.h, g.w]),
        tensor(dw, vec![g.cout, g.cin, g.kh, g.kw]),
        tensor(db, vec![g.cout]),
    )
}
