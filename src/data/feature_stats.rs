//! Feature statistics as LeRobot writes them to `meta/stats.json` (its `compute_stats`): per
//! dimension `min`, `max`, `mean`, `std` (population), `count` and the quantiles `q01`, `q10`,
//! `q50`, `q90`, `q99` that its QUANTILES normalisation reads; images per channel on the
//! [0, 1] scale, shaped `[3, 1, 1]` so they broadcast over a `[3, H, W]` frame. Over a
//! dataset's frames ([`of_frames`], `stats.json`) and per episode as the columns LeRobot's
//! `meta/episodes` holds ([`episode_columns`], what its editing tools aggregate).

use std::sync::Arc;

use arrow::array::ArrayRef;
use serde_json::{Value, json};

use super::dataset::Dataset;
use super::trajectory::Frame;

/// The quantiles LeRobot records, with their keys.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];

/// Statistics of `rows` (each `dims` long), one value per dimension; `None` for no rows.
/// Quantiles interpolate linearly between order statistics, as numpy's default does.
pub fn vectors<'a>(rows: impl IntoIterator<Item = &'a [f32]>, dims: usize) -> Option<Value> {
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); dims];
    for row in rows {
        for (column, v) in columns.iter_mut().zip(row) {
            column.push(f64::from(*v));
        }
    }
    let count = columns.first().map_or(0, Vec::len);
    if dims == 0 || count == 0 {
        return None;
    }
    for column in &mut columns {
        column.sort_by(f64::total_cmp);
    }
    let per_dim =
        |f: &dyn Fn(&[f64]) -> f64| json!(columns.iter().map(|c| f(c)).collect::<Vec<_>>());
    let mut stats = serde_json::Map::new();
    // Sorted: the first and last are the extremes.
    stats.insert("min".into(), per_dim(&|x| x[0]));
    stats.insert("max".into(), per_dim(&|x| x[x.len() - 1]));
    stats.insert("mean".into(), per_dim(&mean));
    stats.insert(
        "std".into(),
        per_dim(&|x| {
            let m = mean(x);
            (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
        }),
    );
    for (q, key) in QUANTILES {
        stats.insert(
            key.into(),
            per_dim(&|sorted| {
                let at = q * (sorted.len() - 1) as f64;
                let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
                sorted[lo] + (sorted[hi] - sorted[lo]) * (at - lo as f64)
            }),
        );
    }
    stats.insert("count".into(), json!([count]));
    Some(Value::Object(stats))
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Per-channel statistics of packed RGB `frames` over all their pixels, on the [0, 1] scale
/// (`count` is the number of frames, as LeRobot counts images); `None` for no frames. Exact:
/// 8-bit pixels make a 256-bin histogram per channel, and a quantile is the first value whose
/// cumulative count reaches it.
pub fn images<'a>(frames: impl IntoIterator<Item = &'a [u8]>) -> Option<Value> {
    let mut histogram = [[0u64; 256]; 3];
    let mut count = 0u64;
    for frame in frames {
        count += 1;
        for pixel in frame.chunks_exact(3) {
            for (channel, value) in pixel.iter().enumerate() {
                histogram[channel][usize::from(*value)] += 1;
            }
        }
    }
    let pixels: u64 = histogram[0].iter().sum();
    if count == 0 || pixels == 0 {
        return None;
    }
    let per_channel = |f: &dyn Fn(&[u64; 256]) -> f64| -> Value {
        json!(histogram.iter().map(|h| [[f(h)]]).collect::<Vec<_>>())
    };
    let level = |v: usize| v as f64 / 255.0;
    let mean_of = |h: &[u64; 256]| {
        h.iter()
            .enumerate()
            .map(|(v, n)| level(v) * *n as f64)
            .sum::<f64>()
            / pixels as f64
    };
    let mut stats = serde_json::Map::new();
    stats.insert(
        "min".into(),
        per_channel(&|h| level(h.iter().position(|n| *n > 0).unwrap_or(0))),
    );
    stats.insert(
        "max".into(),
        per_channel(&|h| level(h.iter().rposition(|n| *n > 0).unwrap_or(0))),
    );
    stats.insert("mean".into(), per_channel(&mean_of));
    stats.insert(
        "std".into(),
        per_channel(&|h| {
            let m = mean_of(h);
            let var = h
                .iter()
                .enumerate()
                .map(|(v, n)| (level(v) - m).powi(2) * *n as f64)
                .sum::<f64>()
                / pixels as f64;
            var.sqrt()
        }),
    );
    for (q, key) in QUANTILES {
        stats.insert(
            key.into(),
            per_channel(&|h| {
                let target = q * pixels as f64;
                let mut seen = 0u64;
                let value = h.iter().position(|n| {
                    seen += n;
                    seen as f64 >= target
                });
                level(value.unwrap_or(255))
            }),
        );
    }
    stats.insert("count".into(), json!([count]));
    Some(Value::Object(stats))
}

/// The `action`, `observation.state` and `observation.image` statistics of `rows`, as
/// LeRobot's `compute_stats` writes them.
pub fn of_frames(
    rows: &[&Frame],
    action_dims: usize,
    state_dims: usize,
) -> serde_json::Map<String, Value> {
    let mut stats = serde_json::Map::new();
    let features = [
        (
            "action",
            vectors(rows.iter().map(|f| f.action.as_slice()), action_dims),
        ),
        (
            "observation.state",
            vectors(rows.iter().map(|f| f.state.as_slice()), state_dims),
        ),
        (
            "observation.image",
            images(rows.iter().map(|f| f.image.as_slice())),
        ),
    ];
    for (name, value) in features {
        if let Some(value) = value {
            stats.insert(name.into(), value);
        }
    }
    stats
}

/// One `stats/FEATURE/STAT` column per statistic, a row per episode: lists of doubles
/// (`[3][1][1]` nested for images), `count` a list of one integer.
pub fn episode_columns(dataset: &Dataset) -> Vec<(String, ArrayRef)> {
    let (a, s) = (
        dataset.meta.action_names.len(),
        dataset.meta.state_names.len(),
    );
    let per_episode: Vec<serde_json::Map<String, Value>> = dataset
        .episodes
        .iter()
        .map(|e| of_frames(&e.transitions().collect::<Vec<_>>(), a, s))
        .collect();
    let Some(first) = per_episode.first() else {
        return Vec::new();
    };
    let mut columns = Vec::new();
    for (feature, stats) in first {
        let Some(stats) = stats.as_object() else {
            continue;
        };
        for stat in stats.keys() {
            let values: Vec<&Value> = per_episode
                .iter()
                .map(|e| &e[feature][stat.as_str()])
                .collect();
            columns.push((
                format!("stats/{feature}/{stat}"),
                list_column(&values, stat == "count"),
            ));
        }
    }
    columns
}

/// A list column from JSON arrays of numbers, nested as deep as they are (1 or 3).
fn list_column(values: &[&Value], integers: bool) -> ArrayRef {
    use arrow::array::{Float64Builder, Int64Builder, ListBuilder};
    let numbers = |v: &Value| -> Vec<f64> {
        v.as_array()
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_default()
    };
    if integers {
        let mut b = ListBuilder::new(Int64Builder::new());
        for v in values {
            b.values()
                .append_slice(&numbers(v).iter().map(|&x| x as i64).collect::<Vec<_>>());
            b.append(true);
        }
        return Arc::new(b.finish());
    }
    let nested = values
        .first()
        .and_then(|v| v.get(0))
        .is_some_and(Value::is_array);
    if !nested {
        let mut b = ListBuilder::new(Float64Builder::new());
        for v in values {
            b.values().append_slice(&numbers(v));
            b.append(true);
        }
        return Arc::new(b.finish());
    }
    // Images: [channel][1][1].
    let mut b = ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
    for v in values {
        for channel in v.as_array().into_iter().flatten() {
            for row in channel.as_array().into_iter().flatten() {
                b.values().values().values().append_slice(&numbers(row));
                b.values().values().append(true);
            }
            b.values().append(true);
        }
        b.append(true);
    }
    Arc::new(b.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_quantiles_interpolate_as_numpy_does() {
        let rows: Vec<[f32; 2]> = (0..=10).map(|i| [i as f32, -(i as f32)]).collect();
        let stats = vectors(rows.iter().map(|r| r.as_slice()), 2).unwrap();
        // numpy.quantile(range(11), [0.01, 0.5, 0.99]) = 0.1, 5, 9.9
        let q = |key: &str| stats[key][0].as_f64().unwrap();
        assert!((q("q01") - 0.1).abs() < 1e-9 && q("q50") == 5.0 && (q("q99") - 9.9).abs() < 1e-9);
        assert_eq!(stats["min"][1], -10.0);
        assert!((stats["std"][0].as_f64().unwrap() - 10f64.sqrt()).abs() < 1e-9);
        assert_eq!(stats["count"], json!([11]));
        assert!(vectors(std::iter::empty(), 2).is_none());
    }

    #[test]
    fn image_statistics_are_per_channel_on_the_unit_scale() {
        // Two 1x2 frames: red channel 0 and 255 in equal parts, green 51, blue 255.
        let frames = [
            vec![0u8, 51, 255, 255, 51, 255],
            vec![0, 51, 255, 255, 51, 255],
        ];
        let stats = images(frames.iter().map(Vec::as_slice)).unwrap();
        assert_eq!(stats["mean"], json!([[[0.5]], [[0.2]], [[1.0]]]));
        assert_eq!(stats["std"][0], json!([[0.5]]));
        assert_eq!(stats["q01"][0], json!([[0.0]]));
        assert_eq!(stats["q99"][0], json!([[1.0]]));
        assert_eq!(stats["count"], json!([2]));
    }
}
