//! How actions condition the world model. World4RL's two-hot encoding spreads each scalar over
//! the two nearest bins of an ordered grid (weights proportional to closeness, summing to 1):
//! lossless inside the bounds and smooth in the action. One-hot and raw linear encodings are
//! here for the ablation.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EncodingKind {
    TwoHot,
    OneHot,
    /// The action scaled to [-1, 1] per dimension.
    Linear,
}

/// An action encoding with its grid; bounds come from the data it was fitted on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionEncoder {
    pub kind: EncodingKind,
    /// Bins per dimension (two-hot, one-hot).
    pub bins: usize,
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl ActionEncoder {
    /// An encoder whose bounds are the per-dimension range of `actions` (widened when a
    /// dimension is constant, so the grid never collapses).
    pub fn fit<'a>(
        kind: EncodingKind,
        bins: usize,
        actions: impl IntoIterator<Item = &'a [f32]>,
    ) -> Option<ActionEncoder> {
        let mut low: Vec<f32> = Vec::new();
        let mut high: Vec<f32> = Vec::new();
        for a in actions {
            if low.is_empty() {
                low = a.to_vec();
                high = a.to_vec();
            }
            for (i, &x) in a.iter().enumerate().take(low.len()) {
                low[i] = low[i].min(x);
                high[i] = high[i].max(x);
            }
        }
        if low.is_empty() {
            return None;
        }
        for (lo, hi) in low.iter_mut().zip(high.iter_mut()) {
            if *hi - *lo < 1e-6 {
                *lo -= 0.5;
                *hi += 0.5;
            }
        }
        Some(ActionEncoder::new(kind, bins, low, high))
    }

    pub fn new(kind: EncodingKind, bins: usize, low: Vec<f32>, high: Vec<f32>) -> ActionEncoder {
        ActionEncoder {
            kind,
            bins: bins.max(2),
            low,
            high,
        }
    }

    pub fn dims(&self) -> usize {
        self.low.len()
    }

    /// Length of one encoded action.
    pub fn width(&self) -> usize {
        match self.kind {
            EncodingKind::TwoHot | EncodingKind::OneHot => self.dims() * self.bins,
            EncodingKind::Linear => self.dims(),
        }
    }

    /// The grid of dimension `d`: `bins` evenly spaced values from low to high.
    pub fn grid(&self, d: usize) -> Vec<f32> {
        let k = self.bins;
        (0..k)
            .map(|i| self.low[d] + (self.high[d] - self.low[d]) * i as f32 / (k - 1) as f32)
            .collect()
    }

    /// Position of `x` on dimension `d`'s grid, in [0, bins - 1].
    fn position(&self, d: usize, x: f32) -> f32 {
        let span = self.high[d] - self.low[d];
        let x = if x.is_finite() { x } else { self.low[d] };
        ((x - self.low[d]) / span).clamp(0.0, 1.0) * (self.bins - 1) as f32
    }

    /// Appends the encoding of `action` to `out`. Values outside the bounds are clamped.
    pub fn encode_into(&self, action: &[f32], out: &mut Vec<f32>) {
        let k = self.bins;
        for d in 0..self.dims() {
            let x = action.get(d).copied().unwrap_or(self.low[d]);
            match self.kind {
                EncodingKind::TwoHot => {
                    let pos = self.position(d, x);
                    let i = (pos.floor() as usize).min(k - 2);
                    let w = pos - i as f32;
                    let start = out.len();
                    out.resize(start + k, 0.0);
                    out[start + i] = 1.0 - w;
                    out[start + i + 1] = w;
                }
                EncodingKind::OneHot => {
                    let i = self.position(d, x).round() as usize;
                    let start = out.len();
                    out.resize(start + k, 0.0);
                    out[start + i.min(k - 1)] = 1.0;
                }
                EncodingKind::Linear => {
                    out.push(2.0 * self.position(d, x) / (k - 1) as f32 - 1.0);
                }
            }
        }
    }

    pub fn encode(&self, action: &[f32]) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.width());
        self.encode_into(action, &mut out);
        out
    }

    /// The action an encoding stands for: the weighted mean of the grid (two-hot, and one-hot
    /// as a special case), or the rescaled value (linear).
    pub fn decode(&self, code: &[f32]) -> Vec<f32> {
        (0..self.dims())
            .map(|d| match self.kind {
                EncodingKind::TwoHot | EncodingKind::OneHot => {
                    let part = &code[d * self.bins..(d + 1) * self.bins];
                    let total: f32 = part.iter().sum();
                    let grid = self.grid(d);
                    part.iter().zip(&grid).map(|(w, g)| w * g).sum::<f32>() / total.max(1e-12)
                }
                EncodingKind::Linear => {
                    self.low[d]
                        + (code[d].clamp(-1.0, 1.0) + 1.0) / 2.0 * (self.high[d] - self.low[d])
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encoder(kind: EncodingKind) -> ActionEncoder {
        ActionEncoder::new(kind, 21, vec![-1.0, 0.0], vec![1.0, 512.0])
    }

    #[test]
    fn two_hot_round_trips_inside_the_bounds() {
        let e = encoder(EncodingKind::TwoHot);
        for a in [
            [-1.0, 0.0],
            [1.0, 512.0],
            [0.0, 256.0],
            [0.337, 100.5],
            [-0.999, 511.0],
        ] {
            let code = e.encode(&a);
            assert_eq!(code.len(), 42);
            let back = e.decode(&code);
            assert!(
                (back[0] - a[0]).abs() < 1e-5 && (back[1] - a[1]).abs() < 1e-3,
                "{a:?} -> {back:?}"
            );
        }
    }

    #[test]
    fn two_hot_weights_are_proportional_to_closeness() {
        let e = encoder(EncodingKind::TwoHot);
        // Grid step 0.1 on [-1, 1]: 0.33 lies between bins 13 (0.3) and 14 (0.4), 30% of the way.
        let code = e.encode(&[0.33, 0.0]);
        assert!(
            (code[13] - 0.7).abs() < 1e-5 && (code[14] - 0.3).abs() < 1e-5,
            "{:?}",
            &code[..21]
        );
        assert!((code[..21].iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(code[..21].iter().filter(|&&w| w > 0.0).count(), 2);
        // On a bin exactly: all weight there.
        let code = e.encode(&[0.5, 0.0]);
        assert!((code[15] - 1.0).abs() < 1e-5);
        // Outside the bounds: clamped to the edge bin.
        let code = e.encode(&[7.0, -3.0]);
        assert!((code[20] - 1.0).abs() < 1e-6 && (code[21] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn one_hot_and_linear_encode_as_documented() {
        let e = encoder(EncodingKind::OneHot);
        let code = e.encode(&[0.33, 512.0]);
        assert_eq!(code.iter().filter(|&&w| w == 1.0).count(), 2);
        assert_eq!(code[13], 1.0);
        assert!((e.decode(&code)[0] - 0.3).abs() < 1e-6);
        let e = encoder(EncodingKind::Linear);
        assert_eq!(e.width(), 2);
        let code = e.encode(&[0.25, 128.0]);
        assert!((code[0] - 0.25).abs() < 1e-6 && (code[1] + 0.5).abs() < 1e-6);
        assert!((e.decode(&code)[1] - 128.0).abs() < 1e-3);
    }

    #[test]
    fn bounds_are_fitted_from_data() {
        let data = [vec![0.5f32, 2.0], vec![-0.25, 2.0], vec![0.1, 2.0]];
        let e = ActionEncoder::fit(EncodingKind::TwoHot, 21, data.iter().map(|a| a.as_slice()))
            .unwrap();
        assert_eq!(e.low, vec![-0.25, 1.5]);
        assert_eq!(e.high, vec![0.5, 2.5]);
    }
}
