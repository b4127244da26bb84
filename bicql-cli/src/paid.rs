//! `bicql paid`: what a saved reward pays per step on a dataset's transitions — with the data's
//! own actions and with zero or uniform actions at the same states, gated as saved and ungated —
//! and the mean potential Φ(s) of its shaping: the numbers behind a diagnosis like "the reward
//! barely depends on the action where the demonstrations are".

use bicql_core::reward::{RewardScaling, RewardSource};
use clap::Args;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct PaidArgs {
    /// The reward folder.
    #[arg(long)]
    reward: PathBuf,
    /// The dataset (D4RL HDF5) whose transitions are paid, episode by episode.
    #[arg(long)]
    data: PathBuf,
    /// How the reward is scaled (as `bicql sac --reward-scaling`).
    #[arg(long, default_value = "non-negative")]
    reward_scaling: RewardScaling,
    /// Seed of the uniform actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(args: PaidArgs) -> anyhow::Result<ExitCode> {
    let (model, data) = crate::args::reward_and_data(&args.reward, &args.data)?;
    let model = model.scaled(args.reward_scaling);
    anyhow::ensure!(!data.is_empty(), "{}: the dataset holds no transitions", args.data.display());
    let widen = |xs: &[f32]| xs.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let uniform: Vec<Vec<f64>> =
        (0..data.len()).map(|_| (0..data.act_dim).map(|_| rng.gen_range(-1.0..1.0)).collect()).collect();
    let ungated = model.clone().with_support(None);
    println!("{} on {} transitions of {}", model.describe(), data.len(), args.data.display());
    println!("\n| actions | per step, as saved | per step, ungated |\n|---|---:|---:|");
    for name in ["the data's", "zero", "uniform"] {
        let action = |i: usize| match name {
            "zero" => vec![0.0; data.act_dim],
            "uniform" => uniform[i].clone(),
            _ => widen(data.action(i)),
        };
        let mut means = [0.0f64; 2];
        for (k, reward) in [model.clone(), ungated.clone()].iter_mut().enumerate() {
            let mut total = 0.0;
            for episode in data.episodes() {
                reward.episode_start();
                for i in episode {
                    total += reward.reward(&widen(data.obs(i)), &action(i), &widen(data.next_obs(i)), 0.0);
                }
            }
            means[k] = total / data.len() as f64;
        }
        println!("| {name} | {:.3} | {:.3} |", means[0], means[1]);
    }
    if let Some(mut shaping) = model.shaping.clone() {
        let phi: Vec<f64> = (0..data.len()).map(|i| shaping.potential(&widen(data.obs(i)))).collect();
        let (mean, std) = bicql_core::stats::mean_std(&phi);
        println!("\nthe shaping's potential Φ(s) over the data's states: mean {mean:.3}, std {std:.3}");
    }
    Ok(ExitCode::SUCCESS)
}
