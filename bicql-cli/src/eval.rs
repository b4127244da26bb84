//! `bicql eval`: the true return of a saved policy over deterministic episodes.

use bicql_core::eval::{evaluate, EVAL_SEED_BASE};
use bicql_core::policy::Policy;
use bicql_envs::rollout::ReturnSummary;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct EvalArgs {
    /// A policy folder (policy.safetensors + policy.json).
    #[arg(long)]
    policy: PathBuf,
    /// The task (default: the one in the policy's card).
    #[arg(long)]
    task: Option<Task>,
    /// Number of deterministic episodes (run in parallel).
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Seed of the first episode's reset; episode i uses seed + i.
    #[arg(long, default_value_t = EVAL_SEED_BASE)]
    seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let policy = Policy::load(&args.policy)?;
    let task = match args.task {
        Some(t) => t,
        None => policy.card.task.parse()?,
    };
    anyhow::ensure!(
        policy.card.obs_dim == task.observation_dim() && policy.card.act_dim == task.action_dim(),
        "{}: the policy takes {} observations and gives {} actions, but {} has {} and {}",
        args.policy.display(),
        policy.card.obs_dim,
        policy.card.act_dim,
        task.gym_id(),
        task.observation_dim(),
        task.action_dim()
    );
    let episodes = evaluate(&policy, task, args.episodes, args.seed)?;
    let summary = ReturnSummary::of(&episodes);
    if args.json {
        let value = serde_json::json!({"task": task.gym_id(), "policy": args.policy, "seed": args.seed,
            "episodes": episodes, "summary": summary});
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!(
            "{} on {}: mean return {:.1} ± {:.1} (std) over {} deterministic episodes (seeds {}..{}), mean length {:.1}",
            args.policy.display(),
            task.gym_id(),
            summary.mean_return,
            summary.std_return,
            summary.episodes,
            args.seed,
            args.seed + args.episodes as u64 - 1,
            summary.mean_length
        );
    }
    Ok(ExitCode::SUCCESS)
}
