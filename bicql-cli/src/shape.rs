//! `bicql shape`: a saved reward with potential-based shaping (bicql_core::shaping) — toward its
//! demonstrations' states (`--data`), or by the soft value of the critic learned with it
//! (`--critic`); its gate and networks are kept as they are.

use bicql_core::reward::RewardModel;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ShapeArgs {
    /// The reward folder to shape.
    #[arg(long)]
    reward: PathBuf,
    /// The dataset whose expert states (of D_E) the distance potential is measured to (e.g.
    /// RUN/demonstrations.hdf5).
    #[arg(long, conflicts_with = "critic", required_unless_present = "critic")]
    data: Option<PathBuf>,
    /// The critic learned with the reward (RUN/irl/q/q.safetensors): Φ = β × its soft value, in the
    /// scaled reward's units, instead of the distance potential.
    #[arg(long)]
    critic: Option<PathBuf>,
    /// The fixed uniform actions of the critic's soft value.
    #[arg(long, default_value_t = 64)]
    samples: usize,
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
    bicql_core::store::ensure_new_folder(&args.out)?;
    if let Some(critic) = &args.critic {
        let most = bicql_core::reward::MAX_SOFT_VALUE_SAMPLES;
        anyhow::ensure!((1..=most).contains(&args.samples), "--samples is {}; it must be 1 to {most}", args.samples);
        let model = RewardModel::load(&args.reward)?;
        let shaping = model.critic_shaping(critic, args.scale, args.samples)?;
        println!("potential of {} × the soft value of the critic {}", shaping.scale, critic.display());
        model.with_shaping(Some(shaping)).save_new(&args.out)?;
        println!("shaped reward written to {}", args.out.display());
        return Ok(ExitCode::SUCCESS);
    }
    let Some(data_path) = args.data.as_ref() else {
        anyhow::bail!("pass --data DEMOS.hdf5 (the distance potential) or --critic Q.safetensors");
    };
    let (model, data) = crate::args::reward_and_data(&args.reward, data_path)?;
    let shaping = RewardModel::demonstration_shaping(&data, args.scale, args.width)
        .map_err(anyhow::Error::msg)?
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: fewer than two distinct expert transitions to fit the potential to",
                data_path.display()
            )
        })?;
    if let Some(support) = shaping.support() {
        println!(
            "potential of scale {} on {} expert states, width {:.3} standardised units",
            shaping.scale,
            support.len(),
            support.width
        );
    }
    let shaped = model.with_shaping(Some(shaping));
    shaped.save_new(&args.out)?;
    println!("shaped reward written to {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
