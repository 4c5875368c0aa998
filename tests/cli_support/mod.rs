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
