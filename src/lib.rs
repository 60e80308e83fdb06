//! flywheel: the data flywheel of world-model reinforcement learning for robot manipulation.
//!
//! See `ARCHITECTURE.md` for the map. In short: [`pipeline`] is the orchestrator (spec, DAG,
//! cache, runner), [`store`] the content-addressed artifact store, [`data`] the trajectory
//! table, [`sim`] the ground-truth simulator, [`model`] the world and reward models, [`rl`] the
//! policy with PPO and GRPO, [`viz`] Rerun recordings, [`stages`] the stage
//! kinds, [`cli`] the `flywheel` command, and [`build`] the compute backend it was built with.

pub mod build;
pub mod child;
pub mod cli;
pub mod data;
pub mod model;
pub mod pipeline;
pub mod rl;
pub mod seed;
pub mod sim;
pub mod stages;
pub mod store;
pub mod viz;
