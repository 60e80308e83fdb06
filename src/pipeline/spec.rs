//! The pipeline spec as the user wrote it: YAML parsed with serde, every node keeping the line
//! and column it came from so that later checks (dangling references, cycles, parameter types)
//! can point back into the file.
//!
//! Nothing here knows what a stage kind means; [`super::graph`] resolves the spec against a
//! [`super::Registry`].

use std::fmt;
use std::path::{Path, PathBuf};

use schemars::{JsonSchema, Schema, SchemaGenerator, json_schema};
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};

use super::stage::ParamKey;

/// A position in a spec file. Line 0 means "not from the file" (e.g. a `--set` override).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Pos {
    pub line: u32,
    pub column: u32,
}

impl Pos {
    pub const UNKNOWN: Pos = Pos { line: 0, column: 0 };
}

/// A value together with where it was written.
#[derive(Clone, Debug, PartialEq)]
pub struct Located<T> {
    pub value: T,
    pub pos: Pos,
}

impl<T> Located<T> {
    pub fn new(value: T, pos: Pos) -> Self {
        Located { value, pos }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Located<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let spanned = serde_saphyr::Spanned::<T>::deserialize(deserializer)?;
        let pos = Pos {
            line: u32::try_from(spanned.referenced.line()).unwrap_or(u32::MAX),
            column: u32::try_from(spanned.referenced.column()).unwrap_or(u32::MAX),
        };
        Ok(Located::new(spanned.value, pos))
    }
}

impl<T: JsonSchema> JsonSchema for Located<T> {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        T::schema_name()
    }
    fn json_schema(generator: &mut SchemaGenerator) -> Schema {
        T::json_schema(generator)
    }
    fn inline_schema() -> bool {
        T::inline_schema()
    }
}

/// A YAML mapping that keeps its order and the position of every key. Duplicate keys are an
/// error, reported at the second occurrence.
#[derive(Clone, Debug, PartialEq)]
pub struct OrderedMap<V>(pub Vec<(Located<String>, V)>);

impl<V> Default for OrderedMap<V> {
    fn default() -> Self {
        OrderedMap(Vec::new())
    }
}

impl<V> OrderedMap<V> {
    pub fn get(&self, key: &str) -> Option<&V> {
        self.0.iter().find(|(k, _)| k.value == key).map(|(_, v)| v)
    }
    pub fn iter(&self) -> impl Iterator<Item = (&Located<String>, &V)> {
        self.0.iter().map(|(k, v)| (k, v))
    }
}

impl<'de, V: Deserialize<'de>> Deserialize<'de> for OrderedMap<V> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct MapVisitor<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> Visitor<'de> for MapVisitor<V> {
            type Value = OrderedMap<V>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a mapping")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut access: A) -> Result<Self::Value, A::Error> {
                let mut entries: Vec<(Located<String>, V)> = Vec::new();
                while let Some(key) = access.next_key::<Located<String>>()? {
                    if entries.iter().any(|(k, _)| k.value == key.value) {
                        return Err(de::Error::custom(format!("duplicate key `{}`", key.value)));
                    }
                    let value = access.next_value::<V>()?;
                    entries.push((key, value));
                }
                Ok(OrderedMap(entries))
            }
        }
        deserializer.deserialize_map(MapVisitor(std::marker::PhantomData))
    }
}

impl<V: JsonSchema> JsonSchema for OrderedMap<V> {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        format!("Map_of_{}", V::schema_name()).into()
    }
    fn json_schema(generator: &mut SchemaGenerator) -> Schema {
        let values = generator.subschema_for::<V>();
        json_schema!({ "type": "object", "additionalProperties": values })
    }
}

/// An untyped YAML value whose every node remembers its position, so that a parameter that
/// fails its stage's typed deserialisation can be reported at the right line.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    Null,
    Bool(bool),
    Int(i64),
    UInt(u64),
    Float(f64),
    Str(String),
    Seq(Vec<Located<Node>>),
    Map(OrderedMap<Located<Node>>),
}

impl<'de> Deserialize<'de> for Node {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct NodeVisitor;
        impl<'de> Visitor<'de> for NodeVisitor {
            type Value = Node;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("any YAML value")
            }
            fn visit_unit<E>(self) -> Result<Node, E> {
                Ok(Node::Null)
            }
            fn visit_none<E>(self) -> Result<Node, E> {
                Ok(Node::Null)
            }
            fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Node, D::Error> {
                Node::deserialize(d)
            }
            fn visit_bool<E>(self, v: bool) -> Result<Node, E> {
                Ok(Node::Bool(v))
            }
            fn visit_i64<E>(self, v: i64) -> Result<Node, E> {
                Ok(Node::Int(v))
            }
            fn visit_u64<E>(self, v: u64) -> Result<Node, E> {
                Ok(Node::UInt(v))
            }
            fn visit_f64<E>(self, v: f64) -> Result<Node, E> {
                Ok(Node::Float(v))
            }
            fn visit_str<E>(self, v: &str) -> Result<Node, E> {
                Ok(Node::Str(v.to_owned()))
            }
            fn visit_string<E>(self, v: String) -> Result<Node, E> {
                Ok(Node::Str(v))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Node, A::Error> {
                let mut items = Vec::new();
                while let Some(item) = seq.next_element::<Located<Node>>()? {
                    items.push(item);
                }
                Ok(Node::Seq(items))
            }
            fn visit_map<A: MapAccess<'de>>(self, access: A) -> Result<Node, A::Error> {
                let map = OrderedMap::<Located<Node>>::deserialize(
                    de::value::MapAccessDeserializer::new(access),
                )?;
                Ok(Node::Map(map))
            }
        }
        deserializer.deserialize_any(NodeVisitor)
    }
}

impl Node {
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value;
        match self {
            Node::Null => Value::Null,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::from(*i),
            Node::UInt(u) => Value::from(*u),
            Node::Float(f) => serde_json::Number::from_f64(*f).map_or(Value::Null, Value::Number),
            Node::Str(s) => Value::String(s.clone()),
            Node::Seq(items) => Value::Array(items.iter().map(|i| i.value.to_json()).collect()),
            Node::Map(map) => Value::Object(
                map.iter()
                    .map(|(k, v)| (k.value.clone(), v.value.to_json()))
                    .collect(),
            ),
        }
    }

    /// The position of the node at a serde path (`a.b[2].c`), or of its deepest ancestor
    /// with a known position when the path leads nowhere (e.g. a missing field) or into a
    /// value given by `--set`.
    pub fn locate(node: &Located<Node>, path: &[ParamKey]) -> Pos {
        let mut current = node;
        let mut known = node.pos;
        for segment in path {
            if current.pos != Pos::UNKNOWN {
                known = current.pos;
            }
            let next = match (segment, &current.value) {
                (ParamKey::Key(key), Node::Map(map)) => map.get(key),
                (ParamKey::Index(index), Node::Seq(items)) => items.get(*index),
                _ => None,
            };
            match next {
                Some(n) => current = n,
                None => {
                    // An unknown field is reported on its key, which we can find by name.
                    if let (ParamKey::Key(key), Node::Map(map)) = (segment, &current.value)
                        && let Some((k, _)) = map.iter().find(|(k, _)| &k.value == key)
                        && k.pos != Pos::UNKNOWN
                    {
                        return k.pos;
                    }
                    break;
                }
            }
        }
        if current.pos == Pos::UNKNOWN {
            known
        } else {
            current.pos
        }
    }

    /// The same tree with every position unknown.
    fn unlocated(self) -> Node {
        let forget = |n: Located<Node>| Located::new(n.value.unlocated(), Pos::UNKNOWN);
        match self {
            Node::Seq(items) => Node::Seq(items.into_iter().map(forget).collect()),
            Node::Map(map) => Node::Map(OrderedMap(
                map.0
                    .into_iter()
                    .map(|(k, v)| (Located::new(k.value, Pos::UNKNOWN), forget(v)))
                    .collect(),
            )),
            leaf => leaf,
        }
    }

    /// Sets `value` at a dotted path, creating mappings on the way; used by `--set`.
    pub fn set_path(&mut self, path: &[&str], value: Node) -> Result<(), OverrideError> {
        let Some((first, rest)) = path.split_first() else {
            *self = value;
            return Ok(());
        };
        if matches!(self, Node::Null) {
            *self = Node::Map(OrderedMap::default());
        }
        let Node::Map(map) = self else {
            return Err(OverrideError::NotAMapping((*first).to_owned()));
        };
        if let Some((_, child)) = map.0.iter_mut().find(|(k, _)| k.value == *first) {
            return child.value.set_path(rest, value);
        }
        let mut child = Node::Null;
        child.set_path(rest, value)?;
        map.0.push((
            Located::new((*first).to_owned(), Pos::UNKNOWN),
            Located::new(child, Pos::UNKNOWN),
        ));
        Ok(())
    }
}

impl JsonSchema for Node {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Value".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!(true)
    }
}

/// The top level of a pipeline file.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "flywheel pipeline")]
pub struct SpecFile {
    /// Pipeline name, shown in plans and run records.
    pub name: Located<String>,
    /// Seed handed to every stage (part of every fingerprint); a stage may override it.
    #[serde(default)]
    pub seed: u64,
    /// Artifact store: a directory, relative to the working directory (default `artifacts`),
    /// or `s3://BUCKET/PREFIX` (S3-compatible object storage, cached locally).
    #[serde(default)]
    pub store: Option<String>,
    /// Default parameters per stage kind, merged under each stage's own `params`.
    #[serde(default)]
    pub defaults: OrderedMap<Located<Node>>,
    /// The stages, by name.
    pub stages: OrderedMap<StageSpec>,
    /// Repeat a group of stages: the flywheel's rounds.
    #[serde(default)]
    pub rounds: Option<RoundsSpec>,
    /// Where stages run: in this process (`local`, the default) or each as a cluster job.
    /// Not part of any fingerprint: the same stage gives the same artifact wherever it runs.
    #[serde(default)]
    pub executor: Option<ExecutorSpec>,
}

/// `executor:` how the stages that are not cached get computed.
#[derive(Debug, Default, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExecutorSpec {
    /// The default for every stage (a stage's own `executor` wins; `run --executor` replaces
    /// this default).
    #[serde(default)]
    pub kind: ExecutorKind,
    /// Resources per stage kind (`default`: every kind); a stage's own `resources` win,
    /// field by field.
    #[serde(default)]
    pub resources: OrderedMap<Located<Resources>>,
    /// Extra `sbatch` flags for every job, e.g. `["--account=robots", "--qos=normal"]`.
    #[serde(default)]
    pub sbatch_args: Vec<String>,
    /// The flywheel binary the jobs run (default: the one running the pipeline). The nodes
    /// must reach it, the working directory and the store at the same paths.
    #[serde(default)]
    pub binary: Option<String>,
    /// Seconds between two looks at a job's state (`squeue`).
    #[serde(default)]
    pub poll_s: Option<f64>,
}

/// Where a stage runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ExecutorKind {
    /// In the `flywheel run` process.
    #[default]
    Local,
    /// One Slurm job per stage (`sbatch`), running `flywheel run-stage` against the store.
    Slurm,
}

impl ExecutorKind {
    pub fn name(self) -> &'static str {
        match self {
            ExecutorKind::Local => "local",
            ExecutorKind::Slurm => "slurm",
        }
    }
}

/// What a cluster job asks for. Unset fields take the cluster's defaults.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    /// CPU cores (`--cpus-per-task`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpus: Option<u32>,
    /// Memory, as Slurm writes it: `4G`, `500M` (`--mem`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mem: Option<String>,
    /// GPUs (`--gres=gpu:N`); the model stages use them when the binary is built with
    /// `--features cuda`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gpus: Option<u32>,
    /// Wall-clock limit, as Slurm writes it: `30`, `2:00:00`, `1-00:00:00` (`--time`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<String>,
    /// Partition (`--partition`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partition: Option<String>,
    /// More `sbatch` flags for this stage, after the executor's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sbatch_args: Vec<String>,
}

impl Resources {
    /// These resources, with each unset field taken from `base`.
    pub fn or(&self, base: &Resources) -> Resources {
        Resources {
            cpus: self.cpus.or(base.cpus),
            mem: self.mem.clone().or_else(|| base.mem.clone()),
            gpus: self.gpus.or(base.gpus),
            time: self.time.clone().or_else(|| base.time.clone()),
            partition: self.partition.clone().or_else(|| base.partition.clone()),
            sbatch_args: base
                .sbatch_args
                .iter()
                .chain(&self.sbatch_args)
                .cloned()
                .collect(),
        }
    }
}

/// One stage as written.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StageSpec {
    /// The stage kind (see `flywheel kinds`).
    pub kind: Located<String>,
    /// Named inputs: `STAGE.OUTPUT` (an output of another stage; `STAGE@K.OUTPUT` names round
    /// K of a repeated stage) or `file:PATH` (a file or directory whose content is digested).
    #[serde(default)]
    pub inputs: OrderedMap<Located<String>>,
    /// Parameters of the kind; checked against its typed parameters.
    #[serde(default)]
    pub params: Option<Located<Node>>,
    /// Overrides the pipeline seed for this stage.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Where this stage runs, over the pipeline's `executor.kind`.
    #[serde(default)]
    pub executor: Option<Located<ExecutorKind>>,
    /// What its cluster job asks for, over `executor.resources`.
    #[serde(default)]
    pub resources: Option<Located<Resources>>,
}

/// `rounds:` repeats a group of stages `count` times. In round k > 1 an input of a group stage
/// that names a `carry` key is wired to round k-1's output named by the value, e.g.
/// `carry: {collect.data: fold.data}` feeds each round's fold output into the next round.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RoundsSpec {
    /// How many rounds (>= 1).
    pub count: Located<u32>,
    /// The stages repeated each round; they are named `STAGE@1`, `STAGE@2`, ...
    pub stages: Vec<Located<String>>,
    /// `STAGE.OUTPUT` read in round 1 -> `GROUP_STAGE.OUTPUT` of the previous round read after.
    #[serde(default)]
    pub carry: OrderedMap<Located<String>>,
    /// Stages of `stages` that only prepare the next round (folding real episodes in,
    /// fine-tuning the world model on them): the last round does not run them, so it spends no
    /// real episodes and no compute on a round that never comes. Nothing may read their last
    /// round.
    #[serde(default)]
    pub skip_in_last: Vec<Located<String>>,
    /// Params of one round's copy of a stage, over the stage's own (`refine@1: {ppo:
    /// {kl_coef: 0.1}}`: round 1 anchors more loosely than the rounds after it); maps merge
    /// key by key, as a stage's params merge into its kind's defaults.
    #[serde(default)]
    pub params: OrderedMap<Located<Node>>,
}

/// An error in a pipeline file, with its position when known.
#[derive(Debug, thiserror::Error)]
pub struct SpecError {
    pub file: PathBuf,
    pub pos: Pos,
    pub message: String,
}

impl SpecError {
    pub fn new(file: &Path, pos: Pos, message: impl Into<String>) -> Self {
        SpecError {
            file: file.to_path_buf(),
            pos,
            message: message.into(),
        }
    }
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.pos.line == 0 {
            write!(f, "{}: {}", self.file.display(), self.message)
        } else {
            write!(
                f,
                "{}:{}:{}: {}",
                self.file.display(),
                self.pos.line,
                self.pos.column,
                self.message
            )
        }
    }
}

/// A `--set STAGE.params.KEY=VALUE` (or `seed=N`) override; VALUE is parsed as YAML.
#[derive(Clone, Debug)]
pub struct Override {
    pub target: String,
    pub value: String,
}

/// Why a `--set` cannot be read or applied.
#[derive(Debug, thiserror::Error)]
pub enum OverrideError {
    #[error("`{0}` is not of the form STAGE.params.KEY=VALUE")]
    Form(String),
    #[error("`{0}` is inside a value that is not a mapping")]
    NotAMapping(String),
}

impl std::str::FromStr for Override {
    type Err = OverrideError;
    fn from_str(s: &str) -> Result<Self, OverrideError> {
        let (target, value) = s
            .split_once('=')
            .ok_or_else(|| OverrideError::Form(s.to_owned()))?;
        Ok(Override {
            target: target.trim().to_owned(),
            value: value.to_owned(),
        })
    }
}

/// Parses a spec file's text. Errors carry the file, line and column.
pub fn parse(file: &Path, text: &str) -> Result<SpecFile, SpecError> {
    serde_saphyr::from_str::<SpecFile>(text).map_err(|e| {
        let pos = e.location().map_or(Pos::UNKNOWN, |l| Pos {
            line: u32::try_from(l.line()).unwrap_or(u32::MAX),
            column: u32::try_from(l.column()).unwrap_or(u32::MAX),
        });
        SpecError::new(file, pos, first_line(&e.to_string()))
    })
}

/// serde-saphyr renders a code snippet after the message; our own `file:line:col:` prefix
/// already says where, so keep only the message.
fn first_line(message: &str) -> String {
    let line = message.lines().next().unwrap_or(message).trim();
    let line = line.strip_prefix("error: ").unwrap_or(line);
    // "line N column M: message" repeats what the prefix says.
    match line
        .strip_prefix("line ")
        .and_then(|rest| rest.split_once(": "))
    {
        Some((position, rest)) if position.contains(" column ") => plain(rest),
        _ => plain(line),
    }
}

/// The parser's messages in the user's terms: no advice about its own options or debug dumps
/// of its types.
fn plain(message: &str) -> String {
    if let Some(key) = message
        .strip_prefix("duplicate mapping key: ")
        .and_then(|rest| rest.split(", set DuplicateKeyPolicy").next())
    {
        return format!("duplicate key `{key}` (a mapping may name each key once)");
    }
    if let Some(rest) = message.strip_prefix("budget breached: ") {
        let depth = rest
            .strip_prefix("Depth { depth: ")
            .and_then(|d| d.strip_suffix(" }"));
        return match depth {
            Some(depth) => {
                format!("the document nests {depth} levels deep, more than a pipeline may")
            }
            None => "the document is larger or deeper than a pipeline may be".to_owned(),
        };
    }
    message.to_owned()
}

/// Applies `--set` overrides to a parsed spec.
pub fn apply_overrides(
    spec: &mut SpecFile,
    file: &Path,
    overrides: &[Override],
) -> Result<(), SpecError> {
    for o in overrides {
        let bad =
            |msg: String| SpecError::new(file, Pos::UNKNOWN, format!("--set {}: {msg}", o.target));
        let value: Node = serde_saphyr::from_str(&o.value).map_err(|e| {
            bad(format!(
                "value `{}` is not YAML: {}",
                o.value,
                first_line(&e.to_string())
            ))
        })?;
        // Positions inside the override's text are not positions in the file.
        let value = value.unlocated();
        let parts: Vec<&str> = o.target.split('.').collect();
        match parts.as_slice() {
            ["seed"] => match value {
                Node::Int(n) if n >= 0 => spec.seed = n as u64,
                Node::UInt(n) => spec.seed = n,
                _ => return Err(bad("seed must be a non-negative integer".into())),
            },
            [stage, "params", path @ ..] if !path.is_empty() && stage.contains('@') => {
                // One round's copy: its params in `rounds.params`, checked with the rounds.
                let Some(rounds) = spec.rounds.as_mut() else {
                    return Err(bad(format!(
                        "`{stage}` names a round, and there are no rounds"
                    )));
                };
                let slot = match rounds.params.0.iter().position(|(k, _)| k.value == *stage) {
                    Some(i) => i,
                    None => {
                        let name = Located::new((*stage).to_owned(), Pos::UNKNOWN);
                        let empty = Located::new(Node::Null, Pos::UNKNOWN);
                        rounds.params.0.push((name, empty));
                        rounds.params.0.len() - 1
                    }
                };
                rounds.params.0[slot]
                    .1
                    .value
                    .set_path(path, value)
                    .map_err(|e| bad(e.to_string()))?;
            }
            [stage, "params", path @ ..] if !path.is_empty() => {
                let Some((_, s)) = spec.stages.0.iter_mut().find(|(k, _)| k.value == *stage) else {
                    return Err(bad(format!("no stage named `{stage}`")));
                };
                let params = s
                    .params
                    .get_or_insert_with(|| Located::new(Node::Null, Pos::UNKNOWN));
                params
                    .value
                    .set_path(path, value)
                    .map_err(|e| bad(e.to_string()))?;
            }
            [stage, "seed"] => {
                let Some((_, s)) = spec.stages.0.iter_mut().find(|(k, _)| k.value == *stage) else {
                    return Err(bad(format!("no stage named `{stage}`")));
                };
                s.seed = match value {
                    Node::Int(n) if n >= 0 => Some(n as u64),
                    Node::UInt(n) => Some(n),
                    _ => return Err(bad("seed must be a non-negative integer".into())),
                };
            }
            _ => {
                return Err(bad(
                    "expected STAGE.params.KEY[.KEY...]=VALUE, STAGE.seed=N or seed=N".into(),
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: &str = "name: t\nseed: 1\nstages:\n  a:\n    kind: echo\n    params:\n      text: hi\n      nested: {x: [1, 2.5, true]}\n";

    #[test]
    fn nodes_keep_their_positions() {
        let spec = parse(Path::new("t.yaml"), SPEC).unwrap();
        let (name, stage) = &spec.stages.0[0];
        assert_eq!(
            (name.value.as_str(), name.pos),
            ("a", Pos { line: 4, column: 3 })
        );
        assert_eq!(
            stage.kind.pos,
            Pos {
                line: 5,
                column: 11
            }
        );
        let params = stage.params.as_ref().unwrap();
        assert_eq!(
            params.value.to_json(),
            serde_json::json!({"text": "hi", "nested": {"x": [1, 2.5, true]}})
        );
        let path = serde_path_to_error::deserialize::<_, std::collections::BTreeMap<String, u8>>(
            params.value.to_json(),
        )
        .unwrap_err();
        assert_eq!(
            Node::locate(params, &ParamKey::of_serde(path.path())).line,
            8
        ); // `nested` fails first
    }

    #[test]
    fn parser_messages_speak_of_the_document_not_the_parser() {
        let dup = parse(Path::new("t.yaml"), "name: a\nname: b\nstages: {}\n").unwrap_err();
        let dup = dup.to_string();
        assert!(dup.starts_with("t.yaml:2:1: duplicate key `name`"), "{dup}");
        assert!(!dup.contains("DuplicateKeyPolicy"), "{dup}");
        let deep = format!(
            "name: a\nstages: {{x: {{kind: echo, params: {{v: {}{}}}}}}}\n",
            "[".repeat(70),
            "]".repeat(70)
        );
        let deep = parse(Path::new("t.yaml"), &deep).unwrap_err().to_string();
        assert!(
            deep.contains("levels deep") && !deep.contains("Depth {"),
            "{deep}"
        );
    }

    #[test]
    fn overrides_set_nested_params_and_seeds() {
        let mut spec = parse(Path::new("t.yaml"), SPEC).unwrap();
        let overrides: Vec<Override> = [
            "a.params.nested.y=3",
            "a.params.text=[1]",
            "seed=9",
            "a.seed=4",
        ]
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
        apply_overrides(&mut spec, Path::new("t.yaml"), &overrides).unwrap();
        let stage = &spec.stages.0[0].1;
        let json = stage.params.as_ref().unwrap().value.to_json();
        assert_eq!(json["nested"]["y"], 3);
        assert_eq!(json["text"], serde_json::json!([1]));
        assert_eq!((spec.seed, stage.seed), (9, Some(4)));
        for bad in [
            "b.params.x=1",
            "a.params=1",
            "a.params.text.deeper=1",
            "noequals",
        ] {
            let parsed: Result<Override, _> = bad.parse();
            let ok = parsed.map(|o| apply_overrides(&mut spec, Path::new("t.yaml"), &[o]).is_ok());
            assert!(!ok.unwrap_or(false), "{bad} was accepted");
        }
    }

    #[test]
    fn duplicate_stage_names_are_errors() {
        let err = parse(
            Path::new("t.yaml"),
            "name: t\nstages:\n  a: {kind: echo}\n  a: {kind: echo}\n",
        )
        .unwrap_err();
        assert!(err.to_string().contains("duplicate key `a`"), "{err}");
        assert_eq!(err.pos.line, 4);
    }
}
