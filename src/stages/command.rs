//! `command`: runs a user's program as a stage, like a DVC or Snakemake rule, so an existing
//! training script joins the flywheel unchanged.
//!
//! Inputs: any; outputs: as declared in `outputs`. In `run`, `{inputs.NAME}`,
//! `{outputs.NAME}`, `{params.NAME}`, `{seed}`, `{checkpoint}` and `{stage}` are replaced, each
//! by its value shell-quoted as one word (so a parameter `x; rm -rf ~` reaches the program as
//! that text, never as shell code; write `{params.m}`, not `'{params.m}'`); other braces are
//! left alone, so `${HOME}` still reaches the shell. The same values are in the environment as
//! `FLYWHEEL_INPUT_<NAME>`, `FLYWHEEL_OUTPUT_<NAME>`, `FLYWHEEL_PARAM_<NAME>`, `FLYWHEEL_SEED`,
//! `FLYWHEEL_CHECKPOINT_DIR` and `FLYWHEEL_STAGE`. stdout and stderr go to the stage log. A
//! non-zero exit fails the stage; so does a declared output it did not write. Every process the
//! command starts ends with the stage: the ones still running when `sh` exits are killed, and so
//! are the ones a killed run left behind, before the stage runs again.

use std::collections::BTreeMap;
use std::process::{Command, Stdio};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::pipeline::{Invalid, Ports, Stage, StageContext, StageError};

#[derive(Debug, Deserialize, Serialize, JsonSchema)]
pub struct CommandParams {
    /// The command line, run with `sh -c`.
    pub run: String,
    /// Names of the outputs the command writes (files or directories).
    #[serde(default)]
    pub outputs: Vec<String>,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Any other key is a parameter for `{params.KEY}`; it is part of the fingerprint.
    #[serde(flatten)]
    pub vars: BTreeMap<String, serde_json::Value>,
}

pub struct CommandStage;

#[derive(Debug, PartialEq)]
enum Piece<'a> {
    Text(&'a str),
    Input(&'a str),
    Output(&'a str),
    Param(&'a str),
    Seed,
    Checkpoint,
    Stage,
}

/// Splits a command template into literal text and placeholders.
fn pieces(template: &str) -> Vec<Piece<'_>> {
    let mut out = Vec::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        let Some(close) = rest[open..].find('}').map(|c| open + c) else {
            break;
        };
        let inner = &rest[open + 1..close];
        let piece = match inner.split_once('.') {
            Some(("inputs", n)) => Some(Piece::Input(n)),
            Some(("outputs", n)) => Some(Piece::Output(n)),
            Some(("params", n)) => Some(Piece::Param(n)),
            None if inner == "seed" => Some(Piece::Seed),
            None if inner == "checkpoint" => Some(Piece::Checkpoint),
            None if inner == "stage" => Some(Piece::Stage),
            _ => None,
        };
        match piece {
            Some(p) => {
                if open > 0 {
                    out.push(Piece::Text(&rest[..open]));
                }
                out.push(p);
                rest = &rest[close + 1..];
            }
            None => {
                out.push(Piece::Text(&rest[..=open]));
                rest = &rest[open + 1..];
            }
        }
    }
    if !rest.is_empty() {
        out.push(Piece::Text(rest));
    }
    out
}

/// `s` as one shell word; a NUL byte, which no shell word can hold, is an error.
fn quote(s: &str) -> Result<String, StageError> {
    shlex::try_quote(s).map(|q| q.into_owned()).map_err(|_| {
        StageError::Failed(format!("{s:?} holds a NUL byte, which a shell word cannot"))
    })
}

fn param_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn env_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_uppercase()
            } else {
                '_'
            }
        })
        .collect()
}

impl Stage for CommandStage {
    type Params = CommandParams;
    const KIND: &'static str = "command";
    const VERSION: u32 = 1;
    const ABOUT: &'static str =
        "run a program (sh -c) with {inputs.x} / {outputs.y} / {params.z} placeholders";

    fn check(&self, p: &CommandParams) -> Result<(), Invalid> {
        for piece in pieces(&p.run) {
            match piece {
                Piece::Output(n) if !p.outputs.iter().any(|o| o == n) => {
                    return Err(Invalid::at(
                        "run",
                        format!("`run` uses {{outputs.{n}}} but `outputs` does not list `{n}`"),
                    ));
                }
                Piece::Param(n) if !p.vars.contains_key(n) => {
                    return Err(Invalid::at(
                        "run",
                        format!("`run` uses {{params.{n}}} but there is no parameter `{n}`"),
                    ));
                }
                _ => {}
            }
        }
        for o in &p.outputs {
            if o.is_empty() || o.contains('/') || o.starts_with('.') || o == crate::store::MANIFEST
            {
                return Err(Invalid::at(
                    "outputs",
                    format!("output name `{o}` must be a plain file name"),
                ));
            }
        }
        Ok(())
    }

    fn ports(&self, p: &CommandParams) -> Ports {
        let mut inputs: Vec<String> = Vec::new();
        for piece in pieces(&p.run) {
            if let Piece::Input(n) = piece
                && !inputs.iter().any(|i| i == n)
            {
                inputs.push(n.to_owned());
            }
        }
        Ports {
            inputs,
            optional: vec![],
            extra_inputs: true,
            outputs: p.outputs.clone(),
        }
    }

    fn run(&self, p: &CommandParams, ctx: &mut StageContext<'_>) -> Result<(), StageError> {
        let checkpoint = ctx
            .checkpoints()
            .dir()
            .map_err(super::failed)?
            .to_path_buf();
        let mut line = String::new();
        for piece in pieces(&p.run) {
            let value = match piece {
                Piece::Text(t) => {
                    line.push_str(t);
                    continue;
                }
                Piece::Input(n) => ctx.input(n)?.to_string_lossy().into_owned(),
                Piece::Output(n) => ctx.output(n).to_string_lossy().into_owned(),
                Piece::Param(n) => param_text(&p.vars[n]),
                Piece::Seed => ctx.seed().to_string(),
                Piece::Checkpoint => checkpoint.to_string_lossy().into_owned(),
                Piece::Stage => ctx.stage().to_owned(),
            };
            line.push_str(&quote(&value)?);
        }
        ctx.log(format!("$ {line}"));
        let log = std::fs::OpenOptions::new()
            .append(true)
            .open(ctx.log_path())
            .map_err(|e| StageError::io(ctx.log_path().display().to_string(), e))?;
        let log2 = log
            .try_clone()
            .map_err(|e| StageError::io(ctx.log_path().display().to_string(), e))?;
        let mut cmd = Command::new("sh");
        cmd.arg("-c")
            .arg(&line)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2)
            .env("FLYWHEEL_SEED", ctx.seed().to_string())
            .env("FLYWHEEL_STAGE", ctx.stage())
            .env("FLYWHEEL_CHECKPOINT_DIR", &checkpoint)
            .envs(&p.env)
            .env(crate::store::WRITER_ENV, ctx.writer_token());
        for (name, value) in &p.vars {
            cmd.env(
                format!("FLYWHEEL_PARAM_{}", env_name(name)),
                param_text(value),
            );
        }
        for (name, path) in ctx.inputs() {
            cmd.env(format!("FLYWHEEL_INPUT_{}", env_name(name)), path);
        }
        for name in &p.outputs {
            cmd.env(
                format!("FLYWHEEL_OUTPUT_{}", env_name(name)),
                ctx.output(name),
            );
        }
        crate::child::kill_with_parent(&mut cmd);
        let status = cmd
            .status()
            .map_err(|e| StageError::io("cannot start `sh`", e))?;
        // Programs it left running in the background would write on after the artifact is
        // digested.
        crate::store::kill_writers(ctx.writer_token());
        if !status.success() {
            return Err(StageError::Failed(format!("`{line}` exited with {status}")));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_are_found_and_other_braces_kept() {
        assert_eq!(
            pieces("cp {inputs.a} {outputs.b} ${HOME} {seed}{x}"),
            vec![
                Piece::Text("cp "),
                Piece::Input("a"),
                Piece::Text(" "),
                Piece::Output("b"),
                Piece::Text(" ${"),
                Piece::Text("HOME} "),
                Piece::Seed,
                Piece::Text("{"),
                Piece::Text("x}"),
            ]
        );
    }

    #[test]
    fn undeclared_outputs_and_params_are_rejected() {
        let p: CommandParams =
            serde_json::from_value(serde_json::json!({"run": "x {outputs.y}"})).unwrap();
        let refused = CommandStage.check(&p).unwrap_err();
        assert!(refused.message.contains("outputs"), "{refused:?}");
        assert_eq!(refused.field.as_deref(), Some("run"));
        let p: CommandParams =
            serde_json::from_value(serde_json::json!({"run": "x {params.lr}", "lr": 0.1})).unwrap();
        assert!(CommandStage.check(&p).is_ok());
        let p: CommandParams =
            serde_json::from_value(serde_json::json!({"run": "x {params.lr}"})).unwrap();
        assert!(CommandStage.check(&p).unwrap_err().message.contains("lr"));
    }
}
