//! `bicql experts`: choose, measure and ship the expert and medium policies of a SAC run.

use bicql_core::experts::{run_task, ship};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ExpertsArgs {
    /// The SAC run folder (made by `bicql sac --out`).
    #[arg(long)]
    run: PathBuf,
    /// Where to write expert/, medium/ and returns.json (e.g. assets/policies/hopper).
    #[arg(long)]
    out: PathBuf,
    /// Deterministic episodes to measure each policy on.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
}

pub fn run(args: ExpertsArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let task = run_task(&args.run)?;
    let commands = vec![
        format!("scripts/bicql --threads 1 sac --task {} --seed <seed> --out <run>", task.name()),
        format!("scripts/bicql experts --run <run> --out {} --episodes {}", args.out.display(), args.episodes),
    ];
    let r = ship(&args.run, task, args.episodes, &args.out, commands)?;
    println!("{} ({} episodes each, seeds from {}):", r.task, args.episodes, r.expert.first_seed);
    for (name, p) in [("expert", &r.expert), ("medium", &r.medium)] {
        println!(
            "  {name:<7} step {:>8}: {:>8.1} ± {:<7.1} (training eval {:.1})",
            p.env_steps, p.mean_return, p.std_return, p.training_eval
        );
    }
    println!("  random {:>15.1} ± {:.1}", r.random.mean_return, r.random.std_return);
    println!("written to {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
