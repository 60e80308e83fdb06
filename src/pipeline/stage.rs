//! The contract between the orchestrator and a stage kind.
//!
//! A kind declares typed parameters, the inputs it reads and the outputs it writes, and a
//! version that is bumped whenever its behaviour changes (so old artifacts stop matching).
//! The orchestrator only ever sees the type-erased [`StageKind`], so it stays ignorant of what
//! any kind computes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use schemars::{JsonSchema, Schema, SchemaGenerator};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::progress::Progress;
use crate::store::Checkpoints;

/// What a stage reads and writes, derived from its parameters.
#[derive(Clone, Debug, Default)]
pub struct Ports {
    /// Input names that must be wired.
    pub inputs: Vec<String>,
    /// Input names that may be wired (a stage that can use more than it needs).
    pub optional: Vec<String>,
    /// Whether inputs beyond `inputs` and `optional` are accepted (e.g. "compare any number of
    /// policies").
    pub extra_inputs: bool,
    /// Output names; each becomes a file or directory in the artifact.
    pub outputs: Vec<String>,
}

/// A stage kind with typed parameters.
pub trait Stage: Send + Sync + 'static {
    /// Parameters; unknown keys should be rejected (`#[serde(deny_unknown_fields)]`).
    type Params: DeserializeOwned + Serialize + JsonSchema + Send + Sync + 'static;
    /// The name used as `kind:` in the YAML.
    const KIND: &'static str;
    /// Bump when the same inputs and parameters would now give a different artifact.
    const VERSION: u32;
    /// One line for `flywheel kinds`.
    const ABOUT: &'static str;

    /// Refuses parameter values that fit `Params` but that no run can use (a negative
    /// weight, two options that exclude each other), naming the key when one is to blame;
    /// the graph reports it at that key's line. Default: none.
    fn check(&self, _params: &Self::Params) -> Result<(), Invalid> {
        Ok(())
    }
    /// The inputs and outputs these (checked) parameters give.
    fn ports(&self, params: &Self::Params) -> Ports;
    fn run(&self, params: &Self::Params, ctx: &mut StageContext<'_>) -> Result<(), StageError>;

    /// What else the artifact depends on for these parameters, beyond [`Self::VERSION`]: a
    /// revision of code only some parameters reach (one task's scripted expert). It joins
    /// the canonical parameters as `revision`, so it changes the fingerprint of those
    /// stages alone and `explain` names it. Default: none.
    fn revision(&self, _params: &Self::Params) -> Option<u32> {
        None
    }

    /// What the artifact depends on outside this binary for these parameters (the versions of
    /// the Python packages that define a Gymnasium task), found when the stage is prepared, so
    /// `flywheel plan` fails before anything runs when it cannot be found. It joins the
    /// canonical parameters as `environment`. Default: none.
    fn environment(&self, _params: &Self::Params) -> Result<Option<serde_json::Value>, String> {
        Ok(None)
    }
}

/// Why a stage run failed.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("{context}: {source}")]
    Io {
        context: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Failed(String),
    /// An error of a library the stage runs (a model that would not load, ...), with its
    /// source chain. The stage layer says which library errors convert into it.
    #[error(transparent)]
    Library(Box<dyn std::error::Error + Send + Sync>),
}

impl StageError {
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        StageError::Io {
            context: context.into(),
            source,
        }
    }
}

/// A parameter value a kind refuses ([`Stage::check`]), with the key under `params` to
/// blame where there is one.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct Invalid {
    /// The key's path under `params`, dot-separated (`ppo.kl_coef`; an index as a number).
    pub field: Option<String>,
    pub message: String,
}

impl Invalid {
    /// `field`'s value is refused.
    pub fn at(field: &str, message: impl Into<String>) -> Invalid {
        Invalid {
            field: Some(field.to_owned()),
            message: message.into(),
        }
    }

    /// Several keys together are refused.
    pub fn new(message: impl Into<String>) -> Invalid {
        Invalid {
            field: None,
            message: message.into(),
        }
    }

    /// The same refusal one level down, under `parent` (a nested params struct's own check).
    pub fn under(self, parent: &str) -> Invalid {
        Invalid {
            field: Some(match self.field {
                Some(f) => format!("{parent}.{f}"),
                None => parent.to_owned(),
            }),
            message: self.message,
        }
    }
}

/// A refusal of the params as a whole.
impl From<String> for Invalid {
    fn from(message: String) -> Invalid {
        Invalid::new(message)
    }
}

impl From<&str> for Invalid {
    fn from(message: &str) -> Invalid {
        Invalid::new(message)
    }
}

/// Parameters that do not fit the kind's type, or that its check refuses, with the path
/// inside `params` to blame (empty: the params as a whole).
#[derive(Debug)]
pub struct ParamError {
    pub path: Vec<ParamKey>,
    pub message: String,
}

/// One step of a path inside `params`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ParamKey {
    Key(String),
    Index(usize),
}

impl ParamKey {
    pub fn of_serde(path: &serde_path_to_error::Path) -> Vec<ParamKey> {
        use serde_path_to_error::Segment;
        path.iter()
            .filter_map(|s| match s {
                Segment::Map { key } => Some(ParamKey::Key(key.clone())),
                Segment::Seq { index } => Some(ParamKey::Index(*index)),
                Segment::Enum { .. } | Segment::Unknown => None,
            })
            .collect()
    }

    fn of_field(field: &str) -> Vec<ParamKey> {
        field
            .split('.')
            .map(|k| match k.parse() {
                Ok(i) => ParamKey::Index(i),
                Err(_) => ParamKey::Key(k.to_owned()),
            })
            .collect()
    }

    /// `ppo.kl_coef`, `behaviours[0].policy`.
    pub fn display(path: &[ParamKey]) -> String {
        let mut out = String::new();
        for key in path {
            match key {
                ParamKey::Key(k) if out.is_empty() => out.push_str(k),
                ParamKey::Key(k) => {
                    out.push('.');
                    out.push_str(k);
                }
                ParamKey::Index(i) => out.push_str(&format!("[{i}]")),
            }
        }
        out
    }
}

type RunFn = dyn Fn(&mut StageContext<'_>) -> Result<(), StageError> + Send + Sync;

/// A stage whose parameters have been checked: ready to fingerprint and run.
#[derive(Clone)]
pub struct Prepared {
    /// The parameters after typed parsing and re-serialisation: defaults filled in, numbers
    /// normalised. This is what the fingerprint hashes.
    pub params: serde_json::Value,
    pub ports: Ports,
    run: Arc<RunFn>,
}

impl Prepared {
    pub fn run(&self, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        (self.run)(ctx)
    }
}

/// The type-erased face of a [`Stage`].
pub trait StageKind: Send + Sync {
    fn kind(&self) -> &'static str;
    fn version(&self) -> u32;
    fn about(&self) -> &'static str;
    fn params_schema(&self, generator: &mut SchemaGenerator) -> Schema;
    fn prepare(&self, params: serde_json::Value) -> Result<Prepared, ParamError>;
}

struct Erased<S: Stage>(Arc<S>);

impl<S: Stage> StageKind for Erased<S> {
    fn kind(&self) -> &'static str {
        S::KIND
    }
    fn version(&self) -> u32 {
        S::VERSION
    }
    fn about(&self) -> &'static str {
        S::ABOUT
    }
    fn params_schema(&self, generator: &mut SchemaGenerator) -> Schema {
        generator.subschema_for::<S::Params>()
    }
    fn prepare(&self, params: serde_json::Value) -> Result<Prepared, ParamError> {
        let typed: S::Params =
            serde_path_to_error::deserialize(params).map_err(|e| ParamError {
                path: ParamKey::of_serde(e.path()),
                message: e.inner().to_string(),
            })?;
        self.0.check(&typed).map_err(|e| ParamError {
            path: e
                .field
                .as_deref()
                .map(ParamKey::of_field)
                .unwrap_or_default(),
            message: e.message,
        })?;
        let mut canonical = serde_json::to_value(&typed).map_err(|e| ParamError {
            path: Vec::new(),
            message: e.to_string(),
        })?;
        if let (Some(revision), serde_json::Value::Object(map)) =
            (self.0.revision(&typed), &mut canonical)
        {
            map.insert("revision".into(), revision.into());
        }
        let ports = self.0.ports(&typed);
        let environment = self.0.environment(&typed).map_err(|message| ParamError {
            path: Vec::new(),
            message,
        })?;
        if let (Some(environment), serde_json::Value::Object(map)) = (environment, &mut canonical) {
            map.insert("environment".into(), environment);
        }
        let stage = Arc::clone(&self.0);
        let typed = Arc::new(typed);
        Ok(Prepared {
            params: canonical,
            ports,
            run: Arc::new(move |ctx| stage.run(&typed, ctx)),
        })
    }
}

/// The stage kinds a pipeline may use.
#[derive(Default)]
pub struct Registry {
    kinds: BTreeMap<&'static str, Box<dyn StageKind>>,
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a kind; a second kind with the same name replaces the first.
    pub fn register<S: Stage>(&mut self, stage: S) -> &mut Self {
        self.kinds
            .insert(S::KIND, Box::new(Erased(Arc::new(stage))));
        self
    }

    pub fn get(&self, kind: &str) -> Option<&dyn StageKind> {
        self.kinds.get(kind).map(|k| k.as_ref())
    }

    pub fn kinds(&self) -> impl Iterator<Item = &dyn StageKind> {
        self.kinds.values().map(|k| k.as_ref())
    }
}

/// What a running stage sees: its inputs, where to write, its seed, checkpoints, progress and
/// log. Outputs are written under a temporary directory that becomes the artifact only if the
/// stage succeeds.
pub struct StageContext<'a> {
    pub(crate) stage: &'a str,
    pub(crate) seed: u64,
    pub(crate) inputs: &'a BTreeMap<String, PathBuf>,
    pub(crate) output_dir: &'a Path,
    pub(crate) checkpoints: Checkpoints,
    pub(crate) progress: &'a Progress,
    pub(crate) log_path: &'a Path,
    pub(crate) log: Mutex<File>,
    /// Marks the processes the stage starts as this artifact's writers (`store::WRITER_ENV`).
    pub(crate) writer: &'a str,
}

impl StageContext<'_> {
    /// The stage's name in the unrolled pipeline (e.g. `train@2`).
    pub fn stage(&self) -> &str {
        self.stage
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The path of a wired input: a file or directory inside another stage's artifact, or a
    /// user file named with `file:`. Read-only.
    pub fn input(&self, name: &str) -> Result<&Path, StageError> {
        self.inputs
            .get(name)
            .map(PathBuf::as_path)
            .ok_or_else(|| StageError::Failed(format!("input `{name}` is not wired")))
    }

    /// An optional input's path, if the pipeline wired it.
    pub fn optional_input(&self, name: &str) -> Option<&Path> {
        self.inputs.get(name).map(PathBuf::as_path)
    }

    pub fn inputs(&self) -> &BTreeMap<String, PathBuf> {
        self.inputs
    }

    /// Where to write an output (a file or a directory, the stage decides).
    pub fn output(&self, name: &str) -> PathBuf {
        self.output_dir.join(name)
    }

    /// In-progress state that survives a killed run; cleared once the artifact is committed.
    pub fn checkpoints(&self) -> &Checkpoints {
        &self.checkpoints
    }

    pub fn progress(&self) -> &Progress {
        self.progress
    }

    /// The file that collects this stage's log lines (and a command stage's stdout/stderr).
    pub fn log_path(&self) -> &Path {
        self.log_path
    }

    /// The value of `store::WRITER_ENV` for programs the stage starts, so that a killed run's
    /// leftover programs are found and ended before the stage runs again.
    pub fn writer_token(&self) -> &str {
        self.writer
    }

    /// Appends a line to the stage log in the run record.
    pub fn log(&self, line: impl AsRef<str>) {
        if let Ok(mut f) = self.log.lock() {
            // The log is a diagnostic aid; a full disk shows up in the artifact write anyway.
            let _ = writeln!(f, "{}", line.as_ref());
        }
    }
}
