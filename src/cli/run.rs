//! `run`, `plan`, `explain` and `kinds`: what a pipeline computes and why.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;

use super::{
    Access, CLUSTER_JOBS, PipelineArgs, RunArgs, Usage, default_jobs, load_with_remote,
    open_remote, open_store,
};
use crate::pipeline::progress::Mode;
use crate::pipeline::runner::{self, StageState};
use crate::pipeline::{Pipeline, PlanState, Registry, Reporter, RunOptions};
use crate::store::Store;

/// `flywheel run`: plans, runs and reports one pipeline.
pub(super) fn run(registry: &Registry, args: RunArgs) -> Result<ExitCode> {
    let RunArgs {
        target,
        jobs,
        from,
        only,
        force,
        dry_run,
        quiet,
        connect,
        json,
        executor,
    } = args;
    let access = if dry_run { Access::Read } else { Access::Write };
    let (mut pipeline, store, remote) = target.load(registry, access)?;
    if let Some(executor) = executor {
        pipeline.set_default_executor(executor.into());
    }
    if let Some(url) = &connect {
        crate::viz::connect(url).map_err(|e| Usage(format!("--connect {e}")))?;
    }
    let jobs = jobs.unwrap_or_else(|| {
        if pipeline.uses_cluster() {
            CLUSTER_JOBS
        } else {
            default_jobs()
        }
    });
    let opts = RunOptions {
        jobs,
        force,
        from,
        only,
        remote,
        // Once a cluster run's jobs are cancelled, the signal's exit code (130 or 143).
        on_interrupt: Some(|signal| std::process::exit(128 + signal)),
    };
    if dry_run {
        print_plan(&pipeline, &store, &opts, false)?;
        return Ok(ExitCode::SUCCESS);
    }
    let reporter = Reporter::new(Mode::detect(quiet));
    let summary = runner::run(&pipeline, &store, &opts, &target.set, &reporter)?;
    let counts = |s: StageState| {
        summary
            .record
            .stages
            .iter()
            .filter(|r| r.state == s)
            .count()
    };
    reporter.event(&format!(
        "run {}: {} done, {} cached, {} failed, {} skipped",
        summary.run_id,
        counts(StageState::Done),
        counts(StageState::Cached),
        counts(StageState::Failed),
        counts(StageState::Skipped),
    ));
    if json {
        println!("{}", serde_json::to_string_pretty(&summary.record)?);
    }
    Ok(if summary.failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `flywheel kinds`: the stage kinds this binary knows.
/// One stage of a pipeline, as a cluster job runs it (`flywheel run-stage`).
pub(super) fn run_stage(
    registry: &Registry,
    target: &PipelineArgs,
    job: &runner::StageJob<'_>,
) -> Result<ExitCode> {
    let (pipeline, store, remote) = target.load(registry, Access::Read)?;
    let reporter = Reporter::new(Mode::Lines);
    runner::run_stage(&pipeline, &store, remote.as_ref(), job, &reporter)?;
    Ok(ExitCode::SUCCESS)
}

/// `flywheel plan`: which stages are cached, stale (and why) or new.
pub(super) fn plan(registry: &Registry, target: &PipelineArgs, json: bool) -> Result<ExitCode> {
    let (pipeline, store, remote) = target.load(registry, Access::Read)?;
    let opts = RunOptions {
        remote,
        ..RunOptions::default()
    };
    print_plan(&pipeline, &store, &opts, json)?;
    Ok(ExitCode::SUCCESS)
}

pub(super) fn kinds(registry: &Registry, json: bool) -> Result<ExitCode> {
    if json {
        let kinds: Vec<serde_json::Value> = registry
            .kinds()
            .map(|k| {
                serde_json::json!({
                    "kind": k.kind(), "version": k.version(), "about": k.about()
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&kinds)?);
    } else {
        for k in registry.kinds() {
            println!("{:<10} v{}  {}", k.kind(), k.version(), k.about());
        }
    }
    Ok(ExitCode::SUCCESS)
}

pub(super) fn print_plan(
    pipeline: &Pipeline,
    store: &Store,
    opts: &RunOptions,
    json: bool,
) -> Result<()> {
    let entries = runner::plan(pipeline, store, opts)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&entries)?);
        return Ok(());
    }
    println!(
        "pipeline `{}` ({} stages), store {}",
        pipeline.name,
        entries.len(),
        store.root().display()
    );
    let width = entries.iter().map(|e| e.name.len()).max().unwrap_or(0);
    for e in &entries {
        let state = match e.state {
            PlanState::Cached => "cached",
            PlanState::Stale => "stale",
            PlanState::New => "new",
            PlanState::Skipped => "skipped",
        };
        let after = if e.parents.is_empty() {
            String::new()
        } else {
            format!("  <- {}", e.parents.join(", "))
        };
        println!("  {state:<7} {:<width$}  {:<8}{after}", e.name, e.kind);
        for r in &e.reasons {
            println!("          {:<width$}    {r}", "");
        }
    }
    Ok(())
}

pub(super) fn explain(
    registry: &Registry,
    args: &[String],
    set: &[String],
    store: Option<&Path>,
) -> Result<ExitCode> {
    let (pipeline, store, remote, stage) = match args {
        [pipeline, stage] => {
            let (p, s, r) =
                load_with_remote(registry, Path::new(pipeline), set, store, Access::Read)?;
            (p, s, r, stage.clone())
        }
        [stage] => {
            let named = store.map_or_else(|| PathBuf::from("artifacts"), Path::to_path_buf);
            let (root, bucket) = open_remote(&named)?;
            let last = runner::last_run_with(&open_store(&root, Access::Read)?, bucket.as_ref())?
                .ok_or_else(|| {
                Usage(format!(
                    "no run recorded in {}; name the pipeline: flywheel explain PIPELINE STAGE",
                    named.display()
                ))
            })?;
            let mut all = last.overrides.clone();
            all.extend(set.iter().cloned());
            let (p, s, r) = load_with_remote(
                registry,
                Path::new(&last.pipeline),
                &all,
                Some(&named),
                Access::Read,
            )?;
            (p, s, r, stage.clone())
        }
        _ => return Err(Usage("explain takes [PIPELINE] STAGE".into()).into()),
    };
    let selected = pipeline.select(&stage);
    if selected.is_empty() {
        return Err(Usage(format!(
            "no stage `{stage}` in {}",
            pipeline.source.display()
        ))
        .into());
    }
    let opts = RunOptions {
        remote,
        ..RunOptions::default()
    };
    let entries = runner::plan(&pipeline, &store, &opts)?;
    for i in selected {
        let e = &entries[i];
        match e.state {
            PlanState::Cached => println!(
                "{}: cached, fingerprint {} matches {}",
                e.name,
                e.fingerprint.as_deref().unwrap_or(""),
                e.artifact
                    .as_ref()
                    .map(|a| a.display().to_string())
                    .unwrap_or_default()
            ),
            PlanState::New => println!(
                "{}: new, no artifact of this stage in {}",
                e.name,
                store.root().display()
            ),
            _ => {
                println!("{}: stale, it will run because:", e.name);
                for r in &e.reasons {
                    println!("  - {r}");
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
