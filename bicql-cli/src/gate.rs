//! `bicql gate`: a saved reward gated by the support of its demonstrations (bicql_core::support).

use bicql_core::bicql::SupportGate;
use bicql_core::reward::RewardModel;
use bicql_core::support::SupportFeatures;
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, ValueEnum)]
enum Features {
    /// The observation.
    States,
    /// The observation and the action.
    StateActions,
}

#[derive(Args)]
pub struct GateArgs {
    /// The reward folder to gate.
    #[arg(long)]
    reward: PathBuf,
    /// The dataset whose expert transitions (D_E) are the support (e.g. RUN/demonstrations.hdf5).
    #[arg(long)]
    data: PathBuf,
    /// Where to write the gated reward (a new reward folder).
    #[arg(long)]
    out: PathBuf,
    /// What the distance is measured on.
    #[arg(long, value_enum, default_value = "states")]
    features: Features,
    /// The gate's width d₀ as a multiple of the median distance between demonstrations.
    #[arg(long, default_value_t = 1.0)]
    width: f64,
    /// The occupancy gate: each demonstration point pays for a share of an episode's 1000 steps,
    /// so revisiting the same states stops paying (bicql_core::support::Support::coupled_gate).
    #[arg(long)]
    occupancy: bool,
    /// With `--occupancy`: the demonstrations' mass against one episode's — each point pays for
    /// SLACK times its share of the 1000 steps. 1 (the default) couples an episode to the whole
    /// support, so its last steps are paid from what is left far away, the expert's too; above 1
    /// an expert-like episode keeps finding fresh points to its end while revisits still use up
    /// their neighbourhood.
    #[arg(long, default_value_t = 1.0, value_name = "SLACK", requires = "occupancy")]
    occupancy_slack: f64,
}

pub fn run(args: GateArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.width.is_finite() && args.width > 0.0, "--width must be a positive number");
    anyhow::ensure!(
        args.occupancy_slack.is_finite() && args.occupancy_slack >= 1.0,
        "--occupancy-slack must be a number ≥ 1 (1: an episode's steps against the whole support)"
    );
    bicql_core::store::ensure_new_folder(&args.out)?;
    let (model, data) = crate::args::reward_and_data(&args.reward, &args.data)?;
    let features = match args.features {
        Features::States => SupportFeatures::States,
        Features::StateActions => SupportFeatures::StateActions,
    };
    let gate =
        SupportGate { features, width: args.width, occupancy: args.occupancy, occupancy_slack: args.occupancy_slack };
    let support =
        RewardModel::demonstration_support(&data, features, args.width, gate.episode_mass()).ok_or_else(|| {
            anyhow::anyhow!("{}: fewer than two distinct expert transitions to fit a support to", args.data.display())
        })?;
    println!(
        "support of {} expert transitions ({features:?}), width {:.3} standardised units",
        support.len(),
        support.width
    );
    let gated = model.with_support(Some(support));
    gated.save_new(&args.out)?;
    println!("gated reward written to {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
