//! From a parsed spec to a plain DAG: kinds looked up, parameters typed, `rounds:` unrolled,
//! references resolved and checked for cycles. Every error points at the spec.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

use super::spec::{
    self, ExecutorKind, Located, Node, Override, Pos, Resources, SpecError, SpecFile, StageSpec,
};
use super::stage::{ParamKey, Prepared, Registry, StageKind};
use crate::store::RESERVED;

mod order;
use order::{find_cycle, topo_order};

/// Where an input comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum InputRef {
    /// Output `output` of node `node` (an index into [`Pipeline::nodes`]).
    Stage { node: usize, output: String },
    /// A user file or directory, digested before the stage runs.
    File(PathBuf),
}

/// One stage of the unrolled pipeline.
#[derive(Clone)]
pub struct StageNode {
    /// Unique name: the YAML name, or `NAME@K` for round K of a repeated stage.
    pub name: String,
    /// The YAML name this node was unrolled from.
    pub template: String,
    pub round: Option<u32>,
    pub kind: String,
    pub kind_version: u32,
    pub seed: u64,
    pub inputs: BTreeMap<String, InputRef>,
    pub prepared: Prepared,
    /// Where it runs and what it asks for there (no part of its fingerprint).
    pub placement: Placement,
}

/// A stage's executor and its resources, resolved from the stage, the pipeline's
/// `executor:` and `run --executor`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Placement {
    pub executor: ExecutorKind,
    pub resources: Resources,
    /// The stage's YAML names its executor (`run --executor` leaves it).
    pub pinned: bool,
}

/// The pipeline's executor settings that are not per stage.
#[derive(Clone, Debug)]
pub struct ExecutorSettings {
    /// The flywheel binary cluster jobs run (None: this one).
    pub binary: Option<PathBuf>,
    pub poll: std::time::Duration,
}

impl Default for ExecutorSettings {
    fn default() -> Self {
        ExecutorSettings {
            binary: None,
            poll: std::time::Duration::from_millis(500),
        }
    }
}

impl StageNode {
    pub fn outputs(&self) -> &[String] {
        &self.prepared.ports.outputs
    }

    /// Nodes this one reads from.
    pub fn parents(&self) -> impl Iterator<Item = usize> + '_ {
        self.inputs.values().filter_map(|i| match i {
            InputRef::Stage { node, .. } => Some(*node),
            InputRef::File(_) => None,
        })
    }
}

/// A resolved pipeline: nodes in a topological order (parents before children).
#[derive(Clone)]
pub struct Pipeline {
    pub name: String,
    pub source: PathBuf,
    pub seed: u64,
    pub store: PathBuf,
    pub nodes: Vec<StageNode>,
    /// The spec as resolved (after `--set` and defaults), for the run record.
    pub resolved: serde_json::Value,
    pub executor: ExecutorSettings,
}

impl Pipeline {
    /// Reads, checks and unrolls a pipeline file.
    pub fn load(
        path: &Path,
        overrides: &[Override],
        registry: &Registry,
    ) -> Result<Pipeline, SpecError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SpecError::new(path, Pos::UNKNOWN, format!("cannot read: {e}")))?;
        let mut spec = spec::parse(path, &text)?;
        spec::apply_overrides(&mut spec, path, overrides)?;
        resolve(path, &spec, registry)
    }

    /// Runs every stage whose YAML does not name its own executor on `kind` instead of the
    /// pipeline's default (`run --executor`).
    pub fn set_default_executor(&mut self, kind: ExecutorKind) {
        for node in &mut self.nodes {
            if !node.placement.pinned {
                node.placement.executor = kind;
            }
        }
    }

    /// Whether any stage runs on a cluster executor.
    pub fn uses_cluster(&self) -> bool {
        self.nodes
            .iter()
            .any(|n| n.placement.executor != ExecutorKind::Local)
    }

    /// Nodes matching a name given on the command line: an unrolled name (`train@2`) or a
    /// YAML name, which selects every round of it.
    pub fn select(&self, name: &str) -> Vec<usize> {
        (0..self.nodes.len())
            .filter(|&i| self.nodes[i].name == name || self.nodes[i].template == name)
            .collect()
    }

    /// `roots` and every node downstream of them.
    pub fn downstream(&self, roots: &[usize]) -> HashSet<usize> {
        let mut set: HashSet<usize> = roots.iter().copied().collect();
        // Topological order means one forward pass suffices.
        for (i, node) in self.nodes.iter().enumerate() {
            if node.parents().any(|p| set.contains(&p)) {
                set.insert(i);
            }
        }
        set
    }
}

fn valid_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// `STAGE.OUTPUT` or `STAGE@K.OUTPUT`.
struct StageRef<'a> {
    stage: &'a str,
    round: Option<u32>,
    output: &'a str,
}

fn parse_ref(text: &str) -> Option<StageRef<'_>> {
    let (stage, output) = text.split_once('.')?;
    let (stage, round) = match stage.split_once('@') {
        Some((s, k)) => (s, Some(k.parse().ok()?)),
        None => (stage, None),
    };
    (!stage.is_empty() && !output.is_empty()).then_some(StageRef {
        stage,
        round,
        output,
    })
}

struct Template<'a> {
    name: &'a Located<String>,
    spec: &'a StageSpec,
    kind_version: u32,
    kind: String,
    prepared: Prepared,
    /// Rounds whose copy has params of its own (`rounds.params`), prepared with them.
    round_prepared: HashMap<u32, Prepared>,
    placement: Placement,
}

impl Template<'_> {
    fn has_output(&self, name: &str) -> bool {
        self.prepared.ports.outputs.iter().any(|o| o == name)
    }
}

fn merge_defaults(
    defaults: Option<&Located<Node>>,
    params: Option<&Located<Node>>,
) -> Located<Node> {
    let merged = defaults
        .cloned()
        .unwrap_or_else(|| Located::new(Node::Map(Default::default()), Pos::UNKNOWN));
    let Some(params) = params else {
        return merged;
    };
    merge_maps(merged, params)
}

/// `own` over `base`: keys of both maps merge (maps within maps too, so a stage's
/// `ppo: {kl_coef: 0}` keeps the defaults' other `ppo` keys); any other value of `own`
/// replaces `base`'s. The result is placed where `own` is.
fn merge_maps(mut base: Located<Node>, own: &Located<Node>) -> Located<Node> {
    match (&mut base.value, &own.value) {
        (Node::Map(base_map), Node::Map(own_map)) => {
            for (k, v) in own_map.iter() {
                match base_map.0.iter_mut().find(|(bk, _)| bk.value == k.value) {
                    Some(slot) => *slot = (k.clone(), merge_maps(slot.1.clone(), v)),
                    None => base_map.0.push((k.clone(), v.clone())),
                }
            }
            base.pos = own.pos;
            base
        }
        _ => own.clone(),
    }
}

fn resolve(file: &Path, spec: &SpecFile, registry: &Registry) -> Result<Pipeline, SpecError> {
    for (kind, _) in spec.defaults.iter() {
        if registry.get(&kind.value).is_none() {
            return Err(SpecError::new(
                file,
                kind.pos,
                format!("defaults for unknown stage kind `{}`", kind.value),
            ));
        }
    }
    if spec.stages.0.is_empty() {
        return Err(SpecError::new(
            file,
            spec.name.pos,
            "the pipeline has no stages",
        ));
    }
    // 1. Each stage on its own: name, kind, typed parameters, wired inputs.
    let mut templates = spec
        .stages
        .iter()
        .map(|(name, stage)| template(file, spec, registry, name, stage))
        .collect::<Result<Vec<_>, _>>()?;
    // Templates are in the file's order.
    let by_name: HashMap<&str, usize> = spec
        .stages
        .iter()
        .enumerate()
        .map(|(i, (name, _))| (name.value.as_str(), i))
        .collect();
    // 2. Rounds.
    let rounds = Rounds::new(file, spec, &templates, &by_name)?;
    prepare_rounds(file, spec, registry, &mut templates, &by_name, &rounds)?;
    // 3. Template-level edges, checked for dangling references and cycles.
    check_edges(file, &templates, &by_name, &rounds)?;
    // 4. Unroll.
    let nodes = unroll(spec, &templates, &by_name, &rounds);
    let resolved = resolved_record(spec, &nodes);
    if let Some(executor) = &spec.executor {
        for (kind, _) in executor.resources.iter() {
            if kind.value != "default" && registry.get(&kind.value).is_none() {
                return Err(SpecError::new(
                    file,
                    kind.pos,
                    format!(
                        "executor.resources: unknown stage kind `{}` (a kind, or `default`)",
                        kind.value
                    ),
                ));
            }
        }
    }
    let settings = spec.executor.as_ref();
    let poll = settings.and_then(|e| e.poll_s).unwrap_or(0.5);
    if !(poll.is_finite() && (0.01..=600.0).contains(&poll)) {
        return Err(SpecError::new(
            file,
            Pos::UNKNOWN,
            format!("executor.poll_s: {poll} is not between 0.01 and 600 seconds"),
        ));
    }
    Ok(Pipeline {
        name: spec.name.value.clone(),
        source: file.to_path_buf(),
        seed: spec.seed,
        store: PathBuf::from(spec.store.clone().unwrap_or_else(|| "artifacts".into())),
        nodes,
        resolved,
        executor: ExecutorSettings {
            binary: settings.and_then(|e| e.binary.as_ref()).map(PathBuf::from),
            poll: std::time::Duration::from_secs_f64(poll),
        },
    })
}

/// One stage of the file, checked on its own: its name, its kind, its parameters (the kind's
/// defaults merged under them) typed by the kind, and its inputs against the kind's ports.
fn template<'a>(
    file: &Path,
    spec: &SpecFile,
    registry: &Registry,
    name: &'a Located<String>,
    stage: &'a StageSpec,
) -> Result<Template<'a>, SpecError> {
    let err = |pos: Pos, msg: String| SpecError::new(file, pos, msg);
    if !valid_name(&name.value) || RESERVED.contains(&name.value.as_str()) {
        return Err(err(
            name.pos,
            format!(
                "stage name `{}` must start with a letter or `_` and hold only letters, digits, `_` and `-` (and not be {:?})",
                name.value, RESERVED
            ),
        ));
    }
    let Some(kind) = registry.get(&stage.kind.value) else {
        let known: Vec<&str> = registry.kinds().map(|k| k.kind()).collect();
        return Err(err(
            stage.kind.pos,
            format!(
                "stage `{}`: unknown kind `{}` (known kinds: {})",
                name.value,
                stage.kind.value,
                known.join(", ")
            ),
        ));
    };
    let params = merge_defaults(spec.defaults.get(&stage.kind.value), stage.params.as_ref());
    let prepared = prepare(file, kind, &name.value, stage, &params)?;
    let ports = &prepared.ports;
    for required in &ports.inputs {
        if stage.inputs.get(required).is_none() {
            return Err(err(
                name.pos,
                format!(
                    "stage `{}` (kind `{}`) needs input `{required}`",
                    name.value, stage.kind.value
                ),
            ));
        }
    }
    if !ports.extra_inputs {
        for (input, _) in stage.inputs.iter() {
            if !ports.inputs.contains(&input.value) && !ports.optional.contains(&input.value) {
                return Err(err(
                    input.pos,
                    format!(
                        "stage `{}` (kind `{}`) has no input `{}` (its inputs: {})",
                        name.value,
                        stage.kind.value,
                        input.value,
                        ports
                            .inputs
                            .iter()
                            .chain(&ports.optional)
                            .cloned()
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
    }
    Ok(Template {
        name,
        spec: stage,
        kind_version: kind.version(),
        kind: stage.kind.value.clone(),
        prepared,
        round_prepared: HashMap::new(),
        placement: placement(file, spec, stage)?,
    })
}

/// A stage's params typed by its kind; an error names the stage and points at the value.
fn prepare(
    file: &Path,
    kind: &dyn StageKind,
    name: &str,
    stage: &StageSpec,
    params: &Located<Node>,
) -> Result<Prepared, SpecError> {
    kind.prepare(params.value.to_json()).map_err(|e| {
        let (pos, at) = if e.path.is_empty() {
            (params.pos.max_known(stage.kind.pos), String::new())
        } else {
            (
                Node::locate(params, &e.path).max_known(stage.kind.pos),
                format!(" at `{}`", ParamKey::display(&e.path)),
            )
        };
        SpecError::new(
            file,
            pos,
            format!(
                "stage `{name}` (kind `{}`): bad params{at}: {}",
                stage.kind.value, e.message
            ),
        )
    })
}

/// `rounds.params`: each `STAGE@K` of a repeated stage's round that runs, prepared with its
/// own params over the stage's; the ports must be the stage's (a round is the same stage).
fn prepare_rounds(
    file: &Path,
    spec: &SpecFile,
    registry: &Registry,
    templates: &mut [Template],
    by_name: &HashMap<&str, usize>,
    rounds: &Rounds,
) -> Result<(), SpecError> {
    let Some(r) = spec.rounds.as_ref() else {
        return Ok(());
    };
    for (key, own) in r.params.iter() {
        let err = |msg: String| SpecError::new(file, key.pos, format!("rounds.params: {msg}"));
        let parsed = key
            .value
            .split_once('@')
            .and_then(|(stage, k)| Some((by_name.get(stage).copied()?, k.parse::<u32>().ok()?)));
        let Some((i, k)) = parsed else {
            return Err(err(format!(
                "`{}` is not STAGE@K with STAGE a stage of this file",
                key.value
            )));
        };
        if !rounds.in_group.contains(&i) || !rounds.runs(i, k) {
            return Err(err(format!(
                "`{}`: no such round of a repeated stage (rounds 1 to {}{})",
                key.value,
                rounds.count,
                if rounds.skip_last.contains(&i) {
                    ", the last one skipped"
                } else {
                    ""
                }
            )));
        }
        let t = &templates[i];
        let kind = registry
            .get(&t.kind)
            .expect("a template's kind is registered");
        let base = merge_defaults(spec.defaults.get(&t.kind), t.spec.params.as_ref());
        let params = merge_maps(base, own);
        let prepared = prepare(file, kind, &key.value, t.spec, &params)?;
        let (a, b) = (&prepared.ports, &t.prepared.ports);
        if a.inputs != b.inputs || a.optional != b.optional || a.outputs != b.outputs {
            return Err(err(format!(
                "`{}`: these params change the stage's inputs or outputs",
                key.value
            )));
        }
        templates[i].round_prepared.insert(k, prepared);
    }
    Ok(())
}

/// A stage's executor and resources: its own, over its kind's in `executor.resources`, over
/// `executor.resources.default`, after the executor's `sbatch_args`.
fn placement(file: &Path, spec: &SpecFile, stage: &StageSpec) -> Result<Placement, SpecError> {
    let executor = spec.executor.as_ref();
    let table = |key: &str| {
        executor
            .and_then(|e| e.resources.get(key))
            .map(|r| r.value.clone())
            .unwrap_or_default()
    };
    let common = Resources {
        sbatch_args: executor.map(|e| e.sbatch_args.clone()).unwrap_or_default(),
        ..Resources::default()
    };
    let own = stage.resources.as_ref();
    let resources = own
        .map(|r| r.value.clone())
        .unwrap_or_default()
        .or(&table(&stage.kind.value).or(&table("default").or(&common)));
    let pos = own.map_or(stage.kind.pos, |r| r.pos);
    check_resources(file, pos, &resources)?;
    Ok(Placement {
        executor: stage
            .executor
            .as_ref()
            .map(|e| e.value)
            .or(executor.map(|e| e.kind))
            .unwrap_or_default(),
        resources,
        pinned: stage.executor.is_some(),
    })
}

fn check_resources(file: &Path, pos: Pos, r: &Resources) -> Result<(), SpecError> {
    let err = |msg: String| Err(SpecError::new(file, pos, msg));
    if r.cpus == Some(0) {
        return err("resources: `cpus` must be at least 1".into());
    }
    if let Some(mem) = &r.mem {
        let digits = mem.trim_end_matches(['K', 'M', 'G', 'T', 'k', 'm', 'g', 't']);
        if digits.is_empty()
            || !digits.bytes().all(|b| b.is_ascii_digit())
            || mem.len() > digits.len() + 1
        {
            return err(format!(
                "resources: `mem: {mem}` is not a size as Slurm writes it (e.g. `500M`, `4G`)"
            ));
        }
    }
    if let Some(time) = &r.time
        && (time.is_empty()
            || !time
                .bytes()
                .all(|b| b.is_ascii_digit() || b == b':' || b == b'-'))
    {
        return err(format!(
            "resources: `time: {time}` is not a time as Slurm writes it (e.g. `30`, `2:00:00`, `1-00:00:00`)"
        ));
    }
    Ok(())
}

/// The file's `rounds:`, checked: which templates repeat, how often, and what each round
/// reads from the previous one.
struct Rounds {
    count: u32,
    in_group: HashSet<usize>,
    /// (template, output) read by the group -> (group template, output) of the round before.
    carry: HashMap<(usize, String), (usize, String)>,
    /// Group templates the last round does not run (`rounds.skip_in_last`).
    skip_last: HashSet<usize>,
}

impl Rounds {
    /// Whether template `i` runs in round `k`.
    fn runs(&self, i: usize, k: u32) -> bool {
        k >= 1 && k <= self.count && !(k == self.count && self.skip_last.contains(&i))
    }

    fn new(
        file: &Path,
        spec: &SpecFile,
        templates: &[Template],
        by_name: &HashMap<&str, usize>,
    ) -> Result<Rounds, SpecError> {
        let err = |pos: Pos, msg: String| SpecError::new(file, pos, msg);
        let mut rounds = Rounds {
            count: 0,
            in_group: HashSet::new(),
            carry: HashMap::new(),
            skip_last: HashSet::new(),
        };
        let Some(r) = spec.rounds.as_ref() else {
            return Ok(rounds);
        };
        if r.count.value == 0 {
            return Err(err(r.count.pos, "rounds.count must be at least 1".into()));
        }
        rounds.count = r.count.value;
        for s in &r.stages {
            let Some(&i) = by_name.get(s.value.as_str()) else {
                return Err(err(
                    s.pos,
                    format!("rounds.stages names no stage `{}`", s.value),
                ));
            };
            rounds.in_group.insert(i);
        }
        let in_group = &rounds.in_group;
        let parsed = |l: &Located<String>, group: bool| -> Result<(usize, String), SpecError> {
            let Some(reference) = parse_ref(&l.value).filter(|r| r.round.is_none()) else {
                return Err(err(
                    l.pos,
                    format!("rounds.carry: `{}` is not STAGE.OUTPUT", l.value),
                ));
            };
            let Some(&i) = by_name.get(reference.stage) else {
                return Err(err(
                    l.pos,
                    format!("rounds.carry: no stage `{}`", reference.stage),
                ));
            };
            if !templates[i].has_output(reference.output) {
                return Err(err(
                    l.pos,
                    format!(
                        "rounds.carry: stage `{}` has no output `{}`",
                        reference.stage, reference.output
                    ),
                ));
            }
            if in_group.contains(&i) != group {
                let want = if group {
                    "one of rounds.stages"
                } else {
                    "outside rounds.stages"
                };
                return Err(err(
                    l.pos,
                    format!("rounds.carry: `{}` must be {want}", l.value),
                ));
            }
            Ok((i, reference.output.to_owned()))
        };
        let mut carry = HashMap::new();
        for (from, to) in r.carry.iter() {
            carry.insert(parsed(from, false)?, parsed(to, true)?);
        }
        rounds.carry = carry;
        for s in &r.skip_in_last {
            match by_name.get(s.value.as_str()) {
                Some(&i) if rounds.in_group.contains(&i) => {
                    rounds.skip_last.insert(i);
                }
                _ => {
                    return Err(err(
                        s.pos,
                        format!(
                            "rounds.skip_in_last: `{}` is not one of rounds.stages",
                            s.value
                        ),
                    ));
                }
            }
        }
        Ok(rounds)
    }
}

/// Every stage input names an existing stage's output (and an existing round of it), and the
/// stages form no cycle.
fn check_edges(
    file: &Path,
    templates: &[Template],
    by_name: &HashMap<&str, usize>,
    rounds: &Rounds,
) -> Result<(), SpecError> {
    let err = |pos: Pos, msg: String| SpecError::new(file, pos, msg);
    let mut edges: Vec<Vec<(usize, Pos)>> = vec![Vec::new(); templates.len()];
    for (i, t) in templates.iter().enumerate() {
        for (input, source) in t.spec.inputs.iter() {
            if source.value.starts_with("file:") {
                continue;
            }
            let Some(reference) = parse_ref(&source.value) else {
                return Err(err(
                    source.pos,
                    format!(
                        "stage `{}`: input `{}` = `{}` is neither STAGE.OUTPUT nor file:PATH",
                        t.name.value, input.value, source.value
                    ),
                ));
            };
            let Some(&j) = by_name.get(reference.stage) else {
                return Err(err(
                    source.pos,
                    format!(
                        "stage `{}`: input `{}` refers to stage `{}`, which does not exist",
                        t.name.value, input.value, reference.stage
                    ),
                ));
            };
            if !templates[j].has_output(reference.output) {
                return Err(err(
                    source.pos,
                    format!(
                        "stage `{}`: input `{}` refers to output `{}` of `{}`, which only has: {}",
                        t.name.value,
                        input.value,
                        reference.output,
                        reference.stage,
                        templates[j].prepared.ports.outputs.join(", ")
                    ),
                ));
            }
            if let Some(k) = reference.round
                && (!rounds.in_group.contains(&j) || k == 0 || k > rounds.count)
            {
                return Err(err(
                    source.pos,
                    format!(
                        "stage `{}`: `{}` names round {k} of `{}`, which has no such round",
                        t.name.value, source.value, reference.stage
                    ),
                ));
            }
            // Reading a group stage without a round reads the last round, from outside the
            // group, or the same round, from inside it.
            let reads_last = match reference.round {
                Some(k) => k == rounds.count,
                None => !rounds.in_group.contains(&i) || rounds.runs(i, rounds.count),
            };
            if rounds.skip_last.contains(&j) && reads_last {
                return Err(err(
                    source.pos,
                    format!(
                        "stage `{}`: `{}` reads round {} of `{}`, which rounds.skip_in_last \
                         does not run",
                        t.name.value, source.value, rounds.count, reference.stage
                    ),
                ));
            }
            edges[i].push((j, source.pos));
        }
    }
    if let Some(cycle) = find_cycle(&edges) {
        let names: Vec<&str> = cycle
            .iter()
            .map(|&i| templates[i].name.value.as_str())
            .collect();
        let first = cycle[0];
        return Err(err(
            templates[first].name.pos,
            format!(
                "the stages form a cycle: {} -> {}",
                names.join(" -> "),
                names[0]
            ),
        ));
    }
    Ok(())
}

/// One input of a template's copy in `round` as a reference to a file or to the slot of the
/// node it reads: a carried input of round k > 1 reads round k-1's carried output; an input
/// from a stage of the rounds reads the round it names, else its own round, else the last.
fn resolve_input(
    source: &str,
    round: Option<u32>,
    rounds: &Rounds,
    by_name: &HashMap<&str, usize>,
    slot: &HashMap<(usize, Option<u32>), usize>,
) -> InputRef {
    if let Some(path) = source.strip_prefix("file:") {
        return InputRef::File(PathBuf::from(path));
    }
    let r = parse_ref(source).expect("checked by check_edges");
    let j = by_name[r.stage];
    let carried = round
        .filter(|&k| k > 1)
        .and_then(|k| rounds.carry.get(&(j, r.output.to_owned())).map(|c| (k, c)));
    match carried {
        Some((k, (to, to_out))) => InputRef::Stage {
            node: slot[&(*to, Some(k - 1))],
            output: to_out.clone(),
        },
        None => {
            let src_round = rounds
                .in_group
                .contains(&j)
                .then(|| r.round.or(round).unwrap_or(rounds.count));
            InputRef::Stage {
                node: slot[&(j, src_round)],
                output: r.output.to_owned(),
            }
        }
    }
}

/// Every (template, round) pair becomes a node, in dependency order; its parents follow from
/// the references, with carried inputs of later rounds read from the previous round. The
/// references were checked by [`check_edges`].
fn unroll(
    spec: &SpecFile,
    templates: &[Template],
    by_name: &HashMap<&str, usize>,
    rounds: &Rounds,
) -> Vec<StageNode> {
    let virtual_nodes: Vec<(usize, Option<u32>)> = (0..templates.len())
        .flat_map(|i| -> Vec<(usize, Option<u32>)> {
            if rounds.in_group.contains(&i) {
                (1..=rounds.count)
                    .filter(|&k| rounds.runs(i, k))
                    .map(|k| (i, Some(k)))
                    .collect()
            } else {
                vec![(i, None)]
            }
        })
        .collect();
    let slot: HashMap<(usize, Option<u32>), usize> = virtual_nodes
        .iter()
        .enumerate()
        .map(|(v, key)| (*key, v))
        .collect();
    // Inputs with `InputRef::Stage::node` indexing `virtual_nodes` until the final order is known.
    let virtual_inputs: Vec<Vec<(String, InputRef)>> = virtual_nodes
        .iter()
        .map(|&(t_idx, round)| {
            templates[t_idx]
                .spec
                .inputs
                .iter()
                .map(|(input, source)| {
                    let resolved = resolve_input(&source.value, round, rounds, by_name, &slot);
                    (input.value.clone(), resolved)
                })
                .collect()
        })
        .collect();
    let virtual_edges: Vec<Vec<(usize, Pos)>> = virtual_inputs
        .iter()
        .map(|ins| {
            ins.iter()
                .filter_map(|(_, r)| match r {
                    InputRef::Stage { node, .. } => Some((*node, Pos::UNKNOWN)),
                    InputRef::File(_) => None,
                })
                .collect()
        })
        .collect();
    let order = topo_order(&virtual_edges);
    let mut position = vec![0; virtual_nodes.len()];
    for (at, &v) in order.iter().enumerate() {
        position[v] = at;
    }
    order
        .iter()
        .map(|&v| {
            let (t_idx, round) = virtual_nodes[v];
            let t = &templates[t_idx];
            let inputs = virtual_inputs[v]
                .iter()
                .map(|(name, r)| {
                    let input = match r {
                        InputRef::Stage { node, output } => InputRef::Stage {
                            node: position[*node],
                            output: output.clone(),
                        },
                        file => file.clone(),
                    };
                    (name.clone(), input)
                })
                .collect();
            StageNode {
                name: match round {
                    Some(k) => format!("{}@{k}", t.name.value),
                    None => t.name.value.clone(),
                },
                template: t.name.value.clone(),
                round,
                kind: t.kind.clone(),
                kind_version: t.kind_version,
                seed: t.spec.seed.unwrap_or(spec.seed),
                inputs,
                prepared: round
                    .and_then(|k| t.round_prepared.get(&k))
                    .unwrap_or(&t.prepared)
                    .clone(),
                placement: t.placement.clone(),
            }
        })
        .collect()
}

/// The unrolled pipeline as the run record keeps it: names, kinds, typed params, inputs.
fn resolved_record(spec: &SpecFile, nodes: &[StageNode]) -> serde_json::Value {
    serde_json::json!({
        "name": spec.name.value,
        "seed": spec.seed,
        "stages": nodes.iter().map(|n| serde_json::json!({
            "name": n.name,
            "kind": n.kind,
            "params": n.prepared.params,
            "inputs": n.inputs.iter().map(|(k, v)| (k.clone(), match v {
                InputRef::Stage { node, output } => serde_json::Value::String(format!("{}.{output}", nodes[*node].name)),
                InputRef::File(p) => serde_json::Value::String(format!("file:{}", p.display())),
            })).collect::<serde_json::Map<_, _>>(),
        })).collect::<Vec<_>>(),
    })
}

impl Pos {
    fn max_known(self, fallback: Pos) -> Pos {
        if self.line == 0 { fallback } else { self }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::merge_defaults;
    use crate::pipeline::spec::parse;

    #[test]
    fn a_stages_params_merge_into_its_kinds_defaults_map_by_map() {
        let spec = parse(
            Path::new("t.yaml"),
            "name: t\ndefaults:\n  echo: {text: a, ppo: {lr: 1, kl_coef: 2}, list: [1, 2]}\nstages:\n  s:\n    kind: echo\n    params: {ppo: {kl_coef: 0}, list: [3]}\n",
        )
        .unwrap();
        let (_, stage) = &spec.stages.0[0];
        let merged = merge_defaults(spec.defaults.get("echo"), stage.params.as_ref());
        assert_eq!(
            merged.value.to_json(),
            serde_json::json!({"text": "a", "ppo": {"lr": 1, "kl_coef": 0}, "list": [3]})
        );
        // The merged params are placed at the stage's, where an error in them is reported.
        assert_eq!(merged.pos.line, 7);
    }
}
