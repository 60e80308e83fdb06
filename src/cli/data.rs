//! `flywheel ingest` and `flywheel export`: the data readers and writers without a pipeline.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::ValueEnum;

use super::Usage;
use crate::data::dataset::{Dataset, Options};
use crate::data::ingest::{self, Source};
use crate::store::remote::{self, RemoteError};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum InFormat {
    Lerobot,
    Mcap,
    Parquet,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum OutFormat {
    /// A LeRobot v3.0 dataset directory (images as PNG in Parquet).
    Lerobot,
    /// One MCAP file: Foxglove images, JSON actions, rewards and episode markers.
    Mcap,
}

/// A reading recipe from `--map KEY=VALUE` pairs: VALUE is JSON when it parses as JSON (`10`,
/// `true`, `[32, 32]`, `{"gap": 1.0}`), else a string; `a.b=v` nests.
pub fn source_from_map(format: InFormat, pairs: &[String]) -> Result<Source, Usage> {
    let mut object = serde_json::Map::new();
    let name = match format {
        InFormat::Lerobot => "lerobot",
        InFormat::Mcap => "mcap",
        InFormat::Parquet => "parquet",
    };
    object.insert("format".into(), name.into());
    for pair in pairs {
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| Usage(format!("--map {pair}: expected KEY=VALUE")))?;
        let value = serde_json::from_str(value).unwrap_or_else(|_| value.into());
        let mut parts = key.split('.').peekable();
        let mut slot = &mut object;
        while let Some(part) = parts.next() {
            if parts.peek().is_none() {
                slot.insert(part.to_owned(), value);
                break;
            }
            let entry = slot
                .entry(part.to_owned())
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            slot = entry
                .as_object_mut()
                .ok_or_else(|| Usage(format!("--map {pair}: `{part}` is not an object")))?;
        }
    }
    serde_path_to_error::deserialize(serde_json::Value::Object(object)).map_err(|e| {
        let at = e.path().to_string();
        let at = if at == "." {
            String::new()
        } else {
            format!(" `{at}`")
        };
        Usage(format!("--map{at}: {}", e.inner()))
    })
}

fn parse_size(text: &str) -> Result<[u32; 2], Usage> {
    let parsed = match text.split_once('x') {
        Some((h, w)) => h.parse().ok().zip(w.parse().ok()).map(|(h, w)| [h, w]),
        None => text.parse().ok().map(|s| [s, s]),
    };
    parsed.ok_or_else(|| Usage(format!("--image-size {text}: expected HxW or N")))
}

pub fn ingest(
    format: InFormat,
    map: &[String],
    image_size: Option<&str>,
    policy: Option<String>,
    sources: &[PathBuf],
    out: &Path,
    json: bool,
) -> Result<ExitCode> {
    let source = source_from_map(format, map)?;
    // As `export`: an existing path is never replaced.
    if out.exists() {
        return Err(Usage(format!(
            "{}: already exists; choose a new path",
            out.display()
        ))
        .into());
    }
    let options = Options {
        image_size: image_size.map(parse_size).transpose()?,
        policy,
    };
    let started = std::time::Instant::now();
    let mut parts = Vec::new();
    for path in sources {
        // A source in object storage is read from its copy in the local cache.
        let text = path.to_string_lossy();
        let local = if remote::is_remote(&text) {
            Cow::Owned(remote::fetch_source(&text).map_err(|e| match e {
                RemoteError::Url { .. } => anyhow::Error::from(Usage(e.to_string())),
                e => e.into(),
            })?)
        } else {
            Cow::Borrowed(path.as_path())
        };
        let dataset = ingest::read(&source, &local, &options).map_err(|e| Usage(e.to_string()))?;
        if let Some(warning) = dataset.alignment.and_then(|a| a.gap_warning()) {
            eprintln!("warning: {}: {warning}", path.display());
        }
        parts.push((path.display().to_string(), dataset));
    }
    let merged = ingest::merge(parts).map_err(|e| Usage(e.to_string()))?;
    let (episodes, frames) = counts(&merged);
    let (h, w) = (merged.meta.image_height, merged.meta.image_width);
    let alignment = merged.alignment;
    let rows = ingest::save(merged, out).map_err(|e| Usage(e.to_string()))?;
    let seconds = started.elapsed().as_secs_f64();
    if json {
        let mut result = serde_json::json!({
            "out": out.display().to_string(),
            "episodes": episodes,
            "frames": frames,
            "rows": rows,
            "image_size": [h, w],
            "seconds": seconds,
        });
        if let Some(a) = alignment {
            result["camera"] = serde_json::json!({
                "frames": a.frames, "dropped": a.dropped, "duplicated": a.duplicated
            });
        }
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(ExitCode::SUCCESS);
    }
    let camera = alignment.map_or(String::new(), |a| {
        format!(
            "; of the {} camera frames they span, {} dropped, {} duplicated",
            a.frames, a.dropped, a.duplicated
        )
    });
    println!(
        "{}: {episodes} episodes, {frames} frames ({rows} rows, {h}x{w}) in {seconds:.2} s{camera}",
        out.display(),
    );
    Ok(ExitCode::SUCCESS)
}

fn counts(dataset: &Dataset) -> (usize, usize) {
    let frames = dataset.episodes.iter().map(|e| e.frames.len()).sum();
    (dataset.episodes.len(), frames)
}

pub fn export(
    artifact: &Path,
    format: OutFormat,
    compressed: bool,
    state: &[String],
    out: &Path,
    json: bool,
) -> Result<ExitCode> {
    // As `ingest`: an existing path is never replaced, in either format.
    if out.exists() {
        return Err(Usage(format!(
            "{}: already exists; choose a new path",
            out.display()
        ))
        .into());
    }
    let mut dataset = ingest::load(artifact).map_err(|e| Usage(e.to_string()))?;
    if !state.is_empty() {
        dataset
            .keep_state(state, artifact)
            .map_err(|e| Usage(e.to_string()))?;
    }
    let (episodes, frames) = counts(&dataset);
    if episodes == 0 {
        return Err(Usage(format!(
            "{}: the trajectory table has no episodes; there is nothing to export",
            artifact.display()
        ))
        .into());
    }
    match format {
        OutFormat::Lerobot => crate::data::lerobot::write(&dataset, out),
        OutFormat::Mcap => {
            let images = if compressed {
                crate::data::mcap::ImageChannel::Compressed
            } else {
                crate::data::mcap::ImageChannel::Raw
            };
            crate::data::mcap::write(&dataset, out, images)
        }
    }
    .map_err(|e| Usage(e.to_string()))?;
    if json {
        let format = match format {
            OutFormat::Lerobot => "lerobot",
            OutFormat::Mcap => "mcap",
        };
        let result = serde_json::json!({
            "out": out.display().to_string(),
            "format": format,
            "episodes": episodes,
            "frames": frames,
        });
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        println!("{}: {episodes} episodes, {frames} frames", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_pairs_build_a_source() {
        let pairs = [
            "action_topic=/cmd_vel".to_owned(),
            "rate=10".into(),
            "episodes.gap=0.5".into(),
        ];
        let Source::Mcap(m) = source_from_map(InFormat::Mcap, &pairs).unwrap() else {
            panic!("not mcap")
        };
        assert_eq!(m.action_topic.as_deref(), Some("/cmd_vel"));
        assert_eq!(m.rate, Some(10.0));
        assert_eq!(m.episodes, crate::data::mcap::Boundaries::Gap(0.5));
        let err = source_from_map(InFormat::Lerobot, &["imag=x".into()]).unwrap_err();
        assert!(err.0.contains("imag"), "{}", err.0);
        assert!(source_from_map(InFormat::Parquet, &[]).is_ok());
        let err = source_from_map(InFormat::Parquet, &["foo=1".into()]).unwrap_err();
        assert!(err.0.contains("foo"), "{}", err.0);
        assert_eq!(parse_size("32x48").unwrap(), [32, 48]);
        assert!(parse_size("big").is_err());
    }
}
