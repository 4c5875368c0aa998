//! What the CLI output tests share: the binary under test and one way to run it.
#![allow(dead_code)]

use std::process::{Command, Output};

/// The binary under test: cargo's, or the build `FAULTMARGIN_BIN` names (to check a copy that
/// another build into the same target directory cannot replace mid-run).
pub fn bin() -> String {
    std::env::var("FAULTMARGIN_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_faultmargin").into())
}

/// Runs `faultmargin ARGS --no-progress`.
pub fn run(args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .arg("--no-progress")
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", bin()))
}

/// The subcommand names a `--help` text lists (clap's "Commands:" block), without `help`.
pub fn listed_subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|name| name != "help")
        .collect()
}

/// The smallest coupled layer the CLI runs (as `configs/campaigns/smoke.toml`: L = 16 d, 114
/// grains, compressed holds), so a coupled command finishes in seconds: the scene arguments.
pub fn tiny_coupled_scene() -> Vec<String> {
    let mut args = vec![
        "--scene".to_string(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper_L72.toml").to_string(),
    ];
    for set in TINY_COUPLED_SETS {
        args.extend(["--set".to_string(), set.to_string()]);
    }
    args
}

/// The `--set` keys of [`tiny_coupled_scene`] (a campaign file lists the same).
pub const TINY_COUPLED_SETS: [&str; 6] = [
    "fault.length_m=0.16",
    "fault.thickness_m=0.06",
    "coupled.equilibration_s=0.0005",
    "coupled.sample_every_steps=20",
    "coupled.fluid_every_steps=5",
    "coupled.compressed_hold_s=0.001",
];

/// A folder under the system temp, emptied, for one test binary's files (removed on drop).
pub struct TempDir(pub std::path::PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        let d = std::env::temp_dir().join(format!("fm-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display()));
        TempDir(d)
    }

    /// A path inside the folder, as a string for an argument list.
    pub fn path(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}
