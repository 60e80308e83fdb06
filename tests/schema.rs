//! The committed JSON Schema matches the Rust types, and every shipped pipeline loads.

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
                if let Err(e) = flywheel::pipeline::Pipeline::load(&path, &[], &registry) {
                    panic!("{e}");
                }
                count += 1;
            }
        }
    }
    assert!(count >= 4, "{count} pipelines");
}
