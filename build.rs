//! Records the git commit the engine is built from as `FAULTMARGIN_ENGINE_COMMIT`, which
//! checkpoints and campaign records cite (`coupled::ENGINE_COMMIT`). Outside a git checkout,
//! or without git, it is left unset and the engine reports `unknown`.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
    (out.status.success() && !text.is_empty()).then_some(text)
}

fn main() {
    if let Some(commit) = git(&["rev-parse", "HEAD"]) {
        println!("cargo:rustc-env=FAULTMARGIN_ENGINE_COMMIT={commit}");
    }
    // Rebuilt when HEAD moves: a commit, a checkout, or a branch's ref (loose or packed).
    let mut watched = vec!["HEAD".to_string(), "packed-refs".to_string()];
    watched.extend(git(&["symbolic-ref", "-q", "HEAD"]));
    for name in watched {
        // A path that does not exist would make cargo rerun this on every build.
        if let Some(path) = git(&["rev-parse", "--git-path", &name])
            && std::path::Path::new(&path).exists()
        {
            println!("cargo:rerun-if-changed={path}");
        }
    }
}
