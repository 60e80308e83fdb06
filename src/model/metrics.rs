//! Frame fidelity metrics that need no downloaded network: MSE, PSNR and SSIM (Wang et al.:
//! Gaussian 11x11 window, sigma 1.5, K1 0.01, K2 0.03, valid filtering, averaged over channels).
//! Images are packed RGB with values in [0, 1].

pub fn mse(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>()
        / n as f64
}

/// PSNR in dB for a peak of 1; identical images give +infinity.
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    let m = mse(a, b);
    if m == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / m).log10()
    }
}

fn gaussian_window() -> [f64; 11] {
    let mut w = [0.0; 11];
    for (i, v) in w.iter_mut().enumerate() {
        let x = i as f64 - 5.0;
        *v = (-x * x / (2.0 * 1.5 * 1.5)).exp();
    }
    let sum: f64 = w.iter().sum();
    w.map(|v| v / sum)
}

/// Separable valid-mode filtering of one channel plane.
fn filter(plane: &[f64], width: usize, height: usize, w: &[f64; 11]) -> (Vec<f64>, usize, usize) {
    let (ow, oh) = (width.saturating_sub(10), height.saturating_sub(10));
    let mut rows = vec![0.0; ow * height];
    for y in 0..height {
        for x in 0..ow {
            rows[y * ow + x] = (0..11).map(|k| w[k] * plane[y * width + x + k]).sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = (0..11).map(|k| w[k] * rows[(y + k) * ow + x]).sum();
        }
    }
    (out, ow, oh)
}

/// Mean SSIM of two `width` x `height` RGB images (at least 11 pixels on each side).
pub fn ssim(a: &[f32], b: &[f32], width: usize, height: usize) -> f64 {
    let (c1, c2) = ((0.01f64).powi(2), (0.03f64).powi(2));
    let w = gaussian_window();
    let mut total = 0.0;
    for ch in 0..3 {
        let plane = |img: &[f32]| -> Vec<f64> {
            (0..width * height)
                .map(|i| f64::from(img[i * 3 + ch]))
                .collect()
        };
        let (x, y) = (plane(a), plane(b));
        let prod =
            |p: &[f64], q: &[f64]| -> Vec<f64> { p.iter().zip(q).map(|(u, v)| u * v).collect() };
        let (mx, ow, oh) = filter(&x, width, height, &w);
        let (my, _, _) = filter(&y, width, height, &w);
        let (sxx, _, _) = filter(&prod(&x, &x), width, height, &w);
        let (syy, _, _) = filter(&prod(&y, &y), width, height, &w);
        let (sxy, _, _) = filter(&prod(&x, &y), width, height, &w);
        let n = (ow * oh).max(1);
        let mut sum = 0.0;
        for i in 0..ow * oh {
            let (ux, uy) = (mx[i], my[i]);
            let vx = sxx[i] - ux * ux;
            let vy = syy[i] - uy * uy;
            let cxy = sxy[i] - ux * uy;
            sum += ((2.0 * ux * uy + c1) * (2.0 * cxy + c2))
                / ((ux * ux + uy * uy + c1) * (vx + vy + c2));
        }
        total += sum / n as f64;
    }
    total / 3.0
}

/// Area under the ROC curve of `scores` for binary `labels` (ties count half).
pub fn auc(scores: &[f32], labels: &[bool]) -> f64 {
    let mut pairs: Vec<(f32, bool)> = scores.iter().copied().zip(labels.iter().copied()).collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let positives = pairs.iter().filter(|p| p.1).count() as f64;
    let negatives = pairs.len() as f64 - positives;
    if positives == 0.0 || negatives == 0.0 {
        return f64::NAN;
    }
    // Rank-sum (Mann-Whitney U) with average ranks for ties.
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < pairs.len() {
        let mut j = i;
        while j + 1 < pairs.len() && pairs[j + 1].0 == pairs[i].0 {
            j += 1;
        }
        let avg_rank = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += pairs[i..=j].iter().filter(|p| p.1).count() as f64 * avg_rank;
        i = j + 1;
    }
    (rank_sum - positives * (positives + 1.0) / 2.0) / (positives * negatives)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn constant(v: f32, n: usize) -> Vec<f32> {
        vec![v; n * n * 3]
    }

    #[test]
    fn psnr_matches_its_formula() {
        let (a, b) = (constant(0.5, 16), constant(0.6, 16));
        // MSE 0.01 -> 20 dB.
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-4);
        assert!(psnr(&a, &a).is_infinite());
    }

    #[test]
    fn ssim_of_constant_images_is_the_luminance_term() {
        let (a, b) = (constant(0.2, 16), constant(0.6, 16));
        let c1 = 0.01f64.powi(2);
        let expected = (2.0 * 0.2 * 0.6 + c1) / (0.04 + 0.36 + c1);
        assert!(
            (ssim(&a, &b, 16, 16) - expected).abs() < 1e-4,
            "{}",
            ssim(&a, &b, 16, 16)
        );
        let pattern: Vec<f32> = (0..16 * 16 * 3)
            .map(|i| ((i * 7919) % 13) as f32 / 13.0)
            .collect();
        assert!((ssim(&pattern, &pattern, 16, 16) - 1.0).abs() < 1e-9);
        let noisy: Vec<f32> = pattern
            .iter()
            .enumerate()
            .map(|(i, v)| v + if i % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        let s = ssim(&pattern, &noisy, 16, 16);
        assert!(s < 0.99 && s > 0.0 && (s - ssim(&noisy, &pattern, 16, 16)).abs() < 1e-12);
    }

    #[test]
    fn auc_of_known_rankings() {
        assert_eq!(
            auc(&[0.1, 0.4, 0.35, 0.8], &[false, false, true, true]),
            0.75
        );
        assert_eq!(auc(&[0.1, 0.2, 0.3], &[false, true, true]), 1.0);
        assert_eq!(auc(&[0.5, 0.5], &[false, true]), 0.5);
    }
}
