//! Measuring a policy by its true return: deterministic episodes, in parallel.

use crate::nn::MlpTape;
use crate::policy::Policy;
use bicql_envs::rollout::{run_episode, EpisodeStats, ReturnSummary};
use bicql_envs::{EnvError, Task};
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
