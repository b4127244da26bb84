//! `bicql reach`: how far SAC gets on a task's true reward by each 100k env steps, over one or
//! more runs, and the default budget the rule of `sac::default_env_steps` reads off them.

use bicql_core::experts::{
    budget_rule, budget_runs, load_returns, reach, true_reward_curve, ReachRow, BUDGET_BAR, BUDGET_FLOOR, BUDGET_GRAIN,
    EXPERT_RUN,
};
use bicql_core::reward::{EnvReward, RewardSource};
use bicql_core::store;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ReachArgs {
    /// The task.
    #[arg(long)]
    task: Task,
    /// A `bicql sac` folder trained on the task's true reward (its evals.csv); give it once per
    /// run. Without any, the runs the shipped default was read off: the task's shipped controls
    /// (`assets/policies/<task>/controls/`) when there are three or more, else the expert's own run.
    #[arg(long = "run")]
    runs: Vec<PathBuf>,
    /// Count the shipped expert's own training run too when --run is given.
    #[arg(long)]
    with_expert_run: bool,
    /// One JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: ReachArgs) -> anyhow::Result<ExitCode> {
    let dir = bicql_core::assets::policies_dir(args.task)?;
    let returns = load_returns(&dir)?;
    let (expert, random) = (returns.expert.mean_return, returns.random.mean_return);
    let mut names = Vec::new();
    let mut curves = Vec::new();
    if args.runs.is_empty() {
        // The runs the shipped default was read off.
        let runs = budget_runs(&dir);
        anyhow::ensure!(!runs.is_empty(), "{}: no training_evals.csv (the expert's run)", dir.display());
        for (name, curve) in runs {
            names.push(name);
            curves.push(curve);
        }
    } else if args.with_expert_run {
        let curve = true_reward_curve(&dir);
        anyhow::ensure!(!curve.is_empty(), "{}: no training_evals.csv (the expert's run)", dir.display());
        names.push(EXPERT_RUN.to_string());
        curves.push(curve);
    }
    for run in &args.runs {
        curves.push(true_reward_run(run, args.task)?);
        names.push(run.display().to_string());
    }
    let rows = reach(&curves, random, expert, BUDGET_GRAIN);
    let budget = budget_rule(&rows, BUDGET_FLOOR, BUDGET_BAR);
    let shipped = bicql_core::sac::default_env_steps(args.task);
    if args.json {
        let json = serde_json::json!({
            "task": args.task.gym_id(), "runs": names, "expert_return": expert, "random_return": random,
            "rows": rows, "bar": BUDGET_BAR, "floor": BUDGET_FLOOR, "budget": budget, "default_env_steps": shipped,
        });
        println!("{json}");
        return Ok(ExitCode::SUCCESS);
    }
    print!("{}", table(args.task, &names, &rows, (expert, random)));
    let rule = format!(
        "the first multiple of {}k env steps, at least {}k, from which on the runs' mean holds ≥ {BUDGET_BAR}",
        BUDGET_GRAIN / 1000,
        BUDGET_FLOOR / 1000
    );
    match budget {
        Some(steps) => println!("budget by the rule ({rule}): {steps} (the shipped default: {shipped})"),
        None => println!(
            "budget by the rule ({rule}): not within these runs (they end at {}; the shipped default: {shipped})",
            rows.last().map_or(0, |r| r.steps)
        ),
    }
    Ok(ExitCode::SUCCESS)
}

/// The evaluation curve of a `bicql sac` folder, refused unless it trained on `task`'s true
/// reward with no demonstrations in its batches (the evaluator's reach is about that SAC alone).
fn true_reward_run(run: &std::path::Path, task: Task) -> anyhow::Result<Vec<(u64, f64)>> {
    let path = run.join("config.json");
    let config: serde_json::Value = store::read_json(&path)?;
    let (trained_on, reward) = (config["task"].as_str().unwrap_or_default(), config["reward"].as_str());
    anyhow::ensure!(
        trained_on == task.gym_id(),
        "{}: field `task` is {trained_on:?}, not {} (--task {})",
        path.display(),
        task.gym_id(),
        task.name()
    );
    anyhow::ensure!(
        reward == Some(EnvReward.describe().as_str()),
        "{}: field `reward` is {reward:?}: not a run on the task's true reward (`bicql sac` without --reward)",
        path.display()
    );
    let share = config["config"]["demonstration_share"].as_f64().unwrap_or(0.0);
    anyhow::ensure!(
        share == 0.0,
        "{}: field `config.demonstration_share` is {share}: demonstrations in SAC's batches are another evaluator",
        path.display()
    );
    let curve = bicql_core::pipeline::eval_curve(run);
    anyhow::ensure!(!curve.is_empty(), "{}: no evaluations yet (evals.csv)", run.display());
    Ok(curve)
}

/// The markdown table: a row per multiple of the grain, the runs' mean and each run's score.
fn table(task: Task, names: &[String], rows: &[ReachRow], (expert, random): (f64, f64)) -> String {
    let mut t = format!(
        "{}: SAC on the true reward, normalised (expert {expert:.1}, random {random:.1}); runs: {}\n\n",
        task.gym_id(),
        names.iter().enumerate().map(|(i, n)| format!("{} = {n}", i + 1)).collect::<Vec<_>>().join(", ")
    );
    t.push_str(&format!(
        "each run: its evaluation at that step (in brackets: the mean of its evaluations over the {}k before)\n\n",
        BUDGET_GRAIN / 1000
    ));
    t.push_str(&format!(
        "| env steps | mean | mean over the {}k before | {} |\n",
        BUDGET_GRAIN / 1000,
        (1..=names.len()).map(|i| i.to_string()).collect::<Vec<_>>().join(" | ")
    ));
    t.push_str(&format!("|---|---|---|{}\n", "---|".repeat(names.len())));
    for r in rows {
        let scores: Vec<String> =
            r.scores.iter().zip(&r.window_scores).map(|(s, w)| format!("{s:.1} ({w:.1})")).collect();
        t.push_str(&format!("| {} | {:.1} | {:.1} | {} |\n", r.steps, r.mean, r.window_mean, scores.join(" | ")));
    }
    t
}
