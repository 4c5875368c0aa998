//! What an operator reads speaks their words: no help text, text output (on the shipped scenes
//! and the shipped recording) or guide mentions an "issue", shows a time as raw epoch seconds,
//! or names an internal snake_case field where the command has a flag for it; and no help text
//! or output sends the reader to the sources (`src/…`, a `.rs` file) instead of a guide.

mod cli_support;

use std::collections::BTreeSet;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Internal names that once reached users in place of the flag that sets them.
const INTERNAL_NAMES: &[&str] = &["hold_safe_forever"];

fn faultmargin(args: &[&str]) -> (bool, String) {
    let out = cli_support::run(args);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// The subcommands a path's `--help` lists.
fn subcommands(path: &[String]) -> Vec<String> {
    let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
    args.push("--help");
    cli_support::listed_subcommands(&faultmargin(&args).1)
}

/// Every subcommand path, depth first: [], [pfail], [audit], [audit, show], ...
fn all_paths() -> Vec<Vec<String>> {
    let mut out = vec![vec![]];
    let mut k = 0;
    while k < out.len() {
        let path = out[k].clone();
        for sub in subcommands(&path) {
            let mut p = path.clone();
            p.push(sub);
            out.push(p);
        }
        k += 1;
    }
    out
}

/// The long flags a help text lists, with a hyphen (`--allow-transient`), in snake_case.
fn snake_flags(help: &str) -> BTreeSet<String> {
    help.split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
        .filter_map(|w| w.strip_prefix("--"))
        .map(|w| w.split(['=', '<', ' ']).next().unwrap_or(""))
        .filter(|w| w.contains('-') && w.chars().all(|c| c.is_ascii_lowercase() || c == '-'))
        .map(|w| w.replace('-', "_"))
        .collect()
}

fn is_word_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Whole-word occurrences of `word` in `text`, not inside a dotted key (`advisor.horizon_s` is
/// a settings key the user types).
fn has_word(text: &str, word: &str) -> bool {
    text.match_indices(word).any(|(i, _)| {
        let before = text[..i].chars().next_back();
        let after = text[i + word.len()..].chars().next();
        !before.is_some_and(|c| is_word_char(c) || c == '.')
            && !after.is_some_and(|c| is_word_char(c) || c == '=')
    })
}

/// "issue" or "issues" as a word ("re-issued" is another word).
fn mentions_issue(text: &str) -> bool {
    let lower = text.to_lowercase();
    lower.match_indices("issue").any(|(i, _)| {
        let before = lower[..i].chars().next_back();
        let rest = &lower[i + 5..];
        let after = rest.strip_prefix('s').unwrap_or(rest).chars().next();
        !before.is_some_and(|c| c.is_alphanumeric() || c == '-')
            && !after.is_some_and(char::is_alphanumeric)
    })
}

/// Numbers that read as Unix epoch seconds of 2017–2036 (ten digits from 1.5e9 to 2.1e9, not
/// inside a longer token such as a hash).
fn epoch_stamps(text: &str) -> Vec<String> {
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        if !chars[i].is_ascii_digit() {
            i += 1;
            continue;
        }
        let start = i;
        while i < chars.len() && chars[i].is_ascii_digit() {
            i += 1;
        }
        let glued_before =
            start > 0 && (chars[start - 1].is_alphanumeric() || chars[start - 1] == '.');
        let glued_after = i < chars.len() && chars[i].is_alphabetic();
        let digits: String = chars[start..i].iter().collect();
        if digits.len() == 10 && !glued_before && !glued_after {
            let v: f64 = digits.parse().unwrap_or(0.0);
            if (1.5e9..2.1e9).contains(&v) {
                out.push(digits);
            }
        }
    }
    out
}

/// A path into the sources (`src/coupled/mod.rs`, `main.rs`): what users are not sent to.
fn mentions_source(text: &str) -> bool {
    text.split(|c: char| c.is_whitespace() || "()[],;:`'\"".contains(c))
        .any(|w| w.starts_with("src/") || w.trim_end_matches('.').ends_with(".rs"))
}

/// The findings in one text a user reads (help or output), each naming where it was seen.
fn user_findings(origin: &str, text: &str, flags: &BTreeSet<String>) -> Vec<String> {
    let mut out = findings(origin, text, flags);
    if mentions_source(text) {
        out.push(format!("{origin}: points to the sources"));
    }
    out
}

/// The findings in one text, each naming where it was seen.
fn findings(origin: &str, text: &str, flags: &BTreeSet<String>) -> Vec<String> {
    let mut out = Vec::new();
    if mentions_issue(text) {
        out.push(format!("{origin}: mentions an issue"));
    }
    for stamp in epoch_stamps(text) {
        out.push(format!("{origin}: raw epoch stamp {stamp}"));
    }
    for name in flags
        .iter()
        .map(String::as_str)
        .chain(INTERNAL_NAMES.iter().copied())
    {
        if has_word(text, name) {
            out.push(format!("{origin}: internal name `{name}`"));
        }
    }
    out
}

#[test]
fn the_scanners_find_what_they_look_for() {
    assert!(mentions_issue("as stated in issue 5"));
    assert!(mentions_issue("Issues: none"));
    assert!(!mentions_issue("stale holds re-issued from the log"));
    assert_eq!(
        epoch_stamps("stale input since 1798104420.701345031 s"),
        ["1798104420"]
    );
    assert!(epoch_stamps("sha 53694b629c3204421 and 38576.4618800888 Pa").is_empty());
    assert!(has_word("needs hold_safe_forever off", "hold_safe_forever"));
    assert!(mentions_source("See src/coupled/mod.rs for the model"));
    assert!(mentions_source("(see main.rs)"));
    assert!(!mentions_source("docs/guide/physics.md, results.jsonl"));
    assert!(!has_word("--set advisor.horizon_s=300", "horizon_s"));
    assert_eq!(
        snake_flags("  --allow-transient  x\n  --json\n  --min-hold-s <S>"),
        ["allow_transient", "min_hold_s"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    );
}

#[test]
fn help_outputs_and_guides_speak_the_operators_words() {
    let mut problems = Vec::new();
    let mut flags_of = std::collections::BTreeMap::new();
    for path in all_paths() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--help");
        let (ok, help) = faultmargin(&args);
        assert!(ok, "{args:?}");
        let flags = snake_flags(&help);
        problems.extend(user_findings(&args.join(" "), &help, &flags));
        flags_of.insert(path.first().cloned().unwrap_or_default(), flags);
    }
    let recording = format!("{ROOT}/tests/data/sample-run.mcap");
    let history = format!("{ROOT}/examples/history_staircase.csv");
    let mut scenes: Vec<Vec<String>> = vec![vec![]];
    for name in ["paper_L72", "paper_L192", "paper_L384"] {
        scenes.push(vec![
            "--scene".into(),
            format!("{ROOT}/configs/{name}.toml"),
        ]);
    }
    let mut runs: Vec<Vec<String>> = Vec::new();
    for scene in &scenes {
        for args in [
            vec!["scene"],
            vec!["pfail"],
            vec!["pfail", "--sweep-rates", "20,200kPa/min"],
            vec!["profile", "--boundary-pressure", "0.3sn"],
            vec!["forecast", "--horizon-s", "60"],
            vec!["plan"],
            vec!["plan", "--allow-transient", "--target", "0.3sn"],
        ] {
            let mut a: Vec<String> = args.into_iter().map(String::from).collect();
            a.extend(scene.iter().cloned());
            runs.push(a);
        }
    }
    for args in [
        vec!["forecast", "--history", &history],
        vec!["audit", "show", &recording],
        vec!["audit", "verify", &recording],
        vec!["replay", &recording],
    ] {
        runs.push(args.into_iter().map(String::from).collect());
    }
    // The coupled commands and their benchmarks, on the smallest layer the CLI runs.
    let cache = cli_support::TempDir::new("outputs-coupled");
    for args in [
        vec!["simulate", "--rate", "200kPa/min"],
        vec!["sweep", "--rates", "200kPa/min"],
        vec!["bench", "coupled", "--steps", "200"],
        vec![
            "bench",
            "dem",
            "--steps",
            "50",
            "--repeats",
            "1",
            "--lengths-d",
            "16",
            "--threads",
            "1",
            "--no-lammps",
        ],
    ] {
        let mut a: Vec<String> = args.into_iter().map(String::from).collect();
        a.extend(cli_support::tiny_coupled_scene());
        a.extend(["--cache-dir".into(), cache.path("packings")]);
        runs.push(a);
    }
    for args in &runs {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, text) = faultmargin(&a);
        assert!(ok, "{a:?}: {text}");
        let flags = flags_of.get(&args[0]).cloned().unwrap_or_default();
        problems.extend(user_findings(&a.join(" "), &text, &flags));
    }
    let mut docs = vec![
        format!("{ROOT}/README.md"),
        format!("{ROOT}/ARCHITECTURE.md"),
    ];
    for e in std::fs::read_dir(format!("{ROOT}/docs/guide")).unwrap() {
        docs.push(e.unwrap().path().display().to_string());
    }
    for doc in docs {
        let text = std::fs::read_to_string(&doc).unwrap();
        problems.extend(findings(&doc, &text, &BTreeSet::new()));
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// Runs `faultmargin ARGS` with stderr on a pseudo-terminal (util-linux `script`), stdout
/// discarded; what the terminal showed.
#[cfg(target_os = "linux")]
fn on_a_terminal(args: &str) -> String {
    let out = std::process::Command::new("script")
        .args([
            "-qec",
            &format!("{} {args} >/dev/null", cli_support::bin()),
            "/dev/null",
        ])
        .output()
        .expect("util-linux `script` runs");
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[cfg(target_os = "linux")]
#[test]
fn a_long_step_shows_progress_on_a_terminal_only_and_not_with_no_progress() {
    // About two seconds of planning: past the second after which the line appears.
    let shown = on_a_terminal("bench plan --repeats 600");
    assert!(shown.contains("bench plan … 1 s"), "{shown:?}");
    let quiet = on_a_terminal("--no-progress bench plan --repeats 600");
    assert!(!quiet.contains("bench plan …"), "{quiet:?}");
    // Off a terminal (as here, stderr captured) nothing is drawn either.
    let out = std::process::Command::new(cli_support::bin())
        .args(["bench", "plan", "--repeats", "600"])
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stderr).contains('…'));
}
