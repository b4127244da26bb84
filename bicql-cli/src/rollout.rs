//! `bicql rollout`: episodes of a task under the uniform random policy.

use bicql_envs::rollout::{random_policy_episodes, ReturnSummary};
use bicql_envs::Task;
use clap::Args;
use std::process::ExitCode;

#[derive(Args)]
pub struct RolloutArgs {
    /// The task: halfcheetah, hopper, walker2d or ant.
    #[arg(long, default_value = "hopper")]
    task: Task,
    /// Number of episodes (run in parallel).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the first episode; episode i uses seed + i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the episodes and summary as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: RolloutArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let episodes = random_policy_episodes(args.task, args.episodes, args.seed)?;
    let summary = ReturnSummary::of(&episodes);
    if args.json {
        let value = serde_json::json!({
            "task": args.task.gym_id(), "policy": "uniform random", "episodes": episodes, "summary": summary,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!("{} under the uniform random policy, {} episodes:", args.task.gym_id(), args.episodes);
    println!("{:>8} {:>12} {:>8}  end", "seed", "return", "length");
    for e in &episodes {
        let end = if e.terminated { "terminated" } else { "truncated" };
        println!("{:>8} {:>12.2} {:>8}  {end}", e.seed, e.episode_return, e.length);
    }
    println!(
        "mean return {:.2} ± {:.2} (std), mean length {:.1}",
        summary.mean_return, summary.std_return, summary.mean_length
    );
    Ok(ExitCode::SUCCESS)
}
