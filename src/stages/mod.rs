//! The built-in stage kinds, one file each. Every kind says its inputs, outputs and parameters
//! in its own file; [`builtin`] is the registry the CLI uses.

pub mod artifacts;
pub mod collect;
pub mod command;
pub mod concat;
pub mod echo;
pub mod evaluate;
pub mod fold;
pub(crate) mod imagination;
pub mod ingest;
pub mod online_ppo;
pub mod ppo_params;
pub mod pretrain_policy;
pub mod refine;
pub mod steps;
pub mod train_reward;
pub mod train_world_model;
pub mod world_model_eval;

use crate::pipeline::{Registry, Stage, StageError};

/// `skip_serializing_if` for a param added later with its default: leaving it out of the
/// serialized params keeps every fingerprint made before it existed.
pub(crate) fn is_default<T: Default + PartialEq>(value: &T) -> bool {
    *value == T::default()
}

/// `default` and `skip_serializing_if` for a count added later with default 1.
pub(crate) fn one() -> std::num::NonZeroUsize {
    count(1)
}
pub(crate) fn is_one(n: &std::num::NonZeroUsize) -> bool {
    n.get() == 1
}

/// A param's count that must be at least 1, as a default: the field's type
/// (`NonZeroUsize`) says so, so the schema has `minimum: 1` and a 0 is refused where it is
/// written, instead of a check in each kind.
pub(crate) const fn count(n: usize) -> std::num::NonZeroUsize {
    match std::num::NonZeroUsize::new(n) {
        Some(c) => c,
        None => panic!("a default count of 0"),
    }
}

/// How many times each of `chosen` items must appear beside `others` (once each) for them to
/// make about `share` of the whole; at least once. A pool weighted this way keeps every draw
/// from it uniform and deterministic.
pub(crate) fn repeats_for_share(share: f32, chosen: usize, others: usize) -> usize {
    if chosen == 0 || others == 0 {
        return 1;
    }
    let share = f64::from(share);
    let wanted = share / (1.0 - share) * others as f64 / chosen as f64;
    (wanted.round() as usize).max(1)
}

/// A learning rate (or any rate) must be a positive, finite number.
pub(crate) fn positive(name: &str, value: f64) -> Result<(), crate::pipeline::Invalid> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(crate::pipeline::Invalid::at(
            name,
            format!("{name} must be a positive number, not {value}"),
        ))
    }
}

/// The state head's scales of the reward model in `dir` (`state`, its spec's), or the error
/// a judge that reads the task state gives without one.
pub(crate) fn state_head(
    state: Option<Vec<crate::model::reward::ProgressScale>>,
    dir: &std::path::Path,
) -> Result<Vec<crate::model::reward::ProgressScale>, StageError> {
    state.ok_or_else(|| {
        failed(format!(
            "judge: state needs a reward model with a state head \
             (train_reward's `state: true`); {} has none",
            dir.display()
        ))
    })
}

/// A stage failure carrying a message (for the kind's own checks).
pub(crate) fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Failed(e.to_string())
}

/// The libraries' typed errors, kept whole (the orchestrator knows none of their types).
macro_rules! library_errors {
    ($($error:ty),*) => {$(
        impl From<$error> for StageError {
            fn from(e: $error) -> Self {
                StageError::Library(Box::new(e))
            }
        }
    )*};
}
library_errors!(
    crate::model::ModelError,
    crate::data::JsonFileError,
    crate::rl::RlError,
    crate::store::StoreError,
    crate::data::trajectory::DataError,
    crate::data::ingest::MergeError,
    crate::viz::VizError,
    crate::sim::gym::GymError,
    serde_json::Error
);

/// Every built-in kind, one line each: the stage, and what `flywheel report` draws from its
/// artifacts (the `CHARTS` its file declares; `NONE` for none). Makes [`builtin`] and
/// [`charts`], so a kind and its charts are registered once.
macro_rules! kinds {
    ($($stage:expr => $charts:expr),* $(,)?) => {
        /// Every built-in kind.
        pub fn builtin() -> Registry {
            let mut registry = Registry::new();
            $(registry.register($stage);)*
            registry
        }

        /// What `flywheel report` draws from an artifact of `kind`; nothing for kinds that
        /// declare no charts (or are not built in).
        pub fn charts(kind: &str) -> &'static [crate::viz::report::Chart] {
            $(if kind == kind_of(&$stage) {
                return $charts;
            })*
            NONE
        }
    };
}

const NONE: &[crate::viz::report::Chart] = &[];

fn kind_of<S: Stage>(_: &S) -> &'static str {
    S::KIND
}

kinds! {
    collect::CollectStage => NONE,
    command::CommandStage => NONE,
    concat::ConcatStage => NONE,
    echo::EchoStage => NONE,
    evaluate::EvaluateStage => evaluate::CHARTS,
    fold::FoldStage => NONE,
    ingest::IngestStage => NONE,
    online_ppo::OnlinePpoStage => online_ppo::CHARTS,
    pretrain_policy::PretrainPolicyStage => pretrain_policy::CHARTS,
    refine::RefineStage => refine::CHARTS,
    steps::StepsStage => NONE,
    train_reward::TrainRewardStage => NONE,
    train_world_model::TrainWorldModelStage => train_world_model::CHARTS,
    world_model_eval::WorldModelEvalStage => world_model_eval::CHARTS,
}
