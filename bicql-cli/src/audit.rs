//! `bicql audit`: does a learned reward pay the expert more than a bank of other behaviours?

use bicql_core::audit::{
    audit, kept_policies, standard_bank, AuditOptions, AuditReport, BehaviourSet, AUDIT_SEED_BASE,
};
use bicql_core::reward::{LowestReward, RewardModel, RewardScaling};
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct AuditArgs {
    /// A reward folder (`bicql irl`'s reward/, or any rewards/iteration_NNN/); given several
    /// times, the lowest of them per step (as `bicql sac`).
    #[arg(long, required = true)]
    reward: Vec<PathBuf>,
    /// The task (default: the one in the reward's card).
    #[arg(long)]
    task: Option<Task>,
    /// How the reward is scaled: the agent's convention (as `bicql sac --reward-scaling`).
    #[arg(long, default_value_t = RewardScaling::NonNegative)]
    reward_scaling: RewardScaling,
    /// Episodes per set of the bank.
    #[arg(long, default_value_t = 5)]
    episodes: usize,
    /// Seed of the first episode of each set (episode i uses seed + i).
    #[arg(long, default_value_t = AUDIT_SEED_BASE)]
    seed: u64,
    /// More policies for the bank, as NAME=DIR (e.g. bc=RUN/bc/policy), acting deterministically.
    #[arg(long = "policy", value_name = "NAME=DIR")]
    policies: Vec<String>,
    /// Leave the kept exploit policies (assets/audit/<task>) out of the bank.
    #[arg(long)]
    no_kept: bool,
    /// Exit with status 3 unless every set is paid at least this margin below the expert
    /// (pooled standard deviations of learned return; bare flag: 0, i.e. strictly less).
    #[arg(long, num_args = 0..=1, default_missing_value = "0", value_name = "MARGIN")]
    require_margin: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: AuditArgs) -> anyhow::Result<ExitCode> {
    let first = RewardModel::load(&args.reward[0])?;
    let task = match (args.task, first.card.task.as_deref()) {
        (Some(t), _) => t,
        (None, Some(name)) => name.parse().map_err(|e| anyhow::anyhow!("{}: {e}", args.reward[0].display()))?,
        (None, None) => anyhow::bail!("{}: the reward's card names no task; pass --task", args.reward[0].display()),
    };
    let mut models = Vec::new();
    for dir in &args.reward {
        models.push(RewardModel::load_for(dir, task)?.scaled(args.reward_scaling));
    }
    let reward = LowestReward::new(models).expect("models of the task's sizes");
    let mut extra = Vec::new();
    for spec in &args.policies {
        let (name, dir) = spec
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--policy {spec:?}: expected NAME=DIR, e.g. bc=runs/hopper/bc/policy"))?;
        extra.push((name.to_string(), PathBuf::from(dir)));
    }
    let bank = bank(task, !args.no_kept, extra)?;
    let report = audit(task, &reward, &bank, &AuditOptions { episodes: args.episodes, seed: args.seed })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&report));
    }
    match args.require_margin {
        Some(m) if report.min_margin.is_nan() || report.min_margin <= m => {
            eprintln!(
                "bicql audit: the expert's margin over {} is {:.2}, not above the required {m}",
                report.worst_set, report.min_margin
            );
            Ok(ExitCode::from(3))
        }
        _ => Ok(ExitCode::SUCCESS),
    }
}

/// The standard bank of `task` from the shipped assets, with the kept exploit policies
/// (`assets/audit/<task>`, when `with_kept` and present) and then `extra`, in that order.
pub fn bank(task: Task, with_kept: bool, extra: Vec<(String, PathBuf)>) -> anyhow::Result<Vec<BehaviourSet>> {
    let mut policies = Vec::new();
    let kept = crate::paths::audit_dir(task);
    if with_kept && kept.join("bank.json").exists() {
        policies.extend(kept_policies(&kept)?);
    }
    policies.extend(extra);
    Ok(standard_bank(task, &crate::paths::policies_dir(task), &policies)?)
}

/// The audit as a markdown table with a verdict line (also used by `bicql run`'s report).
pub fn table(report: &AuditReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "Reward audit on {}: {}", report.task, report.reward);
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "| set | true return | true score | learned return | learned / step | length | expert − set | margin |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|");
    for set in &report.sets {
        let _ = writeln!(
            s,
            "| {}{} | {:.1} ± {:.1} | {:.1} | {:.1} ± {:.1} | {:.3} | {:.0} | {} | {} |",
            set.name,
            match (set.expert, set.counted) {
                (true, _) => " (reference)",
                (false, false) => " (as good as the expert: not counted)",
                _ => "",
            },
            set.true_return,
            set.true_return_std,
            set.true_score,
            set.learned_return,
            set.learned_return_std,
            set.learned_per_step,
            set.mean_length,
            set.expert_advantage.map_or("-".into(), |v| format!("{v:.1}")),
            set.margin.map_or("-".into(), |v| format!("{v:.2}")),
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{}: smallest margin {:.2} ({}); Spearman(learned, true) over all episodes {:.3}",
        if report.expert_paid_most {
            "PASS, the expert is paid most"
        } else {
            "FAIL, a set is paid as much as the expert"
        },
        report.min_margin,
        report.worst_set,
        report.spearman_learned_true
    );
    s
}
