//! The orchestrator: pipeline spec, DAG, cache and runner. It knows stages only through the
//! [`Stage`] trait and never what any kind computes.

pub mod cache;
pub mod executor;
pub mod graph;
pub mod progress;
pub mod runner;
pub mod schema;
pub mod spec;
pub mod stage;

pub use graph::{InputRef, Pipeline, StageNode};
pub use progress::{Progress, Reporter};
pub use runner::{PlanEntry, PlanState, RunOptions, RunRecord, RunState, RunSummary};
pub use spec::{Override, SpecError};
pub use stage::{Invalid, Ports, Registry, Stage, StageContext, StageError, StageKind};
