//! ROS 2 command-line arguments as rcl parses them (`rcl/src/rcl/arguments.c`): everything
//! between `--ros-args` and `--` (or the end), with
//!
//! - `-r`/`--remap [node:]from:=to`: `__ns:=/x`, `__node:=n` (or `__name:=n`), and topic
//!   remaps, matched on the fully qualified name after namespace resolution, as ROS does;
//! - `-p`/`--param name:=value`: the value read as a YAML scalar or sequence, as rcl does;
//! - `--params-file FILE`: the rcl YAML form `node_name: {ros__parameters: {...}}`, node names
//!   fully qualified or with the `*` / `**` wildcards (`/**` for every node), nested namespaces
//!   allowed, nested parameter maps flattened into dotted names;
//! - `--log-level [logger:=]LEVEL`;
//! - `--enable-rosout-logs` / `--disable-rosout-logs`, `--enable-stdout-logs` /
//!   `--disable-stdout-logs`, `--enable-external-lib-logs` / `--disable-external-lib-logs`,
//!   `-e`/`--enclave NAME`, `--log-config-file FILE`, `--log-file-name NAME` (accepted; only
//!   the rosout and stdout switches change anything here).
//!
//! A parameter becomes a node-settings override (the same path as `--set node.KEY=VALUE`), so
//! a ROS parameter is validated by the same code as every other way of setting it. Anything
//! rcl would leave unparsed is refused, naming the argument.

use crate::scene::Override;
use std::path::PathBuf;
use thiserror::Error;
use yaml_rust2::{Yaml, YamlLoader};

/// A ROS argument that rcl would refuse.
#[derive(Debug, Error)]
pub enum RosArgsError {
    #[error("--ros-args: unknown ROS argument `{0}`")]
    Unknown(String),
    #[error("--ros-args: `{flag}` needs a value")]
    MissingValue { flag: String },
    #[error("--ros-args: bad remap rule `{rule}`: {reason}")]
    BadRemap { rule: String, reason: String },
    #[error("--ros-args: bad parameter `{arg}`: {reason}")]
    BadParam { arg: String, reason: String },
    #[error("--ros-args: bad log level `{0}` (debug, info, warn, error or fatal)")]
    BadLogLevel(String),
    #[error("--params-file {path}: {message}")]
    ParamsFile { path: String, message: String },
    #[error("unexpected argument `{0}` outside --ros-args")]
    Unexpected(String),
}

impl RosArgsError {
    /// Every ROS-argument error is in what the user typed or the file they named.
    pub fn is_input_error(&self) -> bool {
        true
    }
}

/// One `-r from:=to` rule for a topic name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Remap {
    /// The node the rule is for (`node:from:=to`); None: every node.
    pub node: Option<String>,
    pub from: String,
    pub to: String,
}

/// A parameter from `-p` or a params file: a dotted name and its value.
#[derive(Debug, Clone, PartialEq)]
pub struct RosParam {
    pub name: String,
    pub value: toml::Value,
}

/// The parsed `--ros-args` sections.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// `-r __node:=NAME`.
    pub node_name: Option<String>,
    /// `-r __ns:=/NS`.
    pub namespace: Option<String>,
    pub remaps: Vec<Remap>,
    /// `--params-file` paths, in order.
    pub params_files: Vec<PathBuf>,
    /// `-p` parameters, in order (they win over params files, as in rcl).
    pub params: Vec<RosParam>,
    /// `--log-level LEVEL` (the default logger's level).
    pub log_level: Option<log::LevelFilter>,
    /// `--log-level NAME:=LEVEL`, per logger.
    pub logger_levels: Vec<(String, log::LevelFilter)>,
    /// `--disable-rosout-logs` turns publishing on `/rosout` off.
    pub rosout_logs: bool,
    /// `--disable-stdout-logs` turns the log on stderr off.
    pub stdout_logs: bool,
}

impl RosArgs {
    /// Parses the arguments after faultmargin's own flags: `--ros-args ... [-- ...]`, any number
    /// of sections, nothing else.
    pub fn parse<S: AsRef<str>>(args: &[S]) -> Result<RosArgs, RosArgsError> {
        let mut out = RosArgs {
            rosout_logs: true,
            stdout_logs: true,
            ..RosArgs::default()
        };
        let mut in_ros = false;
        let mut it = args.iter().map(AsRef::as_ref);
        while let Some(arg) = it.next() {
            if arg == "--ros-args" {
                in_ros = true;
                continue;
            }
            if !in_ros {
                return Err(RosArgsError::Unexpected(arg.to_string()));
            }
            let mut value = |flag: &str| {
                it.next()
                    .map(str::to_string)
                    .ok_or_else(|| RosArgsError::MissingValue {
                        flag: flag.to_string(),
                    })
            };
            match arg {
                "--" => in_ros = false,
                "-r" | "--remap" => {
                    let rule = value(arg)?;
                    out.add_remap(&rule)?;
                }
                "-p" | "--param" => {
                    let p = value(arg)?;
                    out.params.push(parse_param_arg(&p)?);
                }
                "--params-file" => out.params_files.push(PathBuf::from(value(arg)?)),
                "--log-level" => {
                    let spec = value(arg)?;
                    match spec.split_once(":=") {
                        Some((logger, level)) => out
                            .logger_levels
                            .push((logger.to_string(), parse_level(level)?)),
                        None => out.log_level = Some(parse_level(&spec)?),
                    }
                }
                "-e" | "--enclave" | "--log-config-file" | "--log-file-name" => {
                    value(arg)?;
                }
                "--enable-rosout-logs" => out.rosout_logs = true,
                "--disable-rosout-logs" => out.rosout_logs = false,
                "--enable-stdout-logs" => out.stdout_logs = true,
                "--disable-stdout-logs" => out.stdout_logs = false,
                "--enable-external-lib-logs" | "--disable-external-lib-logs" => {}
                other => return Err(RosArgsError::Unknown(other.to_string())),
            }
        }
        Ok(out)
    }

    fn add_remap(&mut self, rule: &str) -> Result<(), RosArgsError> {
        let bad = |reason: &str| RosArgsError::BadRemap {
            rule: rule.to_string(),
            reason: reason.to_string(),
        };
        let (lhs, to) = rule
            .split_once(":=")
            .ok_or_else(|| bad("expected from:=to"))?;
        let (node, from) = match lhs.rsplit_once(':') {
            Some((node, from)) => (Some(node.to_string()), from),
            None => (None, lhs),
        };
        if from.is_empty() || to.is_empty() {
            return Err(bad("empty name"));
        }
        if node.as_deref().is_some_and(|n| !valid_token(n)) {
            return Err(bad("the node name before `:` is not a ROS node name"));
        }
        match from {
            "__ns" => {
                if !to.starts_with('/') || (to != "/" && !valid_name(to.trim_matches('/'))) {
                    return Err(bad("a namespace is absolute: /a/b"));
                }
                let ns = to.trim_end_matches('/');
                self.namespace = Some(if ns.is_empty() { "/" } else { ns }.to_string());
            }
            "__node" | "__name" => {
                if !valid_token(to) {
                    return Err(bad(
                        "a node name is letters, digits and _, starting with a letter or _",
                    ));
                }
                self.node_name = Some(to.to_string());
            }
            _ if from.starts_with("__") => return Err(bad("unknown special rule")),
            _ => {
                for name in [from, to] {
                    let body = name.strip_prefix("~/").unwrap_or(name);
                    let body = body.strip_prefix('/').unwrap_or(body);
                    if !valid_name(body) {
                        return Err(bad("not a ROS topic name"));
                    }
                }
                self.remaps.push(Remap {
                    node,
                    from: from.to_string(),
                    to: to.to_string(),
                });
            }
        }
        Ok(())
    }

    /// The remap rules that apply to the node `node_name`, in order.
    pub fn remaps_for<'a>(&'a self, node_name: &'a str) -> impl Iterator<Item = &'a Remap> + 'a {
        self.remaps
            .iter()
            .filter(move |r| r.node.as_deref().is_none_or(|n| n == node_name))
    }

    /// Every parameter for the node named `fqn` (e.g. `/rig2/faultmargin`): the params files in
    /// order, then `-p`, as settings overrides (later ones win).
    pub fn overrides_for(&self, fqn: &str) -> Result<Vec<Override>, RosArgsError> {
        let mut params = Vec::new();
        for path in &self.params_files {
            let text = std::fs::read_to_string(path).map_err(|e| RosArgsError::ParamsFile {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
            params.extend(params_from_yaml(&text, fqn).map_err(|message| {
                RosArgsError::ParamsFile {
                    path: path.display().to_string(),
                    message,
                }
            })?);
        }
        params.extend(self.params.iter().cloned());
        Ok(params
            .into_iter()
            .map(|p| Override {
                key: p.name,
                value: p.value,
            })
            .collect())
    }
}

fn parse_level(s: &str) -> Result<log::LevelFilter, RosArgsError> {
    match s.to_ascii_lowercase().as_str() {
        "debug" => Ok(log::LevelFilter::Debug),
        "info" => Ok(log::LevelFilter::Info),
        "warn" | "warning" => Ok(log::LevelFilter::Warn),
        "error" | "fatal" => Ok(log::LevelFilter::Error),
        "unset" => Ok(log::LevelFilter::Info),
        _ => Err(RosArgsError::BadLogLevel(s.to_string())),
    }
}

fn valid_token(s: &str) -> bool {
    let mut chars = s.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn valid_name(s: &str) -> bool {
    !s.is_empty() && s.split('/').all(valid_token)
}

fn parse_param_arg(arg: &str) -> Result<RosParam, RosArgsError> {
    let bad = |reason: String| RosArgsError::BadParam {
        arg: arg.to_string(),
        reason,
    };
    let (name, raw) = arg
        .split_once(":=")
        .ok_or_else(|| bad("expected name:=value".into()))?;
    if name.is_empty() || name.split('.').any(|s| !valid_token(s)) {
        return Err(bad(
            "a parameter name is dotted tokens, e.g. advisor.horizon_s".into(),
        ));
    }
    // rcl reads the value as YAML: `300` is an integer, `300.0` a double, `true` a bool.
    let docs = YamlLoader::load_from_str(raw).map_err(|e| bad(e.to_string()))?;
    let value = match docs.first() {
        Some(y) => yaml_to_toml(y).map_err(bad)?,
        None => toml::Value::String(String::new()),
    };
    Ok(RosParam {
        name: name.to_string(),
        value,
    })
}

/// A YAML parameter value as the TOML value a settings override carries.
fn yaml_to_toml(y: &Yaml) -> Result<toml::Value, String> {
    Ok(match y {
        Yaml::Boolean(b) => toml::Value::Boolean(*b),
        Yaml::Integer(i) => toml::Value::Integer(*i),
        Yaml::Real(_) => toml::Value::Float(
            y.as_f64()
                .ok_or_else(|| format!("`{y:?}` is not a number"))?,
        ),
        Yaml::String(s) => toml::Value::String(s.clone()),
        Yaml::Array(items) => toml::Value::Array(
            items
                .iter()
                .map(yaml_to_toml)
                .collect::<Result<Vec<_>, _>>()?,
        ),
        Yaml::Null => return Err("a parameter value cannot be null".into()),
        other => return Err(format!("unsupported parameter value {other:?}")),
    })
}

/// Does the params-file node key `pattern` name the node `fqn`? `*` stands for one name token,
/// `**` for any number of them (rcl's wildcards).
fn node_matches(pattern: &str, fqn: &str) -> bool {
    fn go(p: &[&str], n: &[&str]) -> bool {
        match (p.first(), n.first()) {
            (None, None) => true,
            (Some(&"**"), _) => go(&p[1..], n) || (!n.is_empty() && go(p, &n[1..])),
            (Some(&"*"), Some(_)) => go(&p[1..], &n[1..]),
            (Some(a), Some(b)) if a == b => go(&p[1..], &n[1..]),
            _ => false,
        }
    }
    let split = |s: &str| -> Vec<String> {
        s.trim_start_matches('/')
            .split('/')
            .filter(|t| !t.is_empty())
            .map(str::to_string)
            .collect()
    };
    let p = split(pattern);
    let n = split(fqn);
    let p: Vec<&str> = p.iter().map(String::as_str).collect();
    let n: Vec<&str> = n.iter().map(String::as_str).collect();
    go(&p, &n)
}

/// The parameters a params file gives the node `fqn`, in file order.
pub fn params_from_yaml(text: &str, fqn: &str) -> Result<Vec<RosParam>, String> {
    let docs = YamlLoader::load_from_str(text).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    for doc in &docs {
        let Yaml::Hash(top) = doc else {
            return Err("expected a map of node names".into());
        };
        for (key, value) in top {
            walk_nodes(key, value, "", fqn, &mut out)?;
        }
    }
    Ok(out)
}

fn yaml_key(key: &Yaml) -> Result<String, String> {
    match key {
        Yaml::String(s) => Ok(s.clone()),
        Yaml::Integer(i) => Ok(i.to_string()),
        other => Err(format!("a key must be a name, not {other:?}")),
    }
}

/// Walks namespace maps down to each `ros__parameters` map.
fn walk_nodes(
    key: &Yaml,
    value: &Yaml,
    prefix: &str,
    fqn: &str,
    out: &mut Vec<RosParam>,
) -> Result<(), String> {
    let key = yaml_key(key)?;
    let path = format!("{prefix}/{}", key.trim_matches('/'));
    let Yaml::Hash(map) = value else {
        return Err(format!("`{key}`: expected a map"));
    };
    for (k, v) in map {
        if yaml_key(k)? == "ros__parameters" {
            if node_matches(&path, fqn) {
                let Yaml::Hash(params) = v else {
                    return Err(format!("`{key}.ros__parameters`: expected a map"));
                };
                for (pk, pv) in params {
                    flatten_params(&yaml_key(pk)?, pv, out)?;
                }
            }
        } else {
            walk_nodes(k, v, &path, fqn, out)?;
        }
    }
    Ok(())
}

fn flatten_params(name: &str, value: &Yaml, out: &mut Vec<RosParam>) -> Result<(), String> {
    match value {
        Yaml::Hash(map) => {
            for (k, v) in map {
                flatten_params(&format!("{name}.{}", yaml_key(k)?), v, out)?;
            }
            Ok(())
        }
        v => {
            let value = yaml_to_toml(v).map_err(|e| format!("`{name}`: {e}"))?;
            out.push(RosParam {
                name: name.to_string(),
                value,
            });
            Ok(())
        }
    }
}

/// Expands a topic name as rcl does: `~/x` under the node's name, `x` under its namespace,
/// `/x` as it is.
pub fn expand_name(name: &str, namespace: &str, node_name: &str) -> String {
    let ns = namespace.trim_end_matches('/');
    if let Some(rest) = name.strip_prefix("~/") {
        format!("{ns}/{node_name}/{rest}")
    } else if name.starts_with('/') {
        name.to_string()
    } else {
        format!("{ns}/{name}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<RosArgs, RosArgsError> {
        RosArgs::parse(args)
    }

    #[test]
    fn remaps_params_and_levels_parse_as_rcl_does() {
        let a = parse(&[
            "--ros-args",
            "-r",
            "__ns:=/rig2",
            "-r",
            "__node:=fm",
            "-r",
            "boundary_pressure:=/sensors/p0",
            "-r",
            "other:a:=b",
            "-p",
            "advisor.horizon_s:=300",
            "-p",
            "timing.staleness_s:=2.5",
            "--log-level",
            "DEBUG",
            "--",
            "--ros-args",
            "--disable-rosout-logs",
        ])
        .unwrap();
        assert_eq!(a.namespace.as_deref(), Some("/rig2"));
        assert_eq!(a.node_name.as_deref(), Some("fm"));
        assert_eq!(
            a.remaps_for("fm").count(),
            1,
            "the other node's rule is not ours"
        );
        assert_eq!(a.params[0].value, toml::Value::Integer(300));
        assert_eq!(a.params[1].value, toml::Value::Float(2.5));
        assert_eq!(a.log_level, Some(log::LevelFilter::Debug));
        assert!(!a.rosout_logs);
    }

    #[test]
    fn bad_ros_arguments_name_the_argument() {
        for (args, needle) in [
            (&["--ros-args", "-x"][..], "-x"),
            (&["--ros-args", "-r", "nothing"][..], "nothing"),
            (
                &["--ros-args", "-r", "__ns:=relative"][..],
                "__ns:=relative",
            ),
            (&["--ros-args", "-p", "bad name:=1"][..], "bad name:=1"),
            (&["--ros-args", "--log-level", "loud"][..], "loud"),
            (&["--ros-args", "-p"][..], "-p"),
            (&["stray"][..], "stray"),
        ] {
            let e = parse(args).unwrap_err().to_string();
            assert!(e.contains(needle), "{args:?}: {e}");
        }
    }

    #[test]
    fn params_files_match_wildcards_and_nested_namespaces() {
        let text = "
/**:
  ros__parameters:
    advisor:
      horizon_s: 100.0
    timing.staleness_s: 3
/rig2/faultmargin:
  ros__parameters:
    advisor:
      horizon_s: 200.0
rig3:
  faultmargin:
    ros__parameters:
      advisor.horizon_s: 300.0
/*/other:
  ros__parameters:
    advisor.horizon_s: 400.0
";
        let names = |fqn: &str| -> Vec<(String, toml::Value)> {
            params_from_yaml(text, fqn)
                .unwrap()
                .into_iter()
                .map(|p| (p.name, p.value))
                .collect()
        };
        let rig2 = names("/rig2/faultmargin");
        assert_eq!(rig2.len(), 3);
        assert_eq!(
            rig2[2],
            ("advisor.horizon_s".into(), toml::Value::Float(200.0))
        );
        let rig3 = names("/rig3/faultmargin");
        assert_eq!(
            rig3[2],
            ("advisor.horizon_s".into(), toml::Value::Float(300.0))
        );
        assert_eq!(names("/x/other").len(), 3);
        assert!(params_from_yaml("- a\n- b\n", "/n").is_err());
    }

    #[test]
    fn names_expand_under_the_namespace_and_the_node() {
        assert_eq!(expand_name("p", "/rig2", "fm"), "/rig2/p");
        assert_eq!(expand_name("/p", "/rig2", "fm"), "/p");
        assert_eq!(expand_name("~/p", "/rig2", "fm"), "/rig2/fm/p");
        assert_eq!(expand_name("p", "/", "fm"), "/p");
    }
}
