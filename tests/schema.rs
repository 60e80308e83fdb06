//! The committed JSON Schema matches the Rust types, and every shipped pipeline loads.

mod support;

use std::path::Path;

#[test]
fn the_committed_schema_is_in_sync_with_the_spec_types() {
    let generated = flywheel::pipeline::schema::pipeline_schema(&flywheel::stages::builtin());
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/pipeline.schema.json");
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        generated == committed,
        "{} is out of date: run `cargo run --release -- schema > schemas/pipeline.schema.json`",
        path.display()
    );
    let schema: serde_json::Value = serde_json::from_str(&generated).unwrap();
    let kinds = &schema["$defs"]["StageSpec"]["properties"]["kind"]["enum"];
    assert!(
        kinds.as_array().unwrap().iter().any(|k| k == "command"),
        "{kinds}"
    );
}

#[test]
fn every_shipped_pipeline_and_example_loads() {
    let registry = flywheel::stages::builtin();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut count = 0;
    for dir in ["pipelines", "examples"] {
        for entry in std::fs::read_dir(root.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "yaml") {
                let text = std::fs::read_to_string(&path).unwrap();
                let gym = text.lines().any(|l| l.trim_start().starts_with("gym: "));
                if gym || text.contains("{gym: ") {
                    // A Gymnasium task loads by asking its worker: the binary, with the test
                    // environment's Python, plans it.
                    plans_with_the_test_python(root, &path);
                } else if let Err(e) = flywheel::pipeline::Pipeline::load(&path, &[], &registry) {
                    panic!("{e}");
                }
                count += 1;
            }
        }
    }
    assert!(count >= 4, "{count} pipelines");
}

fn plans_with_the_test_python(root: &Path, path: &Path) {
    let store = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flywheel"))
        .arg("plan")
        .arg(path)
        .arg("--store")
        .arg(store.path())
        .current_dir(root)
        .env("FLYWHEEL_PYTHON", support::gym_python())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every committed pipeline validates against the committed schema in an independent validator
/// (python-jsonschema, as an editor would check it), also where `defaults:` supplies required
/// parameters; typos inside `defaults:` and unknown kinds there do not.
#[test]
fn an_independent_validator_accepts_our_files_and_refuses_typos() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut good = Vec::new();
    for dir in ["pipelines", "examples"] {
        for entry in std::fs::read_dir(root.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "yaml") {
                good.push(path);
            }
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let stage = "stages:\n  r:\n    kind: refine\n    inputs: {policy: file:p, data: file:d}\n";
    let bad = [
        format!("name: a\ndefaults:\n  refine: {{iteratons: 3}}\n{stage}"),
        format!("name: b\ndefaults:\n  refnie: {{iterations: 3}}\n{stage}"),
        format!("name: c\ndefaults:\n  refine: {{iterations: many}}\n{stage}"),
        format!("name: d\n{stage}    params: {{judge: colours}}\n"),
    ];
    let bad: Vec<std::path::PathBuf> = bad
        .iter()
        .enumerate()
        .map(|(i, text)| {
            let path = tmp.path().join(format!("bad{i}.yaml"));
            std::fs::write(&path, text).unwrap();
            // The loader refuses them too.
            let loaded =
                flywheel::pipeline::Pipeline::load(&path, &[], &flywheel::stages::builtin());
            assert!(loaded.is_err(), "{text}");
            path
        })
        .collect();
    let schema = root.join("schemas/pipeline.schema.json");
    for (expect, files) in [("good", &good), ("bad", &bad)] {
        let out = support::python()
            .arg(root.join("tests/python/check_schema.py"))
            .arg(&schema)
            .arg(expect)
            .args(files)
            .output()
            .expect("python3 runs");
        assert!(
            out.status.success(),
            "check_schema.py {expect}:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
