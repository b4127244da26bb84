//! `bicql dac`: the online DAC baseline (SAC on a discriminator learnt against the dataset's
//! expert transitions), measured by the true return like every SAC run.

use crate::sac::show_progress;
use bicql_core::budget::Budget;
use bicql_core::dac::{train, DacConfig};
use bicql_core::sac::{SacConfig, TrainOptions};
use bicql_core::store;
use bicql_envs::Task;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct DacArgs {
    /// The dataset (HDF5, D4RL's layout); the discriminator learns from its expert transitions
    /// (all of them when none are marked).
    #[arg(long)]
    data: PathBuf,
    /// The task (default: the dataset's own, from its metadata).
    #[arg(long)]
    task: Option<Task>,
    /// Output folder: a SAC run (evals.csv, train.csv, log.jsonl with the discriminator's
    /// statistics, policies/, checkpoints/) plus dac.json.
    #[arg(long)]
    out: PathBuf,
    /// The agent's env steps, as for SAC on a learned reward in `bicql run`: quick 30k,
    /// default the task's (Hopper 300k, Walker2d 1M, HalfCheetah 400k, Ant 900k), full 1M.
    #[arg(long, value_enum, default_value = "default")]
    budget: Budget,
    /// Env steps (overrides the budget's).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed of the agent and of the discriminator.
    #[arg(long)]
    seed: Option<u64>,
    /// A JSON file of DacConfig fields (the discriminator; the rest keep their defaults, except
    /// `reward` and `absorbing_states`, which when left out mean the variant before absorbing
    /// states, `non-negative` and off, so earlier runs read as they were; without a file DAC is
    /// the paper's: absorbing states and the logit).
    #[arg(long)]
    config: Option<PathBuf>,
    /// A JSON file of SacConfig fields replacing the budget's SAC settings.
    #[arg(long)]
    sac_config: Option<PathBuf>,
    #[command(flatten)]
    control: crate::args::RunControl,
}

pub fn run(args: DacArgs) -> anyhow::Result<ExitCode> {
    let (data, task) = crate::offline::dataset_and_task(&args.data, args.task)?;
    let (mut sac_config, config): (SacConfig, DacConfig) = if args.control.resume {
        let (path, saved) = crate::args::saved_run(&args.out)?;
        let sac: SacConfig = serde_json::from_value(saved["config"].clone())
            .map_err(|e| anyhow::anyhow!("{}: field `config`: {e}", path.display()))?;
        let dac: DacConfig = store::read_json(&args.out.join("dac.json"))?;
        // Giving the run's own command again (its --seed, which is always the discriminator's,
        // included) resumes it; changing it does not.
        anyhow::ensure!(
            args.config.is_none() && args.sac_config.is_none() && args.seed.is_none_or(|s| s == dac.seed),
            "--resume continues the run's own configuration ({} and {}); only --steps may change it",
            path.display(),
            args.out.join("dac.json").display()
        );
        (sac, dac)
    } else {
        let seed = args.seed.unwrap_or(0);
        let sac = match &args.sac_config {
            Some(path) => store::read_config(path)?,
            None => SacConfig { seed, ..SacConfig::for_budget(args.budget, task) },
        };
        let dac = match &args.config {
            Some(path) => store::read_config::<DacConfig>(path)?,
            None => DacConfig::default(),
        };
        (sac, DacConfig { seed: args.seed.unwrap_or(dac.seed), ..dac })
    };
    if let Some(steps) = args.steps {
        sac_config.total_steps = steps;
    }
    let bar = crate::progress::bar(sac_config.total_steps, "DAC env steps", args.control.quiet);
    let options = TrainOptions { resume: args.control.resume, stop_at: args.control.stop_at };
    let summary = train(&data, task, &sac_config, &config, &args.out, &options, &mut |p| show_progress(&bar, p))?;
    bar.finish_and_clear();
    println!(
        "{} DAC on {} expert transitions of {}: {} env steps, {:.0} s",
        if summary.finished { "finished" } else { "stopped" },
        data.expert_indices().len(),
        summary.task,
        summary.env_steps,
        summary.wall_s
    );
    match summary.last_eval {
        Some((step, mean, std)) => {
            println!("last evaluation: true return {mean:.1} ± {std:.1} at step {step}");
            crate::offline::print_normalised_score(task, mean);
        }
        None => println!("stopped before the first evaluation; resume with --resume"),
    }
    println!("outputs in {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
