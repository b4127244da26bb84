//! `bicql paid`: what a saved reward pays per step on a dataset's transitions — with the data's
//! own actions and with zero or uniform actions at the same states, gated as saved and ungated —
//! and the mean potential Φ(s) of its shaping: the numbers behind a diagnosis like "the reward
//! barely depends on the action where the demonstrations are".
//!
//! With `--along STEPS`, also what it pays per step in each block of STEPS steps of episode
//! time (with the data's actions): as saved, with the same support's nearest-neighbour gate in
//! place of an occupancy gate, and ungated. The occupancy gate is the one reward here that depends
//! on what the episode has already visited; this table shows how much that moves the pay along
//! an episode — what a critic that sees only (s, a) has to average.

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
    /// Also print the per-step pay (the data's actions) in blocks of this many steps of episode
    /// time: as saved, with the nearest-neighbour gate in place of an occupancy gate, ungated.
    #[arg(long, value_name = "STEPS")]
    along: Option<usize>,
}

pub fn run(args: PaidArgs) -> anyhow::Result<ExitCode> {
    let (model, data) = crate::args::reward_and_data(&args.reward, &args.data)?;
    let model = model.scaled(args.reward_scaling);
    anyhow::ensure!(!data.is_empty(), "{}: the dataset holds no transitions", args.data.display());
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
    if let Some(block) = args.along {
        anyhow::ensure!(block > 0, "--along must be a positive number of steps");
        print_along_the_episode(&model, &data, block);
    }
    if let Some(mut shaping) = model.shaping.clone() {
        let phi: Vec<f64> = (0..data.len()).map(|i| shaping.potential(&widen(data.obs(i)))).collect();
        let (mean, std) = bicql_core::stats::mean_std(&phi);
        println!("\nthe shaping's potential Φ(s) over the data's states: mean {mean:.3}, std {std:.3}");
    }
    Ok(ExitCode::SUCCESS)
}

/// The per-step pay in blocks of `block` steps of episode time, with the data's actions: the
/// reward as saved, with its support's nearest-neighbour gate (where it has an occupancy gate)
/// and ungated. A row per block that some episode reaches, with how many steps it averages.
fn print_along_the_episode(model: &bicql_core::reward::RewardModel, data: &bicql_core::dataset::Dataset, block: usize) {
    let occupancy = model.support.as_ref().is_some_and(|s| s.capacity.is_some());
    let mut variants = vec![("as saved", model.clone())];
    if occupancy {
        let nearest = model.support.clone().map(|mut s| {
            s.capacity = None;
            s
        });
        variants.push(("nearest-neighbour gate", model.clone().with_support(nearest)));
    }
    variants.push(("ungated", model.clone().with_support(None)));
    let longest = data.episodes().iter().map(|e| e.len()).max().unwrap_or(0);
    let blocks = longest.div_ceil(block);
    // sums[variant][block], and the steps each block holds (the same for every variant).
    let mut sums = vec![vec![0.0f64; blocks]; variants.len()];
    let mut steps = vec![0usize; blocks];
    // Every variant's pay, episode by episode, for the step-to-step table.
    let mut paid: Vec<Vec<Vec<f64>>> = vec![Vec::new(); variants.len()];
    for (k, (_, reward)) in variants.iter_mut().enumerate() {
        for episode in data.episodes() {
            reward.episode_start();
            let mut pay = Vec::with_capacity(episode.len());
            for (t, i) in episode.enumerate() {
                let r = reward.reward(&widen(data.obs(i)), &widen(data.action(i)), &widen(data.next_obs(i)), 0.0);
                sums[k][t / block] += r;
                pay.push(r);
                if k == 0 {
                    steps[t / block] += 1;
                }
            }
            paid[k].push(pay);
        }
    }
    let names: Vec<&str> = variants.iter().map(|(n, _)| *n).collect();
    println!("\nper step along the episode (the data's actions)\n");
    println!("| steps | transitions | {} |", names.join(" | "));
    println!("|---|---:|{}", "---:|".repeat(names.len()));
    for b in 0..blocks {
        let cells: Vec<String> = sums.iter().map(|s| format!("{:.3}", s[b] / steps[b] as f64)).collect();
        println!("| {}–{} | {} | {} |", b * block, (b + 1) * block - 1, steps[b], cells.join(" | "));
    }
    // How much each reward moves from one step to the next, beside the data's own rewards (the
    // task's, in files of `bicql dataset`): a critic regresses onto these, and a reward that jumps
    // from step to step at the same mean is harder to fit than a smooth one.
    let own: Vec<Vec<f64>> = data.episodes().into_iter().map(|e| e.map(|i| data.rewards[i] as f64).collect()).collect();
    // The ungated reward at the same states with the zero action: what of its movement comes from
    // the states alone (the rest comes from how it depends on the action).
    let mut ungated = model.clone().with_support(None);
    let zero = vec![0.0; data.act_dim];
    let states_only: Vec<Vec<f64>> = data
        .episodes()
        .into_iter()
        .map(|e| {
            ungated.episode_start();
            e.map(|i| ungated.reward(&widen(data.obs(i)), &zero, &widen(data.next_obs(i)), 0.0)).collect()
        })
        .collect();
    println!("\nstep to step along the episode (the data's actions, but where it says the zero action)\n");
    println!("| reward | mean per step | std per step | lag-1 autocorrelation | rms change per step / mean |");
    println!("|---|---:|---:|---:|---:|");
    let rows = names
        .iter()
        .zip(&paid)
        .map(|(n, p)| (n.to_string(), p))
        .chain([("ungated, the zero action".to_string(), &states_only), ("the data's rewards".to_string(), &own)]);
    for (name, episodes) in rows {
        let s = step_to_step(episodes);
        println!("| {name} | {:.3} | {:.3} | {:.3} | {:.3} |", s.mean, s.std, s.lag1, s.relative_change);
    }
}

/// Step-to-step statistics of per-step rewards over episodes ([`step_to_step`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct StepToStep {
    /// Mean over every step.
    mean: f64,
    /// Standard deviation over every step.
    std: f64,
    /// Pearson correlation of r_t with r_{t+1} over the pairs within episodes (NaN if constant).
    lag1: f64,
    /// √mean (r_{t+1} − r_t)² over those pairs, divided by |mean|.
    relative_change: f64,
}

fn step_to_step(episodes: &[Vec<f64>]) -> StepToStep {
    let all: Vec<f64> = episodes.iter().flatten().copied().collect();
    let (mean, std) = bicql_core::stats::mean_std(&all);
    let (now, next): (Vec<f64>, Vec<f64>) = episodes.iter().flat_map(|e| e.windows(2).map(|w| (w[0], w[1]))).unzip();
    let change = (now.iter().zip(&next).map(|(a, b)| (b - a).powi(2)).sum::<f64>() / now.len().max(1) as f64).sqrt();
    StepToStep { mean, std, lag1: bicql_core::stats::pearson(&now, &next), relative_change: change / mean.abs() }
}

/// A dataset's f32 row as the f64 slice a reward takes.
fn widen(xs: &[f32]) -> Vec<f64> {
    xs.iter().map(|&x| x as f64).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_smooth_reward_is_told_from_one_that_jumps_at_the_same_mean() {
        // A slow wave and the same values alternating with their mirror image about the mean.
        let smooth: Vec<f64> = (0..1257).map(|t| 2.0 + (t as f64 / 20.0).sin()).collect();
        let jumpy: Vec<f64> = smooth.iter().enumerate().map(|(t, r)| if t % 2 == 0 { *r } else { 4.0 - r }).collect();
        let (a, b) = (step_to_step(std::slice::from_ref(&smooth)), step_to_step(&[jumpy]));
        assert!((a.mean - 2.0).abs() < 0.05 && (a.mean - b.mean).abs() < 0.05);
        assert!(a.lag1 > 0.99 && b.lag1 < -0.9, "{a:?} {b:?}");
        assert!(a.relative_change < 0.05 && b.relative_change > 0.5, "{a:?} {b:?}");
        // Pairs never cross episodes: two constant episodes at different levels change nothing.
        let two = step_to_step(&[vec![1.0; 10], vec![3.0; 10]]);
        assert_eq!(two.relative_change, 0.0);
    }
}
