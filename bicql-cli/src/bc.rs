//! `bicql bc`: the behavioural-cloning baseline on a dataset's expert transitions.

use bicql_core::bc::{train, BcConfig};
use bicql_core::dataset::Dataset;
use bicql_core::eval::normalized_score;
use bicql_core::experts::load_returns;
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
    let data = Dataset::read_hdf5(&args.data)?;
    let task = match args.task.or_else(|| data.metadata.task.as_deref().and_then(|t| t.parse().ok())) {
        Some(t) => t,
        None => anyhow::bail!("{}: the dataset names no task; pass --task", args.data.display()),
    };
    data.check(&args.data, Some(task))?;
    let mut config = match &args.config {
        Some(path) => store::read_json::<BcConfig>(path)?,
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
    if let Ok(returns) = load_returns(&crate::paths::policies_dir(task)) {
        let score = normalized_score(last.mean_return, returns.random.mean_return, returns.expert.mean_return);
        println!(
            "normalised score {score:.1} (shipped expert {:.1}, random {:.1})",
            returns.expert.mean_return, returns.random.mean_return
        );
    }
    println!("policy written to {}", summary.policy_dir.display());
    Ok(ExitCode::SUCCESS)
}
