//! `bicql eval`: the true return of a saved policy over deterministic episodes.

use bicql_core::eval::{evaluate, evaluate_with_reward, EVAL_SEED_BASE};
use bicql_core::policy::Policy;
use bicql_core::reward::LowestReward;
use bicql_core::reward::{RewardModel, RewardScaling};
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
    /// Also sum this learned reward (a `bicql irl` reward folder) over the same episodes; given
    /// several times, the lowest of them per step (as `bicql sac`).
    #[arg(long)]
    reward: Vec<PathBuf>,
    /// How the learned reward is scaled (as `bicql sac --reward-scaling`).
    #[arg(long, default_value_t = RewardScaling::NonNegative)]
    reward_scaling: RewardScaling,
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
    policy.check_fits(&args.policy, task)?;
    if !args.reward.is_empty() {
        return with_learned_reward(&args, &policy, task);
    }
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

/// The true return and the learned reward's return of the same episodes.
fn with_learned_reward(args: &EvalArgs, policy: &Policy, task: Task) -> anyhow::Result<ExitCode> {
    let mut models = Vec::new();
    for dir in &args.reward {
        let model = RewardModel::load_for(dir, task)?.scaled(args.reward_scaling);
        models.push(model);
    }
    // A yardstick: the (first) reward's mean on its own data, scaled the same way.
    let on_data = models[0].scale(models[0].card.mean_on_data);
    let reward = LowestReward::new(models).expect("models of the task's sizes");
    let runs = evaluate_with_reward(policy, task, args.episodes, args.seed, &reward)?;
    let episodes: Vec<_> = runs.iter().map(|r| r.episode).collect();
    let summary = ReturnSummary::of(&episodes);
    let learned: Vec<f64> = runs.iter().map(|r| r.learned_return).collect();
    let mean_learned = learned.iter().sum::<f64>() / learned.len() as f64;
    let steps = episodes.iter().map(|e| e.length).sum::<usize>().max(1) as f64;
    let per_step = learned.iter().sum::<f64>() / steps;
    if args.json {
        let value = serde_json::json!({"task": task.gym_id(), "policy": args.policy, "seed": args.seed,
            "reward": args.reward, "reward_scaling": args.reward_scaling.to_string(), "episodes": runs,
            "summary": summary, "mean_learned_return": mean_learned, "learned_reward_per_step": per_step,
            "learned_reward_per_step_on_its_data": on_data});
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!(
            "{} on {}: true return {:.1} ± {:.1}, learned ({}) return {:.1} over {} deterministic episodes, mean length {:.1}",
            args.policy.display(),
            task.gym_id(),
            summary.mean_return,
            summary.std_return,
            args.reward_scaling,
            mean_learned,
            summary.episodes,
            summary.mean_length
        );
        println!("learned reward per step {per_step:.3} (on the data it was learned from: {on_data:.3})");
    }
    Ok(ExitCode::SUCCESS)
}
