//! Fingerprints: what decides whether an artifact can be reused.
//!
//! fingerprint = blake3(canonical JSON of kind, kind version, typed params, the content digest
//! of every input, seed, flywheel version). Input digests are content digests, so a parent that
//! reruns and produces the same bytes leaves its children cached.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

pub const FLYWHEEL_VERSION: &str = env!("CARGO_PKG_VERSION");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerprintParts {
    pub kind: String,
    pub kind_version: u32,
    pub params: Value,
    /// Input name -> content digest of what it reads.
    pub inputs: BTreeMap<String, String>,
    pub seed: u64,
    pub flywheel_version: String,
    /// [`crate::build::BACKEND`]; left out for the default backend, so a default build's
    /// fingerprints are the ones stores made before backends were told apart.
    #[serde(
        default = "default_backend",
        skip_serializing_if = "is_default_backend"
    )]
    pub backend: String,
}

fn default_backend() -> String {
    crate::build::DEFAULT_BACKEND.to_owned()
}

fn is_default_backend(backend: &str) -> bool {
    backend == crate::build::DEFAULT_BACKEND
}

impl FingerprintParts {
    /// 128 bits of blake3, hex: short enough for paths, long enough never to collide.
    pub fn fingerprint(&self) -> String {
        let value = serde_json::to_value(self).unwrap_or(Value::Null);
        let hash = blake3::hash(canonical_json(&value).as_bytes());
        hash.to_hex()[..32].to_string()
    }

    /// What changed from `old` to `self`, one line per difference.
    pub fn diff(&self, old: &FingerprintParts) -> Vec<String> {
        let mut changes = Vec::new();
        if self.kind != old.kind {
            changes.push(format!("kind: {} -> {}", old.kind, self.kind));
        }
        if self.kind_version != old.kind_version {
            changes.push(format!(
                "kind version ({}): {} -> {}",
                self.kind, old.kind_version, self.kind_version
            ));
        }
        diff_values("params", &old.params, &self.params, &mut changes);
        for (name, digest) in &self.inputs {
            match old.inputs.get(name) {
                None => changes.push(format!("input `{name}`: new")),
                Some(d) if d != digest => changes.push(format!(
                    "input `{name}`: content changed ({} -> {})",
                    short(d),
                    short(digest)
                )),
                _ => {}
            }
        }
        for name in old.inputs.keys() {
            if !self.inputs.contains_key(name) {
                changes.push(format!("input `{name}`: removed"));
            }
        }
        if self.seed != old.seed {
            changes.push(format!("seed: {} -> {}", old.seed, self.seed));
        }
        if self.flywheel_version != old.flywheel_version {
            changes.push(format!(
                "flywheel version: {} -> {}",
                old.flywheel_version, self.flywheel_version
            ));
        }
        if self.backend != old.backend {
            changes.push(format!("backend: {} -> {}", old.backend, self.backend));
        }
        changes
    }
}

pub fn short(digest: &str) -> &str {
    &digest[..digest.len().min(12)]
}

fn diff_values(path: &str, old: &Value, new: &Value, out: &mut Vec<String>) {
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let child = format!("{path}.{k}");
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => diff_values(&child, x, y, out),
                    (None, Some(y)) => {
                        out.push(format!("{child}: (unset) -> {}", canonical_json(y)))
                    }
                    (Some(x), None) => {
                        out.push(format!("{child}: {} -> (unset)", canonical_json(x)))
                    }
                    (None, None) => {}
                }
            }
        }
        _ => {
            let (before, after) = (canonical_json(old), canonical_json(new));
            if before != after {
                out.push(format!("{path}: {before} -> {after}"));
            }
        }
    }
}

/// JSON with object keys sorted at every level, whatever map type serde_json was built with.
pub fn canonical_json(value: &Value) -> String {
    match value {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            let body: Vec<String> = keys
                .iter()
                .map(|k| {
                    format!(
                        "{}:{}",
                        Value::String((*k).clone()),
                        canonical_json(&map[k.as_str()])
                    )
                })
                .collect();
            format!("{{{}}}", body.join(","))
        }
        Value::Array(items) => {
            let body: Vec<String> = items.iter().map(canonical_json).collect();
            format!("[{}]", body.join(","))
        }
        Value::Number(n) if n.is_f64() => match n.as_f64() {
            // Parameters are mostly f32: one widened to f64 prints as 0.9700000286102295 or
            // ...296 depending on how it got there, so floats are hashed at f32 precision.
            Some(x) => format!("{:?}", x as f32),
            None => n.to_string(),
        },
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn parts() -> FingerprintParts {
        FingerprintParts {
            kind: "echo".into(),
            kind_version: 1,
            params: json!({"text": "hi", "n": {"a": 1, "b": 2}}),
            inputs: BTreeMap::from([("x".to_string(), "abc".to_string())]),
            seed: 7,
            flywheel_version: "0.1.0".into(),
            backend: "flex".into(),
        }
    }

    #[test]
    fn canonical_json_sorts_keys() {
        assert_eq!(
            canonical_json(&json!({"b": 1, "a": [{"d": 1, "c": 2}]})),
            r#"{"a":[{"c":2,"d":1}],"b":1}"#
        );
    }

    #[test]
    fn floats_hash_at_f32_precision() {
        let widened = canonical_json(&json!({"gamma": 0.97f32 as f64, "lr": 1e-4}));
        assert_eq!(widened, r#"{"gamma":0.97,"lr":0.0001}"#);
        assert_eq!(canonical_json(&json!(0.9700000286102296)), "0.97");
        assert_eq!(canonical_json(&json!(3)), "3");
        assert_ne!(canonical_json(&json!(0.97)), canonical_json(&json!(0.971)));
        let (mut a, mut b) = (parts(), parts());
        a.params = json!({"gamma": 0.9700000286102296});
        b.params = json!({"gamma": 0.9700000286102295});
        assert_eq!(a.fingerprint(), b.fingerprint());
        assert!(a.diff(&b).is_empty());
    }

    #[test]
    fn every_part_changes_the_fingerprint() {
        let base = parts();
        let fp = base.fingerprint();
        assert_eq!(fp, parts().fingerprint());
        let mut variants = vec![parts(); 7];
        variants[0].kind = "concat".into();
        variants[1].kind_version = 2;
        variants[2].params = json!({"text": "ho", "n": {"a": 1, "b": 2}});
        variants[3].inputs.insert("x".into(), "abd".into());
        variants[4].seed = 8;
        variants[5].flywheel_version = "0.2.0".into();
        variants[6].backend = "cuda".into();
        for v in &variants {
            assert_ne!(v.fingerprint(), fp);
            assert_eq!(v.diff(&base).len(), 1, "{:?}", v.diff(&base));
        }
        assert_eq!(
            variants[2].diff(&base),
            vec![r#"params.text: "hi" -> "ho""#.to_string()]
        );
    }

    #[test]
    fn the_default_backend_keeps_the_fingerprints_made_before_backends_were_told_apart() {
        let value = serde_json::to_value(parts()).unwrap();
        assert!(value.get("backend").is_none(), "{value}");
        // The parts as they were serialized before the field existed.
        let before: FingerprintParts = serde_json::from_value(json!({
            "kind": "echo", "kind_version": 1, "params": {"text": "hi", "n": {"a": 1, "b": 2}},
            "inputs": {"x": "abc"}, "seed": 7, "flywheel_version": "0.1.0"
        }))
        .unwrap();
        assert_eq!(before, parts());
        assert_eq!(before.fingerprint(), parts().fingerprint());
    }
}
