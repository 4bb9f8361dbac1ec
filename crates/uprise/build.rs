//! Records the commit the binary is built from: run folders and results name the code that
//! made them, not whatever the checkout holds when the binary runs.

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        // Rebuild when HEAD moves: the HEAD file, the branch it names, the packed refs. Only
        // files that exist (cargo reruns the script every build for a missing one).
        let mut watched = vec![format!("{dir}/HEAD"), format!("{dir}/packed-refs")];
        if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
            watched.push(format!("{dir}/{branch}"));
        }
        for f in watched.iter().filter(|f| Path::new(f).exists()) {
            println!("cargo:rerun-if-changed={f}");
        }
    }
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=UPRISE_GIT_COMMIT={commit}");
    // `uprise --version`: the package version and the commit's first 12 digits.
    let short: String = commit.chars().take(12).collect();
    println!(
        "cargo:rustc-env=UPRISE_VERSION={} ({short})",
        std::env::var("CARGO_PKG_VERSION").unwrap_or_default()
    );
}
