//! `view` and `report`: a run's Rerun recordings and its Markdown report with charts.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Result, anyhow};

use super::status::run_record;
use super::{Access, Usage, open_store};
use crate::pipeline::cache::short;
use crate::stages;

pub(super) fn report(run: Option<&str>, store: &Path, out: Option<PathBuf>) -> Result<ExitCode> {
    let store = open_store(store, Access::Read)?;
    let record = run_record(&store, run)?;
    if let Some(run) = run
        && record.run_id != run
    {
        return Err(Usage(format!("no run `{run}` in {}", store.root().display())).into());
    }
    let stages: Vec<crate::viz::report::StageArtifact> = record
        .stages
        .iter()
        .filter_map(|s| {
            Some(crate::viz::report::StageArtifact {
                name: s.name.clone(),
                dir: PathBuf::from(s.artifact.as_ref()?),
                charts: stages::charts(&s.kind),
            })
        })
        .collect();
    let out = out.unwrap_or_else(|| store.runs_dir().join(&record.run_id).join("report"));
    let title = format!("{} (run {})", record.name, record.run_id);
    let path = crate::viz::report::write_report(&title, &stages, &out)?;
    println!("{}", path.display());
    Ok(ExitCode::SUCCESS)
}

/// Every `.rrd` under `dir`, sorted.
pub(super) fn recordings_in(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for path in paths {
        if path.is_dir() {
            recordings_in(&path, out);
        } else if path.extension().is_some_and(|e| e == "rrd") {
            out.push(path);
        }
    }
}

pub(super) fn view(
    target: &str,
    store: &Path,
    print: bool,
    screenshot: Option<&Path>,
    window_size: &str,
) -> Result<ExitCode> {
    let store = open_store(store, Access::Read)?;
    let record = run_record(&store, Some(target))?;
    let is_run = record.run_id == target;
    let mut files = Vec::new();
    for s in &record.stages {
        let template = s.name.split('@').next().unwrap_or(&s.name);
        if (is_run || s.name == target || template == target)
            && let Some(artifact) = &s.artifact
        {
            recordings_in(Path::new(artifact), &mut files);
        }
    }
    // A stage another pipeline's run left out: its newest artifact in the store.
    if files.is_empty()
        && !is_run
        && let Some(newest) = store.manifests_of(target).first()
    {
        eprintln!(
            "`{target}` is not in run {}; its newest artifact is {} (run {}, {})",
            record.run_id,
            short(&newest.fingerprint),
            newest.run_id,
            newest.finished_at
        );
        recordings_in(&store.artifact_dir(target, &newest.fingerprint), &mut files);
    }
    if files.is_empty() {
        return Err(Usage(format!(
            "no Rerun recordings for `{target}` in run {} or among its artifacts in the store",
            record.run_id
        ))
        .into());
    }
    let has_viewer = std::process::Command::new("rerun")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if screenshot.is_some() && !has_viewer {
        // Nothing to fall back on: a script asked for a picture and gets none.
        return Err(anyhow!(
            "--screenshot needs the Rerun viewer on PATH: `pip install rerun-sdk==0.36.3`"
        ));
    }
    if print || !has_viewer {
        for f in &files {
            println!("{}", f.display());
        }
        if !has_viewer && !print {
            eprintln!(
                "the Rerun viewer is not installed: `pip install rerun-sdk==0.36.3`, then `rerun FILE.rrd`"
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(png) = screenshot {
        return take_screenshot(&files, png, window_size);
    }
    let status = std::process::Command::new("rerun").args(&files).status()?;
    Ok(if status.success() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// `files` rendered by a headless viewer into `png`, at `window_size` logical points.
fn take_screenshot(files: &[PathBuf], png: &Path, window_size: &str) -> Result<ExitCode> {
    // Headless: an offscreen viewer on any Vulkan adapter (llvmpipe without a GPU), on a
    // free port so it never meets another viewer; its notices (the software renderer, the
    // port, the files loading) would cover the frames, so only errors are shown.
    let out = std::process::Command::new("rerun")
        .env("RUST_LOG", "error")
        .args([
            "--headless",
            "--renderer",
            "vulkan",
            "--port",
            "auto",
            "--window-size",
        ])
        .arg(window_size)
        .arg("--screenshot-to")
        .arg(png)
        .args(files)
        .output()?;
    if !out.status.success() || !png.exists() {
        return Err(anyhow!(
            "the headless viewer could not take the screenshot ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .filter(|l| l.contains("panicked") || l.contains("rror"))
                .collect::<Vec<_>>()
                .join("; ")
        ));
    }
    println!("{}", png.display());
    Ok(ExitCode::SUCCESS)
}
