//! `bicql sac`: train SAC on a task's true reward, with evaluations, logs and checkpoints (or on
//! learned rewards, and with demonstrations mixed into its batches as an evaluator option).

use anyhow::Context;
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
    /// Env steps to train for (default: the preset's 1,000,000).
    #[arg(long)]
    steps: Option<u64>,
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
    #[command(flatten)]
    control: crate::args::RunControl,
}

fn config_for(args: &SacArgs) -> anyhow::Result<SacConfig> {
    let mut config = if args.control.resume {
        let path = args.out.join("config.json");
        let saved: serde_json::Value = store::read_json(&path)?;
        serde_json::from_value(saved["config"].clone())
            .with_context(|| format!("{}: field `config`", path.display()))?
    } else {
        match &args.config {
            Some(path) => store::read_json::<SacConfig>(path)?,
            None => SacConfig::preset(args.task),
        }
    };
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
    } else {
        // Repeating the run's own values is fine; changing them is not.
        let differs = |given: Option<u64>, saved: u64| given.is_some_and(|g| g != saved);
        if differs(args.seed, config.seed)
            || differs(args.eval_every, config.eval_every)
            || differs(args.checkpoint_every, config.checkpoint_every)
            || args.demonstration_share.is_some_and(|s| s != config.demonstration_share)
            || args.config.is_some()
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
            Some((path.display().to_string(), Dataset::read_hdf5(path)?))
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
