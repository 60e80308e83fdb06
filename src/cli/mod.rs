//! The `flywheel` command line. Errors become exit codes here: 0 ok, 1 a stage failed, 2 bad
//! input or usage.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Result, anyhow};
use clap::{Args, Parser, Subcommand};

mod data;

use crate::pipeline::cache::short;
use crate::pipeline::progress::Mode;
use crate::pipeline::runner::{self, RunError, StageState};
use crate::pipeline::{Override, Pipeline, PlanState, Registry, Reporter, RunOptions, SpecError};
use crate::stages;
use crate::store::Store;
use crate::store::remote::{self, Remote};

#[derive(Parser)]
#[command(
    name = "flywheel",
    version,
    about = "World-model RL for robot manipulation: one YAML, cached stages, rounds"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Clone)]
struct PipelineArgs {
    /// The pipeline file (e.g. pipelines/smoke.yaml).
    pipeline: PathBuf,
    /// Override a parameter: STAGE.params.KEY=VALUE (VALUE is YAML), STAGE.seed=N or seed=N.
    #[arg(long = "set", value_name = "STAGE.params.KEY=VALUE")]
    set: Vec<String>,
    /// Use this artifact store instead of the pipeline's `store`.
    #[arg(long, value_name = "DIR")]
    store: Option<PathBuf>,
}

/// `flywheel run`'s arguments.
#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    target: PipelineArgs,
    /// How many stages may run at once (default: the cores here; with stages on a
    /// cluster, 32 jobs).
    #[arg(long, short,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    jobs: Option<usize>,
    /// Rerun this stage and everything downstream of it.
    #[arg(long, value_name = "STAGE")]
    from: Option<String>,
    /// Run only this stage (repeatable); its upstream must be cached.
    #[arg(long, value_name = "STAGE")]
    only: Vec<String>,
    /// Rerun this stage even if cached (repeatable).
    #[arg(long, value_name = "STAGE")]
    force: Vec<String>,
    /// Print the plan and run nothing.
    #[arg(long)]
    dry_run: bool,
    /// Print errors and warnings only.
    #[arg(long, short)]
    quiet: bool,
    /// Also stream the recordings stages write to a running Rerun viewer, live.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    connect: Option<String>,
    /// Print the run record as JSON on stdout when the run ends (as `status --json`;
    /// events and progress go to stderr).
    #[arg(long)]
    json: bool,
    /// Where the stages that the YAML does not place run: `local` (this process) or
    /// `slurm` (one `sbatch` job each); default: the YAML's `executor.kind`.
    #[arg(long, value_enum)]
    executor: Option<ExecutorArg>,
}

#[derive(Subcommand)]
enum Command {
    /// Run a pipeline: cached stages are reused, the rest run in parallel.
    Run(RunArgs),
    /// A cluster job's command: computes one stage whose inputs are committed, under the lock
    /// of the `flywheel run` that submitted it.
    #[command(hide = true)]
    RunStage {
        #[command(flatten)]
        target: PipelineArgs,
        #[arg(long)]
        stage: String,
        #[arg(long)]
        fingerprint: String,
        #[arg(long)]
        run_id: String,
        #[arg(long)]
        log: PathBuf,
        #[arg(long)]
        fresh: bool,
    },
    /// Show which stages are cached, stale (and why) or new.
    Plan {
        #[command(flatten)]
        target: PipelineArgs,
        /// Print the plan as JSON (one object per stage) instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Say why a stage would rerun: which part of its fingerprint changed.
    Explain {
        /// `[PIPELINE] STAGE`; without PIPELINE, the last run's pipeline and overrides.
        #[arg(num_args = 1..=2, required = true, value_names = ["PIPELINE", "STAGE"])]
        args: Vec<String>,
        /// Override a parameter, as `run --set` does.
        #[arg(long = "set", value_name = "STAGE.params.KEY=VALUE")]
        set: Vec<String>,
        /// Use this artifact store instead of the pipeline's `store`.
        #[arg(long, value_name = "DIR")]
        store: Option<PathBuf>,
    },
    /// Show the last run of a store.
    Status {
        /// Print the run record as JSON.
        #[arg(long)]
        json: bool,
        /// The artifact store to read.
        #[arg(long, value_name = "DIR", default_value = "artifacts")]
        store: PathBuf,
    },
    /// Delete artifacts that no given pipeline (default: pipelines/*.yaml) nor the last run uses.
    Gc {
        /// The pipelines whose artifacts to keep (default: pipelines/*.yaml).
        pipelines: Vec<PathBuf>,
        /// The artifact store to clean (default: the pipelines' `store`).
        #[arg(long, value_name = "DIR")]
        store: Option<PathBuf>,
        /// List what would be deleted.
        #[arg(long)]
        dry_run: bool,
        /// Keep this many of the newest run records (`runs/<id>/`, with their reports and
        /// logs); older ones go, except a live run's.
        #[arg(long, value_name = "N", default_value_t = 20)]
        keep_runs: usize,
        /// Print the result as JSON on stdout (events and progress go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Summarise a trajectory table: episodes, success per behaviour policy, action statistics.
    Inspect {
        /// A trajectory Parquet file or a dataset directory (a `collect` stage's `data`).
        dataset: PathBuf,
        /// Print the result as JSON on stdout (events and progress go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Read recorded trajectories (LeRobot, MCAP, our Parquet) into one trajectory table.
    Ingest {
        /// The source's format.
        #[arg(long, value_enum)]
        format: data::InFormat,
        /// How fields map (repeatable): e.g. `image=observation.images.top` (lerobot),
        /// `action_topic=/cmd_vel`, `rate=10`, `episodes.gap=1.0` (mcap). VALUE is JSON or a string.
        #[arg(long = "map", value_name = "KEY=VALUE")]
        map: Vec<String>,
        /// Resize frames to HxW (or N for NxN).
        #[arg(long, value_name = "HxW")]
        image_size: Option<String>,
        /// The `policy` column of the episodes (default: the format's name).
        #[arg(long)]
        policy: Option<String>,
        /// Dataset directories or files, local or `s3://BUCKET/KEY` (an object, or the
        /// objects under KEY as a directory); several are merged.
        #[arg(required = true)]
        sources: Vec<PathBuf>,
        /// The trajectory table to write.
        #[arg(long, value_name = "FILE.parquet")]
        out: PathBuf,
        /// Print the result as JSON on stdout (events and progress go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Write a trajectory table (a file or dataset directory) as LeRobot v3.0 or MCAP.
    Export {
        /// A trajectory Parquet file or a dataset directory (e.g. a stage's `data`).
        artifact: PathBuf,
        /// The format to write.
        #[arg(long, value_enum)]
        format: data::OutFormat,
        /// MCAP: PNG `foxglove.CompressedImage` frames instead of `RawImage`.
        #[arg(long)]
        compressed: bool,
        /// Keep only these state fields, in this order (e.g. `agent_x,agent_y`: LeRobot's
        /// PushT layout, whose `observation.state` is the agent's position).
        #[arg(long, value_delimiter = ',', value_name = "NAMES")]
        state: Vec<String>,
        /// The LeRobot directory or MCAP file to create.
        #[arg(long)]
        out: PathBuf,
        /// Print the result as JSON on stdout (events and progress go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Open the Rerun recordings of a stage (of the last run, else its newest artifact in the
    /// store) or of every stage of a run.
    View {
        /// A stage name (`world_model`, `train@2`) or a run id.
        target: String,
        /// The artifact store to read.
        #[arg(long, value_name = "DIR", default_value = "artifacts")]
        store: PathBuf,
        /// Only print the recordings' paths.
        #[arg(long)]
        print: bool,
        /// Render the recordings in a headless viewer and save a screenshot (needs the
        /// `rerun` CLI and a Vulkan driver; Mesa's software one works).
        #[arg(long, value_name = "FILE.png", conflicts_with = "print")]
        screenshot: Option<PathBuf>,
        /// The screenshot's size in logical points.
        #[arg(long, value_name = "WxH", default_value = "1280x720")]
        window_size: String,
    },
    /// Write a Markdown report with PNG charts of a run (default: the last one): success with
    /// intervals, learning curves, losses, world-model fidelity.
    Report {
        /// A run id (default: the last run).
        run: Option<String>,
        /// The artifact store to read.
        #[arg(long, value_name = "DIR", default_value = "artifacts")]
        store: PathBuf,
        /// Where to write it (default: the run's record directory, `runs/<id>/report/`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// List the stage kinds.
    Kinds {
        /// Print them as JSON (`[{"kind", "version", "about"}]`).
        #[arg(long)]
        json: bool,
    },
    /// Print the JSON Schema of pipeline files (committed as schemas/pipeline.schema.json).
    Schema,
    /// Print a shell completion script (e.g. `flywheel completions bash > ~/.local/share/bash-completion/completions/flywheel`).
    Completions {
        /// The shell.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
}

/// `run`'s default `--jobs` when stages run as cluster jobs: the cluster, not this machine,
/// bounds how many compute at once.
const CLUSTER_JOBS: usize = 32;

fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

/// Bad input or usage: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Usage(String);

/// `run --executor`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ExecutorArg {
    Local,
    Slurm,
}

impl From<ExecutorArg> for crate::pipeline::spec::ExecutorKind {
    fn from(e: ExecutorArg) -> Self {
        match e {
            ExecutorArg::Local => Self::Local,
            ExecutorArg::Slurm => Self::Slurm,
        }
    }
}

/// Runs the CLI and turns the outcome into an exit code.
pub fn main() -> ExitCode {
    // `flywheel plan | head` should stop quietly when the reader goes away, as Unix tools do,
    // not panic in `println!` on a broken pipe: restore SIGPIPE's default action, which Rust
    // sets to ignore.
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any thread exists; SIG_DFL is a valid handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    match dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", chain(&e));
            let usage = e.downcast_ref::<SpecError>().is_some()
                || e.downcast_ref::<Usage>().is_some()
                || matches!(e.downcast_ref::<RunError>(), Some(RunError::Usage(_)));
            ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}

/// The error and its causes, each cause once: our errors already print their source in
/// their own message, so a cause already said is not repeated.
fn chain(error: &anyhow::Error) -> String {
    let mut text = error.to_string();
    for cause in error.chain().skip(1) {
        let said = cause.to_string();
        if !text.contains(&said) {
            text = format!("{text}: {said}");
        }
    }
    text
}

fn parse_overrides(set: &[String]) -> Result<Vec<Override>> {
    set.iter()
        .map(|s| {
            s.parse::<Override>()
                .map_err(|e| Usage(format!("--set: {e}")).into())
        })
        .collect()
}

impl PipelineArgs {
    /// The pipeline, its store, and the bucket the store caches when it is `s3://`.
    fn load(
        &self,
        registry: &Registry,
        access: Access,
    ) -> Result<(Pipeline, Store, Option<Remote>)> {
        load_with_remote(
            registry,
            &self.pipeline,
            &self.set,
            self.store.as_deref(),
            access,
        )
    }
}

/// How a command uses its store.
#[derive(Clone, Copy)]
enum Access {
    /// `run`: the store is created (and marked) if missing.
    Write,
    /// `plan`, `explain`, `status`, ...: nothing is created.
    Read,
}

fn open_store(root: &Path, access: Access) -> Result<Store> {
    let opened = match access {
        Access::Write => Store::open(root),
        Access::Read => Store::open_existing(root),
    };
    opened.map_err(|e| match e {
        crate::store::StoreError::NotAStore { .. } => Usage(e.to_string()).into(),
        // The place the user named cannot hold a store (unwritable, under a file, ...): a bad
        // argument, not a failed run.
        crate::store::StoreError::Io { .. } => {
            Usage(format!("cannot use {} as a store: {e}", root.display())).into()
        }
        other => anyhow::Error::new(other).context(format!("opening store {}", root.display())),
    })
}

fn load(
    registry: &Registry,
    path: &Path,
    set: &[String],
    store: Option<&Path>,
    access: Access,
) -> Result<(Pipeline, Store)> {
    let (pipeline, store, _) = load_with_remote(registry, path, set, store, access)?;
    Ok((pipeline, store))
}

/// The pipeline and its store: a directory, or for `s3://BUCKET/PREFIX` the bucket with the
/// local store that caches it.
fn load_with_remote(
    registry: &Registry,
    path: &Path,
    set: &[String],
    store: Option<&Path>,
    access: Access,
) -> Result<(Pipeline, Store, Option<Remote>)> {
    let pipeline = Pipeline::load(path, &parse_overrides(set)?, registry)?;
    let named = store.map_or_else(|| pipeline.store.clone(), Path::to_path_buf);
    let (root, remote) = open_remote(&named)?;
    let store = open_store(
        &root,
        if remote.is_some() {
            Access::Write
        } else {
            access
        },
    )?;
    Ok((pipeline, store, remote))
}

/// `s3://...` opens the bucket and names its local cache; anything else is a directory.
fn open_remote(named: &Path) -> Result<(PathBuf, Option<Remote>)> {
    let text = named.to_string_lossy();
    if !remote::is_remote(&text) {
        return Ok((named.to_path_buf(), None));
    }
    let remote = Remote::open(&text).map_err(|e| Usage(e.to_string()))?;
    Ok((remote.cache_dir(), Some(remote)))
}

fn dispatch(cli: Cli) -> Result<ExitCode> {
    let registry = stages::builtin();
    match cli.command {
        Command::Run(args) => run(&registry, args),
        Command::RunStage {
            target,
            stage,
            fingerprint,
            run_id,
            log,
            fresh,
        } => {
            let (pipeline, store, remote) = target.load(&registry, Access::Read)?;
            let reporter = Reporter::new(Mode::Lines);
            let job = runner::StageJob {
                stage: &stage,
                fingerprint: &fingerprint,
                run_id: &run_id,
                log: &log,
                fresh,
            };
            runner::run_stage(&pipeline, &store, remote.as_ref(), &job, &reporter)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Plan { target, json } => {
            let (pipeline, store, remote) = target.load(&registry, Access::Read)?;
            let opts = RunOptions {
                remote,
                ..RunOptions::default()
            };
            print_plan(&pipeline, &store, &opts, json)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Explain { args, set, store } => explain(&registry, &args, &set, store.as_deref()),
        Command::Status { json, store } => status(&store, json),
        Command::Gc {
            pipelines,
            store,
            dry_run,
            keep_runs,
            json,
        } => gc(&registry, pipelines, store, dry_run, keep_runs, json),
        Command::Inspect { dataset, json } => inspect(&dataset, json),
        Command::Ingest {
            format,
            map,
            image_size,
            policy,
            sources,
            out,
            json,
        } => data::ingest(
            format,
            &map,
            image_size.as_deref(),
            policy,
            &sources,
            &out,
            json,
        ),
        Command::Export {
            artifact,
            format,
            compressed,
            state,
            out,
            json,
        } => data::export(&artifact, format, compressed, &state, &out, json),
        Command::View {
            target,
            store,
            print,
            screenshot,
            window_size,
        } => view(&target, &store, print, screenshot.as_deref(), &window_size),
        Command::Report { run, store, out } => report(run.as_deref(), &store, out),
        Command::Kinds { json } => kinds(&registry, json),
        Command::Schema => {
            print!("{}", crate::pipeline::schema::pipeline_schema(&registry));
            Ok(ExitCode::SUCCESS)
        }
        Command::Completions { shell } => {
            use clap::CommandFactory;
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "flywheel",
                &mut std::io::stdout(),
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `flywheel run`: plans, runs and reports one pipeline.
fn run(registry: &Registry, args: RunArgs) -> Result<ExitCode> {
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
fn kinds(registry: &Registry, json: bool) -> Result<ExitCode> {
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

fn print_plan(pipeline: &Pipeline, store: &Store, opts: &RunOptions, json: bool) -> Result<()> {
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

fn explain(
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

fn status(store: &Path, json: bool) -> Result<ExitCode> {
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
        s.problem = match (store.lookup(&s.name, &fp), &remote) {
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
    let problems = record.stages.iter().filter(|s| s.problem.is_some()).count();
    if json {
        println!("{}", serde_json::to_string_pretty(&record)?);
        return Ok(ExitCode::SUCCESS);
    }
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
    if problems > 0 {
        println!(
            "{problems} artifacts of this run are missing or damaged: the next run recomputes them"
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `gc --store s3://...`: deletes the bucket's artifacts that none of the pipelines (nor this
/// machine's last run) uses, and the data of writers that lost a race; an artifact a live
/// lease says is being computed is left alone. The local cache is a store of its own
/// (`gc --store CACHE_DIR`).
fn gc_bucket(
    registry: &Registry,
    pipelines: &[PathBuf],
    store: &Path,
    dry_run: bool,
    keep_runs: usize,
    json: bool,
) -> Result<ExitCode> {
    let mut keep: HashSet<(String, String)> = HashSet::new();
    let mut bucket: Option<(Store, Remote)> = None;
    for path in pipelines {
        let (pipeline, local, remote) =
            load_with_remote(registry, path, &[], Some(store), Access::Read)?;
        let Some(remote) = remote else { continue };
        let opts = RunOptions {
            remote: Some(remote.clone()),
            ..RunOptions::default()
        };
        for e in runner::plan(&pipeline, &local, &opts)? {
            if let Some(fp) = e.fingerprint {
                keep.insert((e.name, fp));
            }
        }
        bucket = Some((local, remote));
    }
    let (local, remote) = match bucket {
        Some(b) => b,
        None => {
            let (root, remote) = open_remote(store)?;
            let remote = remote.ok_or_else(|| anyhow!("{} is not a bucket", store.display()))?;
            (open_store(&root, Access::Read)?, remote)
        }
    };
    keep_last_run(&local, Some(&remote), &mut keep)?;
    let mut removals = Removals::new(dry_run, json);
    // Run records beyond the newest `keep_runs` that have ended (a running one's state is
    // left alone: no lock in a bucket says whether it is still alive).
    let ids = remote.run_ids()?;
    for id in &ids[..ids.len().saturating_sub(keep_runs.max(1))] {
        let ended = match remote.run_file(id, "state.json")? {
            Some(bytes) => serde_json::from_slice::<crate::pipeline::RunRecord>(&bytes)
                .map_or(true, |r| r.state != crate::pipeline::RunState::Running),
            None => true,
        };
        if ended {
            removals.say(format!("{}/runs/{id}", remote.url()));
            if !dry_run {
                remote.delete_run(id)?;
            }
        }
    }
    for artifact in remote.artifacts()? {
        if artifact.leased {
            continue;
        }
        let kept = keep.contains(&(artifact.stage.clone(), artifact.fingerprint.clone()));
        let doomed: Vec<&(String, u64)> = match (&artifact.published, kept) {
            (_, false) => artifact.objects.iter().collect(),
            // Kept: only the files of writers whose manifest lost the race, and leases.
            (Some(data), true) => {
                let ours = format!("{}/{}/{data}/", artifact.stage, artifact.fingerprint);
                artifact
                    .objects
                    .iter()
                    .filter(|(k, _)| !k.starts_with(&ours) && !k.ends_with("/manifest.json"))
                    .collect()
            }
            (None, true) => Vec::new(),
        };
        if doomed.is_empty() {
            continue;
        }
        if !kept {
            removals.count += 1;
        }
        removals.bytes += doomed.iter().map(|(_, size)| size).sum::<u64>();
        let keys: Vec<String> = doomed.iter().map(|(k, _)| k.clone()).collect();
        let place = format!(
            "{}{}",
            remote.artifact_url(&artifact.stage, &artifact.fingerprint),
            if kept { " (a lost writer's files)" } else { "" }
        );
        removals.say(place);
        if !dry_run {
            remote.delete(&keys)?;
        }
    }
    removals.summary(remote.url())
}

fn gc(
    registry: &Registry,
    pipelines: Vec<PathBuf>,
    store: Option<PathBuf>,
    dry_run: bool,
    keep_runs: usize,
    json: bool,
) -> Result<ExitCode> {
    let pipelines = if pipelines.is_empty() {
        default_pipelines()?
    } else {
        pipelines
    };
    if let Some(s) = &store
        && remote::is_remote(&s.to_string_lossy())
    {
        return gc_bucket(registry, &pipelines, s, dry_run, keep_runs, json);
    }
    let (root, mut keep) = kept_by_pipelines(registry, &pipelines, store)?;
    let store = Store::open_marked(&root).map_err(|e| Usage(e.to_string()))?;
    // No run may be live while gc deletes: every run holds the store shared.
    let exclusive = store.hold_exclusive()?;
    keep_last_run(&store, None, &mut keep)?;
    let mut removals = Removals::new(dry_run, json);
    remove_unused(&store, &keep, keep_runs, &mut removals);
    if !dry_run {
        store.prune_locks(&exclusive);
    }
    removals.summary(&root.display().to_string())
}

/// `gc`'s pipelines when none are given: `pipelines/*.yaml` (and `.yml`), sorted.
fn default_pipelines() -> Result<Vec<PathBuf>> {
    let mut found: Vec<PathBuf> = std::fs::read_dir("pipelines")
        .map_err(|e| {
            Usage(format!(
                "no pipelines given and no pipelines/ directory: {e}"
            ))
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
        .collect();
    found.sort();
    Ok(found)
}

/// The store gc sweeps (`store`, else the first pipeline's) and the `(stage, fingerprint)`
/// pairs that the pipelines on that store would use; pipelines on other stores are not
/// about it.
fn kept_by_pipelines(
    registry: &Registry,
    pipelines: &[PathBuf],
    store: Option<PathBuf>,
) -> Result<(PathBuf, HashSet<(String, String)>)> {
    let mut keep = HashSet::new();
    let mut store_root = store.clone();
    for path in pipelines {
        let (pipeline, s) = load(registry, path, &[], store.as_deref(), Access::Read)?;
        match &store_root {
            Some(root) if root != s.root() => continue,
            Some(_) => {}
            None => store_root = Some(s.root().to_path_buf()),
        }
        for e in runner::plan(&pipeline, &s, &RunOptions::default())? {
            if let Some(fp) = e.fingerprint {
                keep.insert((e.name, fp));
            }
        }
    }
    let root = store_root.ok_or_else(|| anyhow!("no pipeline and no --store"))?;
    Ok((root, keep))
}

/// Adds the artifacts of the last run recorded in the store (or its bucket) to `keep`:
/// `status` reads them.
fn keep_last_run(
    store: &Store,
    remote: Option<&Remote>,
    keep: &mut HashSet<(String, String)>,
) -> Result<()> {
    if let Some(last) = runner::last_run_with(store, remote)? {
        keep.extend(
            last.stages
                .into_iter()
                .filter_map(|s| Some((s.name, s.fingerprint?))),
        );
    }
    Ok(())
}

/// Removes (or, dry, lists) the local store's artifacts outside `keep`, checkpoints no kept
/// artifact is still being computed from, leftovers of interrupted writes and all but the
/// newest `keep_runs` run records (at least the newest: `status` and gc itself read it).
fn remove_unused(
    store: &Store,
    keep: &HashSet<(String, String)>,
    keep_runs: usize,
    removals: &mut Removals,
) {
    let dry_run = removals.dry_run;
    for (stage, fp) in store.all_artifacts() {
        if keep.contains(&(stage.clone(), fp.clone())) {
            continue;
        }
        let dir = store.artifact_dir(&stage, &fp);
        if !dry_run {
            match store.remove(&stage, &fp) {
                Ok(b) => removals.bytes += b,
                Err(e) => {
                    eprintln!("warning: {e}");
                    continue;
                }
            }
        }
        removals.say(dir.display().to_string());
        removals.count += 1;
    }
    // A checkpoint only matters while its artifact is still to be computed by some pipeline.
    let checkpoints = store
        .checkpoint_dirs()
        .into_iter()
        .filter(|(stage, fp, _)| {
            !keep.contains(&(stage.clone(), fp.clone())) && !store.is_being_written(stage, fp)
        })
        .map(|(_, _, dir)| dir);
    let runs = runner::stale_runs(store, keep_runs.max(1));
    for dir in checkpoints.chain(store.leftovers()).chain(runs) {
        removals.say(dir.display().to_string());
        if !dry_run {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

/// What gc removed (or, with `--dry-run`, would): each place printed as it goes unless
/// `json`, then [`Removals::summary`].
struct Removals {
    dry_run: bool,
    json: bool,
    /// Artifacts removed.
    count: usize,
    bytes: u64,
    places: Vec<String>,
}

impl Removals {
    fn new(dry_run: bool, json: bool) -> Removals {
        Removals {
            dry_run,
            json,
            count: 0,
            bytes: 0,
            places: Vec::new(),
        }
    }

    fn verb(&self) -> &'static str {
        if self.dry_run {
            "would remove"
        } else {
            "removed"
        }
    }

    fn say(&mut self, place: String) {
        if !self.json {
            println!("{} {place}", self.verb());
        }
        self.places.push(place);
    }

    /// `gc`'s last word: the JSON result, or one line of what it removed (or would).
    fn summary(self, store: &str) -> Result<ExitCode> {
        if self.json {
            let result = serde_json::json!({
                "store": store,
                "dry_run": self.dry_run,
                "artifacts": self.count,
                "bytes": self.bytes,
                "paths": self.places,
            });
            println!("{}", serde_json::to_string_pretty(&result)?);
        } else {
            println!(
                "{} {} artifacts ({:.1} MB) from {store}",
                self.verb(),
                self.count,
                self.bytes as f64 / 1e6
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}

fn inspect(dataset: &Path, json: bool) -> Result<ExitCode> {
    let table = crate::data::locate::find_table(dataset).map_err(|e| Usage(e.to_string()))?;
    let summary = crate::data::inspect::summarize(&table).map_err(|e| Usage(e.to_string()))?;
    if json {
        let mut value = summary.to_json();
        value["path"] = table.display().to_string().into();
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{}: {} episodes, {} transitions",
        table.display(),
        summary.episodes,
        summary.transitions
    );
    println!("{}", summary.per_policy);
    println!("action statistics (transitions only):");
    println!("{}", summary.actions);
    Ok(ExitCode::SUCCESS)
}

/// The run named `target` when it is a run id, else the last run, its artifacts in `store`
/// as it is now (a copied or moved store's record names where the run wrote them).
fn run_record(store: &Store, target: Option<&str>) -> Result<crate::pipeline::RunRecord> {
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

fn report(run: Option<&str>, store: &Path, out: Option<PathBuf>) -> Result<ExitCode> {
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
fn recordings_in(dir: &Path, out: &mut Vec<PathBuf>) {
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

fn view(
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
        // Headless: an offscreen viewer on any Vulkan adapter (llvmpipe without a GPU), on a
        // free port so it never meets another viewer.
        let out = std::process::Command::new("rerun")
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
            .args(&files)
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
        return Ok(ExitCode::SUCCESS);
    }
    let status = std::process::Command::new("rerun").args(&files).status()?;
    Ok(if status.success() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
