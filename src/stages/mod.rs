//! The built-in stage kinds, one file each. Every kind says its inputs, outputs and parameters
//! in its own file; [`builtin`] is the registry the CLI uses.

pub mod collect;
pub mod command;
pub mod concat;
pub mod echo;
pub mod steps;

use crate::pipeline::Registry;

/// Every built-in kind.
pub fn builtin() -> Registry {
    let mut registry = Registry::new();
    registry
        .register(collect::CollectStage)
        .register(command::CommandStage)
        .register(concat::ConcatStage)
        .register(echo::EchoStage)
        .register(steps::StepsStage);
    registry
}
