//! The JSON Schema of pipeline files, generated from the spec types and each registered kind's
//! typed parameters, so editors complete and check `pipelines/*.yaml`.

use schemars::SchemaGenerator;
use schemars::generate::SchemaSettings;
use serde_json::{Value, json};

use super::spec::SpecFile;
use super::stage::Registry;

/// The schema as pretty JSON with a trailing newline (the form committed in `schemas/`).
pub fn pipeline_schema(registry: &Registry) -> String {
    let mut generator = SchemaGenerator::new(SchemaSettings::draft2020_12());
    let mut root = generator.root_schema_for::<SpecFile>().to_value();
    // One branch per kind: `kind: K` selects K's parameters. No parameter is required there,
    // nor under `defaults:`: `defaults:` may supply any of them, and the loader says which is
    // missing once both are merged. Unknown keys still fail in both places.
    let mut branches = Vec::new();
    let mut defaults = serde_json::Map::new();
    let mut referenced = Vec::new();
    for k in registry.kinds() {
        let mut params = k.params_schema(&mut generator).to_value();
        if let Some(obj) = params.as_object_mut() {
            obj.remove("required");
        }
        if let Some(name) = params["$ref"]
            .as_str()
            .and_then(|r| r.strip_prefix("#/$defs/"))
        {
            referenced.push(name.to_owned());
        }
        branches.push(json!({
            "if": { "properties": { "kind": { "const": k.kind() } }, "required": ["kind"] },
            "then": { "properties": { "params": params.clone() } },
        }));
        defaults.insert(k.kind().to_owned(), params);
    }
    let kinds: Vec<Value> = registry.kinds().map(|k| json!(k.kind())).collect();
    let defs = generator.take_definitions(true);
    if let Some(obj) = root.as_object_mut() {
        let all = obj.entry("$defs").or_insert_with(|| json!({}));
        if let (Some(all), Value::Object(new)) = (all.as_object_mut(), Value::Object(defs)) {
            all.extend(new);
        }
        for name in &referenced {
            if let Some(def) = obj
                .get_mut("$defs")
                .and_then(|d| d.get_mut(name))
                .and_then(|d| d.as_object_mut())
            {
                def.remove("required");
            }
        }
        if let Some(stage) = obj
            .get_mut("$defs")
            .and_then(|d| d.get_mut("StageSpec"))
            .and_then(|s| s.as_object_mut())
        {
            stage.insert("allOf".into(), Value::Array(branches));
            if let Some(kind) = stage
                .get_mut("properties")
                .and_then(|p| p.get_mut("kind"))
                .and_then(|k| k.as_object_mut())
            {
                kind.insert("enum".into(), Value::Array(kinds));
            }
        }
    }
    if let Some(props) = root.get_mut("properties").and_then(|p| p.as_object_mut()) {
        props.insert(
            "defaults".into(),
            json!({
                "description": "Default parameters per stage kind, merged under each stage's own `params`.",
                "type": "object",
                "properties": defaults,
                "additionalProperties": false,
            }),
        );
    }
    let mut text = serde_json::to_string_pretty(&root).unwrap_or_default();
    text.push('\n');
    text
}
