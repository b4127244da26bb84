//! `bicql shape`: a saved reward with potential-based shaping toward its demonstrations' states
//! (bicql_core::shaping); its gate and networks are kept as they are.

use bicql_core::dataset::Dataset;
use bicql_core::reward::RewardModel;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ShapeArgs {
    /// The reward folder to shape.
    #[arg(long)]
    reward: PathBuf,
    /// The dataset whose expert states (of D_E) the potential is measured to (e.g. RUN/demonstrations.hdf5).
    #[arg(long)]
    data: PathBuf,
    /// Where to write the shaped reward (a new reward folder).
    #[arg(long)]
    out: PathBuf,
    /// β: the potential Φ on a demonstration state, in units of the non-negatively scaled reward.
    #[arg(long)]
    scale: f64,
    /// The kernel's width d₀ as a multiple of the median distance between demonstration states.
    #[arg(long, default_value_t = 3.0)]
    width: f64,
}

pub fn run(args: ShapeArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.scale.is_finite() && args.scale > 0.0, "--scale must be a positive number (β)");
    anyhow::ensure!(args.width.is_finite() && args.width > 0.0, "--width must be a positive number");
    anyhow::ensure!(
        args.out != args.reward,
        "--out {} is the reward folder itself; write the shaped reward to a new folder",
        args.out.display()
    );
    let model = RewardModel::load(&args.reward)?;
    let data = Dataset::read_hdf5(&args.data)?;
    anyhow::ensure!(
        (data.obs_dim, data.act_dim) == (model.card.obs_dim, model.card.act_dim),
        "{}: the data has {} + {} dimensions, the reward {} takes {} + {}",
        args.data.display(),
        data.obs_dim,
        data.act_dim,
        args.reward.display(),
        model.card.obs_dim,
        model.card.act_dim
    );
    let shaping = RewardModel::demonstration_shaping(&data, args.scale, args.width)
        .map_err(anyhow::Error::msg)?
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: fewer than two distinct expert transitions to fit the potential to",
                args.data.display()
            )
        })?;
    println!(
        "potential of scale {} on {} expert states, width {:.3} standardised units",
        shaping.scale,
        shaping.support.len(),
        shaping.support.width
    );
    let shaped = model.with_shaping(Some(shaping));
    shaped.save(&args.out)?;
    println!("shaped reward written to {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
