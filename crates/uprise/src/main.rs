//! `uprise`: teach wheeled-legged robots to get up after a fall.

mod bench;
mod bench_train;
mod eval;
mod export;
mod pca;
mod play;
mod render;
mod report;
mod robot_cmd;
mod terrain_cmd;
mod tfevents;
mod train;
mod trajectory;

use clap::{Parser, Subcommand};

/// Writes `bytes` to `path` atomically: a temporary file beside it, renamed into place, so
/// a kill never leaves half a file. Errors name `path`, the file the user asked for.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), String> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let fail = |e: std::io::Error| format!("{}: {e}", path.display());
    std::fs::write(&tmp, bytes).map_err(fail)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        fail(e)
    })
}

/// Refuses to write `flag`'s file `path` over something `uprise` did not write there. An
/// output replaces only an earlier output of its own kind (`looks_like` reads the file's
/// first bytes) or an empty file, so a mistyped `--out` never destroys a policy, a config or
/// a user's own file.
pub fn check_replaceable(
    path: &std::path::Path,
    flag: &str,
    kind: &str,
    looks_like: fn(&[u8]) -> bool,
) -> Result<(), String> {
    use std::io::Read;
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(format!("{flag} {}: {e}", path.display())),
    };
    if meta.is_dir() {
        return Err(format!(
            "{flag} {}: is a folder; give a file name for {kind}",
            path.display()
        ));
    }
    let mut head = Vec::with_capacity(256);
    std::fs::File::open(path)
        .and_then(|f| f.take(256).read_to_end(&mut head))
        .map_err(|e| format!("{flag} {}: {e}", path.display()))?;
    if head.is_empty() || looks_like(&head) {
        return Ok(());
    }
    Err(format!(
        "{flag} {}: the file exists and is not {kind}; uprise replaces only an earlier \
         output of its own kind (remove the file or choose another path)",
        path.display()
    ))
}

/// `n` and a noun, plural unless `n` is 1 ("1 episode", "2 episodes").
pub fn count_of(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

/// A path as a shell word, for the commands the tool suggests: as it is where it has only
/// safe characters, else in single quotes (spaces, `$`, quotes...), so it pastes whole.
pub fn shell_word(path: &std::path::Path) -> String {
    let s = path.to_string_lossy();
    let safe = |c: char| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c);
    if !s.is_empty() && s.chars().all(safe) {
        s.into_owned()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// A PNG image's first bytes (its signature).
pub fn is_png(head: &[u8]) -> bool {
    head.starts_with(b"\x89PNG\r\n\x1a\n")
}

/// A count option limited to `lo..=hi`, checked while parsing (`--envs 0` is an error that
/// names the option, not a division by zero later).
pub fn count_in<T: TryFrom<u64> + Clone + Send + Sync + 'static>(
    lo: u64,
    hi: u64,
) -> clap::builder::RangedU64ValueParser<T> {
    clap::builder::RangedU64ValueParser::<T>::new().range(lo..=hi)
}

/// The same file, however the two paths are written (as written, for files not yet made).
pub fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

#[derive(Parser)]
#[command(
    name = "uprise",
    version = env!("UPRISE_VERSION"),
    about = "Fall recovery for wheeled-legged robots, trained on a CPU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a recovery policy with asymmetric PPO (defaults: Go2-W, the paper's settings).
    Train(train::TrainArgs),
    /// Evaluate a policy on N random falls: a results folder (metrics, episodes, traces).
    Eval(Box<eval::EvalArgs>),
    /// Turn results folders (or policies, evaluated first with --eval) into report.md with the paper's tables and PNG figures.
    Report(report::ReportArgs),
    /// Watch recoveries: GIF, filmstrip and trajectory per episode (or --replay one).
    Play(Box<play::PlayArgs>),
    /// Export a policy for a robot: ONNX with the joint order, scales and gains as metadata.
    Export(export::ExportArgs),
    /// Check a robot (built-in or your URDF's settings file): joints, shapes, sizes, stance.
    Robot(robot_cmd::RobotArgs),
    /// Generate a terrain tile and write a shaded image of it.
    Terrain(terrain_cmd::TerrainArgs),
    /// Measure throughput.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(*args).map(|_| ()),
        Command::Report(args) => report::run(args).map(|_| ()),
        Command::Bench { what } => bench::run(what),
        Command::Robot(args) => robot_cmd::run(args),
        Command::Terrain(args) => terrain_cmd::run(args),
        Command::Export(args) => export::run(args),
        Command::Play(args) => play::run(*args),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod shell_word_tests {
    use super::shell_word;
    use std::path::Path;

    #[test]
    fn paths_paste_whole() {
        assert_eq!(
            shell_word(Path::new("runs/go2w-1.5/x.safetensors")),
            "runs/go2w-1.5/x.safetensors"
        );
        assert_eq!(shell_word(Path::new("/tmp/spa ce/ü")), "'/tmp/spa ce/ü'");
        assert_eq!(shell_word(Path::new("it's")), "'it'\\''s'");
        assert_eq!(shell_word(Path::new("")), "''");
    }
}
