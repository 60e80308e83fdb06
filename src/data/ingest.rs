//! Foreign trajectories in: the readers (LeRobot, MCAP, our own Parquet) all end in a
//! [`Dataset`], and several datasets merge into one. The same [`Source`] description serves
//! the `ingest` stage's YAML and `flywheel ingest --map key=value`.

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::dataset::{Dataset, Options};
use super::trajectory::{DataError, TrajectoryReader};
use super::{lerobot, mcap};

/// Where trajectories come from and how their fields map onto ours.
#[derive(Clone, Debug, Deserialize, Serialize, JsonSchema)]
#[serde(tag = "format", rename_all = "lowercase")]
pub enum Source {
    /// A LeRobot dataset directory (v2.0, v2.1 or v3.0).
    Lerobot(lerobot::Mapping),
    /// An MCAP file: a ROS 2 bag or a Foxglove recording.
    Mcap(mcap::Mapping),
    /// Our own trajectory table (a file, or a dataset directory holding one).
    Parquet(ParquetSource),
}

/// Our own table needs no mapping; the empty struct makes a stray key an error, not a no-op.
#[derive(Clone, Debug, Default, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ParquetSource {}

impl Source {
    pub fn format(&self) -> &'static str {
        match self {
            Source::Lerobot(_) => "lerobot",
            Source::Mcap(_) => "mcap",
            Source::Parquet(_) => "parquet",
        }
    }
}

/// Reads one source.
pub fn read(source: &Source, path: &Path, options: &Options) -> Result<Dataset, DataError> {
    if options
        .image_size
        .is_some_and(|[h, w]| h == 0 || w == 0 || h.max(w) > 4096)
    {
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            message: format!("image_size {:?} is outside 1..=4096", options.image_size),
        });
    }
    let dataset = match source {
        Source::Lerobot(mapping) => lerobot::read(path, mapping, options)?,
        Source::Mcap(mapping) => mcap::read(path, mapping, options)?,
        Source::Parquet(_) => {
            let mut dataset = load(path)?;
            if let Some(size) = options.image_size {
                dataset = resized(dataset, size);
            }
            dataset
        }
    };
    checked(dataset, path)
}

/// What every source must give: at least one transition, and finite actions and rewards.
fn checked(dataset: Dataset, path: &Path) -> Result<Dataset, DataError> {
    let invalid = |message: String| DataError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    if !dataset.episodes.iter().any(|e| e.frames.len() > 1) {
        return Err(invalid(format!(
            "no transitions: {} episodes with {} frames in all",
            dataset.episodes.len(),
            dataset
                .episodes
                .iter()
                .map(|e| e.frames.len())
                .sum::<usize>()
        )));
    }
    for e in &dataset.episodes {
        for (i, f) in e.frames.iter().enumerate() {
            if let Some(field) = f.non_finite() {
                return Err(invalid(format!(
                    "episode {} frame {i}: `{field}` holds a non-finite value",
                    e.index
                )));
            }
        }
    }
    Ok(dataset)
}

fn resized(mut dataset: Dataset, [height, width]: [u32; 2]) -> Dataset {
    let (h, w) = (dataset.meta.image_height, dataset.meta.image_width);
    if (h, w) == (height, width) {
        return dataset;
    }
    for frame in dataset
        .episodes
        .iter_mut()
        .flat_map(|e| e.frames.iter_mut())
    {
        let rgb = super::frames::Rgb {
            width: w,
            height: h,
            pixels: std::mem::take(&mut frame.image),
        };
        frame.image = rgb.fit(Some([height, width])).pixels;
    }
    dataset.meta.image_height = height;
    dataset.meta.image_width = width;
    dataset
}

/// Writes a dataset as our trajectory table at `path` (atomically); returns the row count.
pub fn save(dataset: Dataset, path: &Path) -> Result<u64, DataError> {
    let mut writer = super::trajectory::TrajectoryWriter::create(path, dataset.meta)?;
    for episode in dataset.episodes {
        writer.write(episode)?;
    }
    writer.finish()
}

/// Reads our trajectory table (a file or a dataset directory).
pub fn load(path: &Path) -> Result<Dataset, DataError> {
    let (meta, episodes) = TrajectoryReader::read_all(&super::locate::find_table(path)?)?;
    Ok(Dataset {
        meta,
        episodes,
        alignment: None,
    })
}

/// Why datasets could not be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("no sources to merge")]
    Empty,
    #[error(
        "cannot merge `{name}` into `{first}`: {what} {theirs} vs {ours} (set the same \
         image_size / mapping for every source)"
    )]
    Mismatch {
        name: String,
        first: String,
        what: &'static str,
        ours: String,
        theirs: String,
    },
}

/// Merges datasets into one: same frame size, fps, state and action names; tasks united,
/// action bounds widened, episodes renumbered in order. `names` label the datasets in errors.
pub fn merge(parts: Vec<(String, Dataset)>) -> Result<Dataset, MergeError> {
    let mut parts = parts.into_iter();
    let Some((first_name, first)) = parts.next() else {
        return Err(MergeError::Empty);
    };
    let mut merged = first;
    for (name, part) in parts {
        let (a, b) = (&merged.meta, &part.meta);
        let mismatch = |what: &'static str, ours: String, theirs: String| {
            Err(MergeError::Mismatch {
                name: name.clone(),
                first: first_name.clone(),
                what,
                ours,
                theirs,
            })
        };
        if (a.image_height, a.image_width) != (b.image_height, b.image_width) {
            return mismatch(
                "frame size",
                format!("{}x{}", a.image_height, a.image_width),
                format!("{}x{}", b.image_height, b.image_width),
            );
        }
        if a.action_names.len() != b.action_names.len() {
            return mismatch(
                "action dimensions",
                a.action_names.len().to_string(),
                b.action_names.len().to_string(),
            );
        }
        if a.state_names.len() != b.state_names.len() {
            return mismatch(
                "state dimensions",
                a.state_names.len().to_string(),
                b.state_names.len().to_string(),
            );
        }
        if a.fps != b.fps {
            return mismatch("fps", a.fps.to_string(), b.fps.to_string());
        }
        let meta = &mut merged.meta;
        for (d, (lo, hi)) in b.action_low.iter().zip(&b.action_high).enumerate() {
            if let (Some(l), Some(h)) = (meta.action_low.get_mut(d), meta.action_high.get_mut(d)) {
                *l = l.min(*lo);
                *h = h.max(*hi);
            }
        }
        for task in &b.tasks {
            if !meta.tasks.contains(task) {
                meta.tasks.push(task.clone());
            }
        }
        merged.episodes.extend(part.episodes);
        merged.alignment = match (merged.alignment, part.alignment) {
            (Some(a), Some(b)) => Some(a.merged(b)),
            (a, b) => a.or(b),
        };
    }
    for (i, episode) in merged.episodes.iter_mut().enumerate() {
        episode.index = i as i64;
    }
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::episode_from_steps;
    use crate::data::dataset::tests::{one_pixel_meta, step};

    #[test]
    fn merge_renumbers_and_checks_shapes() {
        let e = episode_from_steps(7, "a", "p", 10.0, vec![step(0.0, false), step(1.0, true)]);
        let meta = one_pixel_meta(std::slice::from_ref(&e));
        let one = Dataset {
            meta: meta.clone(),
            episodes: vec![e.clone()],
            alignment: None,
        };
        let mut other = one.clone();
        other.meta.tasks = vec!["b".into()];
        other.episodes[0].task = "b".into();
        let merged = merge(vec![("one".into(), one.clone()), ("two".into(), other)]).unwrap();
        assert_eq!(merged.meta.tasks, vec!["a", "b"]);
        let indices: Vec<i64> = merged.episodes.iter().map(|e| e.index).collect();
        assert_eq!(indices, vec![0, 1]);
        let mut wide = one.clone();
        wide.meta.image_width = 2;
        let err = merge(vec![("one".into(), one), ("wide".into(), wide)])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`wide`") && err.contains("frame size"),
            "{err}"
        );
    }

    #[test]
    fn a_source_without_transitions_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let e = episode_from_steps(0, "t", "p", 10.0, vec![step(0.0, false)]);
        let meta = one_pixel_meta(std::slice::from_ref(&e));
        let path = dir.path().join("one_frame.parquet");
        save(
            Dataset {
                meta,
                episodes: vec![e],
                alignment: None,
            },
            &path,
        )
        .unwrap();
        let source = Source::Parquet(ParquetSource {});
        let err = read(&source, &path, &Options::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("one_frame.parquet") && err.contains("no transitions"),
            "{err}"
        );
    }
}
