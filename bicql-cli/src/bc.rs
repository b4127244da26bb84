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
    /// Write over an earlier BC in --out (without it, a folder that holds anything is refused
    /// before training, so a BC policy, or another command's run, is not replaced by accident).
    #[arg(long)]
    replace: bool,
}

/// Refuses an output folder that holds files, unless they are an earlier BC's and `replace` is
/// given: BC writes `config.json` and `policy/`, which would destroy another command's run (its
/// configuration is what `--resume` reads) or an earlier BC policy.
fn check_out(out: &std::path::Path, replace: bool) -> anyhow::Result<()> {
    let Err(not_new) = store::ensure_new_folder(out) else { return Ok(()) };
    let is_bc = std::fs::read(out.join("config.json"))
        .ok()
        .and_then(|bytes| serde_json::from_slice::<serde_json::Value>(&bytes).ok())
        .is_some_and(|v| v["algorithm"] == "BC");
    if !is_bc {
        return Err(not_new.into());
    }
    anyhow::ensure!(
        replace,
        "{} already holds a BC policy: pass --replace to write over it, or choose another --out",
        out.display()
    );
    Ok(())
}

pub fn run(args: BcArgs) -> anyhow::Result<ExitCode> {
    check_out(&args.out, args.replace)?;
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
