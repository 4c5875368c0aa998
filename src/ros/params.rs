//! The node settings as ROS 2 parameters: every `configs/node.toml` key under its dotted name
//! (`advisor.horizon_s`), typed, described (the comment beside the key in the built-in
//! `configs/node.toml`), read-only where it cannot change while the node runs, served over the
//! parameter services (`get_parameters`, `get_parameter_types`, `list_parameters`,
//! `set_parameters`, `set_parameters_atomically`, `describe_parameters`) in both service
//! mappings: the default middleware's (request id in the RTPS inline QoS, ros2-client's
//! `Enhanced`) and rmw_cyclonedds' (a 16-byte header in the payload, `Cyclone`), so
//! `ros2 param` works from a lab on either. The mechanism is general: [`ParamTable`] is built
//! from whatever the settings hold.
//!
//! A set goes through [`NodeSettings::with_overrides`], the code `--set` takes, so a value
//! `--set` refuses is refused here with the same reason; an accepted one is handed to the node's
//! loop and applied from its next event on. `advisor.*` is read-only: the audit log records the
//! advisor's settings once, at start, and a replay must reproduce every decision from them.

use super::node::NodeError;
use super::settings::NodeSettings;
use crate::scene::Override;
use ros2_client::parameters::raw;
use ros2_client::qos::History;
use ros2_client::rcl_interfaces as rcl;
use ros2_client::{Name, Node, QosProfile, ServiceMapping, ServiceTypeName};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;

/// Settings a parameter set may change while the node runs (the node core's clock-driven ones).
pub const RUNTIME_PARAMETERS: &[&str] = &[
    "timing.staleness_s",
    "timing.warn_min_interval_s",
    "timing.forecast_deadline_s",
];

/// The parameter every ROS 2 node has; this node runs on the system clock only.
pub const USE_SIM_TIME: &str = "use_sim_time";

/// One declared parameter.
#[derive(Debug, Clone)]
pub struct Declared {
    pub value: toml::Value,
    pub description: String,
    pub read_only: bool,
}

/// The node's parameters: the settings flattened, with their descriptions.
#[derive(Debug, Clone)]
pub struct ParamTable {
    settings: NodeSettings,
    params: BTreeMap<String, Declared>,
}

/// The comment beside each key of the built-in settings (`section.key` → text); a section
/// header's own comment describes the keys under it that have none.
fn descriptions(toml_text: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut section = String::new();
    let mut section_note = String::new();
    let mut last_key: Option<String> = None;
    for line in toml_text.lines() {
        let trimmed = line.trim();
        let (code, comment) = match trimmed.split_once('#') {
            Some((c, n)) => (c.trim(), n.trim()),
            None => (trimmed, ""),
        };
        if let Some(name) = code.strip_prefix('[').and_then(|c| c.strip_suffix(']')) {
            section = name.trim().to_string();
            section_note = comment.to_string();
            last_key = None;
        } else if let Some((key, _)) = code.split_once('=') {
            let full = format!("{section}.{}", key.trim());
            let text = if comment.is_empty() {
                section_note.clone()
            } else {
                comment.to_string()
            };
            out.insert(full.clone(), text);
            last_key = Some(full);
        } else if code.is_empty() && !comment.is_empty() && line.starts_with(' ') {
            // A comment continued on the next line, indented under the key's.
            if let Some(k) = &last_key
                && let Some(t) = out.get_mut(k)
            {
                t.push(' ');
                t.push_str(comment);
            }
        } else {
            last_key = None;
        }
    }
    out
}

fn flatten(prefix: &str, value: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let name = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&name, v, out);
            }
        }
        v => out.push((prefix.to_string(), v.clone())),
    }
}

/// A settings value as a ROS parameter value.
pub fn to_ros(value: &toml::Value) -> raw::ParameterValue {
    let mut v = not_set();
    match value {
        toml::Value::Boolean(b) => {
            v.ptype = raw::ParameterType::BOOL;
            v.boolean_value = *b;
        }
        toml::Value::Integer(i) => {
            v.ptype = raw::ParameterType::INTEGER;
            v.int_value = *i;
        }
        toml::Value::Float(f) => {
            v.ptype = raw::ParameterType::DOUBLE;
            v.double_value = *f;
        }
        toml::Value::String(s) => {
            v.ptype = raw::ParameterType::STRING;
            v.string_value = s.clone();
        }
        other => {
            v.ptype = raw::ParameterType::STRING;
            v.string_value = other.to_string();
        }
    }
    v
}

/// A value of type NOT_SET (the answer for a name that is not declared).
fn not_set() -> raw::ParameterValue {
    raw::ParameterValue {
        ptype: raw::ParameterType::NOT_SET,
        boolean_value: false,
        int_value: 0,
        double_value: 0.0,
        string_value: String::new(),
        byte_array: vec![],
        bool_array: vec![],
        int_array: vec![],
        double_array: vec![],
        string_array: vec![],
    }
}

/// A ROS parameter value as the settings value it sets (None: not set / unsupported type).
fn from_ros(v: &raw::ParameterValue) -> Option<toml::Value> {
    Some(match v.ptype {
        raw::ParameterType::BOOL => toml::Value::Boolean(v.boolean_value),
        raw::ParameterType::INTEGER => toml::Value::Integer(v.int_value),
        raw::ParameterType::DOUBLE => toml::Value::Float(v.double_value),
        raw::ParameterType::STRING => toml::Value::String(v.string_value.clone()),
        _ => return None,
    })
}

fn type_code(v: &toml::Value) -> u8 {
    to_ros(v).ptype
}

impl ParamTable {
    /// The parameters of `settings`, described from `described_by` (the built-in node.toml).
    pub fn new(settings: &NodeSettings, described_by: &str) -> ParamTable {
        let notes = descriptions(described_by);
        let mut flat = Vec::new();
        if let Ok(v) = toml::Value::try_from(settings) {
            flatten("", &v, &mut flat);
        }
        let mut params: BTreeMap<String, Declared> = flat
            .into_iter()
            .map(|(name, value)| {
                let read_only = !RUNTIME_PARAMETERS.contains(&name.as_str());
                let mut description = notes.get(&name).cloned().unwrap_or_default();
                if read_only {
                    let why = if name.starts_with("advisor.") {
                        "read-only while running: the audit log records the advisor's settings \
                         at start, so a replay reproduces every decision"
                    } else {
                        "read-only while running: set at start (node.toml, --set, --ros-args -p \
                         or --params-file)"
                    };
                    description = format!("{description} ({why})").trim().to_string();
                }
                (
                    name,
                    Declared {
                        value,
                        description,
                        read_only,
                    },
                )
            })
            .collect();
        params.insert(
            USE_SIM_TIME.to_string(),
            Declared {
                value: toml::Value::Boolean(false),
                description: "the node runs on the system clock; /clock is not followed".into(),
                read_only: true,
            },
        );
        ParamTable {
            settings: settings.clone(),
            params,
        }
    }

    /// The settings as they stand after every accepted set.
    pub fn settings(&self) -> &NodeSettings {
        &self.settings
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.params.keys().map(String::as_str)
    }

    pub fn get(&self, name: &str) -> Option<&Declared> {
        self.params.get(name)
    }

    /// `get_parameters`: NOT_SET for a name that is not declared.
    pub fn get_values(&self, names: &[String]) -> Vec<raw::ParameterValue> {
        names
            .iter()
            .map(|n| match self.params.get(n) {
                Some(d) => to_ros(&d.value),
                None => not_set(),
            })
            .collect()
    }

    pub fn get_types(&self, names: &[String]) -> Vec<u8> {
        names
            .iter()
            .map(|n| {
                self.params
                    .get(n)
                    .map_or(raw::ParameterType::NOT_SET, |d| type_code(&d.value))
            })
            .collect()
    }

    /// `list_parameters` as rclcpp answers it: with no prefixes, names with fewer than `depth`
    /// dots (0: any); else names equal to a prefix or under `prefix.` within `depth` levels.
    pub fn list(&self, prefixes: &[String], depth: u64) -> rcl::ListParametersResult {
        let within = |rest: &str| depth == 0 || (rest.matches('.').count() as u64) < depth;
        let mut names = Vec::new();
        let mut found_prefixes: Vec<String> = Vec::new();
        for name in self.params.keys() {
            let listed = if prefixes.is_empty() {
                within(name)
            } else {
                prefixes.iter().any(|p| {
                    name == p
                        || name
                            .strip_prefix(p.as_str())
                            .and_then(|r| r.strip_prefix('.'))
                            .is_some_and(within)
                })
            };
            if listed {
                names.push(name.clone());
                if let Some((ns, _)) = name.rsplit_once('.')
                    && !found_prefixes.iter().any(|p| p == ns)
                {
                    found_prefixes.push(ns.to_string());
                }
            }
        }
        rcl::ListParametersResult {
            names,
            prefixes: found_prefixes,
        }
    }

    pub fn describe(&self, names: &[String]) -> Vec<raw::ParameterDescriptor> {
        names
            .iter()
            .map(|n| {
                let d = self.params.get(n);
                raw::ParameterDescriptor {
                    name: n.clone(),
                    r#type: d.map_or(raw::ParameterType::NOT_SET, |d| type_code(&d.value)),
                    description: d.map(|d| d.description.clone()).unwrap_or_default(),
                    additional_constraints: if d.is_some_and(|d| !d.read_only) {
                        "checked as --set node.NAME=VALUE is; applied from the next event".into()
                    } else {
                        String::new()
                    },
                    read_only: d.is_none_or(|d| d.read_only),
                    dynamic_typing: false,
                    floating_point_range: vec![],
                    integer_range: vec![],
                }
            })
            .collect()
    }

    /// The settings `params` would give, or the reason they are refused (nothing changes).
    fn check(&self, params: &[raw::Parameter]) -> Result<NodeSettings, String> {
        let mut overrides = Vec::new();
        for p in params {
            let d = self
                .params
                .get(&p.name)
                .ok_or_else(|| format!("parameter `{}` is not declared", p.name))?;
            if d.read_only {
                return Err(format!("parameter `{}` is read-only", p.name));
            }
            let value = from_ros(&p.value).ok_or_else(|| {
                format!(
                    "parameter `{}`: type {} is not supported",
                    p.name, p.value.ptype
                )
            })?;
            // A double parameter also takes an integer (`ros2 param set … 3`), as --set does.
            let same_type = type_code(&value) == type_code(&d.value)
                || matches!(
                    (&value, &d.value),
                    (toml::Value::Integer(_), toml::Value::Float(_))
                );
            if !same_type {
                return Err(format!(
                    "parameter `{}` is of type {}, not {}",
                    p.name,
                    type_code(&d.value),
                    type_code(&value)
                ));
            }
            overrides.push(Override {
                key: p.name.clone(),
                value,
            });
        }
        self.settings
            .with_overrides(&overrides)
            .map_err(|e| e.to_string())
    }

    fn commit(&mut self, settings: NodeSettings) {
        let fresh = ParamTable::new(&settings, "");
        for (name, d) in fresh.params {
            if let Some(mine) = self.params.get_mut(&name) {
                mine.value = d.value;
            }
        }
        self.settings = settings;
    }

    /// `set_parameters`: each one on its own; the settings after the accepted ones (None: no
    /// change).
    pub fn set_each(
        &mut self,
        params: &[raw::Parameter],
    ) -> (Vec<raw::SetParametersResult>, Option<NodeSettings>) {
        let mut changed = None;
        let results = params
            .iter()
            .map(|p| match self.check(std::slice::from_ref(p)) {
                Ok(s) => {
                    self.commit(s.clone());
                    changed = Some(s);
                    ok_result()
                }
                Err(reason) => refused(reason),
            })
            .collect();
        (results, changed)
    }

    /// `set_parameters_atomically`: all or none.
    pub fn set_all(
        &mut self,
        params: &[raw::Parameter],
    ) -> (raw::SetParametersResult, Option<NodeSettings>) {
        match self.check(params) {
            Ok(s) => {
                self.commit(s.clone());
                (ok_result(), Some(s))
            }
            Err(reason) => (refused(reason), None),
        }
    }
}

fn ok_result() -> raw::SetParametersResult {
    raw::SetParametersResult {
        successful: true,
        reason: String::new(),
    }
}

fn refused(reason: String) -> raw::SetParametersResult {
    raw::SetParametersResult {
        successful: false,
        reason,
    }
}

/// The service mappings the parameter services are served in: the default middleware's and
/// rmw_cyclonedds'. Both listen on the same `rq/…Request` topics; a request in the other
/// mapping does not decode (its first bytes are a header, or are not one) and is dropped by the
/// server it is not meant for.
pub const SERVICE_MAPPINGS: [ServiceMapping; 2] =
    [ServiceMapping::Enhanced, ServiceMapping::Cyclone];

/// A parameter request the node's loop must act on: the settings after an accepted set.
pub type SettingsChanged = async_channel::Sender<NodeSettings>;

/// Serves one parameter service in one mapping on `executor` until the node is dropped.
#[allow(clippy::too_many_arguments)]
fn spawn_server<'a, Req, Resp>(
    executor: &smol::LocalExecutor<'a>,
    node: &mut Node,
    mapping: ServiceMapping,
    service: &str,
    type_name: &str,
    mut handle: impl FnMut(Req) -> Resp + 'a,
) -> Result<(), NodeError>
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let fqn = node.fully_qualified_name();
    let name = Name::new(&fqn, service).map_err(|e| NodeError::Name {
        name: format!("{fqn}/{service}"),
        message: e.to_string(),
    })?;
    let qos = QosProfile::publisher_default().history(History::KeepLast { depth: 10 });
    let server = node
        .create_server::<Req, Resp>(
            mapping,
            &name,
            &ServiceTypeName::new("rcl_interfaces", type_name),
            qos.clone(),
            qos,
        )
        .map_err(|e| NodeError::Create {
            what: format!("the {service} service ({mapping:?} mapping)"),
            message: format!("{e:?}"),
        })?;
    executor
        .spawn(async move {
            loop {
                match server.async_receive_request().await {
                    Ok((id, req)) => {
                        let resp = handle(req);
                        if let Err(e) = server.send_response(id, resp) {
                            log::debug!("parameter service: cannot answer: {e:?}");
                        }
                    }
                    // A request in the other mapping, or a broken one: not for this server.
                    Err(e) => log::trace!("parameter service ({mapping:?}): {e:?}"),
                }
            }
        })
        .detach();
    Ok(())
}

/// Serves the six parameter services of `node` in both mappings. Accepted sets are sent on
/// `changed` for the node's loop to apply.
pub fn serve<'a>(
    executor: &smol::LocalExecutor<'a>,
    node: &mut Node,
    table: Rc<RefCell<ParamTable>>,
    changed: SettingsChanged,
) -> Result<(), NodeError> {
    for mapping in SERVICE_MAPPINGS {
        let t = Rc::clone(&table);
        spawn_server(
            executor,
            node,
            mapping,
            "get_parameters",
            "GetParameters",
            move |r: rcl::GetParametersRequest| rcl::GetParametersResponse {
                values: t.borrow().get_values(&r.names),
            },
        )?;
        let t = Rc::clone(&table);
        spawn_server(
            executor,
            node,
            mapping,
            "get_parameter_types",
            "GetParameterTypes",
            move |r: rcl::GetParameterTypesRequest| rcl::GetParameterTypesResponse {
                values: t.borrow().get_types(&r.names),
            },
        )?;
        let t = Rc::clone(&table);
        spawn_server(
            executor,
            node,
            mapping,
            "list_parameters",
            "ListParameters",
            move |r: rcl::ListParametersRequest| rcl::ListParametersResponse {
                result: t.borrow().list(&r.prefixes, r.depth),
            },
        )?;
        let t = Rc::clone(&table);
        spawn_server(
            executor,
            node,
            mapping,
            "describe_parameters",
            "DescribeParameters",
            move |r: rcl::DescribeParametersRequest| rcl::DescribeParametersResponse {
                values: t.borrow().describe(&r.names),
            },
        )?;
        let (t, tx) = (Rc::clone(&table), changed.clone());
        spawn_server(
            executor,
            node,
            mapping,
            "set_parameters",
            "SetParameters",
            move |r: rcl::SetParametersRequest| {
                let (results, settings) = t.borrow_mut().set_each(&r.parameter);
                announce(&r.parameter, &results, settings, &tx);
                rcl::SetParametersResponse { results }
            },
        )?;
        let (t, tx) = (Rc::clone(&table), changed.clone());
        spawn_server(
            executor,
            node,
            mapping,
            "set_parameters_atomically",
            "SetParametersAtomically",
            move |r: rcl::SetParametersRequest| {
                let (result, settings) = t.borrow_mut().set_all(&r.parameter);
                announce(&r.parameter, std::slice::from_ref(&result), settings, &tx);
                rcl::SetParametersAtomicallyResponse { result }
            },
        )?;
    }
    log::info!(
        "parameter services of {} up in the {:?} service mappings",
        node.fully_qualified_name(),
        SERVICE_MAPPINGS
    );
    Ok(())
}

/// Logs each set's outcome and hands accepted settings to the loop.
fn announce(
    params: &[raw::Parameter],
    results: &[raw::SetParametersResult],
    settings: Option<NodeSettings>,
    tx: &SettingsChanged,
) {
    let all: Vec<&str> = params.iter().map(|p| p.name.as_str()).collect();
    for (i, r) in results.iter().enumerate() {
        // One result per parameter (set_parameters), or one for them all (atomically).
        let names = if results.len() == params.len() {
            all[i].to_string()
        } else {
            all.join(", ")
        };
        if r.successful {
            log::info!("parameter set: {names}");
        } else {
            log::warn!("parameter set refused: {}", r.reason);
        }
    }
    if let Some(s) = settings {
        let _ = tx.try_send(s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::settings::DEFAULT_NODE_TOML;

    fn param(name: &str, value: toml::Value) -> raw::Parameter {
        raw::Parameter {
            name: name.into(),
            value: to_ros(&value),
        }
    }

    #[test]
    fn every_setting_is_declared_typed_and_described() {
        let t = ParamTable::new(&NodeSettings::default(), DEFAULT_NODE_TOML);
        let names: Vec<_> = t.names().collect();
        for n in [
            "advisor.horizon_s",
            "timing.staleness_s",
            "qos.schedule.depth",
            "topics.boundary_pressure",
            "node.name",
            "audit.file",
            USE_SIM_TIME,
        ] {
            assert!(names.contains(&n), "{n} missing from {names:?}");
        }
        let d = t.describe(&["advisor.horizon_s".into(), "timing.staleness_s".into()]);
        assert_eq!(d[0].r#type, raw::ParameterType::DOUBLE);
        assert!(d[0].read_only);
        assert!(
            d[0].description.contains("forecast horizon"),
            "{}",
            d[0].description
        );
        assert!(!d[1].read_only);
        assert!(d[1].description.contains("STALE"), "{}", d[1].description);
        assert_eq!(
            t.get_types(&["qos.schedule.depth".into()]),
            [raw::ParameterType::INTEGER]
        );
        let l = t.list(&["timing".into()], 0);
        assert!(
            l.names.iter().all(|n| n.starts_with("timing.")),
            "{:?}",
            l.names
        );
        assert_eq!(l.prefixes, ["timing"]);
    }

    #[test]
    fn sets_are_checked_as_set_is_and_read_only_ones_refused() {
        let mut t = ParamTable::new(&NodeSettings::default(), DEFAULT_NODE_TOML);
        let (r, changed) = t.set_each(&[
            param("timing.staleness_s", toml::Value::Integer(3)),
            param("timing.staleness_s", toml::Value::Float(-1.0)),
            param("advisor.horizon_s", toml::Value::Float(10.0)),
            param("nope", toml::Value::Float(1.0)),
            param("timing.staleness_s", toml::Value::String("x".into())),
        ]);
        assert!(r[0].successful);
        assert!(
            r[1].reason.contains("timing.staleness_s"),
            "{}",
            r[1].reason
        );
        assert!(r[2].reason.contains("read-only"), "{}", r[2].reason);
        assert!(r[3].reason.contains("not declared"), "{}", r[3].reason);
        assert!(!r[4].successful);
        assert_eq!(changed.unwrap().timing.staleness_s, 3.0);
        assert_eq!(t.settings().timing.staleness_s, 3.0);
        assert_eq!(
            t.get_values(&["timing.staleness_s".into()])[0].double_value,
            3.0
        );
        let (r, changed) = t.set_all(&[
            param("timing.staleness_s", toml::Value::Float(4.0)),
            param("timing.forecast_deadline_s", toml::Value::Float(0.0)),
        ]);
        assert!(!r.successful && changed.is_none(), "all or none");
        assert_eq!(t.settings().timing.staleness_s, 3.0);
    }
}
