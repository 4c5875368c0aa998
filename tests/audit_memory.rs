//! Memory of the audit writer and of `verify` against log length: each is run as its own
//! process (`faultmargin audit bulk-writer`, `faultmargin audit verify`) on a short and a
//! twenty-times longer log, and its peak resident set (`ru_maxrss` of the child) must not grow
//! with the log. The `mcap` crate's writer, which keeps an index entry per chunk and per
//! metadata record (two per decision), grows by about 0.7 KB a decision: about 13 MB over the
//! 19,000 decisions between the two logs here.

mod audit_support;

use std::path::Path;
use std::process::Command;

/// Allowed growth of the peak resident set from the short log to the long one (KB): allocator
/// and page-cache noise, well under the per-decision growth of an indexing writer.
const GROWTH_ALLOWED_KB: i64 = 4 * 1024;
const SHORT_DECISIONS: u64 = 1_000;
const LONG_DECISIONS: u64 = 20_000;

/// Runs the binary with `args`, requires exit 0, and returns its peak resident set (KB).
// The child is reaped by `wait4`, which also gives its resource usage; `Child::wait` cannot.
#[allow(clippy::zombie_processes)]
fn peak_rss_kb(args: &[&str]) -> i64 {
    let child = Command::new(env!("CARGO_BIN_EXE_faultmargin"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("spawn faultmargin");
    let pid = child.id() as libc::pid_t;
    let mut status: libc::c_int = 0;
    // SAFETY: `usage` is a plain C struct the kernel fills; `pid` is our own child, waited once.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(waited, pid, "wait4 on faultmargin {args:?}");
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "faultmargin {args:?} failed: status {status}"
    );
    // Linux reports ru_maxrss in KB.
    usage.ru_maxrss
}

fn write(path: &Path, decisions: u64) -> i64 {
    let n = decisions.to_string();
    peak_rss_kb(&[
        "audit",
        "bulk-writer",
        path.to_str().unwrap(),
        "--decisions",
        &n,
        "--no-fsync",
    ])
}

#[test]
fn writer_and_verify_stay_flat_as_the_log_grows() {
    let dir = audit_support::tmp_dir("audit-memory");
    let short = dir.join("short.mcap");
    let long = dir.join("long.mcap");
    let write_short_kb = write(&short, SHORT_DECISIONS);
    let write_long_kb = write(&long, LONG_DECISIONS);
    let verify_short_kb = peak_rss_kb(&["audit", "verify", short.to_str().unwrap()]);
    let verify_long_kb = peak_rss_kb(&["audit", "verify", long.to_str().unwrap()]);
    let bytes = |p: &Path| std::fs::metadata(p).unwrap().len();
    eprintln!(
        "peak resident set: writer {write_short_kb} KB ({SHORT_DECISIONS} decisions, {} bytes) → \
         {write_long_kb} KB ({LONG_DECISIONS} decisions, {} bytes); verify {verify_short_kb} KB → \
         {verify_long_kb} KB",
        bytes(&short),
        bytes(&long)
    );
    // Nothing but the two logs is left in the directory: the writer's index spill files are
    // unlinked as soon as they are opened.
    let mut left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["long.mcap", "short.mcap"]);
    assert!(
        write_long_kb - write_short_kb < GROWTH_ALLOWED_KB,
        "the writer grew from {write_short_kb} KB to {write_long_kb} KB"
    );
    assert!(
        verify_long_kb - verify_short_kb < GROWTH_ALLOWED_KB,
        "verify grew from {verify_short_kb} KB to {verify_long_kb} KB"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
