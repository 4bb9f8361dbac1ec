//! `uprise`: teach wheeled-legged robots to get up after a fall.

mod bench;
mod play;
mod render;
mod terrain_cmd;
mod tfevents;
mod train;
mod trajectory;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "uprise",
    version,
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
    /// Success rate of a trained run's policy on fresh falls (first version).
    Eval(train::EvalArgs),
    /// Watch recoveries: GIF, filmstrip and trajectory per episode (or --replay one).
    Play(Box<play::PlayArgs>),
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
        Command::Eval(args) => train::eval(args),
        Command::Bench { what } => bench::run(what),
        Command::Terrain(args) => terrain_cmd::run(args),
        Command::Play(args) => play::run(*args),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
