//! `bicql`: offline inverse reinforcement learning (BiCQL-ML) on MuJoCo locomotion tasks.
//!
//! This binary only parses arguments and calls the libraries (`bicql-envs`, `bicql-core`);
//! each subcommand has its own file.

mod bench;
mod envs;
mod rollout;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "bicql",
    version,
    about = "Offline inverse RL (BiCQL-ML) on MuJoCo tasks: from raw simulator to report"
)]
struct Cli {
    /// Worker threads for everything parallel (one pool for the whole run). Default: the
    /// machine's available cores. Results do not depend on it unless a command says so.
    #[arg(long, global = true, env = "BICQL_THREADS")]
    threads: Option<usize>,

    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the tasks, or replay recorded Gymnasium transitions against them.
    Envs(envs::EnvsArgs),
    /// Run episodes of a task under the uniform random policy and print their returns.
    Rollout(rollout::RolloutArgs),
    /// Measure speed (env steps against bare mj_step, ...).
    Bench(bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Warnings (MuJoCo's among them) go to stderr; RUST_LOG=info or debug shows more.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    if let Err(e) = init_thread_pool(cli.threads) {
        eprintln!("error: {e:#}");
        return ExitCode::from(2);
    }
    let result = match cli.command {
        Command::Envs(args) => envs::run(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Bench(args) => bench::run(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_thread_pool(threads: Option<usize>) -> anyhow::Result<()> {
    let threads = match threads {
        Some(0) => anyhow::bail!("--threads (or BICQL_THREADS) must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(|e| anyhow::anyhow!("cannot start {threads} worker threads: {e}"))
}
