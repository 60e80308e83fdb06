//! A convolution's forward pass and weight gradient computed directly (AVX2 and FMA): no column
//! matrix and no packing of it for a matrix product. Each image is copied once into a
//! zero-padded buffer whose rows are split into `stride` phases (every `stride`-th column; at
//! stride 1 the row itself), so that a kernel tap's inputs for consecutive output pixels lie
//! side by side. An output tile of up to 6 channels by 16 pixels of one row (or 12 by 8, or 12
//! by 4 in 4-wide vectors) is then twelve accumulator registers, and for every term `k = (c, i,
//! j)` of the sum its input vectors are loaded straight from the padded buffer and multiplied
//! into them by the tile's weights broadcast.
//!
//! The sums are those of [`super::conv`]'s matrix product term for term: the bias first, then
//! each chunk of `K` ([`super::conv::k_chunks`]) summed from zero in `k` order with one fused
//! multiply-add per term and added on, so the results are the same bits (tested against it).
//! The column matrix is rebuilt for each band of rows and read again by the matrix product's
//! packing; here the input is read from L1 where it lies.
//!
//! The weight gradient ([`weight_gradient`]) reads the same padded buffer: for a tile of
//! output channels by terms, the output gradient's rows times each term's input rows, summed
//! along the rows into accumulator vectors, then across them. Its sums run in another order
//! than the column matrix's product `grad · colᵀ`, so it differs from that by rounding.

use super::conv::{Geometry, k_chunks};

/// Whether [`image`] takes this convolution: output rows a whole number of 4-wide vectors,
/// and a CPU with AVX2 and FMA.
pub(super) fn handles(g: &Geometry) -> bool {
    g.ow > 0 && g.ow.is_multiple_of(4) && g.oh > 0 && has_fma()
}

fn has_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The padded buffer's shape: its rows (the padded input rows the output reads), each row's
/// length in one phase, and a row's pitch (all its phases).
struct Padded {
    rows: usize,
    phase: usize,
    pitch: usize,
}

impl Padded {
    fn of(g: &Geometry) -> Padded {
        let phase = g.ow + (g.kw - 1) / g.sw;
        Padded {
            rows: (g.oh - 1) * g.sh + g.kh,
            phase,
            pitch: phase * g.sw,
        }
    }

    /// Where padded column `q` of a row lies within it.
    fn column(&self, g: &Geometry, q: usize) -> usize {
        (q % g.sw) * self.phase + q / g.sw
    }
}

/// Per phase of a padded row, the first input column `x < cols` in it and where that lies
/// in the row: the input columns `first, first + stride, ...` lie side by side from there.
fn phases(g: &Geometry, p: &Padded, cols: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..g.sw)
        .map(move |phase| (phase + g.sw - g.pl % g.sw) % g.sw)
        .filter(move |first| *first < cols)
        .map(move |first| (first, p.column(g, first + g.pl)))
}

/// At stride 2, a padded row's two phases as (even input columns, odd ones), each from the
/// place its first column lies.
fn halves<'a>(g: &Geometry, p: &Padded, row: &'a mut [f32]) -> (&'a mut [f32], &'a mut [f32]) {
    let (a, b) = row.split_at_mut(p.phase);
    let (even, odd) = if g.pl.is_multiple_of(2) {
        (a, b)
    } else {
        (b, a)
    };
    (&mut even[g.pl / 2..], &mut odd[g.pl.div_ceil(2)..])
}

/// Writes one whole padded row: the input row `src` (its first `cols` columns) where its
/// columns go, zeros everywhere else.
fn pad_row(g: &Geometry, p: &Padded, src: &[f32], row: &mut [f32]) {
    if src.is_empty() {
        row.fill(0.0);
        return;
    }
    match g.sw {
        1 => {
            row[..g.pl].fill(0.0);
            row[g.pl..][..src.len()].copy_from_slice(src);
            row[g.pl + src.len()..].fill(0.0);
        }
        2 => {
            row.fill(0.0);
            let (even, odd) = halves(g, p, row);
            for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(src.chunks_exact(2)) {
                (*e, *o) = (pair[0], pair[1]);
            }
            if src.len() % 2 == 1 {
                even[src.len() / 2] = src[src.len() - 1];
            }
        }
        _ => {
            row.fill(0.0);
            for (first, to) in phases(g, p, src.len()) {
                for (d, v) in row[to..].iter_mut().zip(src[first..].iter().step_by(g.sw)) {
                    *d = *v;
                }
            }
        }
    }
}

/// The transpose of [`pad_row`]: the input row's first `dst.len()` columns (at least one)
/// out of a padded row.
fn unpad_row(g: &Geometry, p: &Padded, row: &mut [f32], dst: &mut [f32]) {
    match g.sw {
        1 => dst.copy_from_slice(&row[g.pl..][..dst.len()]),
        2 => {
            let last = dst.len() - 1;
            let (even, odd) = halves(g, p, row);
            for ((e, o), pair) in even.iter().zip(odd.iter()).zip(dst.chunks_exact_mut(2)) {
                (pair[0], pair[1]) = (*e, *o);
            }
            if last.is_multiple_of(2) {
                dst[last] = even[last / 2];
            }
        }
        _ => {
            for (first, from) in phases(g, p, dst.len()) {
                for (d, v) in dst[first..].iter_mut().step_by(g.sw).zip(&row[from..]) {
                    *d = *v;
                }
            }
        }
    }
}

/// The input rows and columns a padded buffer holds: all of them, but where the output size
/// rounds down the last ones no output reads.
fn inside(g: &Geometry, p: &Padded) -> (usize, usize) {
    let width = (g.ow - 1) * g.sw + g.kw;
    (
        g.h.min(p.rows.saturating_sub(g.pt)),
        g.w.min(width.saturating_sub(g.pl)),
    )
}

/// Copies image `x` (`[Cin, H, W]`) into `pad` ([`Padded`], per channel), every value
/// written: the padding zeroed.
fn pad_image(g: &Geometry, x: &[f32], pad: &mut [f32]) {
    let p = Padded::of(g);
    let (rows, cols) = inside(g, &p);
    for c in 0..g.cin {
        let plane = &x[c * g.h * g.w..][..g.h * g.w];
        let dst = &mut pad[c * p.rows * p.pitch..][..p.rows * p.pitch];
        for (r, row) in dst.chunks_exact_mut(p.pitch).enumerate() {
            match r.checked_sub(g.pt).filter(|y| *y < rows) {
                Some(y) => pad_row(g, &p, &plane[y * g.w..][..cols], row),
                None => row.fill(0.0),
            }
        }
    }
}

/// A tile row's vectors for output rows `ow` long, as (lanes per vector, vectors): two 8-wide
/// ones where they divide the row (six channels by two vectors, twelve accumulator
/// registers, measured fastest on the U-Net's 16x16 and 32x32 rows beside four channels by
/// four vectors and twelve by one), else one, else one 4-wide (the policy's last 4x4 rows).
fn vectors(ow: usize) -> (usize, usize) {
    match (ow % 16, ow % 8) {
        (0, _) => (8, 2),
        (_, 0) => (8, 1),
        _ => (4, 1),
    }
}

/// The output channels in blocks of at most `12 / vectors`, as even as they come (32
/// channels in six blocks by two vectors are 6, 6, 5, 5, 5, 5, not five of 6 and one of 2).
fn blocks(g: &Geometry) -> impl Iterator<Item = std::ops::Range<usize>> {
    let most = 12 / vectors(g.ow).1;
    let count = g.cout.div_ceil(most).max(1);
    let (size, extra) = (g.cout / count, g.cout % count);
    (0..count).scan(0, move |start, b| {
        let range = *start..*start + size + usize::from(b < extra);
        *start = range.end;
        Some(range)
    })
}

/// The weights `[Cout, K]` rearranged for [`image`]: per block of output channels
/// ([`blocks`]), `[K, channels]` from `block.start * K`, so that a tile reads its weights in
/// order.
pub(super) fn weights(g: &Geometry, w: &[f32]) -> Vec<f32> {
    let k = g.k();
    let mut out = Vec::with_capacity(g.cout * k);
    for block in blocks(g) {
        for t in 0..k {
            out.extend(block.clone().map(|c| w[c * k + t]));
        }
    }
    out
}

/// One image's output `out` (`[Cout, OH * OW]`, already holding the bias) plus the
/// convolution of `x` (`[Cin, H, W]`) with `wt` ([`weights`]). `pad` is scratch of
/// [`scratch`] values.
pub(super) fn image(g: &Geometry, x: &[f32], wt: &[f32], pad: &mut [f32], out: &mut [f32]) {
    let p = Padded::of(g);
    pad_image(g, x, pad);
    let offsets = offsets(g, &p);
    let k = offsets.len();
    let (lanes, vectors) = vectors(g.ow);
    let n = g.oh * g.ow;
    // Row by row, so that the rows of input a row of output reads stay in L1 across the
    // blocks of channels.
    for y in 0..g.oh {
        for x0 in (0..g.ow).step_by(lanes * vectors) {
            let at = y * g.sh * p.pitch + x0;
            for block in blocks(g) {
                let (co, channels) = (block.start, block.len());
                for ks in k_chunks(k) {
                    // SAFETY: `handles` checked AVX2 and FMA; every offset plus `at` plus the
                    // tile's lanes * vectors values stays inside one padded plane (x0 + lanes
                    // * vectors <= OW and j / stride <= (KW - 1) / stride, so within a phase;
                    // y * stride + i < the padded rows); the block's weights are `K` rows of
                    // `channels` from `co * K`; the output tile's rows lie inside `out`.
                    unsafe {
                        tile(
                            (channels, lanes, vectors),
                            pad[at..].as_ptr(),
                            &offsets[ks.clone()],
                            wt[co * k + ks.start * channels..].as_ptr(),
                            out[co * n + y * g.ow + x0..].as_mut_ptr(),
                            n,
                        );
                    }
                }
            }
        }
    }
}

/// Where each term `k = (c, i, j)`'s input lies in the padded image, from an output pixel's
/// own corner of it.
fn offsets(g: &Geometry, p: &Padded) -> Vec<usize> {
    let mut offsets = Vec::with_capacity(g.k());
    for c in 0..g.cin {
        for i in 0..g.kh {
            for j in 0..g.kw {
                offsets.push((c * p.rows + i) * p.pitch + p.column(g, j));
            }
        }
    }
    offsets
}

/// Whether [`weight_gradient`] takes this convolution: output rows a whole number of 8-wide
/// vectors, and a CPU with AVX2 and FMA.
pub(super) fn handles_weight_gradient(g: &Geometry) -> bool {
    g.ow > 0 && g.ow.is_multiple_of(8) && g.oh > 0 && has_fma()
}

/// The most output channels in a tile of [`weight_gradient`]: with [`DW_TERMS`], twelve
/// accumulators, three gradient vectors and one input vector fill AVX2's sixteen registers
/// (4 x 3 needs seventeen, and ran the backward pass 0.89-0.96x the column matrix's against
/// 0.68-0.83x: `cargo bench --bench kernels`).
const DW_CHANNELS: usize = 3;

/// The most terms `k` in a tile of [`weight_gradient`].
const DW_TERMS: usize = 4;

/// One image's weight gradient `dw` (`[Cout, K]`, every value written): for output channel
/// `o` and term `k = (c, i, j)`, the sum over output pixels of `grad[o]` (`[Cout, OH * OW]`)
/// times term k's input there, read straight from the padded image of `x` (`[Cin, H, W]`)
/// that this builds in `pad` ([`scratch`] values). No column matrix, nor its packing for a
/// matrix product: a tile of up to 3 channels by 4 terms keeps twelve accumulator vectors
/// over 8 pixels at a time, whole rows of output after one another, then sums each across.
/// The terms are summed in another order than the column matrix's product sums them, so the
/// result differs from it by rounding (tested).
pub(super) fn weight_gradient(
    g: &Geometry,
    x: &[f32],
    grad: &[f32],
    pad: &mut [f32],
    dw: &mut [f32],
) {
    let p = Padded::of(g);
    pad_image(g, x, pad);
    let offsets = offsets(g, &p);
    let (k, n) = (offsets.len(), g.oh * g.ow);
    assert!(grad.len() >= g.cout * n && dw.len() >= g.cout * k);
    let count = g.cout.div_ceil(DW_CHANNELS);
    for co in (0..g.cout).step_by(g.cout.div_ceil(count)) {
        let channels = (g.cout - co).min(g.cout.div_ceil(count));
        for t in (0..k).step_by(DW_TERMS) {
            let terms = (k - t).min(DW_TERMS);
            // SAFETY: `handles_weight_gradient` checked AVX2 and FMA and that OW is whole
            // 8-wide vectors; every offset plus a row's start `y * stride * pitch` plus OW
            // stays inside one padded plane (as in `image`); the channels' gradient rows are
            // `n` values from `co * n` inside `grad`; `dw` holds their `K` terms from `co * K`.
            unsafe {
                weight_tile(
                    (channels, terms),
                    (pad.as_ptr(), &offsets[t..t + terms], g.sh * p.pitch),
                    grad[co * n..].as_ptr(),
                    (g.oh, g.ow, n),
                    dw[co * k + t..].as_mut_ptr(),
                    k,
                );
            }
        }
    }
}

/// Dispatches to [`avx::weight_tile`] for `channels` (1 to 3) by `terms` (1 to 4).
///
/// # Safety
/// As [`avx::weight_tile`].
unsafe fn weight_tile(
    (channels, terms): (usize, usize),
    pad: (*const f32, &[usize], usize),
    grad: *const f32,
    size: (usize, usize, usize),
    dw: *mut f32,
    k: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        macro_rules! dispatch {
            ($($c:literal => [$($t:literal),*]),*) => {
                match (channels, terms) {
                    $($(($c, $t) => unsafe {
                        avx::weight_tile::<$c, $t>(pad, grad, size, dw, k)
                    },)*)*
                    _ => unreachable!("a weight tile of {channels} channels by {terms} terms"),
                }
            };
        }
        dispatch!(1 => [1, 2, 3, 4], 2 => [1, 2, 3, 4], 3 => [1, 2, 3, 4])
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (channels, terms, pad, grad, size, dw, k);
        unreachable!("the direct weight gradient runs on x86-64 only")
    }
}

/// The scratch [`image`] needs: one padded image.
pub(super) fn scratch(g: &Geometry) -> usize {
    let p = Padded::of(g);
    g.cin * p.rows * p.pitch
}

/// Dispatches to [`avx::tile`] for a block of `channels` (1 to 12 / `vectors`) by `vectors`
/// (1 or 2) of 8 `lanes`, or to [`avx::narrow`] for one vector of 4.
///
/// # Safety
/// As [`avx::tile`].
unsafe fn tile(
    (channels, lanes, vectors): (usize, usize, usize),
    pad: *const f32,
    offsets: &[usize],
    wt: *const f32,
    out: *mut f32,
    n: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        macro_rules! dispatch {
            ($($l:literal, $v:literal => $f:ident [$($c:literal),*]),*) => {
                match (lanes, vectors, channels) {
                    $($(($l, $v, $c) => unsafe {
                        avx::$f::<$c, $v>(pad, offsets, wt, out, n)
                    },)*)*
                    _ => unreachable!(
                        "a tile of {channels} channels by {vectors} vectors of {lanes}"
                    ),
                }
            };
        }
        dispatch!(
            8, 2 => tile [1, 2, 3, 4, 5, 6],
            8, 1 => tile [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12],
            4, 1 => narrow [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
        )
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (channels, lanes, vectors, pad, offsets, wt, out, n);
        unreachable!("the direct convolution runs on x86-64 only")
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::{
        __m128, __m256, _mm_add_ps, _mm_broadcast_ss, _mm_cvtss_f32, _mm_fmadd_ps, _mm_hadd_ps,
        _mm_loadu_ps, _mm_setzero_ps, _mm_storeu_ps, _mm256_add_ps, _mm256_broadcast_ss,
        _mm256_castps256_ps128, _mm256_extractf128_ps, _mm256_fmadd_ps, _mm256_loadu_ps,
        _mm256_setzero_ps, _mm256_storeu_ps,
    };

    /// `dw[c K + t] = Σ_y Σ_x grad[c n + y OW + x] · pad[offsets[t] + y row + x]` for
    /// `c < CO`, `t < KT`, over `OH` rows of `OW` pixels: each lane sums its pixels in
    /// row order, then the eight lanes are summed across.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; OW is a multiple of 8; `pad + offsets[t] + y row` holds OW
    /// values for every `t < KT` and `y < OH`, `grad + c n` holds `OH * OW` values and
    /// `dw + c k` holds `KT` for every `c < CO`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn weight_tile<const CO: usize, const KT: usize>(
        (pad, offsets, row): (*const f32, &[usize], usize),
        grad: *const f32,
        (oh, ow, n): (usize, usize, usize),
        dw: *mut f32,
        k: usize,
    ) {
        let offsets: &[usize; KT] = offsets.try_into().expect("KT offsets");
        let mut acc = [[_mm256_setzero_ps(); KT]; CO];
        for y in 0..oh {
            for x in (0..ow).step_by(8) {
                // SAFETY: the caller's bounds.
                unsafe {
                    let mut gs = [_mm256_setzero_ps(); CO];
                    for (c, g) in gs.iter_mut().enumerate() {
                        *g = _mm256_loadu_ps(grad.add(c * n + y * ow + x));
                    }
                    let p = pad.add(y * row + x);
                    for (t, offset) in offsets.iter().enumerate() {
                        let v = _mm256_loadu_ps(p.add(*offset));
                        for (acc, g) in acc.iter_mut().zip(&gs) {
                            acc[t] = _mm256_fmadd_ps(*g, v, acc[t]);
                        }
                    }
                }
            }
        }
        for (c, acc) in acc.iter().enumerate() {
            for (t, a) in acc.iter().enumerate() {
                let half = _mm_add_ps(_mm256_castps256_ps128(*a), _mm256_extractf128_ps(*a, 1));
                let pairs = _mm_hadd_ps(half, half);
                // SAFETY: the caller's bounds.
                unsafe { *dw.add(c * k + t) = _mm_cvtss_f32(_mm_hadd_ps(pairs, pairs)) };
            }
        }
    }

    /// `out[c][8 v..8 v + 8] += Σ_k wt[k][c] · pad[offsets[k] + 8 v..]` for `c < CO`, `v < NV`,
    /// the output's channels `n` values apart, the weights `[K, CO]`. The sum starts from
    /// zero and takes the terms in order, one fused multiply-add each.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; `pad + offsets[k]` holds `8 NV` values for every k, `wt`
    /// holds `offsets.len() * CO` values, and `out + c n` holds `8 NV` values for every
    /// `c < CO`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tile<const CO: usize, const NV: usize>(
        pad: *const f32,
        offsets: &[usize],
        wt: *const f32,
        out: *mut f32,
        n: usize,
    ) {
        let mut acc = [[_mm256_setzero_ps(); NV]; CO];
        for (k, &offset) in offsets.iter().enumerate() {
            // SAFETY: the caller's bounds.
            unsafe {
                let p = pad.add(offset);
                let mut xs: [__m256; NV] = [_mm256_setzero_ps(); NV];
                for (v, x) in xs.iter_mut().enumerate() {
                    *x = _mm256_loadu_ps(p.add(8 * v));
                }
                let w = wt.add(k * CO);
                for (c, acc) in acc.iter_mut().enumerate() {
                    let wc = _mm256_broadcast_ss(&*w.add(c));
                    for (a, x) in acc.iter_mut().zip(&xs) {
                        *a = _mm256_fmadd_ps(wc, *x, *a);
                    }
                }
            }
        }
        for (c, acc) in acc.iter().enumerate() {
            for (v, a) in acc.iter().enumerate() {
                // SAFETY: the caller's bounds.
                unsafe {
                    let o = out.add(c * n + 8 * v);
                    _mm256_storeu_ps(o, _mm256_add_ps(_mm256_loadu_ps(o), *a));
                }
            }
        }
    }

    /// [`tile`] in 4-wide vectors: `NV` of them per channel (the dispatch takes one).
    ///
    /// # Safety
    /// As [`tile`], with `4 NV` values where it has `8 NV`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn narrow<const CO: usize, const NV: usize>(
        pad: *const f32,
        offsets: &[usize],
        wt: *const f32,
        out: *mut f32,
        n: usize,
    ) {
        let mut acc = [[_mm_setzero_ps(); NV]; CO];
        for (k, &offset) in offsets.iter().enumerate() {
            // SAFETY: the caller's bounds.
            unsafe {
                let p = pad.add(offset);
                let mut xs: [__m128; NV] = [_mm_setzero_ps(); NV];
                for (v, x) in xs.iter_mut().enumerate() {
                    *x = _mm_loadu_ps(p.add(4 * v));
                }
                let w = wt.add(k * CO);
                for (c, acc) in acc.iter_mut().enumerate() {
                    let wc = _mm_broadcast_ss(&*w.add(c));
                    for (a, x) in acc.iter_mut().zip(&xs) {
                        *a = _mm_fmadd_ps(wc, *x, *a);
                    }
                }
            }
        }
        for (c, acc) in acc.iter().enumerate() {
            for (v, a) in acc.iter().enumerate() {
                // SAFETY: the caller's bounds.
                unsafe {
                    let o = out.add(c * n + 4 * v);
                    _mm_storeu_ps(o, _mm_add_ps(_mm_loadu_ps(o), *a));
                }
            }
        }
    }
}

/// The column matrix `[K, OH * OW]` of image `x` (as [`super::conv`]'s `im2col` builds it,
/// the same values), copied from its padded buffer `pad` ([`scratch`] values) a row of
/// output at a time: at any stride each tap's inputs for one output row lie side by side in
/// one phase.
pub(super) fn im2col(g: &Geometry, x: &[f32], pad: &mut [f32], col: &mut [f32]) {
    let p = Padded::of(g);
    pad_image(g, x, pad);
    let n = g.oh * g.ow;
    for c in 0..g.cin {
        for i in 0..g.kh {
            for j in 0..g.kw {
                let row = &mut col[((c * g.kh + i) * g.kw + j) * n..][..n];
                let from = (c * p.rows + i) * p.pitch + p.column(g, j);
                for (oy, dst) in row.chunks_exact_mut(g.ow).enumerate() {
                    dst.copy_from_slice(&pad[from + oy * g.sh * p.pitch..][..g.ow]);
                }
            }
        }
    }
}

/// Adds the column matrix `col` (`[K, OH * OW]`) back onto one image's gradient `dx`
/// (`[Cin, H, W]`, zero): the transpose of [`im2col`], summed in a padded buffer `pad`
/// ([`scratch`] values) by contiguous runs and then copied out of it. Every input element
/// receives its terms in the order [`super::conv`]'s `col2im` adds them (channel, tap row,
/// tap column, output row), so the same bits.
pub(super) fn col2im(g: &Geometry, col: &[f32], pad: &mut [f32], dx: &mut [f32]) {
    let p = Padded::of(g);
    pad.fill(0.0);
    let n = g.oh * g.ow;
    for c in 0..g.cin {
        for i in 0..g.kh {
            for j in 0..g.kw {
                let row = &col[((c * g.kh + i) * g.kw + j) * n..][..n];
                let to = (c * p.rows + i) * p.pitch + p.column(g, j);
                for (oy, src) in row.chunks_exact(g.ow).enumerate() {
                    let dst = &mut pad[to + oy * g.sh * p.pitch..][..g.ow];
                    for (d, s) in dst.iter_mut().zip(src) {
                        *d += s;
                    }
                }
            }
        }
    }
    let (rows, cols) = inside(g, &p);
    if cols == 0 {
        return;
    }
    for c in 0..g.cin {
        let plane = &mut dx[c * g.h * g.w..][..g.h * g.w];
        let src = &mut pad[c * p.rows * p.pitch..][..p.rows * p.pitch];
        for y in 0..rows {
            let row = &mut src[(y + g.pt) * p.pitch..][..p.pitch];
            unpad_row(g, &p, row, &mut plane[y * g.w..][..cols]);
        }
    }
}
