//! The dependency rules ARCHITECTURE.md states, checked on the source: a stage kind's file
//! uses libraries, the `Stage` trait and the shared `stages` helpers (`mod.rs`, `artifacts`, `imagination`,
//! `ppo_params`), never another kind's file; the orchestrator and the store know nothing of
//! models, learners, the simulator, the stage kinds or the viewer; only `cli` ends the process
//! (it alone decides exit codes).

use std::path::{Path, PathBuf};

fn sources(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            files.extend(sources(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            files.push(path);
        }
    }
    files.sort();
    files
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The module names after `super::` and `crate::stages::` in `text` (outside comments).
fn stage_modules_used(text: &str) -> Vec<String> {
    let mut used = Vec::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or_default();
        for prefix in ["super::", "crate::stages::"] {
            for (at, _) in code.match_indices(prefix) {
                let rest = &code[at + prefix.len()..];
                // `super::{a, b::C}` names several.
                let names: Vec<&str> = match rest.strip_prefix('{') {
                    Some(group) => group
                        .split('}')
                        .next()
                        .unwrap_or_default()
                        .split(',')
                        .collect(),
                    None => vec![rest],
                };
                for name in names {
                    let name: String = name
                        .trim()
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                        .collect();
                    if !name.is_empty() {
                        used.push(name);
                    }
                }
            }
        }
    }
    used
}

#[test]
fn no_stage_kind_file_uses_another() {
    let dir = src().join("stages");
    let shared = ["artifacts", "imagination", "ppo_params"];
    let kinds: Vec<String> = sources(&dir)
        .iter()
        .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .filter(|name| name != "mod" && !shared.contains(&name.as_str()))
        .collect();
    assert!(kinds.len() >= 10, "found only {kinds:?}");
    let mut found = Vec::new();
    for path in sources(&dir) {
        let own = path.file_stem().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        for name in stage_modules_used(&text) {
            if name != own && kinds.contains(&name) {
                found.push(format!("{} uses stages::{name}", path.display()));
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
}

/// Each library module and the modules of ours it may use (`seed`, `build` and `child` are leaves
/// anyone may use): ARCHITECTURE.md's "Invariants".
#[test]
fn each_module_uses_only_the_modules_below_it() {
    let allowed: [(&str, &[&str]); 7] = [
        ("data", &[]),
        ("sim", &["data"]),
        ("viz", &["data"]),
        ("model", &["data"]),
        ("rl", &["data", "model", "sim"]),
        ("store", &[]),
        ("pipeline", &["store"]),
    ];
    let mut found = Vec::new();
    for (module, may) in allowed {
        for path in sources(&src().join(module)) {
            let text = std::fs::read_to_string(&path).unwrap();
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or_default();
                for (at, _) in code.match_indices("crate::") {
                    let used: String = code[at + "crate::".len()..]
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                        .collect();
                    let fine = used == module
                        || used == "seed"
                        || used == "build"
                        || used == "child"
                        || may.contains(&used.as_str());
                    if !fine {
                        found.push(format!("{}:{}: crate::{used}", path.display(), n + 1));
                    }
                }
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
}

#[test]
fn the_orchestrator_and_the_store_know_no_models_learners_simulator_or_kinds() {
    let forbidden = [
        "crate::model",
        "crate::rl",
        "crate::sim",
        "crate::stages",
        "crate::viz",
        "burn::",
        "re_sdk",
        "rerun::",
    ];
    let mut found = Vec::new();
    for module in ["pipeline", "store"] {
        for path in sources(&src().join(module)) {
            let text = std::fs::read_to_string(&path).unwrap();
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or_default();
                for name in forbidden.iter().filter(|f| code.contains(*f)) {
                    found.push(format!("{}:{}: {name}", path.display(), n + 1));
                }
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
}

/// The modules of `model` each file of it uses (`super::X`, `crate::model::X`; a folder such
/// as `kernels/` is one module, and `mod.rs`, the namespace, none).
fn model_imports() -> std::collections::BTreeMap<String, std::collections::BTreeSet<String>> {
    let dir = src().join("model");
    let mut graph = std::collections::BTreeMap::new();
    for path in sources(&dir) {
        let rel = path.strip_prefix(&dir).unwrap();
        let module = rel
            .iter()
            .next()
            .unwrap()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_owned();
        if module == "mod" {
            continue;
        }
        let in_folder = rel.components().count() > 1;
        let text = std::fs::read_to_string(&path).unwrap();
        let used: &mut std::collections::BTreeSet<String> =
            graph.entry(module.clone()).or_default();
        for line in text.lines() {
            let code = line.split("//").next().unwrap_or_default();
            // Inside a folder, `super::` is the folder's own module.
            let prefixes: &[&str] = if in_folder {
                &["crate::model::"]
            } else {
                &["super::", "crate::model::"]
            };
            for prefix in prefixes {
                for (at, _) in code.match_indices(prefix) {
                    let rest = &code[at + prefix.len()..];
                    let name: String = rest
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    let is_module =
                        dir.join(format!("{name}.rs")).exists() || dir.join(&name).is_dir();
                    if !name.is_empty() && name != module && is_module {
                        used.insert(name);
                    }
                }
            }
        }
    }
    graph
}

#[test]
fn no_import_circle_inside_model() {
    let graph = model_imports();
    // Depth-first search for a path back to where it started.
    fn reaches(
        graph: &std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
        from: &str,
        to: &str,
        seen: &mut std::collections::BTreeSet<String>,
        path: &mut Vec<String>,
    ) -> bool {
        for next in graph.get(from).into_iter().flatten() {
            path.push(next.clone());
            if next == to || (seen.insert(next.clone()) && reaches(graph, next, to, seen, path)) {
                return true;
            }
            path.pop();
        }
        false
    }
    for module in graph.keys() {
        let mut path = vec![module.clone()];
        if reaches(&graph, module, module, &mut Default::default(), &mut path) {
            panic!("an import circle in model: {}", path.join(" -> "));
        }
    }
    // And the check sees the edges it should.
    assert!(
        graph["latent"].contains("context") && graph["world_model"].contains("latent"),
        "{graph:?}"
    );
}

#[test]
fn only_the_cli_ends_the_process() {
    let mut found = Vec::new();
    for path in sources(&src()) {
        if path.starts_with(src().join("cli")) || path.ends_with("main.rs") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or_default();
            if code.contains("process::exit") {
                found.push(format!("{}:{}", path.display(), n + 1));
            }
        }
    }
    assert!(found.is_empty(), "process::exit outside cli: {found:#?}");
}

#[test]
fn the_checks_see_a_use_of_another_kind() {
    let used = stage_modules_used(
        "use super::refine::CurveRow; // super::fold in a comment\nlet x = crate::stages::evaluate::X;\nuse super::{failed, collect::write};",
    );
    assert_eq!(used, ["refine", "evaluate", "failed", "collect"]);
}
