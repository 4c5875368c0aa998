//! The node's settings (`configs/node.toml`): topic names, QoS, timing, the advisor's screening
//! and safety limits, and the audit file. A typed struct that refuses unknown keys; every
//! setting can be overridden on the command line with `--set node.SECTION.KEY=VALUE`, and
//! validation names the offending field.

use crate::advisor::AdvisorSettings;
use crate::scene::Override;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The built-in node settings (the text of `configs/node.toml`).
pub const DEFAULT_NODE_TOML: &str = include_str!("../../configs/node.toml");

/// Node settings that could not be read or are out of range.
#[derive(Debug, Error)]
pub enum SettingsError {
    #[error("cannot read node settings {path}: {message}")]
    Io { path: String, message: String },
    #[error("node settings {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("node settings: `{field}` = {value} is invalid: must be {rule}")]
    Invalid {
        field: &'static str,
        value: String,
        rule: &'static str,
    },
    #[error("--set {key}: `{segment}` is a value, not a section")]
    OverrideThroughValue { key: String, segment: String },
}

impl SettingsError {
    /// Every node-settings error is in the file or a `--set` the user gave.
    pub fn is_input_error(&self) -> bool {
        true
    }
}

/// Where the node lives on the ROS graph and what it calls its topics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSection {
    /// ROS node name (no slashes).
    pub name: String,
    /// Namespace of the node and of its relative topic names, e.g. `/faultmargin`.
    pub namespace: String,
}

/// Topic names; a name without a leading `/` is relative to `node.namespace`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicsSection {
    /// Measured boundary pressure in (`sensor_msgs/msg/FluidPressure`, absolute Pa).
    pub boundary_pressure: String,
    /// Proposed schedule out (`faultmargin_msgs/msg/PressureSchedule`).
    pub schedule: String,
    /// Forecast out (`faultmargin_msgs/msg/FailureForecast`).
    pub forecast: String,
    /// Health out (`diagnostic_msgs/msg/DiagnosticArray`).
    pub diagnostics: String,
}

/// Reliability of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReliabilityKind {
    BestEffort,
    Reliable,
}

/// Durability of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DurabilityKind {
    Volatile,
    TransientLocal,
}

/// QoS of one topic (keep-last history of `depth` samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicQos {
    pub reliability: ReliabilityKind,
    pub durability: DurabilityKind,
    pub depth: usize,
}

/// QoS of each topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QosSection {
    pub boundary_pressure: TopicQos,
    pub schedule: TopicQos,
    pub forecast: TopicQos,
    pub diagnostics: TopicQos,
}

/// The node's own clock-driven behaviour (the advisor itself never reads a clock).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingSection {
    /// No accepted sample for this long (s, monotonic clock) → `/diagnostics` STALE and a
    /// "hold" schedule.
    pub staleness_s: f64,
    /// Period of the status on `/diagnostics` (s).
    pub diagnostics_period_s: f64,
    /// Rejections closer together than this (s) are summed into one WARN, so a burst of bad
    /// samples at 1 kHz does not flood `/diagnostics`.
    pub warn_min_interval_s: f64,
    /// A sample whose stamp strays further than this (s, either way) from its receive time plus
    /// the sensor clock's offset (learned from the first samples) is refused before the advisor
    /// sees it (a stamp of 2³¹−1 s mid-run); `inf` turns the check off.
    #[serde(default = "default_max_stamp_offset_s")]
    pub max_stamp_offset_s: f64,
    /// A decision's forecast not back this long (s, monotonic clock) after its sample arrived
    /// is answered by a chained "hold" ([`crate::advisor::Advisor::on_overdue`]) and a WARN, so
    /// decisions keep their cadence whatever a forecast costs; the forecast's own decision
    /// follows when it is back.
    #[serde(default = "default_forecast_deadline_s")]
    pub forecast_deadline_s: f64,
}

/// [`TimingSection::forecast_deadline_s`] by default (s): the default decision period.
pub const DEFAULT_FORECAST_DEADLINE_S: f64 = 1.0;

fn default_forecast_deadline_s() -> f64 {
    DEFAULT_FORECAST_DEADLINE_S
}

/// [`TimingSection::max_stamp_offset_s`] by default (s): an hour, far beyond any drift of a
/// sensor clock against the node's and far short of a zeroed or saturated stamp.
pub const DEFAULT_MAX_STAMP_OFFSET_S: f64 = 3600.0;

fn default_max_stamp_offset_s() -> f64 {
    DEFAULT_MAX_STAMP_OFFSET_S
}

/// The audit log: on by default, into a run folder under `dir` (see [`crate::audit::folder`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuditSection {
    /// Whether the node writes its audit log; false only when asked (`--no-audit`).
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// The audit folder: each run writes a run folder of rotated files here.
    #[serde(default = "default_audit_dir")]
    pub dir: String,
    /// One MCAP file (a name ending in `.mcap`, never rotated) or a folder, instead of `dir`;
    /// empty: `dir`.
    #[serde(default)]
    pub file: String,
    /// A file is closed and the next opened at the first decision after it reached this size
    /// (bytes); 0: no size limit.
    #[serde(default = "default_rotate_bytes")]
    pub rotate_bytes: u64,
    /// ... or after it spans this much log time (s); 0: no time limit.
    #[serde(default = "default_rotate_s")]
    pub rotate_s: f64,
    /// Longest a logged record waits in memory before it is linked into the record chain and
    /// handed to the OS (s): what a killed node can lose. Decisions are flushed (and fsynced)
    /// at once regardless.
    #[serde(default = "default_flush_s")]
    pub flush_s: f64,
    /// The largest log the node verifies on exit (bytes); a longer one is finished and left
    /// for `faultmargin audit verify`, so the exit after SIGINT stays short. Default
    /// [`super::node::EXIT_VERIFY_MAX_BYTES`].
    #[serde(default = "default_verify_on_exit_max_bytes")]
    pub verify_on_exit_max_bytes: u64,
}

impl Default for AuditSection {
    fn default() -> Self {
        AuditSection {
            enabled: true,
            dir: default_audit_dir(),
            file: String::new(),
            rotate_bytes: default_rotate_bytes(),
            rotate_s: default_rotate_s(),
            flush_s: default_flush_s(),
            verify_on_exit_max_bytes: default_verify_on_exit_max_bytes(),
        }
    }
}

fn default_true() -> bool {
    true
}

fn default_audit_dir() -> String {
    "audit".into()
}

fn default_rotate_bytes() -> u64 {
    crate::audit::folder::DEFAULT_ROTATE_BYTES
}

fn default_rotate_s() -> f64 {
    crate::audit::folder::DEFAULT_ROTATE_S
}

/// [`AuditSection::flush_s`] by default (s).
pub const DEFAULT_AUDIT_FLUSH_S: f64 = 0.1;

fn default_flush_s() -> f64 {
    DEFAULT_AUDIT_FLUSH_S
}

fn default_verify_on_exit_max_bytes() -> u64 {
    super::node::EXIT_VERIFY_MAX_BYTES
}

/// Where the node's participant announces itself (with `ROS_AUTOMATIC_DISCOVERY_RANGE`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscoverySection {
    /// One of this host's IP addresses to announce and join multicast on; empty: as the
    /// discovery range says.
    #[serde(default)]
    pub interface: String,
}

/// Everything `faultmargin node` is configured with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSettings {
    pub node: NodeSection,
    pub topics: TopicsSection,
    pub qos: QosSection,
    pub timing: TimingSection,
    /// Decision period, jump limit, horizon and tolerance: the advisor's settings.
    pub advisor: AdvisorSettings,
    #[serde(default)]
    pub discovery: DiscoverySection,
    #[serde(default)]
    pub audit: AuditSection,
    /// Topic remaps from `--ros-args -r from:=to`, applied by [`NodeSettings::resolve_topic`].
    #[serde(skip)]
    pub remaps: Vec<super::args::Remap>,
}

impl Default for NodeSettings {
    fn default() -> Self {
        NodeSettings::from_toml_str(DEFAULT_NODE_TOML, "built-in configs/node.toml", &[])
            .expect("the built-in node settings are valid (checked by tests)")
    }
}

impl NodeSettings {
    /// Reads a settings file, applies overrides (keys relative to the file's root, e.g.
    /// `timing.staleness_s`), validates.
    pub fn from_path(path: &Path, overrides: &[Override]) -> Result<NodeSettings, SettingsError> {
        let text = std::fs::read_to_string(path).map_err(|e| SettingsError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        NodeSettings::from_toml_str(&text, &path.display().to_string(), overrides)
    }

    /// Reads settings from TOML text; `origin` names it in errors.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        overrides: &[Override],
    ) -> Result<NodeSettings, SettingsError> {
        let mut table = text
            .parse::<toml::Table>()
            .map_err(|e| SettingsError::Parse {
                origin: origin.to_string(),
                message: e.to_string(),
            })?;
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        let settings: NodeSettings =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| SettingsError::Parse {
                    origin: origin.to_string(),
                    message: e.to_string(),
                })?;
        settings.validate()?;
        Ok(settings)
    }

    /// These settings with `overrides` applied (keys relative to the root, e.g.
    /// `advisor.horizon_s`) and validated: the one path `--set`, `--ros-args -p`, params files and
    /// a parameter set at run time all take.
    pub fn with_overrides(&self, overrides: &[Override]) -> Result<NodeSettings, SettingsError> {
        let parse = |e: String| SettingsError::Parse {
            origin: "current settings".into(),
            message: e,
        };
        let mut table = match toml::Value::try_from(self).map_err(|e| parse(e.to_string()))? {
            toml::Value::Table(t) => t,
            _ => return Err(parse("not a table".into())),
        };
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        let mut settings: NodeSettings =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| SettingsError::Parse {
                    origin: "override".into(),
                    message: e.to_string(),
                })?;
        settings.validate()?;
        settings.remaps = self.remaps.clone();
        Ok(settings)
    }

    /// Applies `--ros-args`: `__node`/`__ns` first (the node's name decides which params-file
    /// entries apply), then the params files and `-p` in order, then the topic remaps.
    pub fn with_ros_args(
        &self,
        ros: &super::args::RosArgs,
    ) -> Result<NodeSettings, super::node::NodeError> {
        let mut named = self.clone();
        if let Some(n) = &ros.node_name {
            named.node.name = n.clone();
        }
        if let Some(ns) = &ros.namespace {
            named.node.namespace = ns.clone();
        }
        named.validate()?;
        let fqn = named.fully_qualified_name();
        let mut out = named.with_overrides(&ros.overrides_for(&fqn)?)?;
        out.remaps = ros.remaps_for(&out.node.name).cloned().collect();
        Ok(out)
    }

    /// The node's fully qualified name, e.g. `/faultmargin/faultmargin`.
    pub fn fully_qualified_name(&self) -> String {
        format!(
            "{}/{}",
            self.node.namespace.trim_end_matches('/'),
            self.node.name
        )
    }

    /// The audit file, if one is configured.
    pub fn audit_path(&self) -> Option<PathBuf> {
        (!self.audit.file.trim().is_empty()).then(|| PathBuf::from(self.audit.file.trim()))
    }

    /// Where the audit log goes: `audit.file` when set, else the folder `audit.dir`; None
    /// only when the log was turned off.
    pub fn audit_target(&self) -> Option<crate::audit::folder::AuditTarget> {
        use crate::audit::folder::AuditTarget;
        if !self.audit.enabled {
            return None;
        }
        Some(match self.audit_path() {
            Some(path) => AuditTarget::from_path(&path),
            None => AuditTarget::Folder(PathBuf::from(self.audit.dir.trim())),
        })
    }

    /// The audit log's rotation limits.
    pub fn audit_rotation(&self) -> crate::audit::folder::Rotation {
        crate::audit::folder::Rotation {
            rotate_bytes: self.audit.rotate_bytes,
            rotate_s: self.audit.rotate_s,
        }
    }

    /// Checks every range; the error names the field.
    pub fn validate(&self) -> Result<(), SettingsError> {
        fn positive(field: &'static str, v: f64) -> Result<(), SettingsError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SettingsError::Invalid {
                    field,
                    value: v.to_string(),
                    rule: "a finite number > 0",
                })
            }
        }
        fn non_negative(field: &'static str, v: f64) -> Result<(), SettingsError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(SettingsError::Invalid {
                    field,
                    value: v.to_string(),
                    rule: "a finite number >= 0",
                })
            }
        }
        fn name(field: &'static str, v: &str) -> Result<(), SettingsError> {
            let body = v.strip_prefix('/').unwrap_or(v);
            let ok = !body.is_empty()
                && body
                    .split('/')
                    .all(|seg| !seg.is_empty() && valid_segment(seg));
            if ok {
                Ok(())
            } else {
                Err(SettingsError::Invalid {
                    field,
                    value: format!("{v:?}"),
                    rule: "a ROS name: segments of letters, digits and _ separated by /, \
                           each starting with a letter or _",
                })
            }
        }
        if !valid_segment(&self.node.name) {
            return Err(SettingsError::Invalid {
                field: "node.name",
                value: format!("{:?}", self.node.name),
                rule: "a ROS node name: letters, digits and _, starting with a letter or _",
            });
        }
        if self.node.namespace != "/" {
            name("node.namespace", &self.node.namespace)?;
            if !self.node.namespace.starts_with('/') {
                return Err(SettingsError::Invalid {
                    field: "node.namespace",
                    value: format!("{:?}", self.node.namespace),
                    rule: "absolute (start with /)",
                });
            }
        }
        name("topics.boundary_pressure", &self.topics.boundary_pressure)?;
        name("topics.schedule", &self.topics.schedule)?;
        name("topics.forecast", &self.topics.forecast)?;
        name("topics.diagnostics", &self.topics.diagnostics)?;
        for (field, qos) in [
            ("qos.boundary_pressure.depth", &self.qos.boundary_pressure),
            ("qos.schedule.depth", &self.qos.schedule),
            ("qos.forecast.depth", &self.qos.forecast),
            ("qos.diagnostics.depth", &self.qos.diagnostics),
        ] {
            if qos.depth == 0 || qos.depth > 1_000_000 {
                return Err(SettingsError::Invalid {
                    field,
                    value: qos.depth.to_string(),
                    rule: "between 1 and 1000000",
                });
            }
        }
        positive("timing.staleness_s", self.timing.staleness_s)?;
        positive(
            "timing.diagnostics_period_s",
            self.timing.diagnostics_period_s,
        )?;
        non_negative(
            "timing.warn_min_interval_s",
            self.timing.warn_min_interval_s,
        )?;
        non_negative("advisor.decision_period_s", self.advisor.decision_period_s)?;
        positive(
            "advisor.max_jump_rate_pa_s",
            self.advisor.max_jump_rate_pa_s,
        )?;
        positive("advisor.horizon_s", self.advisor.horizon_s)?;
        positive("advisor.tolerance_pa", self.advisor.tolerance_pa)?;
        positive("advisor.max_gap_s", self.advisor.max_gap_s)?;
        non_negative("audit.rotate_s", self.audit.rotate_s)?;
        positive("audit.flush_s", self.audit.flush_s)?;
        if self.audit.enabled
            && self.audit.file.trim().is_empty()
            && self.audit.dir.trim().is_empty()
        {
            return Err(SettingsError::Invalid {
                field: "audit.dir",
                value: String::new(),
                rule: "a folder (the node keeps an audit log unless run with --no-audit)",
            });
        }
        positive(
            "timing.forecast_deadline_s",
            self.timing.forecast_deadline_s,
        )?;
        let window = self.timing.max_stamp_offset_s;
        if window.is_nan() || window <= 0.0 {
            return Err(SettingsError::Invalid {
                field: "timing.max_stamp_offset_s",
                value: window.to_string(),
                rule: "a number of seconds > 0 (inf: no check)",
            });
        }
        Ok(())
    }

    /// The fully qualified name of a topic: absolute as given, else under the namespace (`~/`
    /// under the node), then the first remap rule whose expanded `from` is that name, as ROS
    /// resolves names.
    pub fn resolve_topic(&self, topic: &str) -> String {
        let expand = |n: &str| super::args::expand_name(n, &self.node.namespace, &self.node.name);
        let full = expand(topic);
        self.remaps
            .iter()
            .find(|r| expand(&r.from) == full)
            .map_or(full, |r| expand(&r.to))
    }
}

fn valid_segment(seg: &str) -> bool {
    let mut chars = seg.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn apply_override(root: &mut toml::Table, ov: &Override) -> Result<(), SettingsError> {
    // Settings have integer fields, so an integer stays one where nothing is stored.
    ov.apply_to(root, false)
        .map_err(|segment| SettingsError::OverrideThroughValue {
            key: ov.key.clone(),
            segment,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(s: &str) -> Override {
        s.parse().expect("override syntax")
    }

    #[test]
    fn built_in_settings_are_valid_and_documented_defaults() {
        let s = NodeSettings::default();
        assert_eq!(
            s.resolve_topic(&s.topics.boundary_pressure),
            "/faultmargin/boundary_pressure"
        );
        assert_eq!(s.resolve_topic(&s.topics.schedule), "/faultmargin/schedule");
        assert_eq!(s.resolve_topic(&s.topics.forecast), "/faultmargin/forecast");
        assert_eq!(s.resolve_topic(&s.topics.diagnostics), "/diagnostics");
        assert_eq!(
            s.qos.boundary_pressure.reliability,
            ReliabilityKind::BestEffort
        );
        assert_eq!(s.qos.schedule.durability, DurabilityKind::TransientLocal);
        assert_eq!(s.qos.forecast.reliability, ReliabilityKind::Reliable);
        assert_eq!(s.audit_path(), None);
    }

    #[test]
    fn overrides_apply_and_integers_become_floats() {
        let s = NodeSettings::from_toml_str(
            DEFAULT_NODE_TOML,
            "test",
            &[
                set("timing.staleness_s=3"),
                set("advisor.decision_period_s=0.25"),
                set("audit.file=/tmp/x.mcap"),
            ],
        )
        .unwrap();
        assert_eq!(s.timing.staleness_s, 3.0);
        assert_eq!(s.advisor.decision_period_s, 0.25);
        assert_eq!(s.audit_path(), Some(PathBuf::from("/tmp/x.mcap")));
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_field() {
        let e = NodeSettings::from_toml_str(DEFAULT_NODE_TOML, "test", &[set("timing.stale=1.0")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("stale"), "{e}");
        let e = NodeSettings::from_toml_str(
            DEFAULT_NODE_TOML,
            "test",
            &[set("timing.staleness_s=-1.0")],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("timing.staleness_s"), "{e}");
        let e = NodeSettings::from_toml_str(
            DEFAULT_NODE_TOML,
            "test",
            &[set("qos.boundary_pressure.depth=0")],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("qos.boundary_pressure.depth"), "{e}");
        let e = NodeSettings::from_toml_str(
            DEFAULT_NODE_TOML,
            "test",
            &[set("topics.schedule=bad name")],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("topics.schedule"), "{e}");
        let e =
            NodeSettings::from_toml_str(DEFAULT_NODE_TOML, "test", &[set("advisor.horizon_s=nan")])
                .unwrap_err()
                .to_string();
        assert!(e.contains("advisor.horizon_s"), "{e}");
    }
}
