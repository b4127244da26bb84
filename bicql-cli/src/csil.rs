//! `bicql csil`: CSIL's coherent reward from a stationary behavioural-cloning policy fitted on a
//! dataset's expert transitions.

use bicql_core::csil::{train, CsilConfig, CsilOptions};
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct CsilArgs {
    /// The dataset (HDF5, D4RL's layout); CSIL fits its expert transitions (all of them when none
    /// are marked).
    #[arg(long)]
    data: PathBuf,
    /// The task (default: the dataset's own, from its metadata).
    #[arg(long)]
    task: Option<Task>,
    /// Output folder: reward/ (what `bicql sac --reward` and `bicql audit` read), losses.csv,
    /// checkpoints/, summary.json.
    #[arg(long)]
    out: PathBuf,
    /// Gradient steps (default 20,000).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// A JSON file of CsilConfig fields (the rest keep their defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    control: crate::args::RunControl,
}

pub fn run(args: CsilArgs) -> anyhow::Result<ExitCode> {
    let (data, task) = crate::offline::dataset_and_task(&args.data, args.task)?;
    let mut config: CsilConfig =
        crate::offline::config_of(&args.out, args.control.resume, args.config.as_deref(), args.seed)?;
    if let Some(steps) = args.steps {
        config.steps = steps;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    let quiet = args.control.quiet;
    let options = CsilOptions { resume: args.control.resume, stop_at: args.control.stop_at.map(|s| s as usize) };
    let summary = train(&data, task, &config, &args.out, &options, &mut |l| {
        if !quiet {
            eprintln!("step {:>7}  loss {:+.4}  reward on the batch {:+.4}", l.step, l.loss, l.reward_on_batch);
        }
    })?;
    match summary.logs.last() {
        Some(last) if last.step == config.steps => {
            println!(
                "CSIL on {} expert transitions of {}: loss {:+.4}, reward per step on the last batch {:+.4}",
                summary.expert_transitions, summary.task, last.loss, last.reward_on_batch
            );
            println!("reward written to {}", summary.reward_dir.display());
        }
        _ => println!("stopped before the end; resume with --resume"),
    }
    Ok(ExitCode::SUCCESS)
}
