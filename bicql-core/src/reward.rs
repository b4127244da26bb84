//! Where a learner's reward comes from: the task's own reward, or a learned model of it.
//!
//! SAC asks a [`RewardSource`] for the reward of every transition it collects and stores that
//! reward in its replay buffer; the task's true reward is always logged beside it, so an agent
//! trained on a learned reward is still measured by the true return.
//!
//! A reward may also learn while the agent trains (DAC's discriminator, [`crate::dac`]): it then
//! overrides [`RewardSource::learn`] (one step before every agent update, from the agent's
//! replay buffer), [`RewardSource::relabel`] (the rewards of a sampled batch, recomputed with
//! the current model, so stale rewards stored at collection are never trained on) and the
//! checkpoint pair, so a killed run resumes exactly. A fixed reward keeps the defaults.

use crate::nn::{NamedTensor, NnError};
use crate::replay_buffer::{Batch, ReplayBuffer};

/// A reward for transitions `(s, a, s')`.
pub trait RewardSource: Send {
    /// What this reward is, for logs and reports (e.g. `true reward of Hopper-v4`).
    fn describe(&self) -> String;
    /// The reward of one transition; `env_reward` is what the task paid, which a learned reward
    /// must ignore.
    fn reward(&mut self, obs: &[f64], action: &[f64], next_obs: &[f64], env_reward: f64) -> f64;

    /// One learning step of an online reward, taken before each agent update, with the agent's
    /// replay buffer as its "policy" data; returns what to log (a JSON object). A fixed reward
    /// learns nothing.
    fn learn(&mut self, _replay: &ReplayBuffer) -> Result<Option<serde_json::Value>, NnError> {
        Ok(None)
    }

    /// Rewrites `batch.rewards` with the current reward of each transition. A fixed reward keeps
    /// the rewards stored at collection, which are already its own.
    fn relabel(&mut self, _batch: &mut Batch) {}

    /// The learning state of an online reward for the agent's checkpoint: its tensors and the
    /// rest as JSON (optimiser, random stream). `None` for a fixed reward.
    fn checkpoint(&self) -> Option<(Vec<NamedTensor>, serde_json::Value)> {
        None
    }

    /// Restores what [`RewardSource::checkpoint`] returned; the error says what does not fit.
    fn restore(&mut self, _tensors: &[NamedTensor], _state: &serde_json::Value) -> Result<(), String> {
        Ok(())
    }
}

/// The task's own reward.
#[derive(Debug, Clone, Copy, Default)]
pub struct EnvReward;

impl RewardSource for EnvReward {
    fn describe(&self) -> String {
        "the task's true reward".into()
    }

    fn reward(&mut self, _obs: &[f64], _action: &[f64], _next_obs: &[f64], env_reward: f64) -> f64 {
        env_reward
    }
}

/// Several learned rewards combined pessimistically: each transition is paid the *lowest* of
/// their (scaled) rewards. Where the models agree — near the demonstrations — this is their
/// common value; where they extrapolate differently, the agent gets the least optimistic one,
/// so a behaviour that one model overpays and another does not stops paying.
///
/// ```no_run
/// use bicql_core::bicql::{RewardModel, RewardScaling};
/// use bicql_core::reward::{LowestReward, RewardSource};
/// let load = |p: &str| RewardModel::load(std::path::Path::new(p)).map(|m| m.scaled(RewardScaling::NonNegative));
/// let mut reward = LowestReward::new(vec![load("runs/a/irl/reward")?, load("runs/b/irl/reward")?]).unwrap();
/// let r = reward.reward(&[0.0; 11], &[0.0; 3], &[0.0; 11], 0.0);
/// # Ok::<(), bicql_core::bicql::RewardError>(())
/// ```
#[derive(Clone)]
pub struct LowestReward {
    models: Vec<crate::bicql::RewardModel>,
}

impl LowestReward {
    /// At least one model, all of the same input sizes; `None` otherwise.
    pub fn new(models: Vec<crate::bicql::RewardModel>) -> Option<LowestReward> {
        let first = models.first()?;
        let dims = (first.card.obs_dim, first.card.act_dim);
        models.iter().all(|m| (m.card.obs_dim, m.card.act_dim) == dims).then_some(LowestReward { models })
    }
}

impl RewardSource for LowestReward {
    fn describe(&self) -> String {
        let parts: Vec<String> = self.models.iter().map(|m| m.describe()).collect();
        format!("the lowest of {} learned rewards: {}", parts.len(), parts.join("; "))
    }

    fn reward(&mut self, obs: &[f64], action: &[f64], next_obs: &[f64], env_reward: f64) -> f64 {
        self.models.iter_mut().map(|m| m.reward(obs, action, next_obs, env_reward)).fold(f64::INFINITY, f64::min)
    }
}
