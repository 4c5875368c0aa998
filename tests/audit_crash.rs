//! Crash test: a writer process (`faultmargin audit crash-writer`, which prints `published SEQ
//! SHA256` only after `log_decision` returned) is killed with SIGKILL at 20 random moments. After
//! `faultmargin audit recover`, every decision it reported published is in the recovered log,
//! byte for byte (same digest), and the recovered log passes `audit verify`.

mod common;

use faultmargin::audit::reader::{Mode, read_file};
use faultmargin::audit::{TOPIC_DECISION, hex, verify};
use faultmargin::msgs::{Decision, from_cdr, sha256};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

const BIN: &str = env!("CARGO_BIN_EXE_faultmargin");

#[test]
fn sigkill_at_20_random_moments_loses_no_published_decision() {
    let dir = std::env::temp_dir().join(format!("fm-audit-crash-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = common::SplitMix(0x5eed_c4a5);
    let mut total_published = 0;
    let mut torn = 0;
    for trial in 0..20 {
        let log = dir.join(format!("killed-{trial}.mcap"));
        let recovered = dir.join(format!("recovered-{trial}.mcap"));
        let mut child = Command::new(BIN)
            .args(["audit", "crash-writer"])
            .arg(&log)
            .args(["--samples", "1000000", "--interval-us", "20"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start crash-writer");
        let stdout = child.stdout.take().unwrap();
        let reader = std::thread::spawn(move || {
            BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
                .collect::<Vec<String>>()
        });
        // From "before the header is written" to a few hundred decisions in.
        let delay_ms = (rng.unit() * 400.0) as u64;
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().expect("SIGKILL"); // std sends SIGKILL on Unix
        child.wait().unwrap();
        let lines = reader.join().unwrap();
        let published: Vec<(u64, String)> = lines
            .iter()
            .filter_map(|l| {
                let mut it = l.split_whitespace();
                (it.next()? == "published").then_some(())?;
                Some((it.next()?.parse().ok()?, it.next()?.to_string()))
            })
            .collect();
        total_published += published.len();

        let out = Command::new(BIN)
            .args(["audit", "recover"])
            .arg(&log)
            .arg(&recovered)
            .output()
            .unwrap();
        if !out.status.success() {
            // Only acceptable when killed before the log existed: nothing was published.
            assert!(
                published.is_empty(),
                "trial {trial} (kill after {delay_ms} ms): recover failed with {} decisions published: {}",
                published.len(),
                String::from_utf8_lossy(&out.stderr)
            );
            continue;
        }
        if String::from_utf8_lossy(&out.stdout).contains("dropped the last") {
            torn += 1;
        }
        let report = verify::verify_file(&recovered).unwrap_or_else(|e| {
            panic!("trial {trial} (kill after {delay_ms} ms): recovered log fails verify: {e}")
        });
        let c = read_file(&recovered, Mode::Strict).unwrap();
        let decisions: Vec<(u64, String)> = c
            .messages
            .iter()
            .filter(|m| c.channels[&m.channel_id].topic == TOPIC_DECISION)
            .map(|m| {
                let d: Decision = from_cdr(&m.data).unwrap();
                (d.sequence, hex(&sha256(&m.data)))
            })
            .collect();
        assert_eq!(report.decisions as usize, decisions.len());
        for p in &published {
            assert!(
                decisions.contains(p),
                "trial {trial} (kill after {delay_ms} ms): published decision {} ({}) missing after recovery ({} recovered)",
                p.0,
                p.1,
                decisions.len()
            );
        }
        eprintln!(
            "trial {trial:>2}: killed after {delay_ms:>3} ms, {:>4} published, {:>4} recovered",
            published.len(),
            decisions.len()
        );
    }
    eprintln!(
        "20 kills: {total_published} decisions reported published, all recovered; {torn} logs ended in a torn record"
    );
    assert!(total_published > 0, "the writer never got to publish");
    let _ = std::fs::remove_dir_all(&dir);
}
