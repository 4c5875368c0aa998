//! `faultmargin audit show`: a readable summary of an audit log — the run, the scene, messages per
//! topic, and a table of decisions with units — or the same as JSON. It reads a damaged file as
//! far as it is intact (and says where it stops), so it also serves to look at a crashed log.
//! Times are ISO 8601 UTC or seconds since the run's first logged message; margins keep one
//! sign convention (P_c − min P: negative is beyond failure); every pressure names its kind
//! (absolute, or excess over the reference pressure it states).

use super::reader::{Ending, Mode, read_file};
use super::{
    AuditError, META_REFERENCE_PRESSURE, METADATA_END, METADATA_RUN, PRESSURE_KINDS,
    SCENE_ATTACHMENT, TOPIC_DECISION, hex, ns_as_secs, scene_reference_pressure_pa,
};
use crate::msgs::{Decision, from_cdr, sha256};
use crate::units::{epoch_stamps_as_iso, iso8601_utc};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One decision of the log. Its stamp is written ISO 8601 UTC and as seconds since the run's
/// first logged message, never as raw epoch seconds.
#[derive(Debug, Clone, Serialize)]
pub struct DecisionRow {
    pub sequence: u64,
    pub stamp_utc: String,
    pub since_start_s: f64,
    pub action: String,
    /// The margins and bound of the decision's forecast (Pa); None where it had none (a hold
    /// before any pressure was measured records them as NaN).
    pub margin_pa: Option<f64>,
    pub min_margin_pa: Option<f64>,
    /// P_c, excess over the log's reference pressure (Pa).
    pub threshold_excess_pa: f64,
    pub fails_within_horizon: bool,
    pub model: String,
    pub error_bound_pa: Option<f64>,
    /// Why, as the advisor wrote it, wall-clock stamps in it written ISO 8601 UTC.
    pub reason: String,
    pub sha256: String,
}

/// The kind of the log's pressures: the inputs absolute, forecasts and schedules excess over
/// the reference pressure.
#[derive(Debug, Clone, Serialize)]
pub struct PressureKinds {
    /// The reference pressure excess pressures are measured from (Pa); None where neither the
    /// run metadata nor the attached scene states it.
    pub reference_pressure_pa: Option<f64>,
    /// Where the reference came from: `run metadata` or `attached scene`.
    pub reference_from: Option<String>,
    pub input: String,
    pub forecast: String,
    pub schedule: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct LogSummary {
    pub path: String,
    pub profile: String,
    pub library: String,
    pub run: BTreeMap<String, String>,
    pub pressures: PressureKinds,
    pub end: Option<BTreeMap<String, String>>,
    pub attachments: Vec<String>,
    pub messages_per_topic: BTreeMap<String, u64>,
    /// The first and last logged message (ISO 8601 UTC), and the span between them (s).
    pub first_log_time_utc: Option<String>,
    pub last_log_time_utc: Option<String>,
    pub log_span_s: Option<f64>,
    pub chunks: usize,
    /// Where reading stopped, for a damaged file.
    pub damaged: Option<String>,
    pub decisions: Vec<DecisionRow>,
}

pub fn summarize(path: &Path) -> Result<LogSummary, AuditError> {
    let c = read_file(path, Mode::Salvage)?;
    let mut per_topic: BTreeMap<String, u64> = c
        .channels
        .values()
        .map(|ch| (ch.topic.clone(), 0))
        .collect();
    let mut decisions = Vec::new();
    let first_ns = c.messages.iter().map(|m| m.log_time).min();
    let last_ns = c.messages.iter().map(|m| m.log_time).max();
    // The run starts at its first logged message or its first stamp, whichever is earlier (a
    // decision is stamped with its sample's time, logged a moment later).
    let mut start_s = first_ns.map_or(f64::INFINITY, secs);
    for m in &c.messages {
        if c.channels[&m.channel_id].topic == TOPIC_DECISION
            && let Ok(d) = from_cdr::<Decision>(&m.data)
        {
            start_s = start_s.min(d.header.stamp.as_secs_f64());
        }
    }
    for m in &c.messages {
        let topic = &c.channels[&m.channel_id].topic;
        *per_topic.entry(topic.clone()).or_insert(0) += 1;
        if topic == TOPIC_DECISION {
            let d: Decision = from_cdr(&m.data).map_err(|e| AuditError::Corrupt {
                path: path.display().to_string(),
                record: format!("decision at log time {} s", ns_as_secs(m.log_time)),
                message: e.to_string(),
            })?;
            decisions.push(DecisionRow {
                sequence: d.sequence,
                stamp_utc: iso8601_utc(d.header.stamp.as_secs_f64()),
                since_start_s: d.header.stamp.as_secs_f64() - start_s,
                action: d.action,
                margin_pa: finite(d.forecast.margin_pa),
                min_margin_pa: finite(d.forecast.min_margin_pa),
                threshold_excess_pa: d.forecast.threshold_pa,
                fails_within_horizon: d.forecast.fails_within_horizon,
                model: d.forecast.model,
                error_bound_pa: finite(d.forecast.error_bound_pa),
                reason: epoch_stamps_as_iso(&d.reason),
                sha256: hex(&sha256(&m.data)),
            });
        }
    }
    let find = |name: &str| {
        c.metadata
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.metadata.clone())
    };
    let run = find(METADATA_RUN).unwrap_or_default();
    let attached_scene = c
        .attachments
        .iter()
        .find(|a| a.name == SCENE_ATTACHMENT)
        .and_then(|a| std::str::from_utf8(&a.data).ok());
    let pressures = pressure_kinds(&run, attached_scene);
    Ok(LogSummary {
        path: path.display().to_string(),
        profile: c.profile.clone(),
        library: c.library.clone(),
        run,
        pressures,
        end: find(METADATA_END),
        attachments: c
            .attachments
            .iter()
            .map(|a| format!("{} ({}, {} bytes)", a.name, a.media_type, a.data.len()))
            .collect(),
        messages_per_topic: per_topic,
        first_log_time_utc: first_ns.map(|t| iso8601_utc(secs(t))),
        last_log_time_utc: last_ns.map(|t| iso8601_utc(secs(t))),
        log_span_s: first_ns.zip(last_ns).map(|(a, b)| secs(b - a)),
        chunks: c.chunks,
        damaged: match c.ending {
            Ending::Complete => None,
            Ending::Damaged { offset, reason } => Some(format!("at byte {offset}: {reason}")),
        },
        decisions,
    })
}

/// The kinds as the run metadata names them; a log written before it named them holds the
/// kinds its message definitions fix (inputs absolute, the rest excess), over the attached
/// scene's reference.
fn pressure_kinds(run: &BTreeMap<String, String>, scene_toml: Option<&str>) -> PressureKinds {
    let stated = run
        .get(META_REFERENCE_PRESSURE)
        .and_then(|v| v.parse::<f64>().ok());
    let (reference_pressure_pa, reference_from) = match stated {
        Some(p) => (Some(p), Some("run metadata")),
        None => match scene_toml.and_then(scene_reference_pressure_pa) {
            Some(p) => (Some(p), Some("attached scene")),
            None => (None, None),
        },
    };
    let kind = |k: usize| {
        let (key, default) = PRESSURE_KINDS[k];
        run.get(key).cloned().unwrap_or_else(|| default.to_string())
    };
    PressureKinds {
        reference_pressure_pa,
        reference_from: reference_from.map(str::to_string),
        input: kind(0),
        forecast: kind(1),
        schedule: kind(2),
    }
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// A cell for an optional figure: one decimal, or an en dash.
fn cell(x: Option<f64>) -> String {
    x.map_or_else(|| "–".to_string(), |v| format!("{v:.1}"))
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The text form of a summary.
pub fn render(s: &LogSummary) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let get = |k: &str| s.run.get(k).map(String::as_str).unwrap_or("?");
    let _ = writeln!(out, "audit log {}", s.path);
    let _ = writeln!(
        out,
        "  run {} by faultmargin {} (log format {}, fsync {})",
        get("run_id"),
        get("program_version"),
        get("log_format_version"),
        get("fsync_policy").replace('_', " ")
    );
    let _ = writeln!(
        out,
        "  scene {} (SHA-256 {})",
        get("scene_name"),
        get("scene_sha256")
    );
    let p = &s.pressures;
    let reference = match (p.reference_pressure_pa, &p.reference_from) {
        (Some(r), Some(from)) => format!("the reference {r} Pa (from the {from})"),
        _ => "a reference pressure the log does not state".to_string(),
    };
    let derived = if p.forecast == p.schedule {
        format!("forecasts and schedules {}", p.forecast)
    } else {
        format!("forecasts {}, schedules {}", p.forecast, p.schedule)
    };
    let _ = writeln!(
        out,
        "  pressures: inputs {}; {derived} over {reference}; margins are differences",
        p.input
    );
    let _ = writeln!(out, "  profile {}, written by {}", s.profile, s.library);
    for a in &s.attachments {
        let _ = writeln!(out, "  attachment {a}");
    }
    if let (Some(a), Some(b), Some(span)) =
        (&s.first_log_time_utc, &s.last_log_time_utc, s.log_span_s)
    {
        let _ = writeln!(out, "  logged {a} – {b} ({span:.3} s), {} chunks", s.chunks);
    }
    let _ = writeln!(out, "  messages per topic:");
    for (topic, n) in &s.messages_per_topic {
        let _ = writeln!(out, "    {n:>8}  {topic}");
    }
    match &s.end {
        Some(end) => {
            let _ = writeln!(
                out,
                "  closed by the writer: {} decisions, {} inputs",
                end.get("decisions").map(String::as_str).unwrap_or("?"),
                end.get("inputs").map(String::as_str).unwrap_or("?")
            );
        }
        None => {
            let _ = writeln!(
                out,
                "  no end record: the writer did not finish (crash, or recovered file)"
            );
        }
    }
    if let Some(d) = &s.damaged {
        let _ = writeln!(out, "  DAMAGED, read up to {d}");
    }
    let _ = writeln!(out, "decisions ({}):", s.decisions.len());
    let _ = writeln!(
        out,
        "  {:>5} {:>17} {:>8} {:>14} {:>14} {:>15} {:>5} {:>12}  reason",
        "seq",
        "t since start (s)",
        "action",
        "margin (Pa)",
        "smallest (Pa)",
        "P_c excess (Pa)",
        "fails",
        "model"
    );
    for d in &s.decisions {
        let _ = writeln!(
            out,
            "  {:>5} {:>17.3} {:>8} {:>14} {:>14} {:>15.1} {:>5} {:>12}  {}",
            d.sequence,
            d.since_start_s,
            d.action,
            cell(d.margin_pa),
            cell(d.min_margin_pa),
            d.threshold_excess_pa,
            if d.fails_within_horizon { "yes" } else { "no" },
            d.model,
            d.reason
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kinds_come_from_the_run_metadata_else_from_the_messages_and_the_attached_scene() {
        let stated = BTreeMap::from([
            (META_REFERENCE_PRESSURE.to_string(), "90000".to_string()),
            ("input_pressure_kind".to_string(), "absolute".to_string()),
        ]);
        let k = pressure_kinds(&stated, Some(crate::scene::DEFAULT_SCENE_TOML));
        assert_eq!(k.reference_pressure_pa, Some(90000.0));
        assert_eq!(k.reference_from.as_deref(), Some("run metadata"));
        // A log from before the kinds were recorded: its messages define them, and its
        // attached scene (with the overrides the CLI appends) gives the reference.
        let scene = format!(
            "{}\n# --set fluid.reference_pressure_pa=95000",
            crate::scene::DEFAULT_SCENE_TOML
        );
        let old = pressure_kinds(&BTreeMap::new(), Some(&scene));
        assert_eq!(old.reference_pressure_pa, Some(95000.0));
        assert_eq!(old.reference_from.as_deref(), Some("attached scene"));
        assert_eq!(
            (
                old.input.as_str(),
                old.forecast.as_str(),
                old.schedule.as_str()
            ),
            ("absolute", "excess", "excess")
        );
        let unknown = pressure_kinds(&BTreeMap::new(), Some("not a scene"));
        assert_eq!(unknown.reference_pressure_pa, None);
    }
}
