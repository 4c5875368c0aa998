//! `faultmargin audit show`: a readable summary of an audit log — the run, the scene, messages per
//! topic, and a table of decisions with units — or the same as JSON. It reads a damaged file as
//! far as it is intact (and says where it stops), so it also serves to look at a crashed log.

use super::reader::{Ending, Mode, read_file};
use super::{AuditError, METADATA_END, METADATA_RUN, TOPIC_DECISION, hex, ns_as_secs};
use crate::msgs::{Decision, from_cdr, sha256};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, Clone, Serialize)]
pub struct DecisionRow {
    pub sequence: u64,
    pub stamp_s: f64,
    pub action: String,
    pub margin_pa: f64,
    pub min_margin_pa: f64,
    pub threshold_pa: f64,
    pub fails_within_horizon: bool,
    pub model: String,
    pub error_bound_pa: f64,
    pub reason: String,
    pub sha256: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct LogSummary {
    pub path: String,
    pub profile: String,
    pub library: String,
    pub run: BTreeMap<String, String>,
    pub end: Option<BTreeMap<String, String>>,
    pub attachments: Vec<String>,
    pub messages_per_topic: BTreeMap<String, u64>,
    pub first_log_time_s: Option<f64>,
    pub last_log_time_s: Option<f64>,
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
                stamp_s: d.header.stamp.as_secs_f64(),
                action: d.action,
                margin_pa: d.forecast.margin_pa,
                min_margin_pa: d.forecast.min_margin_pa,
                threshold_pa: d.forecast.threshold_pa,
                fails_within_horizon: d.forecast.fails_within_horizon,
                model: d.forecast.model,
                error_bound_pa: d.forecast.error_bound_pa,
                reason: d.reason,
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
    Ok(LogSummary {
        path: path.display().to_string(),
        profile: c.profile.clone(),
        library: c.library.clone(),
        run: find(METADATA_RUN).unwrap_or_default(),
        end: find(METADATA_END),
        attachments: c
            .attachments
            .iter()
            .map(|a| format!("{} ({}, {} bytes)", a.name, a.media_type, a.data.len()))
            .collect(),
        messages_per_topic: per_topic,
        first_log_time_s: c.messages.iter().map(|m| m.log_time).min().map(secs),
        last_log_time_s: c.messages.iter().map(|m| m.log_time).max().map(secs),
        chunks: c.chunks,
        damaged: match c.ending {
            Ending::Complete => None,
            Ending::Damaged { offset, reason } => Some(format!("at byte {offset}: {reason}")),
        },
        decisions,
    })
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
        get("fsync_policy")
    );
    let _ = writeln!(
        out,
        "  scene {} (SHA-256 {})",
        get("scene_name"),
        get("scene_sha256")
    );
    let _ = writeln!(out, "  profile {}, written by {}", s.profile, s.library);
    for a in &s.attachments {
        let _ = writeln!(out, "  attachment {a}");
    }
    if let (Some(a), Some(b)) = (s.first_log_time_s, s.last_log_time_s) {
        let _ = writeln!(
            out,
            "  log times {a:.3} – {b:.3} s ({:.3} s), {} chunks",
            b - a,
            s.chunks
        );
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
        "  {:>5} {:>16} {:>8} {:>14} {:>14} {:>14} {:>5} {:>12}  reason",
        "seq", "stamp (s)", "action", "margin (Pa)", "min marg (Pa)", "P_c (Pa)", "fails", "model"
    );
    for d in &s.decisions {
        let _ = writeln!(
            out,
            "  {:>5} {:>16.3} {:>8} {:>14.1} {:>14.1} {:>14.1} {:>5} {:>12}  {}",
            d.sequence,
            d.stamp_s,
            d.action,
            d.margin_pa,
            d.min_margin_pa,
            d.threshold_pa,
            if d.fails_within_horizon { "yes" } else { "no" },
            d.model,
            d.reason
        );
    }
    out
}
