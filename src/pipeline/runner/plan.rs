//! Planning: each stage's fingerprint from its resolved inputs, and whether the store
//! holds it (`flywheel plan`, `explain`, and the run's first step).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use super::{Mode, RunError, RunOptions, modes, with_files};
use crate::pipeline::cache::{FLYWHEEL_VERSION, FingerprintParts};
use crate::pipeline::graph::{InputRef, Pipeline, StageNode};
use crate::store::{self, Lookup, Manifest, Parent, Store, StoreError};

/// A node whose artifact is known (cached or just computed).
#[derive(Clone, Debug)]
pub(super) struct Finished {
    pub(super) fingerprint: String,
    pub(super) artifact: PathBuf,
    /// Output name -> content digest.
    pub(super) outputs: BTreeMap<String, String>,
}

impl Finished {
    pub(super) fn from_manifest(store: &Store, node: &StageNode, manifest: &Manifest) -> Finished {
        Finished {
            fingerprint: manifest.fingerprint.clone(),
            artifact: store.artifact_dir(&node.name, &manifest.fingerprint),
            outputs: manifest
                .outputs
                .iter()
                .map(|(k, v)| (k.clone(), v.digest.clone()))
                .collect(),
        }
    }
}

/// A node's inputs made concrete: what its fingerprint hashes, where it reads, its lineage.
pub(super) struct ResolvedInputs {
    pub(super) parts: FingerprintParts,
    pub(super) paths: BTreeMap<String, PathBuf>,
    pub(super) parents: Vec<Parent>,
}

/// Resolves a node's inputs, given its finished parents.
pub(super) fn parts_of(
    pipeline: &Pipeline,
    node: &StageNode,
    finished: &[Option<Finished>],
) -> Result<ResolvedInputs, StoreError> {
    let mut digests = BTreeMap::new();
    let mut paths = BTreeMap::new();
    let mut parents = Vec::new();
    for (name, input) in &node.inputs {
        match input {
            InputRef::Stage { node: p, output } => {
                let parent = finished[*p]
                    .as_ref()
                    .expect("parents finish before their children");
                let digest = parent.outputs.get(output).cloned().unwrap_or_default();
                paths.insert(name.clone(), parent.artifact.join(output));
                parents.push(Parent {
                    input: name.clone(),
                    stage: Some(pipeline.nodes[*p].name.clone()),
                    fingerprint: Some(parent.fingerprint.clone()),
                    output: Some(output.clone()),
                    path: None,
                    digest: digest.clone(),
                });
                digests.insert(name.clone(), digest);
            }
            InputRef::File(path) => {
                let digest = store::digest_path(path)?;
                paths.insert(name.clone(), path.clone());
                parents.push(Parent {
                    input: name.clone(),
                    stage: None,
                    fingerprint: None,
                    output: None,
                    path: Some(path.display().to_string()),
                    digest: digest.clone(),
                });
                digests.insert(name.clone(), digest);
            }
        }
    }
    let parts = FingerprintParts {
        kind: node.kind.clone(),
        kind_version: node.kind_version,
        params: node.prepared.params.clone(),
        inputs: digests,
        seed: node.seed,
        flywheel_version: FLYWHEEL_VERSION.to_owned(),
        backend: crate::build::BACKEND.to_owned(),
    };
    Ok(ResolvedInputs {
        parts,
        paths,
        parents,
    })
}

/// Why a stage would run, comparing with its newest artifact in the store.
pub fn staleness(store: &Store, node: &StageNode, parts: &FingerprintParts) -> Option<Vec<String>> {
    let previous = store.manifests_of(&node.name).into_iter().next()?;
    let old: FingerprintParts = serde_json::from_value(previous.fingerprint_parts).ok()?;
    let changes = parts.diff(&old);
    Some(if changes.is_empty() {
        vec![format!(
            "artifact {} is missing or corrupt",
            previous.fingerprint
        )]
    } else {
        changes
    })
}

#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum PlanState {
    Cached,
    Stale,
    New,
    /// Not part of this run (`--only`).
    Skipped,
}

#[derive(Clone, Debug, Serialize)]
pub struct PlanEntry {
    pub name: String,
    pub kind: String,
    pub state: PlanState,
    pub reasons: Vec<String>,
    pub fingerprint: Option<String>,
    pub artifact: Option<PathBuf>,
    pub parents: Vec<String>,
}

/// What a run would do, without running anything.
pub fn plan(
    pipeline: &Pipeline,
    store: &Store,
    opts: &RunOptions,
) -> Result<Vec<PlanEntry>, RunError> {
    let pipeline = &*with_files(pipeline)?;
    let modes = modes(pipeline, opts)?;
    let mut finished: Vec<Option<Finished>> = vec![None; pipeline.nodes.len()];
    let mut entries: Vec<PlanEntry> = Vec::new();
    for (i, node) in pipeline.nodes.iter().enumerate() {
        let parents: Vec<String> = node
            .parents()
            .map(|p| pipeline.nodes[p].name.clone())
            .collect();
        let mut entry = PlanEntry {
            name: node.name.clone(),
            kind: node.kind.clone(),
            state: PlanState::New,
            reasons: Vec::new(),
            fingerprint: None,
            artifact: None,
            parents: parents.clone(),
        };
        let rerunning: Vec<&str> = node
            .parents()
            .filter(|&p| finished[p].is_none())
            .map(|p| pipeline.nodes[p].name.as_str())
            .collect();
        if modes[i] == Mode::Skip {
            entry.state = PlanState::Skipped;
        } else if !rerunning.is_empty() {
            let has_history = !store.manifests_of(&node.name).is_empty();
            entry.state = if has_history {
                PlanState::Stale
            } else {
                PlanState::New
            };
            entry.reasons = rerunning
                .iter()
                .map(|p| format!("upstream `{p}` will run first"))
                .collect();
        } else {
            let parts = parts_of(pipeline, node, &finished)?.parts;
            let fp = parts.fingerprint();
            entry.fingerprint = Some(fp.clone());
            match store.lookup(&node.name, &fp) {
                Lookup::Valid(m) if modes[i] != Mode::Forced => {
                    entry.state = PlanState::Cached;
                    entry.artifact = Some(store.artifact_dir(&node.name, &fp));
                    finished[i] = Some(Finished::from_manifest(store, node, &m));
                }
                Lookup::Valid(_) => {
                    entry.state = PlanState::Stale;
                    entry.reasons = vec!["forced on the command line".into()];
                }
                Lookup::Corrupt(reason) => {
                    entry.state = PlanState::Stale;
                    entry.reasons = vec![format!("cached artifact is corrupt: {reason}")];
                }
                Lookup::Missing => {
                    let in_bucket = match &opts.remote {
                        Some(r) if modes[i] != Mode::Forced => r
                            .manifest(&node.name, &fp)
                            .map_err(|e| RunError::Usage(e.to_string()))?,
                        _ => None,
                    };
                    if let (Some(m), Some(r)) = (in_bucket, &opts.remote) {
                        entry.state = PlanState::Cached;
                        entry.artifact = Some(PathBuf::from(r.artifact_url(&node.name, &fp)));
                        finished[i] = Some(Finished::from_manifest(store, node, &m));
                    } else {
                        match staleness(store, node, &parts) {
                            Some(reasons) => {
                                entry.state = PlanState::Stale;
                                entry.reasons = reasons;
                            }
                            None => entry.state = PlanState::New,
                        }
                    }
                }
            }
        }
        entries.push(entry);
    }
    Ok(entries)
}
