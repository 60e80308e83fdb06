//! `concat`: joins its input files, in input-name order, into output `out`. A many-to-one
//! stage for exercising fan-in, rounds and content-addressed caching.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::pipeline::{Ports, Stage, StageContext, StageError};

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ConcatParams {
    /// Written between inputs.
    #[serde(default = "newline")]
    pub separator: String,
}

fn newline() -> String {
    "\n".into()
}

pub struct ConcatStage;

impl Stage for ConcatStage {
    type Params = ConcatParams;
    const KIND: &'static str = "concat";
    const VERSION: u32 = 1;
    const ABOUT: &'static str = "concatenate the input files (by input name) into output `out`";

    fn ports(&self, _: &ConcatParams) -> Ports {
        Ports {
            inputs: vec![],
            optional: vec![],
            extra_inputs: true,
            outputs: vec!["out".into()],
        }
    }

    fn run(&self, p: &ConcatParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let mut body = Vec::new();
        for (i, (name, path)) in ctx.inputs().iter().enumerate() {
            if i > 0 {
                body.extend_from_slice(p.separator.as_bytes());
            }
            let bytes = std::fs::read(path)
                .map_err(|e| StageError::io(format!("input `{name}` ({})", path.display()), e))?;
            body.extend_from_slice(&bytes);
        }
        let out = ctx.output("out");
        std::fs::write(&out, body).map_err(|e| StageError::io(out.display().to_string(), e))
    }
}
