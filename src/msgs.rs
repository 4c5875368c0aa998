//! The wire types: Rust mirrors of the ROS 2 messages faultmargin reads and writes, in `.msg`
//! field order (CDR is positional), and their CDR encoding with the 4-byte encapsulation header
//! that rosbag2/MCAP payloads carry.
//!
//! `faultmargin_msgs/*` mirror `msgs/faultmargin_msgs/msg/*.msg`; the others mirror the standard
//! ROS 2 interfaces (`builtin_interfaces/Time`, `std_msgs/Header`, `sensor_msgs/FluidPressure`,
//! `diagnostic_msgs/*`). [`MSG_DEFINITIONS`] holds the `.msg` texts, and a test checks every
//! struct's fields against them, so the two cannot drift.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use thiserror::Error;

/// A message that could not be encoded or decoded.
#[derive(Debug, Error)]
pub enum MsgError {
    #[error("{type_name}: payload of {len} bytes is shorter than the 4-byte CDR header")]
    TooShort { type_name: &'static str, len: usize },
    #[error(
        "{type_name}: unsupported CDR encapsulation {header:02x?} (expected little-endian CDR 00 01 00 00)"
    )]
    Encapsulation {
        type_name: &'static str,
        header: [u8; 4],
    },
    #[error("{type_name}: cannot decode CDR: {message}")]
    Decode {
        type_name: &'static str,
        message: String,
    },
    #[error("{type_name}: cannot encode CDR: {message}")]
    Encode {
        type_name: &'static str,
        message: String,
    },
}

impl MsgError {
    /// A message that cannot be encoded or decoded is a failure at run time.
    pub fn is_input_error(&self) -> bool {
        false
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Seconds since the epoch of the stamp's clock.
    pub fn as_secs_f64(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }

    /// The stamp nearest to `seconds`; `None` if it is not finite or outside the i32 range.
    pub fn from_secs_f64(seconds: f64) -> Option<Time> {
        if !seconds.is_finite() {
            return None;
        }
        let whole = seconds.floor();
        if whole < i32::MIN as f64 || whole > i32::MAX as f64 {
            return None;
        }
        let mut sec = whole as i32;
        let mut nanosec = ((seconds - whole) * 1e9).round() as u64;
        if nanosec >= 1_000_000_000 {
            sec = sec.checked_add(1)?;
            nanosec -= 1_000_000_000;
        }
        Some(Time {
            sec,
            nanosec: nanosec as u32,
        })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/FluidPressure`: ABSOLUTE pressure in Pa (0 variance = unknown).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FluidPressure {
    pub header: Header,
    pub fluid_pressure: f64,
    pub variance: f64,
}

/// `faultmargin_msgs/msg/PressureSchedule`: a proposed stepwise boundary-pressure schedule.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PressureSchedule {
    pub header: Header,
    pub start_time: Time,
    pub action: String,
    pub step_times_s: Vec<f64>,
    pub step_pressures_pa: Vec<f64>,
    pub equivalent_rate_pa_s: f64,
    pub max_pressure_pa: f64,
    pub max_rate_pa_s: f64,
    pub min_margin_pa: f64,
}

/// `faultmargin_msgs/msg/FailureForecast`: the margin now, over the horizon and after shut-in.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FailureForecast {
    pub header: Header,
    pub margin_pa: f64,
    pub min_margin_pa: f64,
    pub horizon_s: f64,
    pub fails_within_horizon: bool,
    pub t_fail_s: f64,
    pub p_fail_pa: f64,
    pub shut_in_fails: bool,
    pub shut_in_t_fail_s: f64,
    pub shut_in_min_margin_pa: f64,
    pub fraction_above_threshold: f64,
    pub threshold_pa: f64,
    pub model: String,
    pub error_bound_pa: f64,
    pub compute_time_s: f64,
}

/// `faultmargin_msgs/msg/Decision`: one audited decision, chained to the previous by SHA-256.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub header: Header,
    pub sequence: u64,
    pub action: String,
    pub schedule: PressureSchedule,
    pub forecast: FailureForecast,
    pub inputs_sha256: [u8; 32],
    pub previous_sha256: [u8; 32],
    pub reason: String,
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`; `level` is one of the `LEVEL_*` constants.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    pub const LEVEL_OK: u8 = 0;
    pub const LEVEL_WARN: u8 = 1;
    pub const LEVEL_ERROR: u8 = 2;
    pub const LEVEL_STALE: u8 = 3;
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

/// The values of `action` in `PressureSchedule` and `Decision` (the `ACTION_*` constants of
/// their `.msg` files).
pub mod action {
    pub const RAISE: &str = "raise";
    pub const HOLD: &str = "hold";
    pub const REDUCE: &str = "reduce";
    pub const STOP: &str = "stop";
    /// Every value, in the order the `.msg` files list them.
    pub const ALL: [&str; 4] = [RAISE, HOLD, REDUCE, STOP];
}

/// A ROS 2 message type: its `pkg/msg/Type` name and its rosbag2 (`ros2msg`) schema text.
pub trait RosMessage: Serialize + for<'de> Deserialize<'de> {
    /// `pkg/msg/Type`, as rosbag2 and MCAP name it.
    const TYPE_NAME: &'static str;

    /// The `ros2msg` schema: the type's `.msg` text, then each dependency after a line of 80 `=`
    /// and a `MSG: pkg/Type` line (rosbag2's convention).
    fn schema_text() -> String {
        schema_text_for(Self::TYPE_NAME)
    }
}

macro_rules! ros_message {
    ($t:ty, $name:expr) => {
        impl RosMessage for $t {
            const TYPE_NAME: &'static str = $name;
        }
    };
}
ros_message!(FluidPressure, "sensor_msgs/msg/FluidPressure");
ros_message!(PressureSchedule, "faultmargin_msgs/msg/PressureSchedule");
ros_message!(FailureForecast, "faultmargin_msgs/msg/FailureForecast");
ros_message!(Decision, "faultmargin_msgs/msg/Decision");
ros_message!(DiagnosticArray, "diagnostic_msgs/msg/DiagnosticArray");

/// `.msg` texts: ours from `msgs/`, the standard ones as ROS 2 Humble/Jazzy ship them (comments
/// dropped; rosbag2 readers only need the fields).
pub const MSG_DEFINITIONS: &[(&str, &str)] = &[
    (
        "faultmargin_msgs/msg/PressureSchedule",
        include_str!("../msgs/faultmargin_msgs/msg/PressureSchedule.msg"),
    ),
    (
        "faultmargin_msgs/msg/FailureForecast",
        include_str!("../msgs/faultmargin_msgs/msg/FailureForecast.msg"),
    ),
    (
        "faultmargin_msgs/msg/Decision",
        include_str!("../msgs/faultmargin_msgs/msg/Decision.msg"),
    ),
    ("builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n"),
    (
        "std_msgs/msg/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    ),
    (
        "sensor_msgs/msg/FluidPressure",
        "std_msgs/Header header\nfloat64 fluid_pressure\nfloat64 variance\n",
    ),
    ("diagnostic_msgs/msg/KeyValue", "string key\nstring value\n"),
    (
        "diagnostic_msgs/msg/DiagnosticStatus",
        "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\n\
         string message\nstring hardware_id\nKeyValue[] values\n",
    ),
    (
        "diagnostic_msgs/msg/DiagnosticArray",
        "std_msgs/Header header\nDiagnosticStatus[] status\n",
    ),
];

/// The `.msg` text of `pkg/msg/Type`, if known.
pub fn msg_definition(type_name: &str) -> Option<&'static str> {
    MSG_DEFINITIONS
        .iter()
        .find(|(name, _)| *name == type_name)
        .map(|(_, text)| *text)
}

/// One field of a `.msg` text: (type as written, name). Constants and comments are skipped.
pub fn msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(|line| line.split('#').next().unwrap_or("").trim())
        .filter(|line| !line.is_empty())
        .filter_map(|line| {
            let mut parts = line.split_whitespace();
            let field_type = parts.next()?;
            let name = parts.next()?;
            if name.contains('=') {
                return None;
            }
            Some((field_type.to_string(), name.to_string()))
        })
        .collect()
}

/// The full `pkg/msg/Type` a field type refers to, or `None` for a primitive.
fn resolve_type(field_type: &str, owner: &str) -> Option<String> {
    let base = field_type.split('[').next().unwrap_or(field_type);
    const PRIMITIVES: &[&str] = &[
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
        "uint32", "int64", "uint64", "string", "wstring",
    ];
    if PRIMITIVES.contains(&base) {
        return None;
    }
    match base.split_once('/') {
        Some((pkg, name)) => Some(format!("{pkg}/msg/{name}")),
        None => {
            let pkg = owner.split('/').next().unwrap_or(owner);
            Some(format!("{pkg}/msg/{base}"))
        }
    }
}

fn schema_text_for(type_name: &str) -> String {
    let mut text = msg_definition(type_name).unwrap_or_default().to_string();
    let mut seen: Vec<String> = vec![type_name.to_string()];
    let mut queue: Vec<String> = vec![type_name.to_string()];
    while let Some(owner) = queue.pop() {
        for (field_type, _) in msg_fields(msg_definition(&owner).unwrap_or_default()) {
            if let Some(dep) = resolve_type(&field_type, &owner)
                && !seen.contains(&dep)
            {
                seen.push(dep.clone());
                queue.insert(0, dep);
            }
        }
    }
    for dep in seen.iter().skip(1) {
        text.push_str(&"=".repeat(80));
        text.push('\n');
        text.push_str("MSG: ");
        text.push_str(&dep.replace("/msg/", "/"));
        text.push('\n');
        text.push_str(msg_definition(dep).unwrap_or_default());
    }
    text
}

/// Little-endian CDR encapsulation header, as rosbag2 writes it.
pub const CDR_LE_HEADER: [u8; 4] = [0, 1, 0, 0];

/// The message as rosbag2/MCAP payload bytes: encapsulation header, then little-endian CDR.
pub fn to_cdr<T: RosMessage>(message: &T) -> Result<Vec<u8>, MsgError> {
    let body = cdr_encoding::to_vec::<T, byteorder::LittleEndian>(message).map_err(|e| {
        MsgError::Encode {
            type_name: T::TYPE_NAME,
            message: e.to_string(),
        }
    })?;
    let mut bytes = Vec::with_capacity(body.len() + 4);
    bytes.extend_from_slice(&CDR_LE_HEADER);
    bytes.extend_from_slice(&body);
    Ok(bytes)
}

/// Decodes rosbag2/MCAP payload bytes (encapsulation header + little-endian CDR).
pub fn from_cdr<T: RosMessage>(bytes: &[u8]) -> Result<T, MsgError> {
    if bytes.len() < 4 {
        return Err(MsgError::TooShort {
            type_name: T::TYPE_NAME,
            len: bytes.len(),
        });
    }
    let header = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if header != CDR_LE_HEADER {
        return Err(MsgError::Encapsulation {
            type_name: T::TYPE_NAME,
            header,
        });
    }
    cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(&bytes[4..])
        .map(|(value, _)| value)
        .map_err(|e| MsgError::Decode {
            type_name: T::TYPE_NAME,
            message: e.to_string(),
        })
}

/// SHA-256 of a decision's payload bytes: what the next decision's `previous_sha256` holds.
pub fn decision_digest(decision: &Decision) -> Result<[u8; 32], MsgError> {
    Ok(sha256(&to_cdr(decision)?))
}

/// SHA-256 of bytes.
pub fn sha256(bytes: &[u8]) -> [u8; 32] {
    Sha256::digest(bytes).into()
}

#[cfg(test)]
mod action_tests {
    use super::*;

    #[test]
    fn msg_files_declare_the_action_constants() {
        for t in [
            "faultmargin_msgs/msg/PressureSchedule",
            "faultmargin_msgs/msg/Decision",
        ] {
            let text = msg_definition(t).unwrap();
            for v in action::ALL {
                let line = format!("string ACTION_{}=\"{v}\"", v.to_uppercase());
                assert!(text.contains(&line), "{t}: {line}");
            }
            assert!(
                msg_fields(text)
                    .iter()
                    .all(|(_, n)| !n.starts_with("ACTION_"))
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The serde field names of a message, in order, via serde_json (which keeps struct order).
    fn struct_fields<T: Serialize + Default>() -> Vec<String> {
        match serde_json::to_value(T::default()) {
            Ok(serde_json::Value::Object(map)) => map.keys().cloned().collect(),
            _ => Vec::new(),
        }
    }

    fn msg_names(type_name: &str) -> Vec<String> {
        msg_fields(msg_definition(type_name).unwrap_or_default())
            .into_iter()
            .map(|(_, name)| name)
            .collect()
    }

    #[test]
    fn rust_types_match_msg_files_field_for_field() {
        let cases: Vec<(&str, Vec<String>)> = vec![
            (
                "faultmargin_msgs/msg/PressureSchedule",
                struct_fields::<PressureSchedule>(),
            ),
            (
                "faultmargin_msgs/msg/FailureForecast",
                struct_fields::<FailureForecast>(),
            ),
            ("faultmargin_msgs/msg/Decision", struct_fields::<Decision>()),
            (
                "sensor_msgs/msg/FluidPressure",
                struct_fields::<FluidPressure>(),
            ),
            ("std_msgs/msg/Header", struct_fields::<Header>()),
            ("builtin_interfaces/msg/Time", struct_fields::<Time>()),
            (
                "diagnostic_msgs/msg/DiagnosticStatus",
                struct_fields::<DiagnosticStatus>(),
            ),
            (
                "diagnostic_msgs/msg/DiagnosticArray",
                struct_fields::<DiagnosticArray>(),
            ),
            ("diagnostic_msgs/msg/KeyValue", struct_fields::<KeyValue>()),
        ];
        for (type_name, rust_fields) in cases {
            assert_eq!(
                rust_fields,
                msg_names(type_name),
                "{type_name} drifted from its .msg"
            );
        }
    }

    /// The JSON kind a `.msg` field type must serialise to, and for a fixed array its length.
    fn kind_of(field_type: &str) -> (&'static str, Option<usize>) {
        if let Some((_, rest)) = field_type.split_once('[') {
            return ("array", rest.trim_end_matches(']').parse().ok());
        }
        match field_type {
            "bool" => ("bool", None),
            "string" | "wstring" => ("string", None),
            "float32" | "float64" | "byte" | "char" | "int8" | "uint8" | "int16" | "uint16"
            | "int32" | "uint32" | "int64" | "uint64" => ("number", None),
            _ => ("object", None),
        }
    }

    /// The fields' types, checked cheaply: every field serialises to the JSON kind its `.msg`
    /// type implies (number, bool, string, array of the fixed length, nested message). Integer
    /// widths and signedness are checked end to end by the interop test, where an independent
    /// decoder reads our CDR with the `.msg` schema.
    fn kinds_match<T: Serialize + Default>(type_name: &str) {
        let value = serde_json::to_value(T::default()).unwrap();
        let fields = msg_fields(msg_definition(type_name).unwrap_or_default());
        for (field_type, name) in fields {
            let v = &value[name.as_str()];
            let got = match v {
                serde_json::Value::Bool(_) => "bool",
                serde_json::Value::Number(_) => "number",
                serde_json::Value::String(_) => "string",
                serde_json::Value::Array(_) => "array",
                serde_json::Value::Object(_) => "object",
                serde_json::Value::Null => "null",
            };
            let (want, len) = kind_of(&field_type);
            assert_eq!(
                got, want,
                "{type_name}.{name}: `{field_type}` but Rust gives {v}"
            );
            if let (Some(n), serde_json::Value::Array(items)) = (len, v) {
                assert_eq!(items.len(), n, "{type_name}.{name}: `{field_type}`");
            }
        }
    }

    #[test]
    fn rust_types_match_msg_files_in_kind() {
        kinds_match::<PressureSchedule>("faultmargin_msgs/msg/PressureSchedule");
        kinds_match::<FailureForecast>("faultmargin_msgs/msg/FailureForecast");
        kinds_match::<Decision>("faultmargin_msgs/msg/Decision");
        kinds_match::<FluidPressure>("sensor_msgs/msg/FluidPressure");
        kinds_match::<Header>("std_msgs/msg/Header");
        kinds_match::<Time>("builtin_interfaces/msg/Time");
        kinds_match::<DiagnosticStatus>("diagnostic_msgs/msg/DiagnosticStatus");
        kinds_match::<DiagnosticArray>("diagnostic_msgs/msg/DiagnosticArray");
        kinds_match::<KeyValue>("diagnostic_msgs/msg/KeyValue");
    }

    #[test]
    fn schema_text_lists_every_dependency_once() {
        let text = Decision::schema_text();
        for dep in [
            "MSG: faultmargin_msgs/PressureSchedule",
            "MSG: faultmargin_msgs/FailureForecast",
            "MSG: std_msgs/Header",
            "MSG: builtin_interfaces/Time",
        ] {
            assert_eq!(text.matches(dep).count(), 1, "{dep} in\n{text}");
        }
    }

    #[test]
    fn cdr_round_trip_and_header() {
        let decision = Decision {
            sequence: 7,
            action: "hold".into(),
            reason: "test".into(),
            previous_sha256: [3; 32],
            schedule: PressureSchedule {
                step_times_s: vec![0.0, 1.5],
                step_pressures_pa: vec![2.0e4, 2.1e4],
                ..Default::default()
            },
            forecast: FailureForecast {
                t_fail_s: f64::NAN,
                ..Default::default()
            },
            ..Default::default()
        };
        let bytes = to_cdr(&decision).unwrap();
        assert_eq!(&bytes[..4], &CDR_LE_HEADER);
        let back: Decision = from_cdr(&bytes).unwrap();
        assert_eq!(back.schedule, decision.schedule);
        assert!(back.forecast.t_fail_s.is_nan());
        assert_eq!(back.previous_sha256, [3; 32]);
        assert!(from_cdr::<Decision>(&bytes[..2]).is_err());
        let mut big_endian = bytes.clone();
        big_endian[1] = 0;
        assert!(matches!(
            from_cdr::<Decision>(&big_endian),
            Err(MsgError::Encapsulation { .. })
        ));
    }

    #[test]
    fn time_from_seconds() {
        assert_eq!(
            Time::from_secs_f64(1.25),
            Some(Time {
                sec: 1,
                nanosec: 250_000_000
            })
        );
        assert_eq!(Time::from_secs_f64(f64::NAN), None);
        assert_eq!(Time::from_secs_f64(1e12), None);
    }
}
