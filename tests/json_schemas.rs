//! Every `--json` output on the shipped scenes parses under a strict parser (a key repeated in
//! one object is an error, as strict parsers make it) and validates against its command's
//! schema under docs/schemas/v1/. The validator is the subset of JSON Schema the schemas use.
//! The coupled commands and the benchmarks run at their smallest sizes (the L = 16 d layer, a
//! few steps, `--quick`), which exercise every field of their output in seconds.

mod cli_support;

use serde::de::{self, Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Value};
use std::collections::HashSet;
use std::fmt;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A JSON value read strictly: a repeated key in an object is an error.
struct Strict(Value);

impl<'de> Deserialize<'de> for Strict {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Strict, D::Error> {
        d.deserialize_any(StrictVisitor)
    }
}

struct StrictVisitor;

impl<'de> Visitor<'de> for StrictVisitor {
    type Value = Strict;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<Strict, E> {
        Ok(Strict(Value::Bool(v)))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Strict, E> {
        Ok(Strict(Value::from(v)))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Strict, E> {
        Ok(Strict(Value::from(v)))
    }
    fn visit_f64<E>(self, v: f64) -> Result<Strict, E> {
        Ok(Strict(Value::from(v)))
    }
    fn visit_str<E>(self, v: &str) -> Result<Strict, E> {
        Ok(Strict(Value::String(v.to_string())))
    }
    fn visit_unit<E>(self) -> Result<Strict, E> {
        Ok(Strict(Value::Null))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Strict, A::Error> {
        let mut items = Vec::new();
        while let Some(Strict(v)) = seq.next_element()? {
            items.push(v);
        }
        Ok(Strict(Value::Array(items)))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Strict, A::Error> {
        let mut out = Map::new();
        let mut seen = HashSet::new();
        while let Some(key) = map.next_key::<String>()? {
            if !seen.insert(key.clone()) {
                return Err(de::Error::custom(format!("duplicate key `{key}`")));
            }
            let Strict(v) = map.next_value()?;
            out.insert(key, v);
        }
        Ok(Strict(Value::Object(out)))
    }
}

fn strict_parse(text: &str) -> Result<Value, String> {
    serde_json::from_str::<Strict>(text)
        .map(|s| s.0)
        .map_err(|e| e.to_string())
}

fn type_matches(t: &str, v: &Value) -> bool {
    match t {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        "null" => v.is_null(),
        "number" => v.is_number(),
        "integer" => v.is_u64() || v.is_i64(),
        _ => false,
    }
}

/// Validates `v` against `schema` (type, properties, required, additionalProperties, items,
/// minItems, maxItems, enum, minimum, anyOf), collecting every failure with its JSON path.
fn validate(schema: &Value, v: &Value, path: &str, errors: &mut Vec<String>) {
    if let Some(options) = schema.get("anyOf").and_then(Value::as_array) {
        let ok = options.iter().any(|s| {
            let mut e = Vec::new();
            validate(s, v, path, &mut e);
            e.is_empty()
        });
        if !ok {
            errors.push(format!("{path}: matches none of anyOf"));
        }
    }
    if let Some(t) = schema.get("type") {
        let types: Vec<&str> = match t {
            Value::String(s) => vec![s.as_str()],
            Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
            _ => vec![],
        };
        if !types.iter().any(|t| type_matches(t, v)) {
            errors.push(format!("{path}: {v} is not of type {types:?}"));
            return;
        }
    }
    if let Some(allowed) = schema.get("enum").and_then(Value::as_array)
        && !allowed.contains(v)
    {
        errors.push(format!("{path}: {v} is not one of {allowed:?}"));
    }
    if let (Some(min), Some(x)) = (schema.get("minimum").and_then(Value::as_f64), v.as_f64())
        && x < min
    {
        errors.push(format!("{path}: {x} < minimum {min}"));
    }
    if let Value::Object(map) = v {
        let props = schema.get("properties").and_then(Value::as_object);
        for key in schema
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
        {
            if !map.contains_key(key) {
                errors.push(format!("{path}: missing required key `{key}`"));
            }
        }
        for (key, value) in map {
            let sub = format!("{path}.{key}");
            match props.and_then(|p| p.get(key)) {
                Some(s) => validate(s, value, &sub, errors),
                None => match schema.get("additionalProperties") {
                    Some(Value::Bool(false)) => {
                        errors.push(format!("{path}: key `{key}` is not in the schema"))
                    }
                    Some(s @ Value::Object(_)) => validate(s, value, &sub, errors),
                    _ => {}
                },
            }
        }
    }
    if let Value::Array(items) = v {
        let n = items.len() as u64;
        if let Some(min) = schema.get("minItems").and_then(Value::as_u64)
            && n < min
        {
            errors.push(format!("{path}: {n} items < minItems {min}"));
        }
        if let Some(max) = schema.get("maxItems").and_then(Value::as_u64)
            && n > max
        {
            errors.push(format!("{path}: {n} items > maxItems {max}"));
        }
        if let Some(s) = schema.get("items") {
            for (i, item) in items.iter().enumerate() {
                validate(s, item, &format!("{path}[{i}]"), errors);
            }
        }
    }
}

fn schema(name: &str) -> Value {
    let path = format!("{ROOT}/docs/schemas/v1/{name}.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    strict_parse(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Runs the command, parses its stdout strictly and validates it; the failures, if any.
fn check(args: &[&str], schema_name: &str) -> Vec<String> {
    let out = cli_support::run(args);
    let what = format!("`faultmargin {}`", args.join(" "));
    if !out.status.success() {
        return vec![format!(
            "{what} exited {:?}: {}",
            out.status.code(),
            String::from_utf8_lossy(&out.stderr)
        )];
    }
    let schema = schema(schema_name);
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    // A JSON-lines output is one value per line, each checked on its own.
    let values: Vec<&str> = if schema.get("x-format").and_then(Value::as_str) == Some("JSON lines")
    {
        text.lines().filter(|l| !l.trim().is_empty()).collect()
    } else {
        vec![text.as_str()]
    };
    if values.is_empty() {
        return vec![format!("{what}: no output")];
    }
    let mut errors = Vec::new();
    for (k, one) in values.iter().enumerate() {
        match strict_parse(one) {
            Ok(v) => validate(&schema, &v, &format!("$[line {}]", k + 1), &mut errors),
            Err(e) => errors.push(format!("line {}: not strict JSON: {e}", k + 1)),
        }
    }
    errors.into_iter().map(|e| format!("{what}: {e}")).collect()
}

/// The scenes that ship: the built-in one (no --scene) and every scene under configs/.
pub fn shipped_scenes() -> Vec<Vec<String>> {
    let mut scenes = vec![vec![]];
    let mut files: Vec<_> = std::fs::read_dir(format!("{ROOT}/configs"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "toml")
                && std::fs::read_to_string(p).is_ok_and(|t| t.contains("[fault]"))
        })
        .collect();
    files.sort();
    for f in files {
        scenes.push(vec!["--scene".into(), f.display().to_string()]);
    }
    scenes
}

#[test]
fn the_strict_parser_refuses_a_repeated_key_and_the_validator_an_unlisted_one() {
    assert!(strict_parse(r#"{"model": "fd", "model": "series"}"#).is_err());
    assert!(strict_parse(r#"[{"a": 1}, {"a": 2}]"#).is_ok());
    let s = schema("pfail-sweep");
    let mut errors = Vec::new();
    let row = r#"[{"rate_pa_s": 1, "rate_kpa_min": 1, "p_fail_pa": 1, "t_fail_s": 1,
        "model": "fd", "error_bound_pa": 1, "closed_form_p_fail_pa": 1, "extra": 2}]"#;
    validate(&s, &strict_parse(row).unwrap(), "$", &mut errors);
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert!(errors[0].contains("`extra`"), "{errors:?}");
}

#[test]
fn every_json_output_on_the_shipped_scenes_is_strict_and_matches_its_schema() {
    let mut failures = Vec::new();
    for scene in shipped_scenes() {
        let with = |args: &[&str]| -> Vec<String> {
            let mut v: Vec<String> = args.iter().map(|s| s.to_string()).collect();
            v.extend(scene.iter().cloned());
            v
        };
        let cases: Vec<(Vec<String>, &str)> = vec![
            (with(&["scene", "--json"]), "scene"),
            (with(&["pfail", "--json"]), "pfail"),
            (
                with(&["pfail", "--json", "--sweep-rates", "20,200kPa/min"]),
                "pfail-sweep",
            ),
            (
                with(&["profile", "--json", "--boundary-pressure", "0.3sn"]),
                "profile",
            ),
            (
                with(&["forecast", "--json", "--horizon-s", "60"]),
                "forecast",
            ),
            (with(&["plan", "--json", "--target", "0.25sn"]), "plan"),
        ];
        for (args, name) in cases {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            failures.extend(check(&args, name));
        }
    }
    let recording = format!("{ROOT}/tests/data/sample-run.mcap");
    failures.extend(check(
        &["audit", "show", "--json", &recording],
        "audit-show",
    ));
    failures.extend(check(
        &["audit", "verify", "--json", &recording],
        "audit-verify",
    ));
    failures.extend(check(&["replay", "--json", &recording], "replay"));
    let l72 = format!("{ROOT}/configs/paper_L72.toml");
    let rows = format!("{ROOT}/tests/data/coupled_L72_c1_seed2.jsonl");
    failures.extend(check(
        &["calibrate", "--json", "--scene", &l72, &rows],
        "calibrate",
    ));
    failures.extend(check(
        &["bench", "plan", "--json", "--repeats", "2"],
        "bench-plan",
    ));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `args` with the tiny coupled layer's scene arguments and a packing cache in `dir`.
fn coupled(args: &[&str], dir: &cli_support::TempDir) -> Vec<String> {
    let mut v: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    v.extend(cli_support::tiny_coupled_scene());
    v.extend(["--cache-dir".to_string(), dir.path("cache")]);
    v
}

fn check_owned(args: &[String], schema_name: &str) -> Vec<String> {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    check(&args, schema_name)
}

#[test]
fn every_coupled_campaign_and_bench_json_output_is_strict_and_matches_its_schema() {
    let dir = cli_support::TempDir::new("json-coupled");
    let mut failures = Vec::new();
    failures.extend(check_owned(
        &coupled(&["simulate", "--json", "--rate", "200kPa/min"], &dir),
        "coupled-run",
    ));
    failures.extend(check_owned(
        &coupled(&["sweep", "--json", "--rates", "100,200kPa/min"], &dir),
        "coupled-run",
    ));
    let campaign = dir.path("tiny.toml");
    let sets: Vec<String> = cli_support::TINY_COUPLED_SETS
        .iter()
        .map(|s| format!("{s:?}"))
        .collect();
    std::fs::write(
        &campaign,
        format!(
            "name = \"tiny\"\nscene = {:?}\nset = [{}]\nseeds = [1]\n[axes]\nrate = [\"200kPa/min\"]\n",
            format!("{ROOT}/configs/paper_L72.toml"),
            sets.join(", ")
        ),
    )
    .unwrap();
    let folder = dir.path("campaign");
    let cache = dir.path("cache");
    let ran = cli_support::run(&[
        "campaign",
        "run",
        &campaign,
        "--dir",
        &folder,
        "--cache-dir",
        &cache,
    ]);
    assert!(
        ran.status.success(),
        "{}",
        String::from_utf8_lossy(&ran.stderr)
    );
    failures.extend(check(
        &["campaign", "status", "--json", &folder],
        "campaign-status",
    ));
    failures.extend(check(
        &["campaign", "merge", &folder, "--out", "-"],
        "campaign-record",
    ));
    failures.extend(check_owned(
        &coupled(&["bench", "coupled", "--json", "--steps", "200"], &dir),
        "bench-coupled",
    ));
    failures.extend(check_owned(
        &coupled(
            &[
                "bench",
                "dem",
                "--json",
                "--steps",
                "50",
                "--repeats",
                "1",
                "--lengths-d",
                "16",
                "--threads",
                "1,2",
                "--no-lammps",
            ],
            &dir,
        ),
        "bench-dem",
    ));
    failures.extend(check(
        &[
            "bench",
            "audit",
            "--json",
            "--scale",
            "0.00001",
            "--dir",
            &dir.path("audit"),
        ],
        "bench-audit",
    ));
    failures.extend(check(
        &["bench", "speed-vs-error", "--json", "--quick"],
        "bench-speed-vs-error",
    ));
    #[cfg(feature = "ros")]
    {
        failures.extend(check(
            &[
                "bench",
                "long-run",
                "--json",
                "--samples",
                "2000",
                "--window",
                "100",
            ],
            "bench-long-run",
        ));
        let domain = (1 + std::process::id() % 200).to_string();
        failures.extend(check(
            &[
                "bench",
                "node",
                "--json",
                "--rates-hz",
                "500",
                "--seconds",
                "0.5",
                "--domain",
                &domain,
            ],
            "bench-node",
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
