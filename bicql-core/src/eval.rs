//! Measuring a policy by its true return: deterministic episodes, in parallel.

use crate::nn::MlpTape;
use crate::policy::Policy;
use crate::reward::RewardSource;
use bicql_envs::rollout::{run_episode, EpisodeStats, ReturnSummary};
use bicql_envs::{Env, EnvError, Task};
use rayon::prelude::*;

/// Seeds of evaluation episodes start here, far from training seeds.
pub const EVAL_SEED_BASE: u64 = 1_000_000_000;

/// Runs `episodes` deterministic episodes of `policy` on `task` (episode `i` resets with seed
/// `seed + i`), in parallel on the current rayon pool. The result does not depend on the
/// thread count.
pub fn evaluate(policy: &Policy, task: Task, episodes: usize, seed: u64) -> Result<Vec<EpisodeStats>, EnvError> {
    (0..episodes as u64)
        .into_par_iter()
        .map(|i| {
            let mut env = task.make()?;
            let mut tape = MlpTape::default();
            // One episode is serial work: keep the network on this thread.
            crate::nn::serial(|| {
                run_episode(&mut env, seed.wrapping_add(i), |obs| policy.act_deterministic(obs, &mut tape))
            })
        })
        .collect()
}

/// [`evaluate`] and its summary.
pub fn evaluate_summary(policy: &Policy, task: Task, episodes: usize, seed: u64) -> Result<ReturnSummary, EnvError> {
    Ok(ReturnSummary::of(&evaluate(policy, task, episodes, seed)?))
}

/// D4RL's normalised score, ×100: `100 (R − R_random) / (R_expert − R_random)`.
pub fn normalized_score(ret: f64, random: f64, expert: f64) -> f64 {
    100.0 * (ret - random) / (expert - random)
}

/// The first env step of an evaluation curve `(step, mean return)` at or above `threshold`.
pub fn steps_to_reach(curve: &[(u64, f64)], threshold: f64) -> Option<u64> {
    curve.iter().find(|(_, r)| *r >= threshold).map(|(s, _)| *s)
}

/// One deterministic episode measured twice: by the task's true reward and by a learned one.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TwoReturns {
    /// The episode by the task's reward: seed, true return, length, termination.
    pub episode: EpisodeStats,
    /// The sum of the learned reward (as scaled by the model) over the same steps.
    pub learned_return: f64,
}

/// [`evaluate`], also summing `reward` over every step: what a learned reward thinks of a
/// policy beside what the task pays (e.g. whether standing still scores as well as the
/// expert's gait). In parallel; the result does not depend on the thread count.
pub fn evaluate_with_reward<R: RewardSource + Clone + Sync>(
    policy: &Policy,
    task: Task,
    episodes: usize,
    seed: u64,
    reward: &R,
) -> Result<Vec<TwoReturns>, EnvError> {
    (0..episodes as u64)
        .into_par_iter()
        .map(|i| {
            let mut env = task.make()?;
            let (mut tape, mut reward) = (MlpTape::default(), reward.clone());
            crate::nn::serial(|| {
                let seed = seed.wrapping_add(i);
                let mut obs = env.reset(Some(seed))?;
                reward.episode_start();
                let mut out = TwoReturns {
                    episode: EpisodeStats { seed, episode_return: 0.0, length: 0, terminated: false },
                    learned_return: 0.0,
                };
                loop {
                    let action = policy.act_deterministic(&obs, &mut tape);
                    let step = env.step(&action)?;
                    out.learned_return += reward.reward(&obs, &action, &step.obs, step.reward);
                    out.episode.episode_return += step.reward;
                    out.episode.length += 1;
                    if step.done() {
                        out.episode.terminated = step.terminated;
                        return Ok(out);
                    }
                    obs = step.obs;
                }
            })
        })
        .collect()
}
