//! Where a learner's reward comes from: the task's own reward, or a learned model of it.
//!
//! SAC asks a [`RewardSource`] for the reward of every transition it collects and stores that
//! reward in its replay buffer; the task's true reward is always logged beside it, so an agent
//! trained on a learned reward is still measured by the true return.

/// A reward for transitions `(s, a, s')`.
pub trait RewardSource: Send {
    /// What this reward is, for logs and reports (e.g. `true reward of Hopper-v4`).
    fn describe(&self) -> String;
    /// The reward of one transition; `env_reward` is what the task paid, which a learned reward
    /// must ignore.
    fn reward(&mut self, obs: &[f64], action: &[f64], next_obs: &[f64], env_reward: f64) -> f64;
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
