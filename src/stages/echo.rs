//! `echo`: writes a parameter to a file. The smallest stage there is: for smoke pipelines,
//! orchestrator tests and benchmarks.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EchoParams {
    /// The text written to output `out`.
    pub text: String,
    /// Repeat the text this many times (makes artifacts of a chosen size).
    #[serde(default = "one")]
    pub repeat: u64,
}

fn one() -> u64 {
    1
}

pub struct EchoStage;

impl Stage for EchoStage {
    type Params = EchoParams;
    const KIND: &'static str = "echo";
    const VERSION: u32 = 1;
    const ABOUT: &'static str = "write `text` (repeated `repeat` times) to output `out`";

    fn check(&self, p: &EchoParams) -> Result<(), Invalid> {
        const LIMIT: u64 = 1 << 30;
        if p.repeat.saturating_mul(p.text.len() as u64) > LIMIT {
            return Err(Invalid::at(
                "repeat",
                format!(
                    "repeat: {} copies of the text would exceed {LIMIT} bytes",
                    p.repeat
                ),
            ));
        }
        Ok(())
    }

    fn ports(&self, _: &EchoParams) -> Ports {
        Ports {
            inputs: vec![],
            optional: vec![],
            extra_inputs: false,
            outputs: vec!["out".into()],
        }
    }

    fn run(&self, p: &EchoParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let path = ctx.output("out");
        let body = p
            .text
            .repeat(usize::try_from(p.repeat).unwrap_or(usize::MAX));
        std::fs::write(&path, body).map_err(|e| StageError::io(path.display().to_string(), e))
    }
}
