//! Running whole episodes: returns, lengths, and many episodes in parallel.

use crate::env::{Env, EnvError};
use crate::tasks::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// What one episode gave.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// The seed the episode's reset (and, for random policies, actions) used.
    pub seed: u64,
    /// Sum of rewards.
    pub episode_return: f64,
    /// Steps taken.
    pub length: usize,
    /// Whether it ended in a terminal state (rather than by truncation).
    pub terminated: bool,
}

/// Mean and (population) standard deviation of the returns of several episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReturnSummary {
    /// Number of episodes summarised.
    pub episodes: usize,
    /// Mean of the undiscounted episode returns (0 for no episodes).
    pub mean_return: f64,
    /// Population standard deviation of the returns.
    pub std_return: f64,
    /// Mean episode length in env steps.
    pub mean_length: f64,
}

impl ReturnSummary {
    /// Summarises episodes.
    pub fn of(episodes: &[EpisodeStats]) -> ReturnSummary {
        let n = episodes.len().max(1) as f64;
        let mean = episodes.iter().map(|e| e.episode_return).sum::<f64>() / n;
        let var = episodes.iter().map(|e| (e.episode_return - mean).powi(2)).sum::<f64>() / n;
        let mean_length = episodes.iter().map(|e| e.length as f64).sum::<f64>() / n;
        ReturnSummary { episodes: episodes.len(), mean_return: mean, std_return: var.sqrt(), mean_length }
    }
}

/// Runs one episode from `env.reset(Some(seed))` until it terminates or is truncated,
/// choosing actions with `policy(observation)`.
pub fn run_episode(
    env: &mut dyn Env,
    seed: u64,
    mut policy: impl FnMut(&[f64]) -> Vec<f64>,
) -> Result<EpisodeStats, EnvError> {
    let mut obs = env.reset(Some(seed))?;
    let mut stats = EpisodeStats { seed, episode_return: 0.0, length: 0, terminated: false };
    loop {
        let action = policy(&obs);
        let step = env.step(&action)?;
        stats.episode_return += step.reward;
        stats.length += 1;
        if step.done() {
            stats.terminated = step.terminated;
            return Ok(stats);
        }
        obs = step.obs;
    }
}

/// A policy that draws every action uniformly from the action box, from its own stream.
pub fn uniform_random_policy(low: Vec<f64>, high: Vec<f64>, seed: u64) -> impl FnMut(&[f64]) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move |_obs| low.iter().zip(&high).map(|(&l, &h)| l + (h - l) * rng.gen::<f64>()).collect()
}

/// Episodes `seed, seed + 1, ...` of `task` under the uniform random policy, run in parallel
/// on the current rayon pool. Episode `i` resets with seed `seed + i` and draws its actions
/// from a stream seeded the same way, so the result does not depend on the thread count.
pub fn random_policy_episodes(task: Task, episodes: usize, seed: u64) -> Result<Vec<EpisodeStats>, EnvError> {
    (0..episodes as u64)
        .into_par_iter()
        .map(|i| {
            let mut env = task.make()?;
            let space = env.spec().action_space.clone();
            let policy = uniform_random_policy(space.low, space.high, seed.wrapping_add(i) ^ 0x5eed_ac71_0000_0000);
            run_episode(&mut env, seed.wrapping_add(i), policy)
        })
        .collect()
}
