//! `bicql bc`: the behavioural-cloning baseline on a dataset's expert transitions.

use bicql_core::bc::{train, BcConfig};
use bicql_core::store;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct BcArgs {
    /// The dataset (HDF5, D4RL's layout); BC fits its expert transitions (all of them when none
    /// are marked).
    #[arg(long)]
    data: PathBuf,
    /// The task (default: the dataset's own, from its metadata).
    #[arg(long)]
    task: Option<Task>,
    /// Output folder: policy/, evals.csv, summary.json.
    #[arg(long)]
    out: PathBuf,
    /// Gradient steps (default 20,000).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// A JSON file of BcConfig fields (the rest keep their defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// No progress lines.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: BcArgs) -> anyhow::Result<ExitCode> {
    let (data, task) = crate::offline::dataset_and_task(&args.data, args.task)?;
    let mut config = match &args.config {
        Some(path) => store::read_config::<BcConfig>(path)?,
        None => BcConfig::default(),
    };
    if let Some(steps) = args.steps {
        config.steps = steps;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    let quiet = args.quiet;
    let summary = train(&data, task, &config, &args.out, &mut |e| {
        if !quiet {
            eprintln!(
                "step {:>7}  action MSE {:.5}  true return {:.1} ± {:.1} (length {:.0})",
                e.step, e.loss, e.mean_return, e.std_return, e.mean_length
            );
        }
    })?;
    let last = summary.evals.last().expect("BC measures at its last step");
    println!(
        "BC on {} expert transitions of {}: final true return {:.1} ± {:.1} after {} steps",
        summary.expert_transitions, summary.task, last.mean_return, last.std_return, last.step
    );
    crate::offline::print_normalised_score(task, last.mean_return);
    println!("policy written to {}", summary.policy_dir.display());
    Ok(ExitCode::SUCCESS)
}
