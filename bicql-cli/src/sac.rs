//! `bicql sac`: train SAC on a task's true reward, with evaluations, logs and checkpoints (or on
//! learned rewards, and with demonstrations mixed into its batches as an evaluator option).

use anyhow::Context;
use bicql_core::budget::Budget;
use bicql_core::dataset::Dataset;
use bicql_core::eval::{normalized_score, steps_to_reach};
use bicql_core::experts::load_returns;
use bicql_core::reward::{EnvReward, LowestReward, RewardSource};
use bicql_core::reward::{RewardModel, RewardScaling};
use bicql_core::sac::{train_with_demonstrations, Demonstrations, SacConfig, TrainOptions};
use bicql_core::store;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct SacArgs {
    /// The task: halfcheetah, hopper, walker2d or ant.
    #[arg(long, default_value = "hopper")]
    task: Task,
    /// Env steps to train for (default: the preset's 1,000,000, or the budget's).
    #[arg(long)]
    steps: Option<u64>,
    /// SAC's settings as `bicql run --budget` gives them to SAC on a learned reward: quick 30k
    /// env steps, default the task's (Hopper 300k, Walker2d 1M, HalfCheetah 400k, Ant 900k;
    /// evaluations every 10k, checkpoints every 50k), full 1M. Without it, the task's preset.
    #[arg(long, value_enum, conflicts_with = "config")]
    budget: Option<Budget>,
    /// Seed of every random stream.
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder (logs, evaluations, policies, checkpoints).
    #[arg(long)]
    out: PathBuf,
    /// A JSON file of SacConfig fields to override the task's preset (the rest keep defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Evaluate every N env steps (10 deterministic episodes by default).
    #[arg(long)]
    eval_every: Option<u64>,
    /// Write a checkpoint every N env steps.
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Train on this learned reward (a `bicql irl` reward folder) instead of the task's; the
    /// true return is still what is evaluated and logged. Pass it again with --resume.
    /// Given several times, each transition is paid the lowest of the learned rewards (each
    /// scaled on its own data): a pessimistic combination.
    #[arg(long)]
    reward: Vec<PathBuf>,
    /// How to scale the learned reward with its statistics on the data it was learned from:
    /// raw, standardised ((r − mean)/std) or non-negative ((r − min)/std, so that no step the data
    /// covers is worth less than ending the episode). Needs --reward.
    #[arg(long)]
    reward_scaling: Option<RewardScaling>,
    /// Mix the expert transitions of this dataset (D4RL layout, e.g. a run's
    /// demonstrations.hdf5) into every update batch, paid the run's reward, never the file's true
    /// one. An evaluator option: it measures the reward and the demonstrations together. Needs
    /// --demonstration-share (or demonstration_share in --config); pass it again with --resume.
    #[arg(long)]
    demonstrations: Option<PathBuf>,
    /// The fraction of every update batch drawn from --demonstrations, in [0, 1)
    /// (round(F × batch_size) rows; the rest from the replay buffer). Default 0: none.
    #[arg(long)]
    demonstration_share: Option<f64>,
    /// Start the actor from this policy folder (the same layer sizes; e.g.
    /// assets/policies/walker2d/expert); the buffer starts with uniform actions as usual. A
    /// diagnostic (does SAC stay at that policy under the reward, or leave it?), never a default.
    #[arg(long, value_name = "DIR")]
    initial_policy: Option<PathBuf>,
    /// Updates after learning starts in which the actor is held while the critics learn and α
    /// tunes (with --initial-policy: the critics learn its values before the actor follows
    /// them). Default 0.
    #[arg(long, value_name = "UPDATES")]
    actor_warmup: Option<u64>,
    #[command(flatten)]
    control: crate::args::RunControl,
}

fn config_for(args: &SacArgs) -> anyhow::Result<SacConfig> {
    let mut config = if args.control.resume {
        let (path, saved) = crate::args::saved_run(&args.out)?;
        serde_json::from_value(saved["config"].clone())
            .with_context(|| format!("{}: field `config`", path.display()))?
    } else {
        match &args.config {
            Some(path) => store::read_config::<SacConfig>(path)?,
            None => match args.budget {
                Some(budget) => SacConfig::for_budget(budget, args.task),
                None => SacConfig::preset(args.task),
            },
        }
    };
    // On --resume the budget must name the run's own settings (--steps alone may change them, so the
    // command that started a run with `--budget B --steps N` resumes it when given again).
    let budget_differs = args.control.resume
        && args.budget.is_some_and(|budget| {
            let mut expected = SacConfig::for_budget(budget, args.task);
            expected.seed = config.seed;
            expected.demonstration_share = config.demonstration_share;
            expected.total_steps = config.total_steps;
            expected != config
        });
    if let Some(steps) = args.steps {
        config.total_steps = steps;
    }
    if !args.control.resume {
        if let Some(seed) = args.seed {
            config.seed = seed;
        }
        if let Some(n) = args.eval_every {
            config.eval_every = n;
        }
        if let Some(n) = args.checkpoint_every {
            config.checkpoint_every = n;
        }
        if let Some(share) = args.demonstration_share {
            config.demonstration_share = share;
        }
        if let Some(dir) = &args.initial_policy {
            config.initial_policy = Some(dir.clone());
        }
        if let Some(n) = args.actor_warmup {
            config.actor_warmup = n;
        }
    } else {
        // Repeating the run's own values is fine; changing them is not.
        let differs = |given: Option<u64>, saved: u64| given.is_some_and(|g| g != saved);
        if differs(args.seed, config.seed)
            || differs(args.eval_every, config.eval_every)
            || differs(args.checkpoint_every, config.checkpoint_every)
            || args.demonstration_share.is_some_and(|s| s != config.demonstration_share)
            || args.initial_policy.as_ref().is_some_and(|d| Some(d) != config.initial_policy.as_ref())
            || differs(args.actor_warmup, config.actor_warmup)
            || args.config.is_some()
            || budget_differs
        {
            anyhow::bail!(
                "--resume continues the run's own configuration ({}); only --steps may change it",
                args.out.join("config.json").display()
            );
        }
    }
    Ok(config)
}

pub fn run(args: SacArgs) -> anyhow::Result<ExitCode> {
    let config = config_for(&args)?;
    let bar = crate::progress::bar(config.total_steps, "env steps", args.control.quiet);
    let options = TrainOptions { resume: args.control.resume, stop_at: args.control.stop_at };
    let scaling = args.reward_scaling.unwrap_or_default();
    let mut models = Vec::new();
    for dir in &args.reward {
        let model = RewardModel::load_for(dir, args.task)?;
        models.push(model.scaled(scaling));
    }
    let mut reward: Box<dyn RewardSource> = match models.len() {
        0 => {
            anyhow::ensure!(args.reward_scaling.is_none(), "--reward-scaling needs --reward DIR (a learned reward)");
            Box::new(EnvReward)
        }
        1 => Box::new(models.pop().expect("one model")),
        _ => Box::new(LowestReward::new(models).expect("models of the task's sizes")),
    };
    let data = match &args.demonstrations {
        None => None,
        Some(path) => {
            anyhow::ensure!(
                config.demonstration_share > 0.0,
                "--demonstrations {} is used only with a demonstration share above 0: pass \
                 --demonstration-share F (or set demonstration_share in --config)",
                path.display()
            );
            let data = Dataset::read_hdf5(path)?;
            data.check(path, Some(args.task))?;
            Some((path.display().to_string(), data))
        }
    };
    let demonstrations = data.as_ref().map(|(name, data)| Demonstrations { data, name });
    let summary = train_with_demonstrations(
        args.task,
        &config,
        reward.as_mut(),
        demonstrations,
        &args.out,
        &options,
        &mut |p| show_progress(&bar, p),
    )?;
    bar.finish_and_clear();
    let eval =
        |e: Option<(u64, f64, f64)>| e.map_or("none".into(), |(s, m, sd)| format!("{m:.1} ± {sd:.1} at step {s}"));
    println!(
        "{} SAC on {}: {} env steps, {} episodes, {:.0} s",
        if summary.finished { "finished" } else { "stopped" },
        summary.task,
        summary.env_steps,
        summary.episodes,
        summary.wall_s
    );
    println!("last evaluation: {}", eval(summary.last_eval));
    println!("best evaluation: {}", eval(summary.best_eval));
    report_against_expert(&args, &summary);
    println!("outputs in {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}

/// The normalised score against the shipped expert and random returns, when they are shipped.
fn report_against_expert(args: &SacArgs, summary: &bicql_core::sac::SacSummary) {
    let Ok(dir) = bicql_core::assets::policies_dir(args.task) else { return };
    let Ok(returns) = load_returns(&dir) else { return };
    let curve = bicql_core::pipeline::eval_curve(&args.out);
    let (expert, random) = (returns.expert.mean_return, returns.random.mean_return);
    if let Some((_, r, _)) = summary.last_eval {
        println!(
            "normalised score {:.1} (expert {expert:.1}, random {random:.1})",
            normalized_score(r, random, expert)
        );
    }
    match steps_to_reach(&curve, random + 0.9 * (expert - random)) {
        Some(step) => println!("reached 90 % of the expert after {step} env steps"),
        None => println!("did not reach 90 % of the expert within {} env steps", summary.env_steps),
    }
}

/// Updates a bar with the training loop's numbers.
pub fn show_progress(bar: &indicatif::ProgressBar, p: &bicql_core::sac::Progress) {
    bar.set_position(p.step);
    let fmt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.0}"));
    bar.set_message(format!(
        "| return {} | eval {} | {:.0} updates/s | α {:.3}",
        fmt(p.recent_return),
        fmt(p.last_eval),
        p.updates_per_s,
        p.stats.alpha
    ));
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        sac: SacArgs,
    }

    fn config(args: &[&str]) -> anyhow::Result<SacConfig> {
        let cli = Cli::try_parse_from(std::iter::once("sac").chain(args.iter().copied()))?;
        config_for(&cli.sac)
    }

    #[test]
    fn the_budget_gives_the_settings_bicql_run_gives_sac() {
        let walker = config(&["--task", "walker2d", "--budget", "default", "--seed", "4", "--out", "x"]).unwrap();
        assert_eq!(walker, SacConfig { seed: 4, ..SacConfig::for_budget(Budget::Default, Task::Walker2d) });
        assert_eq!(walker.total_steps, 1_000_000);
        assert_eq!((walker.eval_every, walker.checkpoint_every), (10_000, 50_000));
        let quick = config(&["--task", "ant", "--budget", "quick", "--steps", "12000", "--out", "x"]).unwrap();
        assert_eq!(quick.total_steps, 12_000);
        assert_eq!(quick.learning_starts, SacConfig::for_budget(Budget::Quick, Task::Ant).learning_starts);
        // Without a budget, the task's preset (1M env steps), as before.
        assert_eq!(config(&["--task", "hopper", "--out", "x"]).unwrap(), SacConfig::preset(Task::Hopper));
        let err = config(&["--budget", "default", "--config", "c.json", "--out", "x"]).err().unwrap();
        assert!(err.to_string().contains("--config"), "{err}");
    }

    #[test]
    fn a_resumed_run_keeps_its_budget() {
        let dir = std::env::temp_dir().join(format!("bicql-sac-budget-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let saved = SacConfig { seed: 7, ..SacConfig::for_budget(Budget::Default, Task::Hopper) };
        store::write_json(&dir.join("config.json"), &serde_json::json!({ "config": saved })).unwrap();
        let out = dir.to_str().unwrap();
        let same = config(&["--task", "hopper", "--budget", "default", "--resume", "--out", out]).unwrap();
        assert_eq!(same, saved);
        let longer =
            config(&["--task", "hopper", "--budget", "default", "--steps", "500000", "--resume", "--out", out]);
        assert_eq!(longer.unwrap().total_steps, 500_000);
        let err = config(&["--task", "hopper", "--budget", "quick", "--resume", "--out", out]).err().unwrap();
        assert!(err.to_string().contains("only --steps"), "{err}");
        // A run started as `--budget default --steps 1000000` resumes when its own command is given again.
        let extended = SacConfig { total_steps: 1_000_000, ..saved };
        store::write_json(&dir.join("config.json"), &serde_json::json!({ "config": extended })).unwrap();
        let again =
            config(&["--task", "hopper", "--budget", "default", "--steps", "1000000", "--resume", "--out", out]);
        assert_eq!(again.unwrap(), extended);
        let same_budget = config(&["--task", "hopper", "--budget", "default", "--resume", "--out", out]);
        assert_eq!(same_budget.unwrap(), extended, "the budget's other settings match; its length is the run's");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
