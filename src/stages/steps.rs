//! `steps`: a stand-in for a long training stage. It advances a deterministic state for
//! `steps` iterations, sleeping between them, and checkpoints every `checkpoint_every` steps,
//! so tests can kill it mid-way and check that the next run resumes and ends identically.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepsParams {
    pub steps: u64,
    /// Milliseconds slept per step.
    #[serde(default)]
    pub sleep_ms: u64,
    /// Save a checkpoint every this many steps (0: never).
    #[serde(default = "ten")]
    pub checkpoint_every: u64,
}

fn ten() -> u64 {
    10
}

pub struct StepsStage;

#[derive(Serialize, Deserialize)]
struct State {
    step: u64,
    value: u64,
}

impl Stage for StepsStage {
    type Params = StepsParams;
    const KIND: &'static str = "steps";
    const VERSION: u32 = 1;
    const ABOUT: &'static str = "iterate a seeded state with checkpoints (a stand-in for training)";

    fn check(&self, p: &StepsParams) -> Result<(), Invalid> {
        if p.sleep_ms > 60_000 {
            return Err(Invalid::at(
                "sleep_ms",
                format!("sleep_ms: {} is more than a minute per step", p.sleep_ms),
            ));
        }
        Ok(())
    }

    fn ports(&self, _: &StepsParams) -> Ports {
        Ports {
            inputs: vec![],
            optional: vec![],
            extra_inputs: true,
            outputs: vec!["out".into()],
        }
    }

    fn run(&self, p: &StepsParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let store_err = |e: crate::store::StoreError| StageError::Failed(e.to_string());
        let mut state = match ctx.checkpoints().load("state.json").map_err(store_err)? {
            Some(bytes) => {
                let s: State = serde_json::from_slice(&bytes)
                    .map_err(|e| StageError::Failed(format!("unreadable checkpoint: {e}")))?;
                ctx.log(format!("resuming from step {}", s.step));
                s
            }
            None => State {
                step: 0,
                value: ctx.seed(),
            },
        };
        ctx.progress().set_total(p.steps);
        ctx.progress().set_position(state.step);
        while state.step < p.steps {
            // A 64-bit LCG step: cheap, deterministic, and any skipped or repeated step shows.
            state.value = state
                .value
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            state.step += 1;
            if p.sleep_ms > 0 {
                std::thread::sleep(std::time::Duration::from_millis(p.sleep_ms));
            }
            if p.checkpoint_every > 0 && state.step % p.checkpoint_every == 0 {
                let bytes = serde_json::to_vec(&state).unwrap_or_default();
                ctx.checkpoints()
                    .save("state.json", &bytes)
                    .map_err(store_err)?;
            }
            ctx.progress().inc(1);
        }
        let out = ctx.output("out");
        std::fs::write(&out, format!("{}\n", state.value))
            .map_err(|e| StageError::io(out.display().to_string(), e))
    }
}
