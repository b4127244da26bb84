//! `bicql`: offline inverse reinforcement learning (BiCQL-ML) on MuJoCo locomotion tasks.
//!
//! This binary only parses arguments and calls the libraries (`bicql-envs`, `bicql-core`);
//! each subcommand has its own file.

#![forbid(unsafe_code)]
// The doc comments of the argument structs are clap's `--help` text, written for a terminal:
// placeholders such as `runs/<task>-seed<seed>` are meant literally, not as HTML.
#![allow(rustdoc::invalid_html_tags)]

mod args;
mod audit;
mod bc;
mod bench;
mod csil;
mod dac;
mod dataset;
mod envs;
mod eval;
mod experts;
mod figures;
mod gate;
mod iqlearn;
mod irl;
mod offline;
mod paid;
mod progress;
mod reach;
mod render;
mod reproduce;
mod results;
mod rollout;
mod run;
mod sac;
mod shape;
mod sweep;
mod valuedice;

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
    /// The main job: expert demonstrations → BiCQL-ML → SAC on the learned reward → a report
    /// (markdown and a plot of true return vs env steps). Run again to resume.
    Run(run::RunArgs),
    /// List the tasks, or replay recorded Gymnasium transitions against them.
    Envs(envs::EnvsArgs),
    /// Run episodes of a task under the uniform random policy and print their returns.
    Rollout(rollout::RolloutArgs),
    /// Train SAC on a task's true reward (experts), with evaluations and exact checkpoints.
    Sac(sac::SacArgs),
    /// The true return of a saved policy over deterministic episodes.
    Eval(eval::EvalArgs),
    /// A clip (animated GIF) of a saved policy's deterministic episode, drawn by MuJoCo's renderer
    /// off screen, with the step, the true return and optionally a learned reward's return.
    Render(render::RenderArgs),
    /// Choose, measure and ship the expert and medium policies of a SAC run.
    Experts(experts::ExpertsArgs),
    /// How far SAC gets on a task's true reward by each 100k env steps, over one or more runs
    /// (default: the shipped expert's own), and the default budget its rule reads off them.
    Reach(reach::ReachArgs),
    /// Generate a dataset (D4RL's HDF5 layout) from the shipped policies.
    Dataset(dataset::DatasetArgs),
    /// Learn a reward from a dataset with BiCQL-ML.
    Irl(irl::IrlArgs),
    /// Audit a learned reward: does it pay the expert more than a bank of other behaviours
    /// (medium, random, zero action, pose hold, noisy expert, kept exploits), as the agent sees it?
    Audit(audit::AuditArgs),
    /// Gate a saved reward by the support of its demonstrations: paid in full near them,
    /// falling toward 0 (the value of ending an episode) away from them.
    Gate(gate::GateArgs),
    /// Shape a saved reward toward its demonstrations' states: the agent is paid
    /// γΦ(s') − Φ(s) on top of it while it trains (a slope toward them, the same optimum).
    Shape(shape::ShapeArgs),
    /// What a saved reward pays per step on a dataset: with its actions, zero or uniform ones,
    /// gated and ungated (and its shaping's mean potential).
    Paid(paid::PaidArgs),
    /// The behavioural-cloning baseline: regress a dataset's expert actions, measure the true return.
    Bc(bc::BcArgs),
    /// The offline ValueDICE baseline: match the expert's state-action distribution, measure the true return.
    Valuedice(valuedice::ValueDiceArgs),
    /// The online DAC baseline: SAC on a discriminator learnt against a dataset's expert transitions.
    Dac(dac::DacArgs),
    /// Offline IQ-Learn: inverse soft-Q learning on a dataset's expert transitions; its policy and
    /// its implicit reward Q(s, a) − γ V(s').
    Iqlearn(iqlearn::IqLearnArgs),
    /// Offline CSIL: a stationary behavioural-cloning policy and its coherent reward
    /// (1/d_a)(log π(a|s) − log prior(a)).
    Csil(csil::CsilArgs),
    /// One markdown table over finished `bicql run` folders (their result.json).
    Results(results::ResultsArgs),
    /// The paper's figures (true return vs env steps per task, one figure per data regime, seeds
    /// averaged, BC and the expert as levels) and their table, from finished `bicql run` folders.
    Figures(figures::FiguresArgs),
    /// A grid of runs from a TOML spec (tasks × trajectories × seeds × methods) on local worker
    /// processes or a Slurm job array; run again to resume. `bicql sweep status DIR` shows it.
    Sweep(sweep::SweepArgs),
    /// The paper's figures in one command: its grid as a sweep (local or Slurm), then the
    /// figures (SVG, PNG), every seed's curve (CSV) and the table of final scores.
    Reproduce(reproduce::ReproduceArgs),
    /// Measure speed (env steps against bare mj_step, training steps against the GEMM peak).
    Bench(bench::BenchArgs),
}

fn main() -> ExitCode {
    // A closed pipe on stdout (`bicql results | head`) ends the process quietly, as it does for
    // Unix tools; every file bicql writes is atomic or resumable, so nothing is left half-written.
    sigpipe::reset();
    let cli = Cli::parse();
    // Warnings (MuJoCo's among them) go to stderr; RUST_LOG=info or debug shows more.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let pool = match thread_pool(cli.threads) {
        Ok(pool) => pool,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    // The command runs on a worker of the pool, so the nn code's fork-joins start there
    // directly (from a non-pool thread every join would be a hand-off between threads).
    let result = pool.install(|| match cli.command {
        Command::Run(args) => run::run(args),
        Command::Envs(args) => envs::run(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Sac(args) => sac::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Render(args) => render::run(args),
        Command::Experts(args) => experts::run(args),
        Command::Reach(args) => reach::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::Irl(args) => irl::run(args),
        Command::Audit(args) => audit::run(args),
        Command::Gate(args) => gate::run(args),
        Command::Shape(args) => shape::run(args),
        Command::Paid(args) => paid::run(args),
        Command::Bc(args) => bc::run(args),
        Command::Valuedice(args) => valuedice::run(args),
        Command::Dac(args) => dac::run(args),
        Command::Iqlearn(args) => iqlearn::run(args),
        Command::Csil(args) => csil::run(args),
        Command::Results(args) => results::run(args),
        Command::Figures(args) => figures::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Bench(args) => bench::run(args),
    });
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The one thread pool of the run.
fn thread_pool(threads: Option<usize>) -> anyhow::Result<rayon::ThreadPool> {
    let threads = match threads {
        Some(0) => anyhow::bail!("--threads (or BICQL_THREADS) must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("bicql-worker-{i}"))
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start {threads} worker threads: {e}"))
}
