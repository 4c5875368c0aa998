//! What the live-node tests share: a network namespace to isolate DDS in, a child process that
//! is killed on drop, and `faultmargin node` started with its stderr collected.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A network namespace with only loopback (multicast on), deleted on drop.
pub struct Netns(pub String);

impl Netns {
    /// A fresh namespace named after the process and `tag`, or None where `ip netns` does not
    /// work (not root).
    pub fn try_new(tag: &str) -> Option<Netns> {
        let name = format!("fm-{tag}-{}", std::process::id());
        let ok = |args: &[&str]| {
            Command::new("ip")
                .args(args)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .map(|s| s.success())
                .unwrap_or(false)
        };
        if !ok(&["netns", "add", &name]) {
            return None;
        }
        let ns = Netns(name.clone());
        let set_up = ok(&[
            "netns",
            "exec",
            &name,
            "ip",
            "link",
            "set",
            "lo",
            "up",
            "multicast",
            "on",
        ]) && ok(&[
            "netns",
            "exec",
            &name,
            "ip",
            "route",
            "add",
            "224.0.0.0/4",
            "dev",
            "lo",
        ]);
        set_up.then_some(ns)
    }

    fn command(&self, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.0]).arg(program);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "del", &self.0]).status();
    }
}

/// `program` run inside `netns` when there is one.
pub fn command(netns: &Option<Netns>, program: &Path) -> Command {
    match netns {
        Some(ns) => ns.command(program),
        None => Command::new(program),
    }
}

/// Kills the child on drop (a failed assertion must not leave the node running).
pub struct Reaper(pub Option<Child>);

impl Drop for Reaper {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Reaper {
    /// Waits for the child to exit, polling every millisecond: its status and how long it took.
    /// Panics past `limit`.
    pub fn wait_exit(&mut self, limit: Duration) -> (ExitStatus, Duration) {
        let started = Instant::now();
        let child = self.0.as_mut().expect("a running child");
        loop {
            if let Some(status) = child.try_wait().expect("wait for the child") {
                self.0 = None;
                return (status, started.elapsed());
            }
            assert!(
                started.elapsed() < limit,
                "the child did not exit within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// A running `faultmargin node` and its stderr so far.
pub struct RunningNode {
    pub child: Reaper,
    pub log: Arc<Mutex<String>>,
    log_thread: Option<std::thread::JoinHandle<()>>,
}

impl RunningNode {
    /// Starts `node_cmd` (a `faultmargin node` command line) and waits until it is up.
    pub fn start(mut node_cmd: Command) -> RunningNode {
        let mut child = Reaper(Some(
            node_cmd
                .env("RUST_LOG", "rustdds=error")
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .expect("spawn faultmargin node"),
        ));
        let log = Arc::new(Mutex::new(String::new()));
        let stderr = child.0.as_mut().unwrap().stderr.take().unwrap();
        let writer = Arc::clone(&log);
        let log_thread = std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut log = writer.lock().unwrap();
                log.push_str(&line);
                log.push('\n');
            }
        });
        let mut node = RunningNode {
            child,
            log,
            log_thread: Some(log_thread),
        };
        let started = Instant::now();
        while !node.log().contains("up on domain") {
            if let Some(status) = node.child.0.as_mut().unwrap().try_wait().unwrap() {
                panic!("node exited early ({status}):\n{}", node.log());
            }
            assert!(
                started.elapsed() < Duration::from_secs(15),
                "node did not come up:\n{}",
                node.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        node
    }

    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    pub fn pid(&self) -> u32 {
        self.child.0.as_ref().expect("running").id()
    }

    /// Sends `signal` and waits for the exit: its status, the time from the signal to the
    /// exit, and the whole log.
    pub fn stop(mut self, signal: &str, limit: Duration) -> (ExitStatus, Duration, String) {
        let pid = self.pid();
        let _ = Command::new("kill")
            .args([&format!("-{signal}"), &pid.to_string()])
            .status();
        let (status, took) = self.child.wait_exit(limit);
        if let Some(t) = self.log_thread.take() {
            let _ = t.join();
        }
        (status, took, self.log())
    }
}

/// The `faultmargin` binary under test: `$FAULTMARGIN_BIN` when set (a binary built or copied
/// elsewhere), else the one cargo built for this test.
pub fn exe() -> std::path::PathBuf {
    std::env::var_os("FAULTMARGIN_BIN")
        .map(Into::into)
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_faultmargin").into())
}

/// Runs `faultmargin ARGS`, panicking with its output unless it succeeds; stdout and stderr.
pub fn faultmargin(args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(exe())
        .args(args)
        .output()
        .expect("run faultmargin");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "faultmargin {args:?} failed:\n{text}");
    text
}

/// The payloads of the decision channel of an audit log, in log order.
pub fn decision_payloads(path: &Path) -> Vec<Vec<u8>> {
    use faultmargin::audit::TOPIC_DECISION;
    use faultmargin::audit::reader::{Mode, read_file};
    let c = read_file(path, Mode::Strict).expect("read the log");
    let id = c
        .channel_by_topic(TOPIC_DECISION)
        .expect("decision channel")
        .id;
    c.messages
        .iter()
        .filter(|m| m.channel_id == id)
        .map(|m| m.data.clone())
        .collect()
}
