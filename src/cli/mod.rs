//! The `flywheel` command line. Errors become exit codes here: 0 ok, 1 a stage failed, 2 bad
//! input or usage.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

mod data;
mod gc;
mod run;
mod status;
mod view;

use gc::gc;
use run::{explain, kinds, plan, run, run_stage};
use status::status;
use view::{report, view};

use crate::pipeline::runner::{self, RunError};
use crate::pipeline::{Override, Pipeline, Registry, SpecError};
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
    Ok(remote::local_root(&named.to_string_lossy()).map_err(|e| Usage(e.to_string()))?)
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
            let job = runner::StageJob {
                stage: &stage,
                fingerprint: &fingerprint,
                run_id: &run_id,
                log: &log,
                fresh,
            };
            run_stage(&registry, &target, &job)
        }
        Command::Plan { target, json } => plan(&registry, &target, json),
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
            let mut command = <Cli as clap::CommandFactory>::command();
            clap_complete::generate(shell, &mut command, "flywheel", &mut std::io::stdout());
            Ok(ExitCode::SUCCESS)
        }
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
