//! The node's `log` backend: env_logger on stderr (timestamps, levels, `RUST_LOG` honoured,
//! `--ros-args --log-level` too) and, once the node is up, its own records on `/rosout` as
//! `rcl_interfaces/msg/Log` with the node's logger name (`rig2.faultmargin` for
//! `/rig2/faultmargin`, as rcl names a node's logger), the source file, module and line, and the
//! ROS level constants (10 debug … 50 fatal).
//!
//! Only records from this crate go to `/rosout`: the DDS stack's own records stay on stderr, and
//! a record logged while publishing one (the DDS stack logging about the rosout write) is never
//! published, so logging cannot feed itself.

use ros2_client::Publisher;
use ros2_client::log::Log;
use std::cell::Cell;
use std::sync::{Arc, Mutex, OnceLock};

/// The publisher and logger name records go to once the node is up.
struct Rosout {
    publisher: Arc<Publisher<Log>>,
    logger_name: String,
}

struct Bridge {
    stderr: env_logger::Logger,
    to_stderr: bool,
    rosout: Mutex<Option<Rosout>>,
}

static BRIDGE: OnceLock<&'static Bridge> = OnceLock::new();

thread_local! {
    static PUBLISHING: Cell<bool> = const { Cell::new(false) };
}

/// The ROS level constant of a `log` level (trace is ROS debug).
pub fn ros_level(level: log::Level) -> u8 {
    match level {
        log::Level::Error => Log::ERROR,
        log::Level::Warn => Log::WARN,
        log::Level::Info => Log::INFO,
        log::Level::Debug | log::Level::Trace => Log::DEBUG,
    }
}

/// rcl's logger name of a node: the fully qualified name with `.` for `/`, no leading one.
pub fn logger_name(fqn: &str) -> String {
    fqn.trim_start_matches('/').replace('/', ".")
}

impl log::Log for Bridge {
    fn enabled(&self, metadata: &log::Metadata) -> bool {
        self.stderr.enabled(metadata)
    }

    fn log(&self, record: &log::Record) {
        if !self.stderr.matches(record) {
            return;
        }
        if self.to_stderr {
            self.stderr.log(record);
        }
        if !record.target().starts_with("faultmargin") || PUBLISHING.with(Cell::get) {
            return;
        }
        let Ok(guard) = self.rosout.lock() else {
            return;
        };
        if let Some(r) = guard.as_ref() {
            PUBLISHING.with(|p| p.set(true));
            let _ = r.publisher.publish(Log {
                stamp: ros2_client::builtin_interfaces::Time::now(),
                level: ros_level(record.level()),
                name: r.logger_name.clone(),
                msg: record.args().to_string(),
                file: record.file().unwrap_or_default().to_string(),
                function: record.module_path().unwrap_or_default().to_string(),
                line: record.line().unwrap_or(0),
            });
            PUBLISHING.with(|p| p.set(false));
        }
    }

    fn flush(&self) {
        self.stderr.flush();
    }
}

/// The filter: this crate at info and the rest at warn by default; `RUST_LOG` replaces that
/// (keeping this crate at info unless it names this crate or a default level); `level`
/// (`--log-level LEVEL`) sets this crate's level and the default one, `logger_levels`
/// (`--log-level NAME:=LEVEL`) a logger's (a module path) on top.
pub fn filter_spec(
    rust_log: Option<&str>,
    level: Option<log::LevelFilter>,
    logger_levels: &[(String, log::LevelFilter)],
) -> String {
    let mut parts: Vec<String> = Vec::new();
    match rust_log.map(str::trim).filter(|s| !s.is_empty()) {
        Some(spec) => {
            let has_default_or_ours = spec.split(',').any(|d| {
                let d = d.trim();
                d.starts_with("faultmargin") || d.parse::<log::LevelFilter>().is_ok()
            });
            if !has_default_or_ours {
                parts.push("faultmargin=info".into());
            }
            parts.push(spec.to_string());
        }
        None => parts.push("warn,faultmargin=info".into()),
    }
    if let Some(l) = level {
        parts.push(format!("{l},faultmargin={l}"));
    }
    for (name, l) in logger_levels {
        parts.push(format!("{}={l}", name.replace('.', "::")));
    }
    parts.join(",").to_lowercase()
}

/// Installs the backend (once per process; later calls do nothing). `to_stderr` false
/// (`--disable-stdout-logs`) keeps records off stderr, still filtered by the same levels.
pub fn init(
    level: Option<log::LevelFilter>,
    logger_levels: &[(String, log::LevelFilter)],
    to_stderr: bool,
) {
    if BRIDGE.get().is_some() {
        return;
    }
    let spec = filter_spec(
        std::env::var("RUST_LOG").ok().as_deref(),
        level,
        logger_levels,
    );
    let stderr = env_logger::Builder::new()
        .parse_filters(&spec)
        .format_timestamp_micros()
        .build();
    let max = stderr.filter();
    let bridge: &'static Bridge = Box::leak(Box::new(Bridge {
        stderr,
        to_stderr,
        rosout: Mutex::new(None),
    }));
    if BRIDGE.set(bridge).is_ok() && log::set_logger(bridge).is_ok() {
        log::set_max_level(max);
    }
}

/// From now on this crate's records also go to `/rosout` through `publisher`.
pub fn attach_rosout(publisher: Arc<Publisher<Log>>, fqn: &str) {
    if let Some(b) = BRIDGE.get()
        && let Ok(mut g) = b.rosout.lock()
    {
        *g = Some(Rosout {
            publisher,
            logger_name: logger_name(fqn),
        });
    }
}

/// Stops publishing on `/rosout` (before the publisher is dropped at shutdown).
pub fn detach_rosout() {
    if let Some(b) = BRIDGE.get()
        && let Ok(mut g) = b.rosout.lock()
    {
        *g = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_keep_the_node_at_info_unless_told_otherwise() {
        assert_eq!(filter_spec(None, None, &[]), "warn,faultmargin=info");
        assert_eq!(
            filter_spec(Some("rustdds=error"), None, &[]),
            "faultmargin=info,rustdds=error"
        );
        assert_eq!(filter_spec(Some("debug"), None, &[]), "debug");
        assert_eq!(
            filter_spec(None, Some(log::LevelFilter::Debug), &[]),
            "warn,faultmargin=info,debug,faultmargin=debug"
        );
        assert_eq!(
            filter_spec(
                None,
                None,
                &[("rustdds.discovery".into(), log::LevelFilter::Error)]
            ),
            "warn,faultmargin=info,rustdds::discovery=error"
        );
        assert_eq!(logger_name("/rig2/faultmargin"), "rig2.faultmargin");
        assert_eq!(ros_level(log::Level::Warn), 30);
    }
}
