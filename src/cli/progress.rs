//! The progress line on stderr for steps that can take more than a second (benchmarks, replays,
//! planning and forecasting on long inputs): after a second of silence it shows what is running
//! and for how long, and clears itself when the step ends. It stays quiet under
//! `--no-progress` and when stderr is not a terminal, so pipes and logs never see it.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

static QUIET: AtomicBool = AtomicBool::new(false);

/// How long a step runs before its line appears: shorter steps show nothing.
const SHOW_AFTER: Duration = Duration::from_secs(1);
/// How often the line is redrawn.
const REDRAW_EVERY: Duration = Duration::from_millis(250);

/// Turns the progress line off for the rest of the run (`--no-progress`).
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// Whether a progress line may be drawn: not turned off, and stderr is a terminal.
pub fn enabled() -> bool {
    !QUIET.load(Ordering::Relaxed) && std::io::stderr().is_terminal()
}

/// Runs `work`, showing "`label` … N s" on stderr while it takes longer than a second.
pub fn run<T>(label: &str, work: impl FnOnce() -> T) -> T {
    if !enabled() {
        return work();
    }
    let (done, ticks) = mpsc::channel::<()>();
    let label = label.to_string();
    let drawer = std::thread::spawn(move || {
        let start = Instant::now();
        let mut drawn = false;
        while let Err(mpsc::RecvTimeoutError::Timeout) = ticks.recv_timeout(REDRAW_EVERY) {
            let elapsed = start.elapsed();
            if elapsed >= SHOW_AFTER {
                let mut err = std::io::stderr().lock();
                let _ = write!(err, "\r{label} … {:.0} s\x1b[K", elapsed.as_secs_f64());
                let _ = err.flush();
                drawn = true;
            }
        }
        if drawn {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[K");
            let _ = err.flush();
        }
    });
    let out = work();
    // The drawer ends when the sender is dropped or sends; either way it clears its line.
    let _ = done.send(());
    let _ = drawer.join();
    out
}
