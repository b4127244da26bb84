//! `bicql iqlearn`: offline IQ-Learn on a dataset's expert transitions: its own policy and its
//! implicit reward.

use bicql_core::iqlearn::{train, IqLearnConfig, IqLearnOptions};
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct IqLearnArgs {
    /// The dataset (HDF5, D4RL's layout); IQ-Learn learns from its expert transitions (all of
    /// them when none are marked).
    #[arg(long)]
    data: PathBuf,
    /// The task (default: the dataset's own, from its metadata).
    #[arg(long)]
    task: Option<Task>,
    /// Output folder: policy/ (what `bicql eval` reads), reward/ (what `bicql sac --reward` and
    /// `bicql audit` read), evals.csv, checkpoints/, summary.json.
    #[arg(long)]
    out: PathBuf,
    /// Gradient steps (default 100,000).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// A JSON file of IqLearnConfig fields (the rest keep their defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    control: crate::args::RunControl,
}

pub fn run(args: IqLearnArgs) -> anyhow::Result<ExitCode> {
    let (data, task) = crate::offline::dataset_and_task(&args.data, args.task)?;
    let mut config: IqLearnConfig =
        crate::offline::config_of(&args.out, args.control.resume, args.config.as_deref(), args.seed)?;
    if let Some(steps) = args.steps {
        config.steps = steps;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    let quiet = args.control.quiet;
    let options = IqLearnOptions { resume: args.control.resume, stop_at: args.control.stop_at.map(|s| s as usize) };
    let summary = train(&data, task, &config, &args.out, &options, &mut |e| {
        if !quiet {
            eprintln!(
                "step {:>7}  critic loss {:+.4}  reward on D_E {:+.4}  action MSE on D_E {:.4}  true return {:.1} ± {:.1} (length {:.0})",
                e.step, e.critic_loss, e.mean_reward, e.action_mse, e.mean_return, e.std_return, e.mean_length
            );
        }
    })?;
    let Some(last) = summary.evals.last() else {
        println!("stopped before the first evaluation; resume with --resume");
        return Ok(ExitCode::SUCCESS);
    };
    println!(
        "IQ-Learn on {} expert transitions of {}: its policy's true return {:.1} ± {:.1} at step {}",
        summary.expert_transitions, summary.task, last.mean_return, last.std_return, last.step
    );
    crate::offline::print_normalised_score(task, last.mean_return);
    if last.step == config.steps {
        println!("policy written to {}", summary.policy_dir.display());
        println!("implicit reward written to {}", summary.reward_dir.display());
    }
    Ok(ExitCode::SUCCESS)
}
