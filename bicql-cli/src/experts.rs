//! `bicql experts`: choose, measure and ship the expert and medium policies of a SAC run, or
//! re-measure a shipped folder on fresh blocks of seeds (`--check`).

use bicql_core::experts::{check, run_task, ship, worst_block, BlockReturn, SEED_BLOCKS};
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ExpertsArgs {
    /// The SAC run folder (made by `bicql sac --out`).
    #[arg(long, required_unless_present = "check", conflicts_with = "check")]
    run: Option<PathBuf>,
    /// Where to write expert/, medium/ and returns.json (e.g. assets/policies/hopper).
    #[arg(long, required_unless_present = "check", conflicts_with = "check")]
    out: Option<PathBuf>,
    /// Re-measure a shipped folder (e.g. assets/policies/ant) on fresh blocks of seeds, beside
    /// its returns.json: whether its numbers hold on other seeds. Writes nothing.
    #[arg(long, requires = "task")]
    check: Option<PathBuf>,
    /// The task of the folder given to --check.
    #[arg(long)]
    task: Option<Task>,
    /// Deterministic episodes to measure each policy on (per block of seeds).
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Write over the policies already in --out (without it, a folder that holds expert/,
    /// medium/ or returns.json is refused before anything runs, so shipped experts are not
    /// replaced by accident).
    #[arg(long, conflicts_with = "check")]
    replace: bool,
}

pub fn run(args: ExpertsArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    if let (Some(dir), Some(task)) = (&args.check, args.task) {
        let (returns, [expert, medium]) = check(dir, task, args.episodes)?;
        println!("{} ({}): {SEED_BLOCKS} blocks of {} episodes each", returns.task, dir.display(), args.episodes);
        for (name, shipped, blocks) in [("expert", &returns.expert, &expert), ("medium", &returns.medium, &medium)] {
            println!(
                "  {name:<7} shipped {:.1} ± {:.1} on {} episodes",
                shipped.mean_return, shipped.std_return, shipped.episodes
            );
            print_blocks(blocks);
        }
        return Ok(ExitCode::SUCCESS);
    }
    let (run, out) = (args.run.expect("clap requires --run"), args.out.expect("clap requires --out"));
    let held: Vec<&str> = ["expert", "medium", "returns.json"].into_iter().filter(|n| out.join(n).exists()).collect();
    anyhow::ensure!(
        held.is_empty() || args.replace,
        "{} already holds {}: pass --replace to write over them, or choose another --out",
        out.display(),
        held.join(", ")
    );
    let task = run_task(&run)?;
    let commands = vec![
        format!("scripts/bicql --threads 1 sac --task {} --seed <seed> --out <run>", task.name()),
        format!("scripts/bicql experts --run <run> --out {} --episodes {} --replace", out.display(), args.episodes),
    ];
    let r = ship(&run, task, args.episodes, &out, commands)?;
    println!("{} ({} episodes each, seeds from {}):", r.task, args.episodes, r.expert.first_seed);
    for c in &r.selection {
        println!(
            "  candidate step {:>8}: worst selection block {:.1} (training eval {:.1})",
            c.env_steps,
            worst_block(&c.blocks),
            c.training_eval
        );
    }
    for (name, p) in [("expert", &r.expert), ("medium", &r.medium)] {
        println!(
            "  {name:<7} step {:>8}: {:>8.1} ± {:<7.1} (training eval {:.1})",
            p.env_steps, p.mean_return, p.std_return, p.training_eval
        );
        print_blocks(&p.blocks);
    }
    println!("  random {:>15.1} ± {:.1}", r.random.mean_return, r.random.std_return);
    println!("written to {}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// One line per block of seeds, then the spread of their means.
fn print_blocks(blocks: &[BlockReturn]) {
    for b in blocks {
        println!(
            "    seeds from {:>10}: {:>8.1} ± {:<7.1} lowest {:>8.1}, {} of {} ended by a fall",
            b.first_seed, b.mean_return, b.std_return, b.min_return, b.terminated, b.episodes
        );
    }
    let best = blocks.iter().map(|b| b.mean_return).fold(f64::NEG_INFINITY, f64::max);
    println!("    block means {:.1} – {:.1}", worst_block(blocks), best);
}
