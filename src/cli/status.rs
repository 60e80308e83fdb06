//! `status`: the last run of a store, its stages and what has become of their artifacts.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;

use super::{Access, Usage, open_remote, open_store};
use crate::pipeline::cache::short;
use crate::pipeline::runner;
use crate::store::Store;

pub(super) fn status(store: &Path, json: bool) -> Result<ExitCode> {
    // A bucket's runs are recorded in it and in the local cache of the machine that ran them:
    // the newest of either is shown.
    let (root, remote) = open_remote(store)?;
    let store = open_store(&root, Access::Read)?;
    let Some(mut record) = runner::last_run_with(&store, remote.as_ref())? else {
        let place = remote.as_ref().map_or_else(
            || store.root().display().to_string(),
            |r| r.url().to_owned(),
        );
        return Err(Usage(format!("no run recorded in {place}")).into());
    };
    check_artifacts(&mut record, &store, remote.as_ref())?;
    let problems = record.stages.iter().filter(|s| s.problem.is_some()).count();
    if json {
        println!("{}", serde_json::to_string_pretty(&record)?);
        return Ok(ExitCode::SUCCESS);
    }
    print_record(&record)?;
    if problems > 0 {
        println!(
            "{problems} artifacts of this run are missing or damaged: the next run recomputes them"
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The run named `target` when it is a run id, else the last run, its artifacts in `store`
/// as it is now (a copied or moved store's record names where the run wrote them).
pub(super) fn run_record(
    store: &Store,
    target: Option<&str>,
) -> Result<crate::pipeline::RunRecord> {
    let state = target.map(|t| store.runs_dir().join(t).join("state.json"));
    let mut record = match state.filter(|s| s.exists()) {
        Some(state) => runner::read_record(&state)?,
        None => runner::last_run(store)?
            .ok_or_else(|| Usage(format!("no run recorded in {}", store.root().display())))?,
    };
    for s in &mut record.stages {
        if let (Some(fp), Some(artifact)) = (&s.fingerprint, &mut s.artifact) {
            *artifact = store.artifact_dir(&s.name, fp).display().to_string();
        }
    }
    Ok(record)
}

/// Points the record's artifacts at this store (a copied or moved store has its own) and
/// notes each stage's problem: missing or damaged now.
fn check_artifacts(
    record: &mut crate::pipeline::RunRecord,
    store: &Store,
    remote: Option<&crate::store::remote::Remote>,
) -> Result<()> {
    // The record is what the run saw; the store is what is there now. Paths are this store's
    // (a copied or moved store has its own), and every artifact is checked against its
    // manifest, as a run would before reusing it; an artifact only the bucket holds is one
    // whose manifest the bucket has (its digests are checked when a run fetches it).
    for s in &mut record.stages {
        let Some(fp) = s.fingerprint.clone() else {
            continue;
        };
        if !matches!(
            s.state,
            runner::StageState::Done | runner::StageState::Cached
        ) {
            continue;
        }
        s.artifact = Some(store.artifact_dir(&s.name, &fp).display().to_string());
        s.problem = match (store.lookup(&s.name, &fp), remote) {
            (crate::store::Lookup::Valid(_), _) => None,
            (crate::store::Lookup::Missing, Some(remote)) if remote.has(&s.name, &fp)? => {
                s.artifact = Some(remote.artifact_url(&s.name, &fp));
                None
            }
            (crate::store::Lookup::Missing, Some(_)) => {
                Some("artifact missing here and in the bucket (removed since the run)".into())
            }
            (crate::store::Lookup::Missing, None) => {
                Some("artifact missing (removed since the run)".into())
            }
            (crate::store::Lookup::Corrupt(reason), _) => {
                Some(format!("artifact damaged: {reason}"))
            }
        };
    }
    Ok(())
}

/// The record as a table: one line per stage, its state, time, fingerprint and artifact or
/// problem.
fn print_record(record: &crate::pipeline::RunRecord) -> Result<()> {
    println!(
        "run {} of `{}` ({}): {}, started {}{}",
        record.run_id,
        record.name,
        record.pipeline,
        record.state,
        record.started_at,
        record
            .finished_at
            .as_ref()
            .map(|f| format!(", finished {f}"))
            .unwrap_or_default()
    );
    let width = record
        .stages
        .iter()
        .map(|s| s.name.len())
        .max()
        .unwrap_or(0);
    for s in &record.stages {
        let state = serde_json::to_value(s.state)?
            .as_str()
            .unwrap_or("")
            .to_owned();
        let job = s
            .job
            .as_ref()
            .map(|j| format!("  ({} job {} {})", j.executor, j.id, j.state))
            .unwrap_or_default();
        println!(
            "  {state:<8} {:<width$}  {:>7}  {}  {}{job}",
            s.name,
            s.duration_s.map(|d| format!("{d:.1}s")).unwrap_or_default(),
            s.fingerprint.as_deref().map(short).unwrap_or(""),
            s.problem
                .as_deref()
                .or(s.error.as_deref())
                .or(s.artifact.as_deref())
                .unwrap_or("")
        );
    }
    Ok(())
}
