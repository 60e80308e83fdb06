//! 2-D convolution on `flex` tensors (f32, NCHW, one group, no dilation). The forward pass runs
//! [`super::direct`]'s kernel where it applies (output rows a whole number of 4-wide vectors,
//! AVX2 and FMA); elsewhere, and when a benchmark asks, per image a column matrix `[Cin * KH *
//! KW, OH * OW]` built by contiguous row copies of the input planes (a stride-1 kernel row is
//! the input row shifted, its edges zero), then one matrix product, a band of output rows at a
//! time, small enough to stay in a core's L2 cache while the product reads it (each sum over
//! `K` is split by `K` alone, so the result does not depend on the band, and the direct kernel
//! sums the same terms in the same order: every path gives the same bits). The backward pass
//! ([`super::ConvBackward::Direct`], the default) computes the weight gradient by
//! [`super::direct`]'s reduction over the padded, phase-split image and, at stride 1, the input
//! gradient as the direct kernel's convolution of the padded output gradient with the flipped
//! weights; where those do not apply (or a benchmark asks for [`super::ConvBackward::Columns`])
//! it builds the whole column matrix per image from the padded image for `grad · colᵀ`, and
//! adds `Wᵀ · grad` back through the same buffer. Scratch lives in one buffer per thread,
//! reused across calls and never cleared (every element read was written first). Images run in
//! parallel; per-image weight gradients are summed in image order, so results do not depend on
//! how rayon splits the work.

use std::cell::RefCell;
use std::ops::Range;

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
pub(super) struct Geometry {
    pub(super) batch: usize,
    pub(super) cin: usize,
    pub(super) h: usize,
    pub(super) w: usize,
    pub(super) cout: usize,
    pub(super) kh: usize,
    pub(super) kw: usize,
    pub(super) sh: usize,
    pub(super) sw: usize,
    pub(super) pt: usize,
    pub(super) pl: usize,
    pub(super) oh: usize,
    pub(super) ow: usize,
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
    pub(super) fn k(&self) -> usize {
        self.cin * self.kh * self.kw
    }

    /// Columns of the column matrix: output pixels.
    fn n(&self) -> usize {
        self.oh * self.ow
    }

    fn image(&self) -> usize {
        self.cin * self.h * self.w
    }

    /// Output rows per band of [`forward`]'s column matrix: at most [`BAND_FLOATS`] values
    /// but at least [`BAND_PIXELS`] output pixels (a narrower product runs slower than the
    /// cache saves), the rows shared out evenly so the last band is not a sliver.
    fn band_rows(&self) -> usize {
        let oh = self.oh.max(1);
        let most = (BAND_FLOATS / (self.k() * self.ow).max(1))
            .max(BAND_PIXELS.div_ceil(self.ow.max(1)))
            .clamp(1, oh);
        oh.div_ceil(oh.div_ceil(most))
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

/// A band of [`forward`]'s column matrix: 64K values (256 KiB), half of a 512 KiB L2 cache.
/// Measured on the U-Net's shapes (forward alone, batch 16, 32 channels out): at 32x32 a
/// band of 8 output rows took 0.79x (32 channels in) and 0.81x (16 in) the time of one
/// band; at 16x16 (256 pixels) bands of fewer rows were slower.
const BAND_FLOATS: usize = 64 * 1024;

/// The fewest output pixels in a band of [`forward`]'s column matrix.
const BAND_PIXELS: usize = 256;

/// The longest sum over `K` that [`forward`] leaves to one matrix product: longer ones it
/// splits into equal chunks itself, so that how a sum is split depends on `K` alone. (The gemm
/// crate splits a longer sum at 512 for products of at most 64 x 64 and by the cache sizes
/// above, so a narrow band would otherwise round differently from a wide one.)
const K_CHUNK: usize = 512;

/// `0..k` in equal chunks of at most [`K_CHUNK`].
pub(super) fn k_chunks(k: usize) -> impl Iterator<Item = Range<usize>> {
    let size = k.div_ceil(k.div_ceil(K_CHUNK).max(1)).max(1);
    (0..k)
        .step_by(size)
        .map(move |start| start..(start + size).min(k))
}

thread_local! {
    /// This thread's column matrix, grown as needed and reused across calls.
    static COLUMNS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Runs `body` on this thread's column buffer, `len` values long. Its contents are whatever
/// the last call left: `body` writes before it reads.
fn with_columns<R>(len: usize, body: impl FnOnce(&mut [f32]) -> R) -> R {
    COLUMNS.with(|cell| {
        let mut col = cell.borrow_mut();
        if col.len() < len {
            col.resize(len, 0.0);
        }
        body(&mut col[..len])
    })
}

/// Fills `col` (`[K, rows.len() * OW]`) with the columns of the output rows `rows` of one
/// image `x` (`[Cin, H, W]`); every element is written.
fn im2col(g: &Geometry, x: &[f32], rows: Range<usize>, col: &mut [f32]) {
    let t = rows.len() * g.ow;
    for c in 0..g.cin {
        let plane = &x[c * g.h * g.w..][..g.h * g.w];
        for i in 0..g.kh {
            let (ylo, yhi) = Geometry::valid(g.oh, g.h, g.sh, i, g.pt);
            let (ylo, yhi) = (
                ylo.clamp(rows.start, rows.end),
                yhi.clamp(rows.start, rows.end),
            );
            for j in 0..g.kw {
                let (xlo, xhi) = Geometry::valid(g.ow, g.w, g.sw, j, g.pl);
                let row = &mut col[((c * g.kh + i) * g.kw + j) * t..][..t];
                row[..(ylo - rows.start) * g.ow].fill(0.0);
                row[(yhi - rows.start) * g.ow..].fill(0.0);
                if g.sh == 1 && g.sw == 1 && g.ow == g.w {
                    shifted_rows(g, plane, (i, j), (ylo, yhi), rows.start, row, (xlo, xhi));
                    continue;
                }
                for oy in ylo..yhi {
                    let src = &plane[(oy * g.sh + i - g.pt) * g.w..][..g.w];
                    let dst = &mut row[(oy - rows.start) * g.ow..][..g.ow];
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

/// [`im2col`]'s rows `ylo..yhi` of tap `(i, j)` where output and input rows are equally long
/// at stride 1: those rows are one contiguous run of the plane, shifted by the tap; copied
/// whole, then the columns outside `xlo..xhi`, which the shift carried across a row's edge
/// (or left uncopied at the run's ends), are zeroed. `row` starts at output row `first`.
fn shifted_rows(
    g: &Geometry,
    plane: &[f32],
    (i, j): (usize, usize),
    (ylo, yhi): (usize, usize),
    first: usize,
    row: &mut [f32],
    (xlo, xhi): (usize, usize),
) {
    if ylo >= yhi {
        return;
    }
    // Output pixel p (over the whole image) reads input pixel p + offset.
    let offset = (i * g.w + j) as isize - (g.pt * g.w + g.pl) as isize;
    let lo = (ylo * g.w).max((-offset).max(0) as usize);
    let hi = (yhi * g.w).min(((g.h * g.w) as isize - offset).max(0) as usize);
    if lo < hi {
        let src = (lo as isize + offset) as usize;
        row[lo - first * g.w..hi - first * g.w].copy_from_slice(&plane[src..src + (hi - lo)]);
    }
    for oy in ylo..yhi {
        let dst = &mut row[(oy - first) * g.w..][..g.w];
        for v in &mut dst[..xlo] {
            *v = 0.0;
        }
        for v in &mut dst[xhi..] {
            *v = 0.0;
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

/// `dst (m x n, row-major, rows `dst_rs` apart) = [dst +] lhs (m x k) · rhs (k x n)`, on the
/// calling thread.
fn gemm(
    (dst, dst_rs): (&mut [f32], usize),
    (m, n, k): (usize, usize, usize),
    accumulate: bool,
    lhs: Mat<*const f32>,
    rhs: Mat<*const f32>,
) {
    assert!(dst_rs >= n && (m == 0 || dst.len() >= (m - 1) * dst_rs + n));
    // SAFETY: `dst` holds the m rows of n values `dst_rs` apart; the callers build `lhs` and
    // `rhs` from slices that hold the m x k and k x n values their strides address.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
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

/// The convolution: `[B, Cout, OH, OW]`, by the path [`super::conv_forward`] chose (the
/// direct kernel where it applies, by default).
pub(super) fn forward(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    options: &ConvOptions<2>,
) -> FlexTensor {
    match super::conv_forward_path() {
        super::ConvForward::Direct => forward_direct(x, weight, bias, options)
            .unwrap_or_else(|| forward_in_bands(x, weight, bias, options, None)),
        super::ConvForward::Bands => forward_in_bands(x, weight, bias, options, None),
        super::ConvForward::OnePiece => {
            forward_in_bands(x, weight, bias, options, Some(usize::MAX))
        }
    }
}

/// The output, starting as the bias: `[B, Cout, N]` values.
fn bias_rows(g: &Geometry, bias: &[f32]) -> Vec<f32> {
    let n = g.n();
    let mut out = Vec::with_capacity(g.batch * g.cout * n);
    for _ in 0..g.batch {
        for value in bias {
            out.extend(std::iter::repeat_n(*value, n));
        }
    }
    out
}

/// [`forward`] by [`super::direct`]'s kernel, where it applies (else `None`): the same bits
/// as [`forward_in_bands`].
pub(super) fn forward_direct(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    options: &ConvOptions<2>,
) -> Option<FlexTensor> {
    let g = Geometry::new(x, weight, options);
    if !super::direct::handles(&g) {
        return None;
    }
    let (x, weight, bias) = (values(x), values(weight), values(bias));
    let (xv, bv) = (contiguous(&x), contiguous(&bias));
    let wt = super::direct::weights(&g, contiguous(&weight));
    let mut out = bias_rows(&g, bv);
    out.par_chunks_mut(g.cout * g.n())
        .enumerate()
        .for_each(|(b, out)| {
            let image = &xv[b * g.image()..][..g.image()];
            with_columns(super::direct::scratch(&g), |pad| {
                super::direct::image(&g, image, &wt, pad, out)
            });
        });
    Some(tensor(out, vec![g.batch, g.cout, g.oh, g.ow]))
}

/// [`forward`] with its column matrix built `band` output rows at a time (default: as many
/// as fit [`BAND_FLOATS`]).
pub(super) fn forward_in_bands(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    options: &ConvOptions<2>,
    band: Option<usize>,
) -> FlexTensor {
    let g = Geometry::new(x, weight, options);
    let (x, weight) = (values(x), values(weight));
    let (xv, wv) = (contiguous(&x), contiguous(&weight));
    let bias = values(bias);
    let bv = contiguous(&bias);
    let (k, n) = (g.k(), g.n());
    let band = band.unwrap_or(g.band_rows()).clamp(1, g.oh.max(1));
    let mut out = bias_rows(&g, bv);
    out.par_chunks_mut(g.cout * n)
        .enumerate()
        .for_each(|(b, out)| {
            let image = &xv[b * g.image()..][..g.image()];
            with_columns(k * band * g.ow, |col| {
                for start in (0..g.oh).step_by(band) {
                    let rows = start..(start + band).min(g.oh);
                    let t = rows.len() * g.ow;
                    let col = &mut col[..k * t];
                    im2col(&g, image, rows, col);
                    // out += W[:, ks] · col[ks, :], chunk by chunk of K.
                    for ks in k_chunks(k) {
                        gemm(
                            (&mut out[start * g.ow..], n),
                            (g.cout, t, ks.len()),
                            true,
                            rm(wv[ks.start..].as_ptr(), k),
                            rm(col[ks.start * t..].as_ptr(), t),
                        );
                    }
                }
            });
        });
    tensor(out, vec![g.batch, g.cout, g.oh, g.ow])
}

/// For a stride-1 convolution, the convolution whose output is its input gradient: over the
/// output's gradient `[Cout, OH, OW]`, padded by the kernel's reach less the padding, to
/// `Cin` channels with the weights [`flipped`]. `None` at other strides, where the padding
/// reaches past the kernel, or where [`super::direct`]'s kernel does not take it.
fn transposed(g: &Geometry) -> Option<Geometry> {
    if (g.sh, g.sw) != (1, 1) {
        return None;
    }
    // At stride 1, OH = H + top + bottom - KH + 1.
    let bottom = (g.oh + g.kh - 1).checked_sub(g.h + g.pt)?;
    let right = (g.ow + g.kw - 1).checked_sub(g.w + g.pl)?;
    (g.kh - 1).checked_sub(bottom)?;
    (g.kw - 1).checked_sub(right)?;
    let t = Geometry {
        batch: g.batch,
        cin: g.cout,
        h: g.oh,
        w: g.ow,
        cout: g.cin,
        kh: g.kh,
        kw: g.kw,
        sh: 1,
        sw: 1,
        pt: (g.kh - 1).checked_sub(g.pt)?,
        pl: (g.kw - 1).checked_sub(g.pl)?,
        oh: g.h,
        ow: g.w,
    };
    super::direct::handles(&t).then_some(t)
}

/// The weights `[Cout, Cin, KH, KW]` as the [`transposed`] convolution's: `[Cin, Cout, KH,
/// KW]`, each kernel turned half way round.
fn flipped(g: &Geometry, w: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; w.len()];
    for (at, value) in w.iter().enumerate() {
        let (j, rest) = (at % g.kw, at / g.kw);
        let (i, rest) = (rest % g.kh, rest / g.kh);
        let (c, o) = (rest % g.cin, rest / g.cin);
        out[((c * g.cout + o) * g.kh + g.kh - 1 - i) * g.kw + g.kw - 1 - j] = *value;
    }
    out
}

/// The gradients of [`forward`] with respect to `x`, `weight` and the bias, given the
/// output's gradient `grad`, by the path [`super::conv_backward`] chose.
pub(super) fn backward(
    x: &FlexTensor,
    weight: &FlexTensor,
    grad: &FlexTensor,
    options: &ConvOptions<2>,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    backward_by(x, weight, grad, options, super::conv_backward_path())
}

/// Which of the backward pass's two products [`ConvBackward::Direct`](super::ConvBackward)
/// computes directly here: (weight gradient, input gradient).
fn direct_backward(g: &Geometry, path: super::ConvBackward) -> (bool, Option<Geometry>) {
    match path {
        super::ConvBackward::Direct => (super::direct::handles_weight_gradient(g), transposed(g)),
        super::ConvBackward::Columns => (false, None),
    }
}

/// Whether [`ConvBackward::Direct`](super::ConvBackward::Direct) computes this
/// convolution's (weight gradient, input gradient) directly.
#[cfg(test)]
pub(super) fn direct_gradients(
    x: &FlexTensor,
    weight: &FlexTensor,
    options: &ConvOptions<2>,
) -> (bool, bool) {
    let g = Geometry::new(x, weight, options);
    let (dw, dx) = direct_backward(&g, super::ConvBackward::Direct);
    (dw, dx.is_some())
}

/// [`backward`] by `path`.
pub(super) fn backward_by(
    x: &FlexTensor,
    weight: &FlexTensor,
    grad: &FlexTensor,
    options: &ConvOptions<2>,
    path: super::ConvBackward,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let g = Geometry::new(x, weight, options);
    let (x, weight, grad) = (values(x), values(weight), values(grad));
    let (xv, wv, gv) = (contiguous(&x), contiguous(&weight), contiguous(&grad));
    let (k, n) = (g.k(), g.n());
    let (direct_dw, direct_dx) = direct_backward(&g, path);
    let direct_dx = direct_dx.map(|t| (t, super::direct::weights(&t, &flipped(&g, wv))));
    let pad = super::direct::scratch(&g).max(
        direct_dx
            .as_ref()
            .map_or(0, |(t, _)| super::direct::scratch(t)),
    );
    // The column matrix, where either product goes through it.
    let columns = if direct_dw && direct_dx.is_some() {
        0
    } else {
        k * n
    };
    let mut dx = vec![0f32; g.batch * g.image()];
    // Each image's weight and bias gradient in its own row, summed in image order below.
    let mut dws = vec![0f32; g.batch * g.cout * k];
    let mut dbs = vec![0f32; g.batch * g.cout];
    dx.par_chunks_mut(g.image())
        .zip(dws.par_chunks_mut(g.cout * k))
        .zip(dbs.par_chunks_mut(g.cout))
        .enumerate()
        .for_each(|(b, ((dx, dw), db))| {
            let gb = &gv[b * g.cout * n..][..g.cout * n];
            let image = &xv[b * g.image()..][..g.image()];
            with_columns(columns + pad, |buffer| {
                let (col, pad) = buffer.split_at_mut(columns);
                if direct_dw {
                    super::direct::weight_gradient(&g, image, gb, pad, dw);
                } else {
                    super::direct::im2col(&g, image, pad, col);
                    // dW_b = grad_b · colᵀ
                    gemm(
                        (dw, k),
                        (g.cout, k, n),
                        false,
                        rm(gb.as_ptr(), n),
                        tr(col.as_ptr(), n),
                    );
                }
                for (d, row) in db.iter_mut().zip(gb.chunks(n)) {
                    *d = row.iter().sum();
                }
                if let Some((t, wt)) = &direct_dx {
                    super::direct::image(t, gb, wt, pad, dx);
                    return;
                }
                // dcol = Wᵀ · grad_b, into the column buffer, then back onto the image.
                gemm(
                    (col, n),
                    (k, n, g.cout),
                    false,
                    tr(wv.as_ptr(), k),
                    rm(gb.as_ptr(), n),
                );
                super::direct::col2im(&g, col, pad, dx);
            });
        });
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
