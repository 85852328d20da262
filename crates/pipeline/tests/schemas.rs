//! The JSON Schemas in `schemas/` describe what the code reads and writes: every key a real
//! `session.toml` (from `synth`) has is declared at its place in the schema, and every key the
//! schema requires is there; the same for the built-in task file.

use std::path::Path;

use serde_json::Value;

fn schema(name: &str) -> Value {
    let p = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("schemas")
        .join(name);
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

/// Resolve a local `$ref` (`#/$defs/x`).
fn resolve<'a>(root: &'a Value, node: &'a Value) -> &'a Value {
    match node.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let name = r.trim_start_matches("#/$defs/");
            &root["$defs"][name]
        }
        None => node,
    }
}

/// Check `value` against `node`: objects key by key, arrays of objects item by item.
fn check(root: &Value, node: &Value, value: &Value, at: &str, errors: &mut Vec<String>) {
    let node = resolve(root, node);
    match value {
        Value::Object(map) => {
            let props = node.get("properties").and_then(Value::as_object);
            for (k, v) in map {
                match props.and_then(|p| p.get(k)) {
                    Some(sub) => check(root, sub, v, &format!("{at}.{k}"), errors),
                    None => errors.push(format!("{at}.{k} is not in the schema")),
                }
            }
            if let Some(req) = node.get("required").and_then(Value::as_array) {
                for r in req.iter().filter_map(Value::as_str) {
                    if !map.contains_key(r) {
                        errors.push(format!("{at}.{r} is required by the schema but missing"));
                    }
                }
            }
        }
        Value::Array(items) => {
            if let Some(item_schema) = node.get("items") {
                for (i, v) in items.iter().enumerate() {
                    check(root, item_schema, v, &format!("{at}[{i}]"), errors);
                }
            }
        }
        _ => {
            if let Some(options) = node.get("enum").and_then(Value::as_array) {
                if !options.contains(value) {
                    errors.push(format!("{at} = {value} is not one of {options:?}"));
                }
            }
        }
    }
}

#[test]
fn synth_session_toml_matches_the_session_schema() {
    let root = schema("session.schema.json");
    let cfg = gazeline_synth::plan_session(7, 0).config();
    // Through TOML and back, as a user's file would be read.
    let text = cfg.to_toml();
    let value: Value = serde_json::to_value(toml::from_str::<toml::Value>(&text).unwrap()).unwrap();
    let mut errors = Vec::new();
    check(&root, &root, &value, "session", &mut errors);
    assert!(errors.is_empty(), "{errors:#?}");
}

#[test]
fn an_lsl_session_toml_matches_the_session_schema() {
    let root = schema("session.schema.json");
    let tmp = tempfile::tempdir().unwrap();
    let rig = gazeline_synth::Rig {
        sync_ttl: false,
        lsl: true,
    };
    let dir = gazeline_synth::generate_rig(tmp.path(), 1, 7, &Default::default(), rig)
        .unwrap()
        .remove(0);
    let text = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    assert!(text.contains("format = \"xdf\"") && text.contains("timestamps_stream"));
    let value: Value = serde_json::to_value(toml::from_str::<toml::Value>(&text).unwrap()).unwrap();
    let mut errors = Vec::new();
    check(&root, &root, &value, "session", &mut errors);
    assert!(errors.is_empty(), "{errors:#?}");
}

#[test]
fn an_unknown_key_is_caught_by_both_schema_and_reader() {
    let root = schema("session.schema.json");
    let cfg = gazeline_synth::plan_session(7, 0).config();
    let mut text = cfg.to_toml();
    text = text.replacen("[camera]", "[camera]\nexposure_ms = 4", 1);
    let value: Value = serde_json::to_value(toml::from_str::<toml::Value>(&text).unwrap()).unwrap();
    let mut errors = Vec::new();
    check(&root, &root, &value, "session", &mut errors);
    assert_eq!(errors, ["session.camera.exposure_ms is not in the schema"]);
    let err = gazeline_session::SessionConfig::parse(&text, Path::new("session.toml")).unwrap_err();
    assert!(err.to_string().contains("exposure_ms"), "{err}");
}

#[test]
fn builtin_task_matches_the_task_schema() {
    let root = schema("task.schema.json");
    let text = gazeline_pipeline::segment::REPLACE_TASK_TOML;
    let value: Value = serde_json::to_value(toml::from_str::<toml::Value>(text).unwrap()).unwrap();
    let mut errors = Vec::new();
    check(&root, &root, &value, "task", &mut errors);
    assert!(errors.is_empty(), "{errors:#?}");
}

#[test]
fn scene_camera_session_tomls_match_the_session_schema() {
    let root = schema("session.schema.json");
    for (file, format) in [
        ("tests/fixtures/neon/session/session.toml", "neon_recording"),
        (
            "tests/fixtures/pupil_core_recording/session/session.toml",
            "pupil_core",
        ),
    ] {
        let path = crate::common::repo_root().join(file);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains(&format!("[camera]\nformat = \"{format}\"")),
            "{file}"
        );
        gazeline_session::SessionConfig::parse(&text, &path).unwrap();
        let value: Value =
            serde_json::to_value(toml::from_str::<toml::Value>(&text).unwrap()).unwrap();
        let mut errors = Vec::new();
        check(&root, &root, &value, "session", &mut errors);
        assert!(errors.is_empty(), "{file}: {errors:#?}");
    }
}
