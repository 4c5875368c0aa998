//! Damage harnesses for `verify` and `recover`:
//! - single-bit flips anywhere in a genuine log: after a flip past the preamble `recover` keeps
//!   ≥ 95 % of the decisions the flip did not touch; a flip in the preamble (header, channels,
//!   run metadata, scene: what every later record is verified against) is refused with the
//!   reason and leaves no output, or is recovered whole; every decision kept is genuine and
//!   every output verifies. `FM_AUDIT_FLIPS=N` runs N flips instead of the CI sample;
//! - corrupted logs (bit flips, overwritten runs, cuts, removed and copied stretches, absurd
//!   record lengths): no panic, no changed log verifies, and every
//!   verify/recover/show under 1 s; `FM_AUDIT_FUZZ=N` runs N instead;
//! - zstd bombs (a chunk that inflates to 256 MiB, with its true size and with a lying one) are
//!   refused quickly.

mod audit_support;

use audit_support::{Rng, chunk_map, decision_digests, genuine_log, runs, tmp_dir};
use faultmargin::audit::reader::{Mode, read_bytes};
use faultmargin::audit::recover::recover_file;
use faultmargin::audit::verify::{verify_bytes, verify_file};
use faultmargin::audit::{AuditError, Compression};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

#[test]
fn recover_keeps_the_intact_decisions_around_single_bit_flips() {
    let dir = tmp_dir("audit-flips");
    let genuine = dir.join("genuine.mcap");
    genuine_log(&genuine, 3000, Compression::Zstd);
    let bytes = std::fs::read(&genuine).unwrap();
    let chunks = chunk_map(&genuine);
    let all: BTreeSet<[u8; 32]> = chunks.iter().flat_map(|c| c.2.iter().copied()).collect();
    // The preamble ends where the first chunk holding a decision starts.
    let preamble_end = chunks
        .iter()
        .find(|c| !c.2.is_empty())
        .map_or(bytes.len() as u64, |c| c.0);
    let (mut preamble_flips, mut preamble_refused) = (0usize, 0usize);
    let flips = runs("FM_AUDIT_FLIPS", 60);
    let mut rng = Rng(0xf11b_5eed);
    let (mut intact_total, mut kept_total, mut refused) = (0usize, 0usize, 0usize);
    let mut slowest = Duration::ZERO;
    for trial in 0..flips {
        let bit = rng.below(bytes.len() as u64 * 8);
        let at = bit / 8;
        let mut damaged = bytes.clone();
        damaged[at as usize] ^= 1 << (bit % 8);
        // The decisions the flip touched: those in the chunk holding the flipped byte.
        let touched: BTreeSet<[u8; 32]> = chunks
            .iter()
            .filter(|c| c.0 <= at && at < c.0 + c.1)
            .flat_map(|c| c.2.iter().copied())
            .collect();
        let intact = all.len() - touched.len();
        let input = dir.join(format!("flip-{trial}.mcap"));
        let output = dir.join(format!("flip-{trial}-recovered.mcap"));
        std::fs::write(&input, &damaged).unwrap();
        let started = Instant::now();
        let result = recover_file(&input, &output, Compression::Zstd);
        slowest = slowest.max(started.elapsed());
        let kept = match result {
            Ok(report) => {
                verify_file(&output).unwrap_or_else(|e| {
                    panic!("trial {trial} (bit {bit}): recover returned Ok, output fails: {e}")
                });
                let got = decision_digests(&output);
                for d in &got {
                    assert!(
                        all.contains(d),
                        "trial {trial}: a decision that is not in the genuine log"
                    );
                }
                assert_eq!(got.len(), report.decisions);
                got.iter().filter(|d| !touched.contains(*d)).count()
            }
            Err(e) => {
                refused += 1;
                eprintln!("trial {trial}: flip at byte {at} refused: {e}");
                assert!(!output.exists(), "a refused recovery leaves no output");
                assert!(
                    at < preamble_end,
                    "trial {trial}: a flip past the preamble (byte {at} ≥ {preamble_end}) refused"
                );
                0
            }
        };
        if at < preamble_end {
            preamble_flips += 1;
            preamble_refused += usize::from(kept == 0 && intact > 0);
            if kept > 0 {
                assert_eq!(
                    kept, intact,
                    "trial {trial}: a preamble flip recovered in part"
                );
            }
            let _ = std::fs::remove_file(&input);
            let _ = std::fs::remove_file(&output);
            continue;
        }
        intact_total += intact;
        kept_total += kept;
        let _ = std::fs::remove_file(&input);
        let _ = std::fs::remove_file(&output);
    }
    let share = kept_total as f64 / intact_total as f64;
    eprintln!(
        "{flips} single-bit flips over a {} byte log of {} decisions ({preamble_end} bytes of \
         preamble): {preamble_flips} in the preamble, {preamble_refused} of them refused; past \
         it kept {kept_total} of {intact_total} intact decisions ({:.2} %); {refused} refused in \
         all; slowest recover {:.3} s",
        bytes.len(),
        all.len(),
        share * 100.0,
        slowest.as_secs_f64()
    );
    assert!(
        share >= 0.95,
        "kept {:.2} % of intact decisions",
        share * 100.0
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// One corruption of `bytes`, chosen by `rng`.
fn corrupt(bytes: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut out = bytes.to_vec();
    let n = out.len() as u64;
    match rng.below(6) {
        0 => {
            for _ in 0..1 + rng.below(8) {
                let bit = rng.below(n * 8);
                out[(bit / 8) as usize] ^= 1 << (bit % 8);
            }
        }
        1 => {
            let at = rng.below(n) as usize;
            let len = (1 + rng.below(64) as usize).min(out.len() - at);
            for b in &mut out[at..at + len] {
                *b = rng.next() as u8;
            }
        }
        2 => out.truncate(rng.below(n) as usize),
        3 => {
            // A stretch removed from the middle.
            let at = rng.below(n) as usize;
            let len = (rng.below(4096) as usize).min(out.len() - at);
            out.drain(at..at + len);
        }
        4 => {
            // A stretch of the file copied elsewhere.
            let from = rng.below(n) as usize;
            let len = (rng.below(4096) as usize).min(out.len() - from);
            let piece = out[from..from + len].to_vec();
            let to = rng.below(out.len() as u64) as usize;
            out.splice(to..to, piece);
        }
        _ => {
            // A huge length written into a record header.
            let at = rng.below(n.saturating_sub(9)) as usize;
            out[at + 1..at + 9].copy_from_slice(&(rng.next() >> rng.below(64)).to_le_bytes());
        }
    }
    out
}

#[test]
fn corrupted_logs_never_panic_and_each_run_takes_under_a_second() {
    let dir = tmp_dir("audit-fuzz");
    let genuine = dir.join("genuine.mcap");
    genuine_log(&genuine, 400, Compression::Zstd);
    let bytes = std::fs::read(&genuine).unwrap();
    let n = runs("FM_AUDIT_FUZZ", 150);
    let mut rng = Rng(0xc0ff_ee00);
    let (mut unchanged, mut recovered) = (0, 0);
    let mut changed_but_verified = Vec::new();
    let mut slowest = Duration::ZERO;
    for trial in 0..n {
        let damaged = corrupt(&bytes, &mut rng);
        let input = dir.join("fuzz.mcap");
        let output = dir.join("fuzz-recovered.mcap");
        std::fs::write(&input, &damaged).unwrap();
        let started = Instant::now();
        // Every byte of a log is under a CRC or the record chain, or checked against one that is.
        if damaged == bytes {
            unchanged += 1;
        } else if verify_bytes(&damaged, "fuzz").is_ok() {
            changed_but_verified.push(trial);
        }
        let _ = read_bytes(&damaged, "fuzz", Mode::Salvage);
        let _ = std::fs::remove_file(&output);
        if recover_file(&input, &output, Compression::Zstd).is_ok() {
            recovered += 1;
            verify_file(&output).expect("recover returns Ok only with a verified output");
        }
        let took = started.elapsed();
        slowest = slowest.max(took);
        assert!(
            took < Duration::from_secs(1),
            "trial {trial}: {:.3} s",
            took.as_secs_f64()
        );
    }
    eprintln!(
        "{n} corrupted logs ({unchanged} left unchanged by a zero-length edit): {} changed logs \
         verified, {recovered} recovered; no panic; slowest verify+show+recover {:.3} s",
        changed_but_verified.len(),
        slowest.as_secs_f64()
    );
    assert!(
        changed_but_verified.is_empty(),
        "changed logs that verified: trials {changed_but_verified:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A minimal MCAP holding one zstd chunk of `inflated` zero bytes whose header claims
/// `claimed` bytes.
fn bomb(inflated: u64, claimed: u64) -> Vec<u8> {
    let mut enc = zstd::stream::Encoder::new(Vec::new(), 3).unwrap();
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..inflated >> 20 {
        std::io::Write::write_all(&mut enc, &zeros).unwrap();
    }
    let data = enc.finish().unwrap();
    let mut f = Vec::new();
    let record = |f: &mut Vec<u8>, op: u8, body: &[u8]| {
        f.push(op);
        f.extend_from_slice(&(body.len() as u64).to_le_bytes());
        f.extend_from_slice(body);
    };
    let string = |b: &mut Vec<u8>, s: &str| {
        b.extend_from_slice(&(s.len() as u32).to_le_bytes());
        b.extend_from_slice(s.as_bytes());
    };
    f.extend_from_slice(mcap::MAGIC);
    let mut header = Vec::new();
    string(&mut header, "ros2");
    string(&mut header, "bomb");
    record(&mut f, 0x01, &header);
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes());
    chunk.extend_from_slice(&0u64.to_le_bytes());
    chunk.extend_from_slice(&claimed.to_le_bytes());
    chunk.extend_from_slice(&1u32.to_le_bytes());
    string(&mut chunk, "zstd");
    chunk.extend_from_slice(&(data.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&data);
    record(&mut f, 0x06, &chunk);
    record(&mut f, 0x0F, &0u32.to_le_bytes());
    f
}

#[test]
fn zstd_bombs_are_refused_quickly() {
    let dir = tmp_dir("audit-bomb");
    for (inflated, claimed) in [(256u64 << 20, 256u64 << 20), (256 << 20, 1 << 20)] {
        let file = bomb(inflated, claimed);
        let path = dir.join("bomb.mcap");
        std::fs::write(&path, &file).unwrap();
        let started = Instant::now();
        let e = verify_file(&path).unwrap_err();
        let took = started.elapsed();
        eprintln!(
            "a {} byte file inflating to {inflated} bytes (header claims {claimed}): refused in \
             {:.3} s: {e}",
            file.len(),
            took.as_secs_f64()
        );
        assert!(matches!(e, AuditError::Corrupt { .. }), "{e}");
        assert!(took < Duration::from_secs(1));
        let out = dir.join("bomb-recovered.mcap");
        assert!(recover_file(&path, &out, Compression::Zstd).is_err());
        assert!(!out.exists());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
